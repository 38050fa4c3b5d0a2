//! Pinch grasps of thin and small objects: the thumb's tip against the index and middle
//! fingertips across the object, from above, the palm clear of it.
//!
//! A power grasp wraps the fingers round an object; a phone, a banana or a flat box lying on
//! a table cannot be wrapped (the fingers would pass under it, through the table). An object
//! is thin when its height as placed is at most `max_height_m` or its smaller horizontal
//! extent at most `max_width_m`. For such an object, grasp axes are laid across it: for each
//! of `azimuths` horizontal directions `g` and three lines parallel to it (through the box
//! centre and offset by a third of the half width across), at a grip height (half the height
//! of a flat object, but at least 6 mm above its base and 1 mm under its top; 1.5 cm under the
//! top of a taller one), the surface is traced from both sides: the thumb's contact `A` on one
//! side, the fingers' `B` on the other. An axis wider than the aperture (`max_aperture_m`) is
//! dropped. The index and middle tips aim at the far side 9 mm either side of the axis (traced
//! there too).
//!
//! The hand's placement comes from a small Levenberg–Marquardt solve in hand space (wrist
//! rotation and position, the thumb's 3 × 3 joint rotations, and the flexion of the other
//! fingers' joints). Residuals:
//! - the three tips' pad vertices (each the tip vertex facing the opposing finger) to their
//!   targets 1 mm off the surface;
//! - every 4th hand vertex clear of the object (hinge at 2 mm, exact signed distance);
//! - the same vertices clear of the scene: 1 mm for the outer two segments of the three
//!   pinching fingers, `lift_m` (2 cm) for the rest of the hand, since the scene-penetration
//!   measure counts vertices in occupied voxels;
//! - the palm facing down (soft), and the fingers near a pinch pre-shape (ring and little
//!   finger curled out of the way).
//!
//! The Jacobian is by central differences of the hand's vertex positions (cheap: hand-local
//! skinning), chained with the signed distances' gradients. A placement is dropped when a tip
//! ends more than `max_tip_error_m` (4 mm) from the object's surface or more than 1.5 cm from
//! its target. The others go through the same checks as every candidate (reach, hand in the
//! object, blocked hand, approach path straight up, forearm's way in).

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::{trace, ObjectGeom, SceneGeom};
use crate::hand::{HandModel, HandPose, THUMB};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PinchSettings {
    /// Make pinch candidates for thin objects.
    pub enabled: bool,
    /// An object at most this tall as placed is thin (it lies flat), m.
    pub max_height_m: f64,
    /// An object whose smaller horizontal extent is at most this is thin (a rod, a standing
    /// phone), m.
    pub max_width_m: f64,
    /// Widest object section between the thumb and the fingers, m.
    pub max_aperture_m: f64,
    /// Grasp-axis directions (over a full turn: the thumb on either side).
    pub azimuths: usize,
    /// Hand-space solver iterations per placement.
    pub iterations: usize,
    /// Largest distance of a tip from the object's surface after the solve, m.
    pub max_tip_error_m: f64,
    /// Hand vertices other than the outer two segments of the thumb, index and middle finger
    /// keep this far from the scene, m: the scene-penetration measure counts vertices in
    /// occupied voxels, which reach up to a voxel (2 cm in the configs) above a support
    /// surface, and a hand resting flat over a thin object on a table would be in them.
    pub lift_m: f64,
}

impl Default for PinchSettings {
    fn default() -> Self {
        PinchSettings {
            enabled: true,
            max_height_m: 0.05,
            max_width_m: 0.035,
            max_aperture_m: 0.085,
            azimuths: 12,
            iterations: 25,
            max_tip_error_m: 0.004,
            lift_m: 0.02,
        }
    }
}

/// Whether `object` is thin enough for pinch candidates (module docs).
pub fn is_thin(object: &ObjectGeom, s: &PinchSettings) -> bool {
    let ext = object.max - object.min;
    s.enabled && (ext.z <= s.max_height_m || ext.x.min(ext.y) <= s.max_width_m)
}

/// One pinch placement: the hand pose, the far contact point (under the fingers) and the
/// approach normal (up).
pub struct PinchPlacement {
    pub hand: HandPose,
    pub surface: DVec3,
    pub normal: DVec3,
}

