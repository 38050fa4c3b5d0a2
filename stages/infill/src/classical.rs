//! The classical infill (METHOD.md 6): for every gap of unknown frames between two known ones,
//! - the root translation follows a cubic Hermite curve whose end tangents are the known
//!   frames' finite-difference velocities, so velocity is continuous at both ends;
//! - every joint rotation (root, body, jaw, eyes and all finger joints, so the walk's hand
//!   pose turns into the grasp's) is a shortest-arc slerp eased by smoothstep, composed with
//!   a Hermite velocity term that carries the known frames' angular velocities into the gap
//!   (smoothstep alone would stop every joint dead at the gap start);
//! - with a body model, a foot that is in contact at the gap start (lowest sole vertex within
//!   `contact_height_m` of the floor, moving slower than `contact_speed_mps`) stays planted
//!   by two-bone leg IK while the body moves; once the body strays too far from it (the
//!   interpolated ankle is more than `release_distance_m` away, or the leg would be stretched
//!   past `max_leg_extension` of its length) it is released and takes one eased, lifted step
//!   to where the end pose has it (planted there if the end pose has it in contact), so the
//!   transition ends exactly on the known frame;
//! - a foot that is low but sliding at the gap start (a source clip's own foot skate) is
//!   locked as well, unless `lock_sliding_feet` is false;
//! - a foot in the air at the gap start that the end pose has planted finishes its swing: it
//!   lands on the end pose's spot within `step_frames` (Hermite from its position and speed,
//!   kept above an arc over the spot), before any locked foot steps;
//! - last, any sole vertex more than 1 mm below the floor is lifted back onto it by IK (no
//!   floor penetration is introduced).
//!
//! Known frames are copied bit-exactly: their f32 values are never converted.

use anyhow::{bail, ensure, Context};
use body::{BodyModel, ShapedBody};
use glam::{DMat3, DQuat, DVec3};
use items::Motion;
use serde::{Deserialize, Serialize};

use crate::legs::{foot_state_of, joint_world, solve_leg, LEGS};
use crate::rot::{exp, log, quat_from_aa, slerp, smoothstep};

/// Settings of the classical infill.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClassicalSettings {
    /// The root may come to rest before the gap ends: when the walk arrives faster than a cubic
    /// can stop without reversing (|v| > 3 |distance| over the gap), the root curve runs over
    /// a shorter share of the gap, never below this share (then it overshoots a little).
    pub min_root_share: f64,
    /// Whether feet in contact at the gap start are locked (needs a body model).
    pub foot_lock: bool,
    /// A foot is in contact when its lowest sole vertex is within this height of the floor...
    pub contact_height_m: f64,
    /// ...and its sole centre moves slower than this.
    pub contact_speed_mps: f64,
    /// A locked foot is released once the interpolated pose puts its ankle this far (xy) away.
    pub release_distance_m: f64,
    /// ...or once the hip-to-ankle distance would exceed this share of the leg's length.
    pub max_leg_extension: f64,
    /// Frames of the step a released foot takes.
    pub step_frames: usize,
    /// Peak lift of that step.
    pub step_height_m: f64,
    /// A foot within `contact_height_m` of the floor at a gap start is locked even when it
    /// moves faster than `contact_speed_mps` (a source clip that slides its feet): it is
    /// stopped where it is instead of carried on along the floor, which the filter would count
    /// as foot skate. `false`: such a foot swings on as a foot in the air.
    pub lock_sliding_feet: bool,
}

impl Default for ClassicalSettings {
    fn default() -> Self {
        ClassicalSettings {
            min_root_share: 0.3,
            foot_lock: true,
            contact_height_m: 0.03,
            contact_speed_mps: 0.25,
            release_distance_m: 0.12,
            max_leg_extension: 0.97,
            step_frames: 10,
            step_height_m: 0.05,
            lock_sliding_feet: true,
        }
    }
}

/// A run of unknown frames `start..end` and the known frames around it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gap {
    pub start: usize,
    pub end: usize,
    pub before: Option<usize>,
    pub after: Option<usize>,
}

/// The gaps of a known-frame mask, in order.
pub fn gaps(known: &[bool]) -> Vec<Gap> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < known.len() {
        if known[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i < known.len() && !known[i] {
            i += 1;
        }
        out.push(Gap { start, end: i, before: start.checked_sub(1), after: (i < known.len()).then_some(i) });
    }
    out
}

