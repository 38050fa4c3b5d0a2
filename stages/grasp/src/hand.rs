//! The grasping hand on its own: its joints and rest axes read from the body model, hand-local
//! skinning (wrist transform + 15 finger joints), and closing the fingers joint by joint until
//! they touch.
//!
//! Hand-local skinning uses the model's skinning weights but not its pose correctives (they
//! depend on the whole body's pose): on the fingers they move vertices by millimetres. The
//! whole-body solve and every reported metric use the full forward pass.

use body::{joint_index, BodyModel, PartSets, ShapedBody};
use glam::{DMat3, DVec3};

use crate::geometry::{ObjectGeom, SceneGeom};
use serde::{Deserialize, Serialize};

/// Which hand grasps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
    /// Offset of the hand's 45 values in the 165-value full pose.
    pub fn pose_offset(self) -> usize {
        match self {
            Side::Left => 75,
            Side::Right => 120,
        }
    }
}

/// SMPL-X finger order of the hand joints.
pub const FINGERS: [&str; 5] = ["index", "middle", "pinky", "ring", "thumb"];
pub const THUMB: usize = 4;

/// One hand vertex: model index and its skinning weights over the hand's joints (slot 0 is
/// the wrist, slots 1..=15 the finger joints; weights on joints above the wrist go to slot 0).
#[derive(Clone, Debug)]
struct HandVertex {
    index: u32,
    weights: Vec<(usize, f64)>,
    /// Finger joint slot (0..15) of the dominant joint, `None` for the palm (wrist).
    segment: Option<usize>,
}

/// The hand of one side, derived from a shaped body.
#[derive(Clone, Debug)]
pub struct HandModel {
    pub side: Side,
    /// Model joint indices: the wrist, then the 15 finger joints in SMPL-X order.
    pub joints: [usize; 16],
    /// Rest positions of those joints (shaped body).
    pub rest: [DVec3; 16],
    /// Rest frame: out of the palm, wrist to middle knuckle, pinky to index knuckle.
    pub palm_normal: DVec3,
    pub finger_dir: DVec3,
    pub lateral: DVec3,
    /// Mean of the palm vertices at rest.
    pub palm_center: DVec3,
    /// Per finger joint, the rest-frame flexion axis (curls toward the palm side).
    pub flex_axis: [DVec3; 15],
    verts: Vec<HandVertex>,
    v_rest: Vec<DVec3>,
    /// Indices into `verts` of the palm vertices and of each finger's tip vertices.
    palm: Vec<usize>,
    tips: [Vec<usize>; 5],
}

/// A placement of the hand: wrist world rotation and position, and the 45 finger values.
#[derive(Clone, Debug, PartialEq)]
pub struct HandPose {
    pub wrist_rot: DMat3,
    pub wrist_pos: DVec3,
    pub fingers: [f64; 45],
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CloseSettings {
    /// A segment stops closing when a vertex comes within this distance of the object, m.
    pub contact_gap_m: f64,
    /// Largest flexion per joint, rad.
    pub max_flex_rad: f64,
    /// Search step before bisection, rad.
    pub step_rad: f64,
}

impl Default for CloseSettings {
    fn default() -> Self {
        CloseSettings { contact_gap_m: 0.001, max_flex_rad: 1.6, step_rad: 0.08 }
    }
}

/// The distance [`HandModel::close`] stops the fingers at: the nearer of the object and the
/// scene. `close` only compares it with 0 and the contact gap, so the object's distance is
/// asked within just beyond the gap (exact below it, the bound above it), which lets the
/// object's far-field grid answer most vertices without a search. The scene keeps the
/// caller's `scene_bound`: beyond it the scene's sign comes from the occupancy grid, not the
/// surface, so the bound is part of its answer.
pub fn stop_distance<'a>(
    object: &'a ObjectGeom,
    scene: &'a SceneGeom<'a>,
    s: &CloseSettings,
    scene_bound: f64,
) -> impl Fn(DVec3) -> f64 + 'a {
    let near = s.contact_gap_m + 1e-4;
    move |p: DVec3| object.distance(p, near).min(scene.distance(p, scene_bound))
}