/// The pinch pre-shape: index and middle half flexed, the thumb flexed toward the fingers,
/// ring and little finger curled.
fn preshape(hand: &HandModel) -> [f64; 45] {
    let mut f = [0.0; 45];
    for (finger, angle) in [(0usize, 0.45), (1, 0.45), (2, 1.2), (3, 1.2), (4, 0.35)] {
        for k in 0..3 {
            let slot = 3 * finger + k;
            let a = hand.flex_axis[slot] * angle;
            f[3 * slot..3 * slot + 3].copy_from_slice(&a.to_array());
        }
    }
    f
}

fn tip_centroid(hand: &HandModel, pose: &HandPose, finger: usize) -> DVec3 {
    let p = hand.positions(pose, hand.tips(finger).iter().copied());
    p.iter().copied().sum::<DVec3>() / p.len().max(1) as f64
}

/// Number of hand-space variables: wrist rotation (3) and position (3), the thumb's joints
/// (9), the flexion of the other 12 finger joints.
const NX: usize = 27;

/// The hand pose of `x` about `base` (wrist rotation increment, position offset, thumb
/// rotation increments, flexion increments of the other joints).
fn pose_at(hand: &HandModel, base: &HandPose, x: &[f64; NX]) -> HandPose {
    let mut p = base.clone();
    p.wrist_rot = DMat3::from_axis_angle(
        DVec3::new(x[0], x[1], x[2]).normalize_or(DVec3::X),
        DVec3::new(x[0], x[1], x[2]).length(),
    ) * base.wrist_rot;
    p.wrist_pos = base.wrist_pos + DVec3::new(x[3], x[4], x[5]);
    for k in 0..9 {
        p.fingers[3 * 3 * THUMB + k] += x[6 + k];
    }
    let mut j = 15;
    for finger in 0..5 {
        if finger == THUMB {
            continue;
        }
        for k in 0..3 {
            let slot = 3 * finger + k;
            let a = hand.flex_axis[slot] * x[j];
            for c in 0..3 {
                p.fingers[3 * slot + c] += a[c];
            }
            j += 1;
        }
    }
    p
}

#[derive(Clone, Copy)]
struct Targets {
    thumb: DVec3,
    index: DVec3,
    middle: DVec3,
}

/// The hand-space solve's problem (module docs): residuals of a variable vector about `base`.
struct Residuals<'a> {
    hand: &'a HandModel,
    object: &'a ObjectGeom,
    scene: &'a SceneGeom<'a>,
    targets: Targets,
    sample: Vec<usize>,
    /// Per sampled vertex, its margin from the scene.
    scene_margin: Vec<f64>,
    base: HandPose,
    /// The pad vertices of the thumb, index and middle tips (the tip vertex facing the
    /// opposing finger in the pre-shape): the points that touch.
    pads: [usize; 3],
}

/// Weights of the palm-down term and of the pre-shape prior (per rad), against the tips'
/// residuals in metres; the object's hinge margin, m.
const W_ORIENT: f64 = 0.02;
const W_PRIOR: f64 = 0.01;
const HINGE_M: f64 = 0.002;
/// The scene's hinge is closer: the fingertips of a pinch of a thin object rest just above
/// the support.
const SCENE_HINGE_M: f64 = 0.001;

