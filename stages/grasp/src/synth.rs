//! One grasp, end to end: candidates, the whole-body solve with restarts per candidate, the
//! post-processing of MOGRAS (wrist aligned toward the object, contacts made consistent), the
//! metrics at the grasp frame, and the rejections.
//!
//! Metrics at the grasp frame (the definitions of `pen_filter`, METHOD.md 7):
//! - `scene_penetration_pct`: body vertices in occupied voxels, % of all vertices;
//! - `object_penetration_pct`: body vertices with a negative object signed distance, %;
//! - `hand_in_object_pct`: the grasping hand's vertices with a negative object signed
//!   distance, % of the hand's (the filter's held-frame measure: the held frames repeat this
//!   pose relative to the object); `object_depth_cm`: the deepest body vertex in the object;
//! - `floor_penetration_pct`: foot vertices more than `floor_tolerance_m` below the floor, %;
//! - `fingertip_contacts`: fingers (of 5) with a tip vertex within `contact_threshold_m` of
//!   the object's surface; `palm_contact`: a palm vertex within it; `thumb_contact`: the
//!   thumb's tip within it;
//! - `grasp_quality_eps`: the Ferrari–Canny ε (`crate::quality`) of the hand's contact
//!   regions (finger segments and palm within `contact_threshold_m`), 0 without force closure.
//!
//! Acceptance: a power grasp needs the thumb, two more fingertips and the palm in contact; a
//! pinch grasp the thumb and two more fingertips (the palm clear).

use std::time::Instant;

use body::{BodyModel, ShapedBody};
use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::approach::{candidates, region_contacts, ApproachSettings, Candidate, GraspKind, ObjectGeom};
use crate::hand::{HandModel, HandPose, Side};
use crate::solve::{Problem, SolveSettings};
use crate::world::World;

/// Which hand may grasp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandChoice {
    Left,
    Right,
    Either,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GraspSettings {
    pub hand: HandChoice,
    /// Starting guesses per candidate (the arm pointed at the target; the walking pose).
    pub restarts: usize,
    /// A start whose solution fits the hand targets within this RMS distance (m) ends the
    /// restarts.
    pub good_fit_m: f64,
    pub max_scene_penetration_pct: f64,
    pub max_object_penetration_pct: f64,
    /// The filter's held-frame thresholds, checked here so that a grasp the filter would
    /// reject makes way for the next candidate: the grasping hand's share inside the
    /// object, %, and the deepest vertex in it, cm.
    pub max_hand_in_object_pct: f64,
    pub max_object_depth_cm: f64,
    pub max_floor_penetration_pct: f64,
    pub min_fingertip_contacts: usize,
    /// Whether an accepted power grasp must also touch the object with the palm (a pinch
    /// grasp never needs it).
    pub require_palm_contact: bool,
    /// Whether an accepted grasp must have the thumb's tip among its fingertip contacts (the
    /// opposition that holds the object).
    pub require_thumb_contact: bool,
    pub contact_threshold_m: f64,
    pub floor_tolerance_m: f64,
    /// Largest wrist turn of the post-processing alignment, degrees.
    pub wrist_align_max_deg: f64,
    /// The pre-grasp pose has the hand this far back along the approach normal, fingers
    /// half open (0: no pre-grasp pose), m.
    pub pregrasp_m: f64,
    pub approach: ApproachSettings,
    pub solve: SolveSettings,
}