fn idx(name: &str) -> anyhow::Result<usize> {
    joint_index(name).ok_or_else(|| anyhow::anyhow!("no SMPL-X joint `{name}`"))
}

impl HandModel {
    pub fn new(model: &BodyModel, shaped: &ShapedBody, parts: &PartSets, side: Side) -> anyhow::Result<HandModel> {
        anyhow::ensure!(model.num_joints() == body::SMPLX_NUM_JOINTS, "the grasp needs the SMPL-X joint layout");
        let s = side.name();
        let mut joints = [0usize; 16];
        joints[0] = idx(&format!("{s}_wrist"))?;
        for (f, name) in FINGERS.iter().enumerate() {
            for k in 0..3 {
                joints[1 + 3 * f + k] = idx(&format!("{s}_{name}{}", k + 1))?;
            }
        }
        let rest = joints.map(|j| shaped.joints_rest[j]);
        let r = |name: &str| -> anyhow::Result<DVec3> { Ok(shaped.joints_rest[idx(&format!("{s}_{name}"))?]) };
        // The same palm frame as body::parts (so the palm part set and this normal agree).
        let sign = if side == Side::Left { 1.0 } else { -1.0 };
        let a = r("middle1")? - rest[0];
        let b = r("index1")? - r("pinky1")?;
        let palm_normal = (sign * a.cross(b)).normalize_or_zero();
        anyhow::ensure!(palm_normal != DVec3::ZERO, "degenerate hand: the knuckles are in line with the wrist");
        let finger_dir = (a - palm_normal * a.dot(palm_normal)).normalize();
        let lateral = (b - palm_normal * b.dot(palm_normal) - finger_dir * b.dot(finger_dir)).normalize();
        let nv = model.num_vertices();
        let v_rest: Vec<DVec3> = (0..nv)
            .map(|v| DVec3::new(shaped.v_shaped[3 * v], shaped.v_shaped[3 * v + 1], shaped.v_shaped[3 * v + 2]))
            .collect();
        let (hand_set, palm_set, tip_set) = match side {
            Side::Left => (&parts.left_hand, &parts.left_palm, &parts.left_fingertips),
            Side::Right => (&parts.right_hand, &parts.right_palm, &parts.right_fingertips),
        };
        anyhow::ensure!(!hand_set.is_empty() && !palm_set.is_empty(), "the body model has no {s} hand vertices");
        let w = model.weights();
        let mut verts = Vec::with_capacity(hand_set.len());
        for &v in hand_set {
            let row = w.row(v as usize);
            let mut weights: Vec<(usize, f64)> = Vec::new();
            let mut best = (0usize, -1.0f64);
            for (j, &wj) in row.iter().enumerate() {
                if wj == 0.0 {
                    continue;
                }
                let slot = joints.iter().position(|&h| h == j).unwrap_or(0);
                match weights.iter_mut().find(|e| e.0 == slot) {
                    Some(e) => e.1 += wj,
                    None => weights.push((slot, wj)),
                }
                if wj > best.1 {
                    best = (slot, wj);
                }
            }
            verts.push(HandVertex { index: v, weights, segment: (best.0 > 0).then(|| best.0 - 1) });
        }
        let pos_of = |list: &[u32]| -> Vec<usize> {
            list.iter().filter_map(|v| verts.iter().position(|h| h.index == *v)).collect()
        };
        let palm = pos_of(palm_set);
        let palm_center =
            palm.iter().map(|&i| v_rest[verts[i].index as usize]).sum::<DVec3>() / palm.len().max(1) as f64;
        let mut tips: [Vec<usize>; 5] = Default::default();
        for i in pos_of(tip_set) {
            if let Some(seg) = verts[i].segment {
                tips[seg / 3].push(i);
            }
        }
        // Finger flexion: rotating the bone direction u about u x n moves it toward n (the
        // palm side). The thumb curls toward a point in front of the palm instead, which
        // makes it oppose the fingers whatever its rest direction.
        let mut flex_axis = [DVec3::ZERO; 15];
        let grip_point = palm_center + palm_normal * 0.04 + finger_dir * 0.03;
        for f in 0..5 {
            for k in 0..3 {
                let slot = 3 * f + k;
                let here = rest[1 + slot];
                let next = if k < 2 { rest[2 + slot] } else { here + (here - rest[slot]) };
                let u = (next - here).normalize_or_zero();
                let toward = if f == THUMB { (grip_point - here).normalize_or_zero() } else { palm_normal };
                flex_axis[slot] = u.cross(toward).normalize_or_zero();
            }
        }
        Ok(HandModel {
            side,
            joints,
            rest,
            palm_normal,
            finger_dir,
            lateral,
            palm_center,
            flex_axis,
            verts,
            v_rest,
            palm,
            tips,
        })
    }