impl Residuals<'_> {
    /// Residual values, and the Jacobian (row-major, NX columns) when `jac`.
    fn eval(&self, x: &[f64; NX], jac: bool) -> (Vec<f64>, Vec<f64>) {
        let pose = pose_at(self.hand, &self.base, x);
        let h = 1e-5;
        // Positions of the tips and sampled vertices, and their central differences.
        let points = |p: &HandPose| -> Vec<DVec3> {
            let mut v = self.hand.positions(p, self.pads.iter().copied());
            v.extend(self.hand.positions(p, self.sample.iter().copied()));
            v.push(p.wrist_rot * self.hand.palm_normal);
            v
        };
        let here = points(&pose);
        let mut d: Vec<Vec<DVec3>> = Vec::new();
        if jac {
            for k in 0..NX {
                let (mut a, mut b) = (*x, *x);
                a[k] += h;
                b[k] -= h;
                let (pa, pb) =
                    (points(&pose_at(self.hand, &self.base, &a)), points(&pose_at(self.hand, &self.base, &b)));
                d.push(pa.iter().zip(&pb).map(|(p, q)| (*p - *q) / (2.0 * h)).collect());
            }
        }
        let mut r = Vec::new();
        let mut j = Vec::new();
        let row = |value: f64, grad: &dyn Fn(usize) -> f64, r: &mut Vec<f64>, j: &mut Vec<f64>| {
            r.push(value);
            if jac {
                j.extend((0..NX).map(grad));
            }
        };
        let t = [self.targets.thumb, self.targets.index, self.targets.middle];
        for (i, target) in t.iter().enumerate() {
            for c in 0..3 {
                row(here[i][c] - target[c], &|k| d[k][i][c], &mut r, &mut j);
            }
        }
        let palm_i = here.len() - 1;
        for c in 0..3 {
            row(W_ORIENT * (here[palm_i][c] + DVec3::Z[c]), &|k| W_ORIENT * d[k][palm_i][c], &mut r, &mut j);
        }
        // Hinges: every sampled vertex clear of the object and of the scene.
        for v in 0..self.sample.len() {
            let p = here[3 + v];
            for which in 0..2 {
                let dist = |q: DVec3| {
                    if which == 0 {
                        self.object.distance(q, 0.02)
                    } else {
                        self.scene.distance(q, 0.02)
                    }
                };
                let margin = if which == 0 { HINGE_M } else { self.scene_margin[v] };
                let dv = dist(p);
                if dv >= margin {
                    continue;
                }
                // The distance's gradient (six more queries) only where a Jacobian is asked
                // for: the trial steps of the solve need the values alone.
                let e = 1e-4;
                let grad = if jac {
                    DVec3::new(
                        dist(p + DVec3::X * e) - dist(p - DVec3::X * e),
                        dist(p + DVec3::Y * e) - dist(p - DVec3::Y * e),
                        dist(p + DVec3::Z * e) - dist(p - DVec3::Z * e),
                    ) / (2.0 * e)
                } else {
                    DVec3::ZERO
                };
                row(margin - dv, &|k| -grad.dot(d[k][3 + v]), &mut r, &mut j);
            }
        }
        // The pre-shape prior on every finger variable.
        for k in 6..NX {
            let value = W_PRIOR * x[k];
            row(value, &|m| if m == k { W_PRIOR } else { 0.0 }, &mut r, &mut j);
        }
        (r, j)
    }
}

/// Levenberg–Marquardt on the residuals; the final `x` and its tip errors.
fn lm(res: &Residuals<'_>, iterations: usize) -> ([f64; NX], f64) {
    let mut x = [0.0; NX];
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let (mut r, mut jm) = res.eval(&x, true);
    let mut c = cost(&r);
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        // The body solve's normal equations and Cholesky (the damped matrix is positive
        // definite); the step is subtracted.
        let (a, g) = crate::solve::normal_equations(&r, &jm, NX);
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = a.clone();
            for p in 0..NX {
                damped[p * NX + p] += lambda * (a[p * NX + p] + 1e-6);
            }
            let Some(step) = crate::solve::cholesky_solve(&mut damped, &g) else { break };
            let mut xn = x;
            (0..NX).for_each(|k| xn[k] -= step[k]);
            let (rn, _) = res.eval(&xn, false);
            let cn = cost(&rn);
            if cn < c {
                x = xn;
                lambda = (lambda * 0.3).max(1e-7);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        (r, jm) = res.eval(&x, true);
        let prev = c;
        c = cost(&r);
        if prev - c < 1e-10 {
            break;
        }
    }
    // A tip counts by its distance from the object's surface (the contact test), provided it
    // is on the intended side: within 1.5 cm of its target.
    let pose = pose_at(res.hand, &res.base, &x);
    let t = &res.targets;
    let err = res
        .hand
        .positions(&pose, res.pads.iter().copied())
        .iter()
        .zip([t.thumb, t.index, t.middle])
        .map(|(p, target)| if p.distance(target) > 0.015 { f64::INFINITY } else { res.object.distance(*p, 0.02).abs() })
        .fold(0.0, f64::max);
    (x, err)
}

/// A grasp axis across the object: the tips' targets and the hand's starting placement.
pub struct Axis {
    targets: Targets,
    /// The hand's starting placement.
    pub base: HandPose,
    /// The far contact (under the fingers) and the tips' midpoint.
    pub far: DVec3,
    pub mid: DVec3,
}