/// What the body-aware parts of the classical infill need.
pub struct BodyContext<'a> {
    pub model: &'a BodyModel,
    pub shaped: &'a ShapedBody,
    /// Sole vertices of the left and right foot.
    pub soles: [&'a [u32]; 2],
    /// Floor height under (x, y) in the motion's frame (z up).
    pub floor: &'a dyn Fn(f64, f64) -> f64,
}

impl BodyContext<'_> {
    /// The posed sole vertices of the left and right foot at `pose`: the full forward pass's
    /// values bit for bit, at the cost of the soles alone.
    fn posed_soles(&self, pose: &[f64], transl: [f64; 3]) -> anyhow::Result<[Vec<DVec3>; 2]> {
        let both: Vec<usize> = self.soles.iter().flat_map(|s| s.iter().map(|&v| v as usize)).collect();
        let (mut left, _) = self.model.forward_subset(self.shaped, pose, transl, &both)?;
        let right = left.split_off(self.soles[0].len());
        Ok([left, right])
    }

    /// What the body-aware parts rely on: the SMPL-X joint layout and sole vertices.
    fn check(&self) -> anyhow::Result<()> {
        ensure!(
            self.model.num_joints() == body::SMPLX_NUM_JOINTS,
            "the infill needs the SMPL-X joint layout (55 joints), the model has {}",
            self.model.num_joints()
        );
        ensure!(self.soles.iter().all(|s| !s.is_empty()), "the body model has no sole vertices");
        Ok(())
    }
}

/// What the classical infill did, for the audit and the tests.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClassicalReport {
    /// Feet (left, right) locked at the start of the first gap.
    pub locked: [bool; 2],
    /// Steps taken by released feet, all gaps.
    pub steps: usize,
    /// Frames in which the floor guard lifted a foot.
    pub floor_lifts: usize,
    /// The deepest sole vertex the floor guard lifted, m below the floor.
    pub max_floor_depth_m: f64,
    /// Largest distance by which a leg could not reach its foot target.
    pub max_reach_deficit_m: f64,
    /// The share of each gap over which the root moved (the smallest).
    pub root_share: f64,
}

/// Checks a motion and its mask: lengths, at least one known frame, finite known frames.
pub fn check_input(motion: &Motion, known: &[bool]) -> anyhow::Result<()> {
    ensure!(
        known.len() == motion.frames() && motion.transl.len() == motion.frames(),
        "the known-frame mask has {} entries for {} frames ({} translations)",
        known.len(),
        motion.frames(),
        motion.transl.len()
    );
    ensure!(known.iter().any(|&k| k), "no known frame: there is nothing to infill from");
    for (i, &k) in known.iter().enumerate() {
        if k && !(motion.poses[i].iter().chain(&motion.transl[i]).all(|x| x.is_finite())) {
            bail!("known frame {i} has a NaN or infinite value");
        }
    }
    Ok(())
}

fn v3(t: [f32; 3]) -> DVec3 {
    DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64)
}

fn joint_quat(pose: &[f32; 165], j: usize) -> DQuat {
    quat_from_aa([pose[3 * j] as f64, pose[3 * j + 1] as f64, pose[3 * j + 2] as f64])
}

/// Cubic Hermite basis functions at u: (h00, h10, h01, h11).
fn hermite(u: f64) -> (f64, f64, f64, f64) {
    let (u2, u3) = (u * u, u * u * u);
    (2.0 * u3 - 3.0 * u2 + 1.0, u3 - 2.0 * u2 + u, -2.0 * u3 + 3.0 * u2, u3 - u2)
}

/// The carried angular velocity over a gap (tangent, rad) below which it is never limited.
const MIN_CARRY_RAD: f64 = 0.35;

/// The factor (at most 1) that shortens a cubic Hermite tangent of length `tangent` to
/// `limit`, three times its chord where it ends at rest: a longer tangent makes the curve
/// pass its end and come back (Fritsch–Carlson). Every joint and a landing foot are limited
/// so (the root, by finishing its curve early: `tau` in `interpolate_gap`).
fn tangent_scale(tangent: f64, limit: f64) -> f64 {
    if tangent > limit {
        limit / tangent
    } else {
        1.0
    }
}