    /// Number of hand vertices.
    pub fn len(&self) -> usize {
        self.verts.len()
    }
    pub fn is_empty(&self) -> bool {
        self.verts.is_empty()
    }
    /// Model vertex index of hand vertex `i`.
    pub fn vertex(&self, i: usize) -> u32 {
        self.verts[i].index
    }
    pub fn palm(&self) -> &[usize] {
        &self.palm
    }
    pub fn tips(&self, finger: usize) -> &[usize] {
        &self.tips[finger]
    }
    /// Finger joint slot of hand vertex `i` (`None` on the palm).
    pub fn segment(&self, i: usize) -> Option<usize> {
        self.verts[i].segment
    }

    /// World transforms of the wrist and finger joints.
    fn frames(&self, pose: &HandPose) -> [(DMat3, DVec3); 16] {
        let mut out = [(DMat3::IDENTITY, DVec3::ZERO); 16];
        out[0] = (pose.wrist_rot, pose.wrist_pos);
        for f in 0..5 {
            let mut parent = 0usize;
            for k in 0..3 {
                let slot = 1 + 3 * f + k;
                let aa = DVec3::new(
                    pose.fingers[3 * (slot - 1)],
                    pose.fingers[3 * (slot - 1) + 1],
                    pose.fingers[3 * (slot - 1) + 2],
                );
                let local = body::rotation::axis_angle_to_matrix(aa);
                let (pr, pp) = out[parent];
                out[slot] = (pr * local, pp + pr * (self.rest[slot] - self.rest[parent]));
                parent = slot;
            }
        }
        out
    }

    /// World positions of hand vertices `which` (indices into the hand) at `pose`.
    pub fn positions(&self, pose: &HandPose, which: impl IntoIterator<Item = usize>) -> Vec<DVec3> {
        let fr = self.frames(pose);
        which
            .into_iter()
            .map(|i| {
                let hv = &self.verts[i];
                let v = self.v_rest[hv.index as usize];
                hv.weights.iter().map(|&(slot, w)| w * (fr[slot].1 + fr[slot].0 * (v - self.rest[slot]))).sum()
            })
            .collect()
    }

    /// The wrist placement that puts the palm centre at `palm_target` with the palm facing
    /// `-normal` and the thumb side along `lateral` (both world, orthogonalised here).
    pub fn place(&self, palm_target: DVec3, normal: DVec3, lateral: DVec3) -> (DMat3, DVec3) {
        let frame = |a: DVec3, b: DVec3| {
            let a = a.normalize();
            let b = (b - a * b.dot(a)).normalize();
            DMat3::from_cols(a, b, a.cross(b))
        };
        let rot = frame(-normal, lateral) * frame(self.palm_normal, self.lateral).transpose();
        (rot, palm_target - rot * (self.palm_center - self.rest[0]))
    }

    /// Flexion value of finger joint `slot` (its rotation about the flexion axis).
    fn set_flex(fingers: &mut [f64; 45], axis: DVec3, slot: usize, angle: f64) {
        fingers[3 * slot..3 * slot + 3].copy_from_slice(&(axis * angle).to_array());
    }