/// The grasp axes across a thin `object` (module docs), with the hand's starting placement
/// on each (palm down, the pre-shaped hand's pinch axis along the grasp axis).
pub fn axes(hand: &HandModel, object: &ObjectGeom, s: &PinchSettings) -> Vec<Axis> {
    let mut out = Vec::new();
    let (c, ext) = (object.center, object.max - object.min);
    // A flat object at half its height, but at least 6 mm above its base (a fingertip's
    // radius above the support) and 1 mm under its top; a taller one 1.5 cm under its top.
    let grip_z = if ext.z <= s.max_height_m {
        (object.min.z + 0.5 * ext.z).max(object.min.z + 0.006).min(object.max.z - 0.001)
    } else {
        object.max.z - 0.015
    };
    let reach = object.radius + 0.05;
    let pre = preshape(hand);
    // The pinch axis of the pre-shaped hand in its rest frame (thumb tip to the index and
    // middle tips).
    let rest = HandPose { wrist_rot: DMat3::IDENTITY, wrist_pos: hand.rest[0], fingers: pre };
    let (t0, f0) =
        (tip_centroid(hand, &rest, THUMB), 0.5 * (tip_centroid(hand, &rest, 0) + tip_centroid(hand, &rest, 1)));
    let n = hand.palm_normal;
    let axis_h = {
        let a = f0 - t0;
        (a - n * a.dot(n)).normalize_or_zero()
    };
    if axis_h == DVec3::ZERO {
        return out;
    }
    let frame = |a: DVec3, b: DVec3| DMat3::from_cols(a, b, a.cross(b));
    let hand_frame = frame(n, axis_h);
    let mid_rest = 0.5 * (t0 + f0);
    for az in 0..s.azimuths.max(1) {
        let ang = std::f64::consts::TAU * az as f64 / s.azimuths.max(1) as f64;
        let g = DVec3::new(ang.cos(), ang.sin(), 0.0);
        let e = DVec3::Z.cross(g);
        let half_across = 0.5 * (ext.x * e.x.abs() + ext.y * e.y.abs());
        for off in [0.0, 1.0 / 3.0, -1.0 / 3.0] {
            let p0 = DVec3::new(c.x, c.y, grip_z) + e * (off * half_across);
            let side = |from_sign: f64, shift: f64| {
                let q = p0 + e * shift;
                trace(object, q + g * (from_sign * reach), q)
            };
            let (Some(a), Some(b)) = (side(-1.0, 0.0), side(1.0, 0.0)) else { continue };
            let width = a.distance(b);
            if !(0.004..=s.max_aperture_m).contains(&width) {
                continue;
            }
            let off_surface = |p: DVec3| p + object.normal(p) * 0.001;
            let targets = Targets {
                thumb: off_surface(a),
                index: off_surface(side(1.0, 0.009).unwrap_or(b)),
                middle: off_surface(side(1.0, -0.009).unwrap_or(b)),
            };
            // Palm down, the pinch axis along g; the tips' midpoint at the contacts'.
            let rot = frame(-DVec3::Z, g) * hand_frame.transpose();
            let mid = 0.5 * (targets.thumb + 0.5 * (targets.index + targets.middle));
            let base = HandPose { wrist_rot: rot, wrist_pos: mid - rot * (mid_rest - hand.rest[0]), fingers: pre };
            out.push(Axis { targets, base, far: b, mid });
        }
    }
    out
}

/// The hand placed on `axis` by the hand-space solve (module docs); `None` when a tip ends
/// farther than `max_tip_error_m` from its target.
pub fn place(
    hand: &HandModel,
    object: &ObjectGeom,
    scene: &SceneGeom<'_>,
    axis: &Axis,
    s: &PinchSettings,
) -> Option<PinchPlacement> {
    let pad = |finger: usize, toward: DVec3| {
        let tips = hand.tips(finger);
        let p = hand.positions(&axis.base, tips.iter().copied());
        (0..tips.len()).min_by(|&a, &b| p[a].distance(toward).total_cmp(&p[b].distance(toward))).map(|k| tips[k])
    };
    let (th, ix) = (tip_centroid(hand, &axis.base, THUMB), tip_centroid(hand, &axis.base, 0));
    let pads = [pad(THUMB, ix)?, pad(0, th)?, pad(1, th)?];
    let sample: Vec<usize> = (0..hand.len()).step_by(4).filter(|i| !pads.contains(i)).collect();
    let scene_margin = sample
        .iter()
        .map(|&i| match hand.segment(i) {
            Some(slot) if [0, 1, THUMB].contains(&(slot / 3)) && slot % 3 > 0 => SCENE_HINGE_M,
            _ => s.lift_m,
        })
        .collect();
    let res =
        Residuals { hand, object, scene, targets: axis.targets, sample, scene_margin, base: axis.base.clone(), pads };
    let (x, err) = lm(&res, s.iterations);
    (err <= s.max_tip_error_m).then(|| PinchPlacement {
        hand: pose_at(hand, &axis.base, &x),
        surface: axis.far,
        normal: DVec3::Z,
    })
}