/// Root translation and joint rotations of every gap frame, in f64 (no body model needed).
/// Returns the full poses and translations of the gap frames of each gap, and the root share.
fn interpolate_gap(
    motion: &Motion,
    known: &[bool],
    g: &Gap,
    s: &ClassicalSettings,
) -> (Vec<[f64; 165]>, Vec<DVec3>, f64) {
    let len = g.end - g.start;
    let (a, b) = match (g.before, g.after) {
        (Some(a), Some(b)) => (a, b),
        // A gap open on one side has nothing to interpolate towards: it holds the known frame.
        (Some(k), None) | (None, Some(k)) => {
            let p: [f64; 165] = std::array::from_fn(|i| motion.poses[k][i] as f64);
            return (vec![p; len], vec![v3(motion.transl[k]); len], 1.0);
        }
        (None, None) => unreachable!("check_input demands a known frame"),
    };
    let n = (b - a) as f64;
    let known_at = |i: isize| i >= 0 && (i as usize) < known.len() && known[i as usize];
    // Per-frame velocities at the ends from the known neighbours (zero when there is none).
    let has_prev = known_at(a as isize - 1);
    let has_next = known_at(b as isize + 1);
    let (p0, p1) = (v3(motion.transl[a]), v3(motion.transl[b]));
    let v0 = if has_prev { p0 - v3(motion.transl[a - 1]) } else { DVec3::ZERO };
    let v1 = if has_next { v3(motion.transl[b + 1]) - p1 } else { DVec3::ZERO };
    // Root share: a cubic from speed |m0| to rest over a chord d reverses when |m0| > 3 |d|;
    // finishing the root curve early (tau < 1) scales the tangent by tau and avoids that.
    let d = (p1 - p0).length();
    let mut tau = 1.0;
    if v1 == DVec3::ZERO && v0.length() * n > 3.0 * d {
        tau = (3.0 * d / (v0.length() * n)).clamp(s.min_root_share.clamp(1e-3, 1.0), 1.0);
    }
    let (m0, m1) = (v0 * n * tau, v1 * n * tau);
    let nj = 55;
    let q0: Vec<DQuat> = (0..nj).map(|j| joint_quat(&motion.poses[a], j)).collect();
    let q1: Vec<DQuat> = (0..nj).map(|j| joint_quat(&motion.poses[b], j)).collect();
    // Angular velocities per frame in the joint's own frame (right-multiplied).
    // Each is limited as the root's tangent is: the eased slerp is the cubic Hermite's h01
    // in the joint's tangent space, so a carried velocity larger than three times the
    // gap's rotation makes the joint swing past its end pose and back (Fritsch–Carlson); a
    // hip swinging at walking speed when the walk ends kicked the leg some 25 degrees on,
    // into the furniture ahead. Below `MIN_CARRY_RAD` a velocity is never cut (a joint that
    // hardly turns over the gap may still drift by 0.148 of it, under 3 degrees).
    // Each joint's limit, from its rotation over the gap (once for both ends).
    let limit: Vec<f64> = (0..nj).map(|j| (3.0 * log(q0[j].inverse() * q1[j]).length()).max(MIN_CARRY_RAD)).collect();
    let carry = |w: Option<DVec3>, j: usize| w.map_or(DVec3::ZERO, |w| w * tangent_scale(w.length() * n, limit[j]));
    let w0: Vec<DVec3> = (0..nj)
        .map(|j| carry(has_prev.then(|| log(joint_quat(&motion.poses[a - 1], j).inverse() * q0[j])), j))
        .collect();
    let w1: Vec<DVec3> = (0..nj)
        .map(|j| carry(has_next.then(|| log(q1[j].inverse() * joint_quat(&motion.poses[b + 1], j))), j))
        .collect();
    let mut poses = Vec::with_capacity(len);
    let mut transl = Vec::with_capacity(len);
    for i in g.start..g.end {
        let u = (i - a) as f64 / n;
        let ur = (u / tau).min(1.0);
        let (h00, h10, h01, h11) = hermite(ur);
        transl.push(p0 * h00 + m0 * h10 + p1 * h01 + m1 * h11);
        let (_, g10, _, g11) = hermite(u);
        let e = smoothstep(u);
        let mut pose = [0f64; 165];
        for j in 0..nj {
            let q = slerp(q0[j], q1[j], e) * exp((w0[j] * g10 + w1[j] * g11) * n);
            pose[3 * j..3 * j + 3].copy_from_slice(&crate::rot::aa_from_quat(q));
        }
        poses.push(pose);
    }
    (poses, transl, tau)
}

/// The interpolation alone (root Hermite and eased slerps, no feet): known frames copied.
pub fn interpolate(motion: &Motion, known: &[bool], s: &ClassicalSettings) -> anyhow::Result<Motion> {
    infill_classical(motion, known, None, &ClassicalSettings { foot_lock: false, ..s.clone() }).map(|r| r.0)
}

/// One foot's world target per gap frame: ankle position and ankle world rotation (`None`:
/// leave the interpolated leg alone).
type FootPlan = Vec<Option<(DVec3, DMat3)>>;