impl Default for GraspSettings {
    fn default() -> Self {
        GraspSettings {
            hand: HandChoice::Right,
            restarts: 2,
            good_fit_m: 0.005,
            max_scene_penetration_pct: 2.0,
            max_object_penetration_pct: 1.5,
            max_hand_in_object_pct: 2.0,
            max_object_depth_cm: 0.5,
            max_floor_penetration_pct: 1.0,
            min_fingertip_contacts: 3,
            require_palm_contact: true,
            require_thumb_contact: true,
            contact_threshold_m: 0.005,
            floor_tolerance_m: 0.01,
            wrist_align_max_deg: 10.0,
            pregrasp_m: 0.12,
            approach: ApproachSettings::default(),
            solve: SolveSettings::default(),
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspMetrics {
    pub scene_penetration_pct: f64,
    pub object_penetration_pct: f64,
    pub hand_in_object_pct: f64,
    pub object_depth_cm: f64,
    pub floor_penetration_pct: f64,
    pub fingertip_contacts: usize,
    pub palm_contact: bool,
    pub thumb_contact: bool,
    pub grasp_quality_eps: f64,
    /// The kind of the solved candidate.
    pub grasp_type: Option<GraspKind>,
    /// Levenberg–Marquardt iterations of the kept solution, and restarts run for it.
    pub iterations: usize,
    pub restarts: usize,
    /// Candidates that passed the approach checks, and candidates solved.
    pub candidates: usize,
    pub candidates_solved: usize,
    /// Hand-target residual of the kept solution: RMS distance of the target vertices, m.
    pub hand_target_rms_m: f64,
    pub wall_ms: f64,
}

/// A grasp: the whole-body pose and the contacts the candidate intended.
#[derive(Clone, Debug)]
pub struct Grasp {
    pub side: Side,
    pub full_pose: [f64; 165],
    pub transl: [f64; 3],
    /// Model vertex indices of the candidate's contacts (the reference for contact metrics).
    pub intended_contacts: Vec<u32>,
    /// The pre-grasp pose (full pose, translation): the same body with the hand retracted
    /// along the approach path the candidate checks, a waypoint for the transition.
    pub pregrasp: Option<([f64; 165], [f64; 3])>,
    pub metrics: GraspMetrics,
}

#[derive(Clone, Debug)]
pub enum Outcome {
    Accepted(Box<Grasp>),
    Rejected { reason: String, metrics: GraspMetrics },
}

struct Posed {
    verts: Vec<f64>,
}

impl Posed {
    fn p(&self, v: u32) -> DVec3 {
        DVec3::new(self.verts[3 * v as usize], self.verts[3 * v as usize + 1], self.verts[3 * v as usize + 2])
    }
}

/// The grasp-frame metrics of a pose (module docs).
pub fn evaluate(
    w: &World<'_>,
    hand: &HandModel,
    full_pose: &[f64; 165],
    transl: [f64; 3],
    s: &GraspSettings,
) -> anyhow::Result<GraspMetrics> {
    let World { model, shaped, parts, object, scene } = *w;
    let (verts, _) = model.forward(shaped, full_pose, transl)?;
    let posed = Posed { verts };
    let nv = model.num_vertices();
    let (mut in_scene, mut in_object, mut depth) = (0usize, 0usize, 0.0f64);
    for v in 0..nv as u32 {
        let q = posed.p(v);
        if (scene.occupied)(q.as_vec3().to_array()) {
            in_scene += 1;
        }
        let d = object.distance(q, 0.01);
        if d < 0.0 {
            in_object += 1;
            depth = depth.max(-d);
        }
    }
    let (mut below, mut feet) = (0usize, 0usize);
    for &v in parts.left_foot.iter().chain(&parts.right_foot) {
        let q = posed.p(v);
        let floor = (scene.floor)(q.x as f32, q.y as f32).unwrap_or(0.0) as f64;
        feet += 1;
        if q.z < floor - s.floor_tolerance_m {
            below += 1;
        }
    }
    let pts: Vec<DVec3> = (0..hand.len()).map(|i| posed.p(hand.vertex(i))).collect();
    let dist: Vec<f64> = pts.iter().map(|p| object.distance(*p, 0.05)).collect();
    let touching = |i: usize| dist[i].abs() <= s.contact_threshold_m;
    Ok(GraspMetrics {
        scene_penetration_pct: 100.0 * in_scene as f64 / nv as f64,
        object_penetration_pct: 100.0 * in_object as f64 / nv as f64,
        hand_in_object_pct: 100.0 * dist.iter().filter(|d| **d < 0.0).count() as f64 / dist.len().max(1) as f64,
        object_depth_cm: 100.0 * depth,
        floor_penetration_pct: 100.0 * below as f64 / feet.max(1) as f64,
        fingertip_contacts: (0..5).filter(|&f| hand.tips(f).iter().any(|&i| touching(i))).count(),
        palm_contact: hand.palm().iter().any(|&i| touching(i)),
        thumb_contact: hand.tips(crate::hand::THUMB).iter().any(|&i| touching(i)),
        grasp_quality_eps: object.epsilon(&region_contacts(hand, object, &pts, &dist, s.contact_threshold_m)),
        ..Default::default()
    })
}

/// The failing checks of `m`, empty when it passes.
pub fn failures(m: &GraspMetrics, s: &GraspSettings) -> Vec<String> {
    let mut f = Vec::new();
    for (name, v, max) in [
        ("scene_penetration_pct", m.scene_penetration_pct, s.max_scene_penetration_pct),
        ("object_penetration_pct", m.object_penetration_pct, s.max_object_penetration_pct),
        ("hand_in_object_pct", m.hand_in_object_pct, s.max_hand_in_object_pct),
        ("object_depth_cm", m.object_depth_cm, s.max_object_depth_cm),
        ("floor_penetration_pct", m.floor_penetration_pct, s.max_floor_penetration_pct),
    ] {
        if v > max {
            f.push(format!("{name} = {v:.3} > {max}"));
        }
    }
    if m.fingertip_contacts < s.min_fingertip_contacts {
        f.push(format!("fingertip_contacts = {} < {}", m.fingertip_contacts, s.min_fingertip_contacts));
    }
    if s.require_thumb_contact && !m.thumb_contact {
        f.push("thumb_contact = false".to_string());
    }
    if s.require_palm_contact && m.grasp_type != Some(GraspKind::Pinch) && !m.palm_contact {
        f.push("palm_contact = false".to_string());
    }
    f
}

/// The hand's world placement in a body pose (wrist frame from the kinematics).
fn hand_pose_of(
    model: &BodyModel,
    shaped: &ShapedBody,
    hand: &HandModel,
    full_pose: &[f64; 165],
    transl: [f64; 3],
) -> HandPose {
    let kin = model.kinematics(shaped, full_pose);
    let w = hand.joints[0];
    let o = hand.side.pose_offset();
    let mut fingers = [0.0; 45];
    fingers.copy_from_slice(&full_pose[o..o + 45]);
    HandPose { wrist_rot: kin.world_rot[w], wrist_pos: kin.world_pos[w] + DVec3::from(transl), fingers }
}

/// How well a pose's hand touches the object (full forward pass), comparable: first whether
/// it has the thumb's tip, two more fingertips and the palm within `threshold`, then how many
/// of those six regions it has (the thumb counted twice), then how many hand vertices.
fn touching(
    w: &World<'_>,
    hand: &HandModel,
    pose: &[f64; 165],
    transl: [f64; 3],
    threshold: f64,
) -> (bool, usize, usize) {
    let World { model, shaped, object, .. } = *w;
    let Ok((verts, _)) = model.forward(shaped, pose, transl) else { return (false, 0, 0) };
    let near: Vec<bool> = (0..hand.len())
        .map(|i| {
            let v = hand.vertex(i) as usize;
            object.distance(DVec3::new(verts[3 * v], verts[3 * v + 1], verts[3 * v + 2]), 0.05).abs() <= threshold
        })
        .collect();
    let tips = (0..5).filter(|&f| hand.tips(f).iter().any(|&i| near[i])).count();
    let thumb = hand.tips(crate::hand::THUMB).iter().any(|&i| near[i]);
    let palm = hand.palm().iter().any(|&i| near[i]);
    let regions = tips + usize::from(thumb) + usize::from(palm);
    (thumb && tips >= 3 && palm, regions, near.iter().filter(|&&n| n).count())
}

/// MOGRAS post-processing. When the palm does not touch the object, the wrist turns (at most
/// `wrist_align_max_deg`) so that the palm faces the nearest object point, and the turn is
/// kept only if the fingers, re-closed, then touch the object better than without it (the
/// contact regions the acceptance needs first, then the hand vertices in contact). Then contact consistency: the fingers re-close from the solved pose
/// (penetrating segments open, segments short of the surface close), and any finger segment
/// still inside the object in the full forward pass opens in small steps.
fn post_process(
    w: &World<'_>,
    hand: &HandModel,
    pose: &mut [f64; 165],
    transl: [f64; 3],
    kind: GraspKind,
    s: &GraspSettings,
) {
    let World { model, shaped, object, scene, .. } = *w;
    let stop = crate::hand::stop_distance(object, scene, &s.approach.close, 0.05);
    let o = hand.side.pose_offset();
    let reclose = |pose: &mut [f64; 165]| {
        let hp = hand_pose_of(model, shaped, hand, pose, transl);
        let closed = hand.close(&hp, &stop, &s.approach.close);
        pose[o..o + 45].copy_from_slice(&closed.fingers);
        settle_fingers(model, shaped, hand, object, pose, transl);
    };
    let hp = hand_pose_of(model, shaped, hand, pose, transl);
    let palm: Vec<DVec3> = hand.positions(&hp, hand.palm().iter().copied());
    let palm_touches = palm.iter().any(|p| object.distance(*p, 0.05).abs() <= s.contact_threshold_m);
    let centre = palm.iter().copied().sum::<DVec3>() / palm.len().max(1) as f64;
    let normal = hp.wrist_rot * hand.palm_normal;
    let mut aligned = None;
    // (A pinch keeps its palm off the object: no wrist turn toward it.)
    if let (false, true, Some(q)) = (
        palm_touches,
        s.wrist_align_max_deg > 0.0 && kind == GraspKind::Power,
        object.sdf.query(centre.as_vec3().to_array()),
    ) {
        let c = DVec3::new(q.closest.point[0] as f64, q.closest.point[1] as f64, q.closest.point[2] as f64);
        let want = (c - centre).normalize_or_zero();
        if want != DVec3::ZERO && q.distance > 0.0 {
            let (axis, angle) = DQuat::from_rotation_arc(normal, want).to_axis_angle();
            let turn = DMat3::from_axis_angle(axis, angle.min(s.wrist_align_max_deg.to_radians()));
            let kin = model.kinematics(shaped, pose);
            let w = hand.joints[0];
            let parent = model.parents()[w].unwrap_or(0);
            let local = kin.world_rot[parent].transpose() * turn * kin.world_rot[w];
            let mut turned = *pose;
            turned[3 * w..3 * w + 3].copy_from_slice(&body::rotation::matrix_to_axis_angle(local).to_array());
            reclose(&mut turned);
            aligned = Some(turned);
        }
    }
    reclose(pose);
    if let Some(turned) = aligned {
        let t = s.contact_threshold_m;
        if touching(w, hand, &turned, transl, t) > touching(w, hand, pose, transl, t) {
            *pose = turned;
        }
    }
}

/// The closing above skins the hand without pose correctives; with them a finger can end a
/// fraction of a millimetre inside the object. Opens the joint of every finger segment that
/// penetrates in the full forward pass, in small steps, until none does.
fn settle_fingers(
    model: &BodyModel,
    shaped: &ShapedBody,
    hand: &HandModel,
    object: &ObjectGeom,
    pose: &mut [f64; 165],
    transl: [f64; 3],
) {
    let o = hand.side.pose_offset();
    for _ in 0..15 {
        let Ok((verts, _)) = model.forward(shaped, pose, transl) else { return };
        let mut slots: Vec<usize> = (0..hand.len())
            .filter(|&i| {
                let v = hand.vertex(i) as usize;
                object.distance(DVec3::new(verts[3 * v], verts[3 * v + 1], verts[3 * v + 2]), 0.01) < 0.0
            })
            .filter_map(|i| hand.segment(i))
            .collect();
        slots.sort_unstable();
        slots.dedup();
        if slots.is_empty() {
            return;
        }
        // A segment's vertices near its joint hardly move with that joint: open the finger's
        // joints up to the segment.
        let mut open: Vec<usize> = slots.iter().flat_map(|&s| (s - s % 3)..=s).collect();
        open.sort_unstable();
        open.dedup();
        for slot in open {
            let axis = hand.flex_axis[slot];
            for c in 0..3 {
                pose[o + 3 * slot + c] -= 0.02 * axis[c];
            }
        }
    }
}

/// Hand-target vertices (model indices) and where `pose` puts them, for hand vertices `sample`.
fn hand_targets(hand: &HandModel, pose: &HandPose, sample: &[usize]) -> Vec<(u32, DVec3)> {
    sample.iter().copied().zip(hand.positions(pose, sample.iter().copied())).map(|(i, p)| (hand.vertex(i), p)).collect()
}

/// The pre-grasp pose: from the grasp solution, the hand brought to the candidate's placement
/// moved back by `pregrasp_m` along the surface normal with the fingers half open, clear of
/// the scene (the approach path of an accepted candidate is clear by construction).
fn pregrasp_pose(
    w: &World<'_>,
    hand: &HandModel,
    s: &GraspSettings,
    walk: ([f64; 165], [f64; 3]),
    cand: &Candidate,
    sample: &[usize],
    grasp_x: &[f64],
) -> anyhow::Result<([f64; 165], [f64; 3])> {
    let mut open = cand.hand.clone();
    open.wrist_pos += cand.normal * s.pregrasp_m;
    open.fingers.iter_mut().for_each(|f| *f *= 0.5);
    let problem =
        Problem::new(w, hand, &s.solve, walk.0, walk.1, hand_targets(hand, &open, sample), Vec::new(), open.fingers)?;
    let mut x0 = grasp_x.to_vec();
    x0[69..].copy_from_slice(&open.fingers);
    let sol = problem.solve_free(x0, s.solve.iterations / 2)?;
    Ok(problem.full_pose(&sol.x))
}

/// Synthesises a grasp of `w.object` from the final walking pose, with analytic candidates.
pub fn synthesize(
    w: &World<'_>,
    walk_pose: [f64; 165],
    walk_transl: [f64; 3],
    s: &GraspSettings,
) -> anyhow::Result<Outcome> {
    synthesize_with(w, walk_pose, walk_transl, s, None)
}

/// Proposed hand placements (scene frame) for one hand, e.g. from an ONNX grasp model, and
/// whether to close their fingers further onto the object.
pub struct Proposals<'a> {
    pub poses: &'a [HandPose],
    pub refine_fingers: bool,
}

/// [`synthesize`] with the candidates taken from `proposals` when given (for the one hand
/// `s.hand` names) instead of the analytic generator.
pub fn synthesize_with(
    w: &World<'_>,
    walk_pose: [f64; 165],
    walk_transl: [f64; 3],
    s: &GraspSettings,
    proposals: Option<Proposals<'_>>,
) -> anyhow::Result<Outcome> {
    let World { model, shaped, parts, object, scene } = *w;
    let t0 = Instant::now();
    let sides: &[Side] = match s.hand {
        HandChoice::Right => &[Side::Right],
        HandChoice::Left => &[Side::Left],
        HandChoice::Either if proposals.is_some() => {
            anyhow::bail!("proposed grasps are for one hand: set `hand` to \"left\" or \"right\"")
        }
        HandChoice::Either => &[Side::Right, Side::Left],
    };
    let kin = model.kinematics(shaped, &walk_pose);
    let t = DVec3::from(walk_transl);
    let pelvis = kin.world_pos[0] + t;
    // With `either`, the hand whose shoulder is nearer the object's surface (reachability
    // from the walk's last pose) goes first; the other's candidates are made and solved only
    // when none of the first's passes.
    let mut order: Vec<(f64, Side, DVec3)> = sides
        .iter()
        .map(|&side| {
            let j = body::joint_index(&format!("{}_shoulder", side.name())).expect("SMPL-X joint");
            let shoulder = kin.world_pos[j] + t;
            (object.sdf.distance(shoulder.as_vec3().to_array()) as f64, side, shoulder)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut discarded = Vec::new();
    let mut best_rejected: Option<(Vec<String>, GraspMetrics)> = None;
    let (mut found, mut solved) = (0usize, 0usize);
    for (_, side, shoulder) in order {
        let hand = HandModel::new(model, shaped, parts, side)?;
        let (c, why) = match &proposals {
            Some(p) => crate::approach::candidates_from(
                &hand,
                object,
                scene,
                shoulder,
                pelvis,
                p.poses,
                p.refine_fingers,
                &s.approach,
            ),
            None => candidates(&hand, object, scene, shoulder, pelvis, &s.approach),
        };
        discarded.push(why);
        found += c.len();
        for cand in c.iter() {
            solved += 1;
            let hand = &hand;
            let stride = (hand.len() / 48).max(1);
            let sample: Vec<usize> = (0..hand.len()).step_by(stride).collect();
            let targets = hand_targets(hand, &cand.hand, &sample);
            let cstride = (cand.contacts.len() / 32).max(1);
            let contacts: Vec<u32> = cand.contacts.iter().step_by(cstride).map(|&i| hand.vertex(i)).collect();
            let problem =
                Problem::new(w, hand, &s.solve, walk_pose, walk_transl, targets, contacts, cand.hand.fingers)?;
            let guesses = [problem.reaching_guess(cand.hand.wrist_pos, cand.hand.wrist_rot), problem.initial()];
            let mut best: Option<crate::solve::Solution> = None;
            let mut restarts = 0;
            for g in guesses.into_iter().take(s.restarts.max(1)) {
                restarts += 1;
                let sol = problem.solve(g)?;
                // A solution that already fits the hand targets is kept without trying the other
                // starts (they only ever lower the cost of a fit that is already close).
                let good = problem.hand_target_rms(&sol.x)? <= s.good_fit_m;
                if best.as_ref().is_none_or(|b| sol.cost < b.cost) {
                    best = Some(sol);
                }
                if good {
                    break;
                }
            }
            let sol = best.expect("at least one restart");
            let (mut pose, transl) = problem.full_pose(&sol.x);
            // The post-processing is kept unless it loses contact regions the acceptance needs
            // (a finger opened out of a penetration of the full forward pass can end clear of
            // the object); the solved pose is then kept as it is.
            let solved_pose = pose;
            post_process(w, hand, &mut pose, transl, cand.kind, s);
            let key = |p: &[f64; 165]| {
                let (pass, regions, _) = touching(w, hand, p, transl, s.contact_threshold_m);
                (pass, regions)
            };
            if key(&solved_pose) > key(&pose) {
                pose = solved_pose;
            }
            let mut m = evaluate(w, hand, &pose, transl, s)?;
            m.grasp_type = Some(cand.kind);
            let rms = problem.hand_target_rms_at(&pose, transl)?;
            m.iterations = sol.iterations;
            m.restarts = restarts;
            m.candidates = found;
            m.candidates_solved = solved;
            m.hand_target_rms_m = rms;
            let fail = failures(&m, s);
            if fail.is_empty() {
                let pregrasp = if s.pregrasp_m > 0.0 {
                    Some(pregrasp_pose(w, hand, s, (walk_pose, walk_transl), cand, &sample, &sol.x)?)
                } else {
                    None
                };
                m.wall_ms = t0.elapsed().as_secs_f64() * 1e3;
                let intended = cand.contacts.iter().map(|&i| hand.vertex(i)).collect();
                return Ok(Outcome::Accepted(Box::new(Grasp {
                    side: hand.side,
                    full_pose: pose,
                    transl,
                    intended_contacts: intended,
                    pregrasp,
                    metrics: m,
                })));
            }
            if best_rejected.as_ref().is_none_or(|b| fail.len() < b.0.len()) {
                best_rejected = Some((fail, m));
            }
        }
    }
    if solved == 0 {
        let metrics = GraspMetrics { wall_ms: t0.elapsed().as_secs_f64() * 1e3, ..Default::default() };
        let reason = discarded.iter().map(|d| d.reason()).collect::<Vec<_>>().join("; ");
        return Ok(Outcome::Rejected { reason, metrics });
    }
    let (fail, mut m) = best_rejected.expect("a candidate was solved");
    m.wall_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(Outcome::Rejected {
        reason: format!("every grasp candidate failed its checks; the best: {}", fail.join(", ")),
        metrics: m,
    })
}