    /// Closes the fingers joint by joint, proximal first: each joint flexes until a vertex of
    /// its segment or the segments after it comes within `contact_gap_m` of `distance` (the
    /// object's, or the scene's, signed distance), or the flexion limit. A joint that starts in
    /// penetration opens instead, until clear. Only flexion about each joint's axis changes.
    pub fn close(&self, pose: &HandPose, distance: &dyn Fn(DVec3) -> f64, s: &CloseSettings) -> HandPose {
        let mut out = pose.clone();
        for f in 0..5 {
            for k in 0..3 {
                let slot = 3 * f + k;
                let axis = self.flex_axis[slot];
                let start = DVec3::from_slice(&out.fingers[3 * slot..3 * slot + 3]).dot(axis);
                // Every other vertex of the moving segments: the surface is sampled at about
                // 3 mm, finer than the contact gap tolerance of the later checks.
                let moving: Vec<usize> = (0..self.verts.len())
                    .filter(|&i| self.verts[i].segment.is_some_and(|g| g / 3 == f && g >= slot))
                    .step_by(2)
                    .collect();
                if moving.is_empty() {
                    continue;
                }
                // Whether a vertex of the moving segments at `angle` is nearer than `limit` (or
                // at it, with `or_at`): the only questions the closing asks of the segments'
                // clearance, their least distance. The answer is the same as comparing that
                // least distance, but the search stops at the first such vertex, and starts at
                // the vertex found last time (it is usually the one that touches again).
                let found = std::cell::Cell::new(0usize);
                let touches = |angle: f64, p: &mut HandPose, limit: f64, or_at: bool| -> bool {
                    Self::set_flex(&mut p.fingers, axis, slot, angle);
                    let pts = self.positions(p, moving.iter().copied());
                    let hit = |q: DVec3| {
                        let d = distance(q);
                        if or_at {
                            d <= limit
                        } else {
                            d < limit
                        }
                    };
                    let first = found.get();
                    if hit(pts[first]) {
                        return true;
                    }
                    match (0..pts.len()).find(|&i| i != first && hit(pts[i])) {
                        Some(i) => {
                            found.set(i);
                            true
                        }
                        None => false,
                    }
                };
                let penetrates = |angle: f64, p: &mut HandPose| touches(angle, p, 0.0, false);
                let mut probe = out.clone();
                let gap = s.contact_gap_m;
                let within_gap = |angle: f64, p: &mut HandPose| touches(angle, p, gap, true);
                let angle = if penetrates(start, &mut probe) {
                    // Open until clear (at most back to a slightly extended finger), then
                    // bisect back toward the penetrating angle, so that the segment ends
                    // touching rather than a whole step away.
                    let (mut a, mut inside) = (start, start);
                    while a > -0.3 && penetrates(a, &mut probe) {
                        inside = a;
                        a -= s.step_rad;
                    }
                    let mut clear = a.max(-0.3);
                    if !penetrates(clear, &mut probe) {
                        for _ in 0..6 {
                            let mid = 0.5 * (clear + inside);
                            if !penetrates(mid, &mut probe) {
                                clear = mid;
                            } else {
                                inside = mid;
                            }
                        }
                    }
                    clear
                } else {
                    // March to the first angle within the gap, then bisect the crossing.
                    let (mut lo, mut hi) = (start, f64::NAN);
                    let mut a = start;
                    while a < s.max_flex_rad {
                        let next = (a + s.step_rad).min(s.max_flex_rad);
                        if within_gap(next, &mut probe) {
                            hi = next;
                            break;
                        }
                        lo = next;
                        a = next;
                    }
                    if hi.is_nan() {
                        lo
                    } else {
                        for _ in 0..6 {
                            let mid = 0.5 * (lo + hi);
                            if within_gap(mid, &mut probe) {
                                hi = mid;
                            } else {
                                lo = mid;
                            }
                        }
                        lo
                    }
                };
                Self::set_flex(&mut out.fingers, axis, slot, angle);
            }
        }
        out
    }
}