struct Ends {
    contact: [bool; 2],
    ankle: [(DVec3, DMat3); 2],
    /// Ankle position of the neighbour frame minus this frame's (zero without a neighbour).
    ankle_step: [DVec3; 2],
}

/// Contacts and ankle transforms at known frame `k`, speed from the neighbour `other`.
fn ends(
    body: &BodyContext,
    motion: &Motion,
    known: &[bool],
    k: usize,
    other: Option<usize>,
    at_start: bool,
    s: &ClassicalSettings,
) -> anyhow::Result<Ends> {
    let pose = |f: usize| -> Vec<f64> { motion.poses[f].iter().map(|&x| x as f64).collect() };
    let soles = body.posed_soles(&pose(k), v3(motion.transl[k]).to_array())?;
    let other = other.filter(|&o| o < known.len() && known[o]);
    let other_soles = match other {
        Some(o) => Some(body.posed_soles(&pose(o), v3(motion.transl[o]).to_array())?),
        None => None,
    };
    let kin = body.model.kinematics(body.shaped, &pose(k));
    let other_kin = other.map(|o| (body.model.kinematics(body.shaped, &pose(o)), v3(motion.transl[o])));
    let fps = motion.fps.max(1e-6);
    let mut contact = [false; 2];
    let mut ankle = [(DVec3::ZERO, DMat3::IDENTITY); 2];
    let mut ankle_step = [DVec3::ZERO; 2];
    for side in 0..2 {
        let (low, centre) = foot_state_of(&soles[side], body.floor);
        let speed = match &other_soles {
            Some(os) => (foot_state_of(&os[side], body.floor).1 - centre).length() * fps,
            None => 0.0,
        };
        let sliding = at_start && s.lock_sliding_feet;
        contact[side] = low < s.contact_height_m && (speed < s.contact_speed_mps || sliding);
        let leg = LEGS[side];
        ankle[side] = (joint_world(&kin, v3(motion.transl[k]), leg.ankle), kin.world_rot[leg.ankle]);
        if let Some((ok, ot)) = &other_kin {
            ankle_step[side] = joint_world(ok, *ot, leg.ankle) - ankle[side].0;
        }
    }
    Ok(Ends { contact, ankle, ankle_step })
}

/// Fills every gap of `motion` (frames where `known` is false). With `body`, feet are locked
/// and the floor guard runs (see the module documentation); without, only the interpolation.
pub fn infill_classical(
    motion: &Motion,
    known: &[bool],
    body: Option<&BodyContext>,
    s: &ClassicalSettings,
) -> anyhow::Result<(Motion, ClassicalReport)> {
    check_input(motion, known)?;
    if let Some(b) = body {
        b.check()?;
    }
    let mut out = motion.clone();
    let mut report = ClassicalReport { root_share: 1.0, ..Default::default() };
    for (gi, g) in gaps(known).iter().enumerate() {
        let (mut poses, transl, tau) = interpolate_gap(motion, known, g, s);
        report.root_share = report.root_share.min(tau);
        if let Some(body) = body {
            lock_gap(body, motion, known, g, gi, &mut poses, &transl, s, &mut report)?;
        }
        write_gap(&mut out, g, &poses, &transl);
    }
    // Known frames are the input's own values (the loop above only writes gap frames).
    debug_assert!(known
        .iter()
        .enumerate()
        .all(|(i, &k)| !k || (out.poses[i] == motion.poses[i] && out.transl[i] == motion.transl[i])));
    Ok((out, report))
}

/// Foot locking and the floor guard over the gaps of a motion that another backend has
/// already filled (an ONNX model's prediction, which knows nothing of the floor): each gap's
/// frames are treated as the classical backend treats its interpolation. The root path and
/// every joint but the legs' stay as given; known frames are untouched.
pub fn lock_feet(
    filled: &Motion,
    known: &[bool],
    body: &BodyContext,
    s: &ClassicalSettings,
) -> anyhow::Result<(Motion, ClassicalReport)> {
    check_input(filled, known)?;
    ensure!(
        filled.poses.iter().flatten().chain(filled.transl.iter().flatten()).all(|x| x.is_finite()),
        "the filled motion has non-finite values"
    );
    body.check()?;
    let mut out = filled.clone();
    let mut report = ClassicalReport { root_share: 1.0, ..Default::default() };
    for (gi, g) in gaps(known).iter().enumerate() {
        let mut poses: Vec<[f64; 165]> =
            (g.start..g.end).map(|i| std::array::from_fn(|k| filled.poses[i][k] as f64)).collect();
        let transl: Vec<DVec3> = (g.start..g.end)
            .map(|i| DVec3::new(filled.transl[i][0] as f64, filled.transl[i][1] as f64, filled.transl[i][2] as f64))
            .collect();
        lock_gap(body, filled, known, g, gi, &mut poses, &transl, s, &mut report)?;
        write_gap(&mut out, g, &poses, &transl);
    }
    Ok((out, report))
}

/// Locks the feet over one gap (`poses`/`transl`: its frames) and lifts soles below the floor.
#[allow(clippy::too_many_arguments)]
fn lock_gap(
    body: &BodyContext,
    motion: &Motion,
    known: &[bool],
    g: &Gap,
    gi: usize,
    poses: &mut [[f64; 165]],
    transl: &[DVec3],
    s: &ClassicalSettings,
    report: &mut ClassicalReport,
) -> anyhow::Result<()> {
    if let (Some(a), Some(b), true) = (g.before, g.after, s.foot_lock) {
        let start =
            ends(body, motion, known, a, a.checked_sub(1), true, s).context("foot contacts at the gap start")?;
        let end = ends(body, motion, known, b, Some(b + 1), false, s).context("foot contacts at the gap end")?;
        if gi == 0 {
            report.locked = start.contact;
        }
        let plans = plan_feet(body, poses, transl, &start, &end, s, report);
        for (k, pose) in poses.iter_mut().enumerate() {
            let kin = body.model.kinematics(body.shaped, pose);
            for side in 0..2 {
                if let Some((target, rot)) = plans[side][k] {
                    let miss = solve_leg(body.model, &kin, transl[k], LEGS[side], target, rot, pose);
                    report.max_reach_deficit_m = report.max_reach_deficit_m.max(miss);
                }
            }
        }
    }
    floor_guard(body, poses, transl, report)
}

/// Writes one gap's frames into `out`.
fn write_gap(out: &mut Motion, g: &Gap, poses: &[[f64; 165]], transl: &[DVec3]) {
    for (k, i) in (g.start..g.end).enumerate() {
        for (dst, src) in out.poses[i].iter_mut().zip(poses[k].iter()) {
            *dst = *src as f32;
        }
        out.transl[i] = [transl[k].x as f32, transl[k].y as f32, transl[k].z as f32];
    }
}

/// Plans both feet over one gap: locked targets, steps, end locks.
#[allow(clippy::too_many_arguments)]
fn plan_feet(
    body: &BodyContext,
    poses: &[[f64; 165]],
    transl: &[DVec3],
    start: &Ends,
    end: &Ends,
    s: &ClassicalSettings,
    report: &mut ClassicalReport,
) -> [FootPlan; 2] {
    let len = poses.len();
    let kins: Vec<_> = poses.iter().map(|p| body.model.kinematics(body.shaped, p)).collect();
    let interp = |side: usize, k: usize| {
        (joint_world(&kins[k], transl[k], LEGS[side].ankle), kins[k].world_rot[LEGS[side].ankle])
    };
    let rest = &body.shaped.joints_rest;
    let leg_len = |side: usize| {
        let l = LEGS[side];
        (rest[l.knee] - rest[l.hip]).length() + (rest[l.ankle] - rest[l.knee]).length()
    };
    // When each locked foot has to let go (gap-relative frame), or None if it never must.
    let mut release: [Option<usize>; 2] = [None; 2];
    let mut stepping = [false; 2];
    for side in 0..2 {
        if !start.contact[side] {
            continue;
        }
        let (lock_pos, lock_rot) = start.ankle[side];
        let (end_pos, end_rot) = end.ankle[side];
        let still = (end_pos - lock_pos).length() < 0.01
            && (lock_rot.transpose() * end_rot - DMat3::IDENTITY).to_cols_array().iter().all(|x| x.abs() < 0.05);
        if still && end.contact[side] {
            continue; // planted in both poses: no step at all
        }
        stepping[side] = true;
        let strained = (0..len).find(|&k| {
            let (p, _) = interp(side, k);
            let hip = joint_world(&kins[k], transl[k], LEGS[side].hip);
            (p - lock_pos).truncate().length() > s.release_distance_m
                || (hip - lock_pos).length() > s.max_leg_extension * leg_len(side)
        });
        release[side] = Some(strained.unwrap_or(len));
    }
    // A foot in the air at the gap start that the end pose has planted lands first (it
    // finishes its swing into the end pose's spot); then the locked feet step, one after the
    // other, each landing by the gap's end.
    let landing: [bool; 2] = std::array::from_fn(|f| !start.contact[f] && end.contact[f]);
    let n_steps = stepping.iter().chain(&landing).filter(|&&x| x).count();
    let step = s.step_frames.max(1).min((len / n_steps.max(1)).max(1));
    let mut order: Vec<usize> = (0..2).filter(|&f| stepping[f]).collect();
    order.sort_by_key(|&f| release[f]);
    let mut next_free = if landing.iter().any(|&x| x) { step } else { 0 };
    for (rank, &f) in order.iter().enumerate() {
        let latest = len.saturating_sub(step * (order.len() - rank));
        let r = release[f].unwrap_or(len).max(next_free).min(latest);
        release[f] = Some(r);
        next_free = r + step;
    }
    let mut plans: [FootPlan; 2] = [vec![None; len], vec![None; len]];
    for side in 0..2 {
        if landing[side] {
            plans[side] = land(start, end, side, len, step, s);
            report.steps += 1;
            continue;
        }
        if !start.contact[side] {
            continue;
        }
        let (lock_pos, lock_rot) = start.ankle[side];
        let lock_q = DQuat::from_mat3(&lock_rot);
        let Some(r) = release[side].filter(|_| stepping[side]) else {
            // Planted at both ends: hold the start spot, blending to the end spot (< 1 cm).
            let (end_pos, end_rot) = end.ankle[side];
            for (k, plan) in plans[side].iter_mut().enumerate() {
                let e = smoothstep((k + 1) as f64 / (len + 1) as f64);
                *plan =
                    Some((lock_pos.lerp(end_pos, e), DMat3::from_quat(slerp(lock_q, DQuat::from_mat3(&end_rot), e))));
            }
            continue;
        };
        report.steps += 1;
        for k in 0..len {
            // Where the foot goes after its step: the end pose's spot if planted there, else
            // wherever the interpolated pose has it.
            let dest = if end.contact[side] { end.ankle[side] } else { interp(side, k) };
            plans[side][k] = Some(if k < r {
                (lock_pos, lock_rot)
            } else if k < r + step {
                // Lifted first, moved across while in the air, set down last.
                let sp = (k - r + 1) as f64 / step as f64;
                let e = smoothstep((sp - 0.15) / 0.7);
                let lift = DVec3::Z * s.step_height_m * (std::f64::consts::PI * sp).sin();
                (lock_pos.lerp(dest.0, e) + lift, DMat3::from_quat(slerp(lock_q, DQuat::from_mat3(&dest.1), e)))
            } else {
                dest
            });
        }
    }
    plans
}

/// The plan of a foot that swings at the gap start and is planted at the end: its ankle
/// follows a cubic Hermite from where it is, at the speed it has, to the end spot at rest over
/// `step` frames, never lower than an arc of `step_height_m` over the end spot (so a foot on
/// its way down does not go through the floor), its rotation eased from start to end; then it
/// stays at the end spot.
fn land(start: &Ends, end: &Ends, side: usize, len: usize, step: usize, s: &ClassicalSettings) -> FootPlan {
    let ((p0, r0), (p1, r1)) = (start.ankle[side], end.ankle[side]);
    // The step from the previous frame to the start frame, per frame, scaled to the landing.
    let mut m0 = -start.ankle_step[side] * step as f64;
    // The start tangent carries the swing's speed into the landing, but horizontally no more
    // than three times the chord to the spot: with a zero end tangent a larger one makes the
    // cubic pass the spot and come back (Fritsch–Carlson). Unclamped, a foot that swings at
    // walking speed when the walk ends overshot by up to about 18 cm, under the furniture
    // the person had stopped at.
    let k = tangent_scale(m0.truncate().length(), 3.0 * (p1 - p0).truncate().length());
    m0 = DVec3::new(m0.x * k, m0.y * k, m0.z);
    let (q0, q1) = (DQuat::from_mat3(&r0), DQuat::from_mat3(&r1));
    (0..len)
        .map(|k| {
            if k + 1 >= step {
                return Some((p1, r1));
            }
            let sp = (k + 1) as f64 / step as f64;
            let (h00, h10, h01, _) = hermite(sp);
            let mut p = p0 * h00 + m0 * h10 + p1 * h01;
            p.z = p.z.max(p1.z + s.step_height_m * (std::f64::consts::PI * sp).sin());
            Some((p, DMat3::from_quat(slerp(q0, q1, smoothstep(sp)))))
        })
        .collect()
}

/// Below this depth a sole vertex counts as on the floor: the known poses themselves rest within
/// about a tenth of a millimetre of it, and lifting those would only add jitter.
const FLOOR_TOLERANCE_M: f64 = 1e-3;

/// Lifts any foot whose lowest sole vertex is below the floor back onto it (IK, rotation kept).
fn floor_guard(
    body: &BodyContext,
    poses: &mut [[f64; 165]],
    transl: &[DVec3],
    report: &mut ClassicalReport,
) -> anyhow::Result<()> {
    for (k, pose) in poses.iter_mut().enumerate() {
        let soles = body.posed_soles(pose, transl[k].to_array())?;
        let kin = body.model.kinematics(body.shaped, pose);
        let mut lifted = false;
        for side in 0..2 {
            let (low, _) = foot_state_of(&soles[side], body.floor);
            if low < -FLOOR_TOLERANCE_M {
                report.max_floor_depth_m = report.max_floor_depth_m.max(-low);
                let leg = LEGS[side];
                let target = joint_world(&kin, transl[k], leg.ankle) + DVec3::Z * (-low);
                solve_leg(body.model, &kin, transl[k], leg, target, kin.world_rot[leg.ankle], pose);
                lifted = true;
            }
        }
        report.floor_lifts += lifted as usize;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn motion(n: usize) -> Motion {
        let poses = (0..n).map(|i| std::array::from_fn(|k| ((i * 7 + k * 13) % 17) as f32 * 0.01)).collect();
        let transl = (0..n).map(|i| [0.04 * i as f32, 0.01, 0.9]).collect();
        Motion { fps: 30.0, poses, transl, betas: [0.0; items::motion::BETAS] }
    }

    /// A foot swinging fast toward a spot close ahead lands on it without passing it: its
    /// ankle's distance along the way never exceeds the spot's, and it is on the spot by the
    /// end of the step. (Without the tangent limit this swing passes the spot by 11 cm.)
    #[test]
    fn a_swinging_foot_lands_without_passing_its_spot() {
        let r = DMat3::IDENTITY;
        let p0 = DVec3::new(0.0, 0.0, 0.12);
        let spot = DVec3::new(0.05, 0.0, 0.08);
        // 0.1 m a frame forward (3 m/s at 30 fps), as a foot in mid-swing.
        let start = Ends { contact: [false; 2], ankle: [(p0, r); 2], ankle_step: [DVec3::new(-0.1, 0.0, 0.0); 2] };
        let end = Ends { contact: [true; 2], ankle: [(spot, r); 2], ankle_step: [DVec3::ZERO; 2] };
        let s = ClassicalSettings::default();
        let plan = land(&start, &end, 0, 20, s.step_frames, &s);
        let xs: Vec<f64> = plan.iter().map(|t| t.unwrap().0.x).collect();
        let furthest = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(furthest <= spot.x + 1e-9, "the ankle reaches x = {furthest} past the spot at {}", spot.x);
        assert!(xs[0] > p0.x, "the foot keeps moving forward at first: {xs:?}");
        assert_eq!(plan[s.step_frames].unwrap().0, spot);
    }

    /// A joint that turns fast when the gap starts but hardly at all over the gap (a hip in
    /// mid-swing, the end pose standing) does not swing past its end pose; one that turns a
    /// lot over the gap keeps its velocity into the gap.
    #[test]
    fn carried_joint_velocities_do_not_swing_past_the_end_pose() {
        let mut m = motion(40);
        for (i, p) in m.poses.iter_mut().enumerate() {
            *p = [0.0; 165];
            let t = i.min(9) as f32;
            // Joint 1: 0.1 rad a frame up to frame 9 (0.9), then 1.0 at the end pose.
            p[3] = if i < 30 { 0.1 * t } else { 1.0 };
            // Joint 2: the same start, 2.4 at the end pose (a large turn over the gap).
            p[6] = if i < 30 { 0.1 * t } else { 2.4 };
        }
        let mut known = vec![true; 40];
        for k in known.iter_mut().take(30).skip(10) {
            *k = false;
        }
        let out = interpolate(&m, &known, &ClassicalSettings::default()).unwrap();
        let angle = |f: usize, j: usize| out.poses[f][3 * j];
        let peak = (10..30).map(|f| angle(f, 1)).fold(f32::NEG_INFINITY, f32::max);
        // Unlimited, the carried 0.1 rad a frame takes it to about 1.2.
        assert!(peak <= 1.01, "joint 1 swings to {peak}, past its end pose at 1.0");
        let step = angle(10, 2) - angle(9, 2);
        assert!((step - 0.1).abs() < 0.02, "joint 2 enters the gap at {step} rad a frame, not 0.1");
    }

    #[test]
    fn gaps_of_a_mask() {
        let k = [true, false, false, true, true, false];
        assert_eq!(
            gaps(&k),
            vec![
                Gap { start: 1, end: 3, before: Some(0), after: Some(3) },
                Gap { start: 5, end: 6, before: Some(4), after: None }
            ]
        );
        assert_eq!(gaps(&[false, true]), vec![Gap { start: 0, end: 1, before: None, after: Some(1) }]);
        assert!(gaps(&[true, true]).is_empty());
    }

    #[test]
    fn known_frames_are_bit_exact_and_the_root_is_c1() {
        let mut m = motion(40);
        // Values that f32 -> f64 -> f32 would keep anyway, plus ones no conversion invents.
        m.poses[9][5] = f32::from_bits(0x3e99_999a);
        m.transl[30] = [f32::from_bits(1.2f32.to_bits() + 1), 0.01, 0.9];
        let mut known = vec![true; 40];
        for k in known.iter_mut().take(30).skip(10) {
            *k = false;
        }
        let mut garbage = m.clone();
        for i in 10..30 {
            garbage.poses[i] = [f32::NAN; 165];
            garbage.transl[i] = [f32::NAN; 3];
        }
        let (out, _) = infill_classical(&garbage, &known, None, &ClassicalSettings::default()).unwrap();
        for i in (0..10).chain(30..40) {
            assert!(out.poses[i].iter().zip(&m.poses[i]).all(|(a, b)| a.to_bits() == b.to_bits()), "frame {i}");
            assert!(out.transl[i].iter().zip(&m.transl[i]).all(|(a, b)| a.to_bits() == b.to_bits()), "frame {i}");
        }
        assert!(out.poses[10..30].iter().flatten().all(|x| x.is_finite()));
        // Velocity continuity at both ends: the first and last steps of the gap match the
        // known neighbours' steps to second order.
        let step = |i: usize| v3(out.transl[i + 1]) - v3(out.transl[i]);
        assert!((step(9) - step(8)).length() < 2e-3, "{} vs {}", step(9), step(8));
        assert!((step(29) - step(30)).length() < 2e-3, "{} vs {}", step(29), step(30));
    }

    #[test]
    fn a_fast_arrival_at_rest_does_not_reverse() {
        // 1.2 m/s into a gap of 30 frames whose end is only 0.2 m further and at rest.
        let n = 50;
        let mut m = motion(n);
        for i in 0..n {
            m.transl[i] = if i < 10 { [0.04 * i as f32, 0.0, 0.9] } else { [0.36 + 0.2, 0.0, 0.9] };
        }
        let known: Vec<bool> = (0..n).map(|i| !(10..40).contains(&i)).collect();
        let (out, report) = infill_classical(&m, &known, None, &ClassicalSettings::default()).unwrap();
        assert!(report.root_share < 1.0 && report.root_share >= 0.3);
        for i in 9..45 {
            assert!(out.transl[i + 1][0] >= out.transl[i][0] - 1e-6, "root reverses at frame {i}");
        }
    }

    #[test]
    fn rotations_interpolate_on_the_short_arc_and_reach_the_end() {
        let n = 12;
        let mut m = motion(n);
        for i in 0..n {
            m.poses[i] = [0.0; 165];
            // Root heading from +170 deg to -170 deg: the short way is through 180.
            let a = if i < 6 { 170f32.to_radians() } else { -170f32.to_radians() };
            m.poses[i][2] = a;
        }
        let known: Vec<bool> = (0..n).map(|i| !(3..9).contains(&i)).collect();
        let (out, _) = infill_classical(&m, &known, None, &ClassicalSettings::default()).unwrap();
        for i in 3..9 {
            let q = joint_quat(&out.poses[i], 0);
            let yaw = 2.0 * q.z.atan2(q.w);
            let off = (yaw.abs() - std::f64::consts::PI).abs();
            assert!(off < 11f64.to_radians(), "frame {i}: yaw {yaw}");
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let m = motion(4);
        assert!(infill_classical(&m, &[false; 4], None, &ClassicalSettings::default()).is_err());
        assert!(infill_classical(&m, &[true; 3], None, &ClassicalSettings::default()).is_err());
        let mut nan = m.clone();
        nan.transl[0][1] = f32::NAN;
        let e = infill_classical(&nan, &[true, false, false, true], None, &ClassicalSettings::default()).unwrap_err();
        assert!(e.to_string().contains("known frame 0"), "{e}");
    }
}
