//! The transition's clearance pass (run after the interpolation of either backend): the arms
//! and the grasping hand's fingers of every unknown transition frame are bent, by an offset
//! that is smooth over the frames, so that arms and hands keep out of the scene's occupying
//! geometry and out of the object until the grasp closes; where the legs pass through the
//! scene, the hips, knees, ankles and feet are bent too, about feet held where the foot locking
//! put them (no new skate, no change at the floor); and, with `clear_torso`, where the torso
//! does, the spine, the neck and the head. The root is not touched.
//!
//! Why a pass after the interpolation: the eased joint slerps know nothing of the furniture.
//! On the demo world the transitions the filter rejected were, frame by frame, a reaching hand
//! swung through the table top beside the body in the first frames of the transition (up to a
//! third of the body's vertices in occupied voxels counts the hand's ~800 vertices plus the
//! arm) and fingers closed early cutting into the object in the last frames before the grasp.
//!
//! Variables: per unknown frame f of the transition, an additive axis-angle offset δ_f of the
//! eight arm joints (collars, shoulders, elbows, wrists) and, when the grasping hand is known,
//! its fifteen finger joints; and, in a transition that puts sampled leg vertices in occupied
//! voxels as interpolated, in a second problem of the same form, of the eight leg joints
//! (hips, knees, ankles, feet), whose residuals are the leg vertices' scene term and the sole
//! samples' displacement from their interpolated positions (`clear_lock_weight`). With the
//! root and the spine fixed, no arm vertex depends on a leg joint and no leg vertex on an arm
//! joint: the two problems share no variable and no residual, so solving them apart is exact.
//! With `clear_torso` (off by default), in a transition that puts sampled spine, neck or head
//! vertices in occupied voxels, those five joints join the arms' problem (they move the arms
//! too), with the legs' joints and residuals when the legs join as well (leg vertices at the waist carry some of the spine's
//! skinning weight, so the problems no longer separate). The root never moves.
//! Known frames (the last walk frame, a pre-grasp waypoint, the held grasp) keep δ = 0.
//! Residuals, minimised by Levenberg–Marquardt on the body model's analytic vertex Jacobians,
//! with a banded Cholesky factorisation (the smoothness couples a frame only with its two
//! neighbours on each side):
//! - scene: each sampled arm, hand (or leg) vertex whose signed distance d to the occupying
//!   scene geometry is below `clear_scene_margin_m`: `clear_scene_weight · (margin − d)`;
//! - object: the same against the placed object and `clear_object_margin_m` (arms and hand);
//! - feet (legs): each sole sample's displacement, `clear_lock_weight · (p − p_interpolated)`;
//! - smoothness: `clear_smooth_weight · (δ_{f−1} − 2 δ_f + δ_{f+1})` over the whole transition
//!   and one frame on either side, so the offset starts and ends at rest (no new jerk at the
//!   joins);
//! - prior: `clear_prior_weight · δ_f`.
//!
//! `clear_iterations` steps, then, for a transition whose result still fails a threshold (score
//! at least 1) with a problem that used every step, up to `clear_extra_iterations` more from
//! where it stopped; the longer run replaces the first where it scores lower.
//!
//! The result is kept only when it lowers the transition's score, the largest of its worst
//! frame's body share in occupied voxels over `clear_scene_pct`, its worst frame's grasping
//! hand share inside the object over `clear_hand_pct` and its deepest body vertex inside the
//! object over `clear_depth_cm` (the filter's measures and default thresholds), and raises
//! none of the three past its threshold (nor further past it, where it was already beyond):
//! the pass never makes a measure fail the filter that passed it, nor fail it by more
//! ([`ClearMeasures::keeps_over`]).

use std::ops::Range;

use anyhow::ensure;
use body::{joint_index, BodyModel, ShapedBody};
use geom::spatial::SignedDistance;
use glam::DVec3;
use items::Motion;
use serde::{Deserialize, Serialize};

/// Settings of the clearance pass (flat keys of the infill's params).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClearSettings {
    /// Whether the pass runs.
    pub clear_transition: bool,
    /// The pass runs only on transitions whose score (see the module documentation; 1 = at a
    /// filter threshold) is at least this: one comfortably under every threshold is left as
    /// interpolated, which saves most of the pass's time (0: every transition with any
    /// penetration).
    pub clear_min_score: f64,
    /// Levenberg–Marquardt iterations (each one Jacobian per frame with active residuals).
    pub clear_iterations: usize,
    /// A transition whose result still fails a threshold after `clear_iterations` (score at
    /// least 1), with a problem that used every iteration, goes on for up to this many more.
    pub clear_extra_iterations: usize,
    /// Arm and hand vertices are pushed to at least this distance from the scene, m.
    pub clear_scene_margin_m: f64,
    /// ...and from the object, m.
    pub clear_object_margin_m: f64,
    pub clear_scene_weight: f64,
    pub clear_object_weight: f64,
    pub clear_smooth_weight: f64,
    pub clear_prior_weight: f64,
    /// Every `clear_vertex_stride`-th arm and hand vertex is sampled.
    pub clear_vertex_stride: usize,
    /// Whether the legs (hips, knees, ankles, feet) join the pass in a transition that puts
    /// sampled leg vertices in occupied voxels before it. The feet are held where the foot
    /// locking put them (see `clear_lock_weight`), so the legs bend about them.
    pub clear_legs: bool,
    /// Whether the spine, neck and head join the pass (in the arms' problem, with the legs
    /// when they join too) in a transition that puts sampled torso vertices in occupied voxels
    /// before it. The root never moves. Off by default: on a quarter of the preset the torso
    /// joined in 32 transitions, and no more sequences passed the filter, for 11 % more infill
    /// time (docs/objects.md).
    pub clear_torso: bool,
    /// With the legs in the pass: weight of the sole samples' displacement from their
    /// interpolated positions, m (high: the feet stay, no new skate and no floor contact moves).
    pub clear_lock_weight: f64,
    /// Normalisers of the keep rule (the filter's default thresholds): scene share %, hand
    /// share %, depth cm.
    pub clear_scene_pct: f64,
    pub clear_hand_pct: f64,
    pub clear_depth_cm: f64,
}

impl Default for ClearSettings {
    fn default() -> Self {
        ClearSettings {
            clear_transition: true,
            clear_min_score: 0.5,
            clear_iterations: 6,
            clear_extra_iterations: 6,
            clear_scene_margin_m: 0.015,
            clear_object_margin_m: 0.003,
            clear_scene_weight: 1.0,
            clear_object_weight: 1.0,
            clear_smooth_weight: 0.3,
            clear_prior_weight: 0.02,
            clear_vertex_stride: 5,
            clear_legs: true,
            clear_torso: false,
            clear_lock_weight: 10.0,
            clear_scene_pct: 2.0,
            clear_hand_pct: 2.0,
            clear_depth_cm: 0.5,
        }
    }
}

impl ClearSettings {
    pub fn check(&self) -> anyhow::Result<()> {
        ensure!(self.clear_vertex_stride >= 1, "clear_vertex_stride must be at least 1");
        ensure!(self.clear_min_score >= 0.0, "clear_min_score must not be negative");
        let w = [
            self.clear_scene_weight,
            self.clear_object_weight,
            self.clear_smooth_weight,
            self.clear_prior_weight,
            self.clear_lock_weight,
        ];
        ensure!(
            w.iter().all(|x| x.is_finite() && *x >= 0.0),
            "the clear_*_weight params must be finite and not negative"
        );
        ensure!(
            self.clear_smooth_weight > 0.0 || self.clear_prior_weight > 0.0,
            "clear_smooth_weight or clear_prior_weight must be positive (the offsets need a regulariser)"
        );
        ensure!(
            self.clear_scene_margin_m >= 0.0 && self.clear_object_margin_m >= 0.0,
            "the clear_*_margin_m params must not be negative"
        );
        ensure!(
            self.clear_scene_pct > 0.0 && self.clear_hand_pct > 0.0 && self.clear_depth_cm > 0.0,
            "clear_scene_pct, clear_hand_pct and clear_depth_cm must be positive"
        );
        Ok(())
    }
}

/// What the pass is kept clear of. Distances are signed (negative inside) with the gradient
/// of the distance (pointing out); `None` where the point is farther than the geometry's reach
/// (no residual).
pub trait Clearance {
    fn scene(&self, p: DVec3) -> Option<(f64, DVec3)>;
    fn object(&self, p: DVec3) -> Option<(f64, DVec3)>;
    /// The filter's test of being in the scene (an occupied voxel).
    fn occupied(&self, p: DVec3) -> bool;
    /// Signed distance to the object's surface (negative inside), for the keep rule.
    fn object_distance(&self, p: DVec3) -> f64;
}

/// Signed distance to the occupied voxels of an occupancy grid, over a window of it: the
/// filter's own definition of being in the scene (occupied voxels, with the fill below a
/// support surface), which a mesh's signed distance does not give (scanned furniture is an open
/// surface, and the space under a table top is "in the scene" for the filter but outside the
/// mesh). Values at voxel centres from exact Euclidean distance transforms (Felzenszwalb and
/// Huttenlocher's lower envelope, one axis at a time): an occupied centre holds minus its
/// distance to the nearest free centre, plus half a voxel; a free one its distance to the
/// nearest occupied centre, minus half a voxel (so zero lies on the faces between them).
/// Sampled trilinearly, with the trilinear gradient.
pub struct VoxelSdf {
    /// Centre of the window's first voxel.
    origin: DVec3,
    h: f64,
    dims: [usize; 3],
    d: Vec<f32>,
}

const FAR: f64 = 1e20;

/// Squared distance transform of one line (`f`: 0 at sites, FAR elsewhere), into `out`.
fn edt_line(f: &[f64], out: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    let cross = |q: usize, p: usize| {
        let (qf, pf) = (q as f64, p as f64);
        ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * qf - 2.0 * pf)
    };
    for q in 1..n {
        let mut s = cross(q, v[k]);
        while s <= z[k] {
            k -= 1;
            s = cross(q, v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let d = q as f64 - v[k] as f64;
        *o = d * d + f[v[k]];
    }
}

/// Squared distance (voxels) from every voxel centre to the nearest centre where `site` holds
/// (`FAR` where no voxel is a site). Exact: every value is an integer, whatever the order of
/// the passes' arithmetic.
fn edt(site: &[bool], dims: [usize; 3]) -> Vec<f64> {
    let [nx, ny, nz] = dims;
    let mut g = vec![FAR; site.len()];
    // Along x, the distance to the nearest site of the line by a scan each way (the lower
    // envelope of the later passes gives the same squares on a 0 / FAR line, at several
    // times the cost).
    for (line, out) in site.chunks_exact(nx.max(1)).zip(g.chunks_exact_mut(nx.max(1))) {
        let mut last: Option<usize> = None;
        for (i, (&s, o)) in line.iter().zip(out.iter_mut()).enumerate() {
            if s {
                last = Some(i);
            }
            if let Some(l) = last {
                *o = ((i - l) as f64).powi(2);
            }
        }
        let mut next: Option<usize> = None;
        for (i, (&s, o)) in line.iter().zip(out.iter_mut()).enumerate().rev() {
            if s {
                next = Some(i);
            }
            if let Some(n) = next {
                *o = o.min(((n - i) as f64).powi(2));
            }
        }
    }
    let n = nx.max(ny).max(nz).max(1);
    let (mut line, mut out, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
    // Along y, then z: the lines are taken with x innermost, so that consecutive lines share
    // their cache lines (x is the contiguous axis).
    let mut pass = |len: usize, stride: usize, starts: &mut dyn Iterator<Item = usize>| {
        for base in starts {
            for t in 0..len {
                line[t] = g[base + t * stride];
            }
            edt_line(&line[..len], &mut out[..len], &mut v, &mut z);
            for t in 0..len {
                g[base + t * stride] = out[t].min(FAR);
            }
        }
    };
    pass(ny, nx, &mut (0..nz).flat_map(|k| (0..nx).map(move |i| k * nx * ny + i)));
    pass(nz, nx * ny, &mut (0..ny).flat_map(|j| (0..nx).map(move |i| j * nx + i)));
    g
}

impl VoxelSdf {
    /// Over the voxels `lo..hi` (indices, clamped to `dims`) of a grid with `dims` voxels of
    /// `spacing` from `min`, where `occupied(i, j, k)` tells a voxel's state.
    pub fn new(
        occupied: &dyn Fn(usize, usize, usize) -> bool,
        min: [f32; 3],
        spacing: f32,
        dims: [usize; 3],
        lo: [usize; 3],
        hi: [usize; 3],
    ) -> VoxelSdf {
        let hi: [usize; 3] = std::array::from_fn(|a| hi[a].min(dims[a]).max(lo[a].min(dims[a])));
        let lo: [usize; 3] = std::array::from_fn(|a| lo[a].min(hi[a]));
        let w: [usize; 3] = std::array::from_fn(|a| hi[a] - lo[a]);
        let count = w[0] * w[1] * w[2];
        let mut occ = vec![false; count];
        for k in 0..w[2] {
            for j in 0..w[1] {
                for i in 0..w[0] {
                    occ[(k * w[1] + j) * w[0] + i] = occupied(lo[0] + i, lo[1] + j, lo[2] + k);
                }
            }
        }
        let free: Vec<bool> = occ.iter().map(|o| !o).collect();
        let to_occ = edt(&occ, w);
        let to_free = edt(&free, w);
        let h = spacing as f64;
        let d = (0..count)
            .map(|c| {
                let v = if occ[c] { -(to_free[c].sqrt() - 0.5) } else { to_occ[c].sqrt() - 0.5 };
                (v.clamp(-1e4, 1e4) * h) as f32
            })
            .collect();
        let origin = DVec3::from_array(std::array::from_fn(|a| min[a] as f64 + (lo[a] as f64 + 0.5) * h));
        VoxelSdf { origin, h, dims: w, d }
    }

    /// Signed distance and its gradient at `p`; `None` outside the window's centres.
    pub fn sample(&self, p: DVec3) -> Option<(f64, DVec3)> {
        let u = (p - self.origin) / self.h;
        let mut i0 = [0usize; 3];
        let mut t = [0f64; 3];
        for a in 0..3 {
            let n = self.dims[a];
            if n < 2 || u[a].is_nan() || u[a] < 0.0 || u[a] > (n - 1) as f64 {
                return None;
            }
            let f = (u[a].floor() as usize).min(n - 2);
            i0[a] = f;
            t[a] = u[a] - f as f64;
        }
        let at = |i: usize, j: usize, k: usize| {
            self.d[((i0[2] + k) * self.dims[1] + (i0[1] + j)) * self.dims[0] + (i0[0] + i)] as f64
        };
        let mut v = 0.0;
        let mut g = DVec3::ZERO;
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..2 {
                    let c = at(i, j, k);
                    let wx = if i == 1 { t[0] } else { 1.0 - t[0] };
                    let wy = if j == 1 { t[1] } else { 1.0 - t[1] };
                    let wz = if k == 1 { t[2] } else { 1.0 - t[2] };
                    let sx = if i == 1 { 1.0 } else { -1.0 };
                    let sy = if j == 1 { 1.0 } else { -1.0 };
                    let sz = if k == 1 { 1.0 } else { -1.0 };
                    v += c * wx * wy * wz;
                    g += DVec3::new(sx * wy * wz, sy * wx * wz, sz * wx * wy) * c;
                }
            }
        }
        Some((v, g / self.h))
    }
}

/// [`Clearance`] from triangle meshes or an occupancy grid: the scene's occupying triangles (or
/// its [`VoxelSdf`]) and its occupancy test, and the placed object, both in the motion's frame.
pub struct MeshClearance<'a> {
    /// The scene's signed distance from its occupancy grid; where given, it is used instead
    /// of `scene` (which is then only a fallback outside its window).
    pub grid: Option<&'a VoxelSdf>,
    pub scene: Option<&'a SignedDistance>,
    pub occupied: &'a dyn Fn([f32; 3]) -> bool,
    /// The placed object and its bounding box.
    pub object: Option<(&'a SignedDistance, [f32; 3], [f32; 3])>,
    /// Distances are looked up within this reach, m.
    pub reach_m: f64,
}

/// Signed distance and outward gradient from a closest-point query.
fn signed_at(p: DVec3, distance: f32, closest: [f32; 3]) -> (f64, DVec3) {
    let c = DVec3::new(closest[0] as f64, closest[1] as f64, closest[2] as f64);
    let d = distance as f64;
    let diff = p - c;
    let len = diff.length();
    let grad = if len > 1e-9 { diff / len * d.signum() } else { DVec3::ZERO };
    (d, grad)
}

fn f32s(p: DVec3) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

impl Clearance for MeshClearance<'_> {
    fn scene(&self, p: DVec3) -> Option<(f64, DVec3)> {
        if let Some(v) = self.grid.and_then(|g| g.sample(p)) {
            return Some(v);
        }
        let sdf = self.scene?;
        let q = f32s(p);
        if let Some(c) = sdf.query_within(q, (self.reach_m * self.reach_m) as f32) {
            return Some(signed_at(p, c.distance, c.closest.point));
        }
        // Farther than the reach from every surface: inside only where the filter says so,
        // then at the depth of the nearest surface and pushed towards it.
        if !(self.occupied)(q) {
            return None;
        }
        let c = sdf.query(q)?;
        Some(signed_at(p, -c.distance.abs(), c.closest.point))
    }
    fn object(&self, p: DVec3) -> Option<(f64, DVec3)> {
        let (sdf, lo, hi) = self.object?;
        let r = self.reach_m as f32;
        let q = f32s(p);
        if (0..3).any(|k| q[k] < lo[k] - r || q[k] > hi[k] + r) {
            return None;
        }
        if let Some(c) = sdf.query_within(q, r * r) {
            return Some(signed_at(p, c.distance, c.closest.point));
        }
        let c = sdf.query(q)?;
        (c.distance < 0.0).then(|| signed_at(p, c.distance, c.closest.point))
    }
    fn occupied(&self, p: DVec3) -> bool {
        (self.occupied)(f32s(p))
    }
    fn object_distance(&self, p: DVec3) -> f64 {
        let Some((sdf, lo, hi)) = self.object else { return f64::INFINITY };
        let q = f32s(p);
        if (0..3).any(|k| q[k] < lo[k] - 1e-3 || q[k] > hi[k] + 1e-3) {
            return f64::INFINITY;
        }
        sdf.distance(q) as f64
    }
}

/// The body and the vertex sets the pass works with.
pub struct ClearBody<'a> {
    pub model: &'a BodyModel,
    pub shaped: &'a ShapedBody,
    /// The grasping hand's vertices (the keep rule's hand share), and which side it is
    /// (`None`: unknown, both hands' fingers stay as interpolated and both hands are measured).
    pub hand: Option<(&'a [u32], Side)>,
    /// Both hands' vertices, for the hand share when the side is unknown.
    pub hands: [&'a [u32]; 2],
    /// The left and right sole vertices (held where they are when the legs move).
    pub soles: [&'a [u32]; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

/// The filter's measures over a set of frames, and the keep rule's score.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ClearMeasures {
    /// Worst frame's body share in occupied voxels, %.
    pub scene_max_pct: f64,
    /// Worst frame's grasping-hand share inside the object, %.
    pub hand_max_pct: f64,
    /// Deepest body vertex inside the object, cm.
    pub depth_max_cm: f64,
}

impl ClearMeasures {
    fn score(&self, s: &ClearSettings) -> f64 {
        (self.scene_max_pct / s.clear_scene_pct)
            .max(self.hand_max_pct / s.clear_hand_pct)
            .max(self.depth_max_cm / s.clear_depth_cm)
    }

    /// The keep rule: these measures (after the pass) replace `before` when they lower the
    /// score and no measure rises past its threshold, or further past it when it was already
    /// beyond. A measure may rise within its threshold: bending an arm out of a table top
    /// brings the hand nearer the object it reaches for, and refusing any rise at all threw
    /// away transitions cleared from a third of the body in the scene to none because the
    /// hand's share in the object went from 0 to 1 % (threshold 2 %).
    pub fn keeps_over(&self, before: &ClearMeasures, s: &ClearSettings) -> bool {
        let pairs = [
            (self.scene_max_pct, before.scene_max_pct, s.clear_scene_pct),
            (self.hand_max_pct, before.hand_max_pct, s.clear_hand_pct),
            (self.depth_max_cm, before.depth_max_cm, s.clear_depth_cm),
        ];
        self.score(s) < before.score(s) && pairs.iter().all(|&(a, b, limit)| a <= b.max(limit) + 1e-9)
    }
}

/// What the pass did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClearReport {
    pub before: ClearMeasures,
    pub after: ClearMeasures,
    /// Whether the optimised transition was kept.
    pub kept: bool,
    /// Levenberg–Marquardt iterations that lowered the cost.
    pub steps: usize,
    /// Whether the legs joined the pass (a sampled leg vertex in an occupied voxel).
    pub legs: bool,
    /// Whether the torso joined the pass (a sampled spine, neck or head vertex in an occupied
    /// voxel).
    pub torso: bool,
    /// Cost before and after.
    pub cost_before: f64,
    pub cost_after: f64,
}

const ARM_JOINTS: [&str; 8] = [
    "left_collar",
    "right_collar",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
];

/// Hips, knees, ankles and feet (SMPL-X joints 1, 2, 4, 5, 7, 8, 10, 11).
const LEG_JOINTS: [usize; 8] = [1, 2, 4, 5, 7, 8, 10, 11];

/// The three spine joints, the neck and the head (SMPL-X joints 3, 6, 9, 12, 15).
const TORSO_JOINTS: [usize; 5] = [3, 6, 9, 12, 15];

/// The joints the arms' problem moves: the arms, then the grasping hand's fingers.
fn moved_joints(side: Option<Side>) -> Vec<usize> {
    let mut js: Vec<usize> = ARM_JOINTS.iter().map(|n| joint_index(n).expect("SMPL-X joint name")).collect();
    let first = match side {
        Some(Side::Left) => Some(25),
        Some(Side::Right) => Some(40),
        None => None,
    };
    if let Some(f) = first {
        js.extend(f..f + 15);
    }
    js
}

/// Every `stride`-th vertex whose largest skinning weight is a joint `keep` accepts (and that
/// `keep` accepts itself): the samples of each body part's residuals.
fn part_vertices(model: &BodyModel, stride: usize, keep: impl Fn(usize, usize) -> bool) -> Vec<usize> {
    model
        .dominant_joints()
        .iter()
        .enumerate()
        .filter(|&(v, &j)| keep(v, j))
        .map(|(v, _)| v)
        .step_by(stride.max(1))
        .collect()
}

/// The leg vertices the scene term samples: vertices whose largest skinning weight is a leg
/// joint, but the soles (sampled apart: they hold the feet), every `stride`-th.
fn leg_vertices(model: &BodyModel, soles: [&[u32]; 2], stride: usize) -> Vec<usize> {
    let mut sole = vec![false; model.num_vertices()];
    for &v in soles.iter().flat_map(|s| s.iter()) {
        if let Some(x) = sole.get_mut(v as usize) {
            *x = true;
        }
    }
    part_vertices(model, stride, |v, j| LEG_JOINTS.contains(&j) && !sole[v])
}

/// The torso's vertices the scene term samples: vertices whose largest skinning weight is a
/// spine, neck or head joint (not the pelvis, which no offset moves), every `stride`-th.
fn torso_vertices(model: &BodyModel, stride: usize) -> Vec<usize> {
    part_vertices(model, stride, |_, j| TORSO_JOINTS.contains(&j))
}

/// The arm and hand vertices the residuals sample: vertices whose largest skinning weight is a
/// shoulder, elbow, wrist or finger joint, every `stride`-th.
fn sampled_vertices(model: &BodyModel, stride: usize) -> Vec<usize> {
    // The arm joints but the collars.
    let arm: Vec<usize> = ARM_JOINTS[2..].iter().map(|n| joint_index(n).expect("SMPL-X joint name")).collect();
    part_vertices(model, stride, |_, j| arm.contains(&j) || (25..55).contains(&j))
}

/// Dot product with four partial sums: the factorisation's inner loop, latency-bound as one
/// running sum (measured: the sum was most of the pass's time in the demo's profile).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    let mut acc = [0.0f64; 4];
    for (x, y) in ca.zip(cb) {
        for t in 0..4 {
            acc[t] += x[t] * y[t];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// Symmetric positive definite banded matrix (lower band of width `bw`), factorised in place.
struct Band {
    n: usize,
    bw: usize,
    a: Vec<f64>,
}

impl Band {
    fn new(n: usize, bw: usize) -> Band {
        Band { n, bw, a: vec![0.0; n * (bw + 1)] }
    }
    /// Entry (i, j), i >= j, i - j <= bw.
    fn at(&mut self, i: usize, j: usize) -> &mut f64 {
        debug_assert!(i >= j && i - j <= self.bw);
        &mut self.a[i * (self.bw + 1) + (i - j)]
    }
    fn get(&self, i: usize, j: usize) -> f64 {
        self.a[i * (self.bw + 1) + (i - j)]
    }
    /// Solves A x = b by a banded Cholesky factorisation (`None`: not positive definite).
    ///
    /// Column by column: the entries below a diagonal use only earlier columns, so their dot
    /// products are independent and overlap in the processor (row by row, each entry waits
    /// for the one before it in its row). Every entry is the same dot product of the same
    /// slices as in the row-by-row order, so the factor has the same bits.
    fn solve(mut self, b: &[f64]) -> Option<Vec<f64>> {
        self.factor()?;
        Some(self.substitute(b))
    }

    /// The lower Cholesky factor in place (see [`Band::solve`]).
    fn factor(&mut self) -> Option<()> {
        let (n, bw) = (self.n, self.bw);
        for j in 0..n {
            // Entries (i, k) and (j, k) for k from j - 1 down to `first` lie contiguous in
            // rows i and j (a row holds its band from the diagonal leftwards); `first` is the
            // start of row i's band, the later of the two rows' starts.
            let rj = j * (bw + 1);
            let first = j.saturating_sub(bw);
            let d = self.a[rj] - dot(&self.a[rj + 1..=rj + j - first], &self.a[rj + 1..=rj + j - first]);
            if d.is_nan() || d <= 0.0 {
                return None;
            }
            let d = d.sqrt();
            self.a[rj] = d;
            for i in j + 1..(j + bw + 1).min(n) {
                let ri = i * (bw + 1);
                let first = i.saturating_sub(bw);
                let s = self.a[ri + i - j]
                    - dot(&self.a[ri + i - j + 1..=ri + i - first], &self.a[rj + 1..=rj + j - first]);
                self.a[ri + i - j] = s / d;
            }
        }
        Some(())
    }

    /// Solves L L^T x = b by forward and back substitution with the factor.
    fn substitute(&self, b: &[f64]) -> Vec<f64> {
        let (n, bw) = (self.n, self.bw);
        let mut y = b.to_vec();
        for i in 0..n {
            for k in i.saturating_sub(bw)..i {
                y[i] -= self.get(i, k) * y[k];
            }
            y[i] /= self.get(i, i);
        }
        for i in (0..n).rev() {
            for k in i + 1..(i + bw + 1).min(n) {
                y[i] -= self.get(k, i) * y[k];
            }
            y[i] /= self.get(i, i);
        }
        y
    }
}

/// Data terms of one sampled point, each (residual, its gradient in the point): the scene and
/// the object, or for a sole sample its displacement (x, y, z) from where it was interpolated.
const TERMS: usize = 5;
type Terms = [(f64, DVec3); TERMS];

/// The sampled points of one frame with a data term: (sample index, terms).
type FrameTerms = Vec<(usize, Terms)>;

struct Problem<'a> {
    body: &'a ClearBody<'a>,
    geo: &'a dyn Clearance,
    s: &'a ClearSettings,
    /// Frames of the motion that carry variables, in order, and their position in the chain.
    vars: Vec<usize>,
    /// The chain of frames the smoothness runs over: one known frame before the transition to
    /// one after, each with its variable block (None: fixed at zero).
    chain: Vec<Option<usize>>,
    joints: Vec<usize>,
    samples: Vec<usize>,
    /// Per sample: whether it is a sole sample (held where it was interpolated).
    sole: Vec<bool>,
    /// Per variable frame: the samples' positions as interpolated (the soles' targets; empty
    /// without the legs).
    rest: Vec<Vec<DVec3>>,
    poses: Vec<[f64; 165]>,
    transl: Vec<[f64; 3]>,
}

impl Problem<'_> {
    fn block(&self) -> usize {
        3 * self.joints.len()
    }
    fn pose_of(&self, k: usize, delta: &[f64]) -> [f64; 165] {
        let mut p = self.poses[k];
        let b = self.block();
        for (i, &j) in self.joints.iter().enumerate() {
            for c in 0..3 {
                p[3 * j + c] += delta[k * b + 3 * i + c];
            }
        }
        p
    }
    /// Data terms of sample `i` of variable frame `k` at `p` (see [`Terms`]).
    fn point_terms(&self, k: usize, i: usize, p: DVec3) -> Terms {
        let mut out = [(0.0, DVec3::ZERO); TERMS];
        if self.sole[i] {
            // A held foot: the scene may not push it (that would be skate).
            let (w, d) = (self.s.clear_lock_weight, p - self.rest[k][i]);
            out[2] = (w * d.x, DVec3::new(w, 0.0, 0.0));
            out[3] = (w * d.y, DVec3::new(0.0, w, 0.0));
            out[4] = (w * d.z, DVec3::new(0.0, 0.0, w));
            return out;
        }
        if let Some((d, g)) = self.geo.scene(p) {
            if d < self.s.clear_scene_margin_m {
                out[0] =
                    (self.s.clear_scene_weight * (self.s.clear_scene_margin_m - d), -self.s.clear_scene_weight * g);
            }
        }
        if let Some((d, g)) = self.geo.object(p) {
            if d < self.s.clear_object_margin_m {
                out[1] =
                    (self.s.clear_object_weight * (self.s.clear_object_margin_m - d), -self.s.clear_object_weight * g);
            }
        }
        out
    }
    fn regular_cost(&self, delta: &[f64]) -> f64 {
        let b = self.block();
        let mut c = 0.0;
        for w in self.chain.windows(3) {
            for i in 0..b {
                let v = |x: Option<usize>| x.map_or(0.0, |k| delta[k * b + i]);
                let r = self.s.clear_smooth_weight * (v(w[0]) - 2.0 * v(w[1]) + v(w[2]));
                c += r * r;
            }
        }
        c + self.s.clear_prior_weight.powi(2) * delta.iter().map(|x| x * x).sum::<f64>()
    }
    /// Sampled point positions of variable frame k.
    fn points(&self, k: usize, delta: &[f64]) -> anyhow::Result<Vec<DVec3>> {
        let pose = self.pose_of(k, delta);
        Ok(self.body.model.forward_vertices(self.body.shaped, &pose, self.transl[k], &self.samples)?)
    }
    /// The cost at `delta`, and the data terms of every variable frame's sampled points
    /// there (which [`Problem::normal`] linearises about, so they are posed and looked up
    /// once per accepted step).
    fn cost(&self, delta: &[f64]) -> anyhow::Result<(f64, Vec<FrameTerms>)> {
        let mut c = self.regular_cost(delta);
        let mut all = Vec::with_capacity(self.vars.len());
        for k in 0..self.vars.len() {
            let pts = self.points(k, delta)?;
            let mut active = Vec::new();
            for (i, p) in pts.iter().enumerate() {
                let terms = self.point_terms(k, i, *p);
                for (r, _) in terms {
                    c += r * r;
                }
                // A sole's terms count at a zero residual too: they hold the foot.
                if terms.iter().any(|(r, g)| *r != 0.0 || *g != DVec3::ZERO) {
                    active.push((i, terms));
                }
            }
            all.push(active);
        }
        Ok((c, all))
    }
    /// Gauss–Newton normal equations at `delta`: (J^T J, J^T r) with the band of the chain.
    /// `terms`: the active data terms of every variable frame at `delta` (from [`Problem::cost`]).
    fn normal(&self, delta: &[f64], terms: &[FrameTerms]) -> anyhow::Result<(Band, Vec<f64>)> {
        let b = self.block();
        let n = b * self.vars.len();
        // Band width 2b: the data terms couple a frame's own block only, the second
        // difference a dof with itself up to two frames on (offset 2b); Cholesky fills in
        // nothing outside the band.
        let mut h = Band::new(n, 2 * b);
        let mut g = vec![0.0; n];
        for k in 0..self.vars.len() {
            let active = &terms[k];
            if active.is_empty() {
                continue;
            }
            let pose = self.pose_of(k, delta);
            let verts: Vec<usize> = active.iter().map(|(i, _)| self.samples[*i]).collect();
            let jac = self.body.model.vertex_jacobian(self.body.shaped, &pose, self.transl[k], &verts)?;
            let mut row = vec![0.0; b];
            for (a, (_, terms)) in active.iter().enumerate() {
                for (r, grad) in terms {
                    if *r == 0.0 && *grad == DVec3::ZERO {
                        continue;
                    }
                    // d r / d delta = grad_r^T d p / d delta (grad_r already carries -w grad_d).
                    for (i, &j) in self.joints.iter().enumerate() {
                        for c in 0..3 {
                            let col = 3 * j + c;
                            row[3 * i + c] = grad.x * jac.jacobian[[3 * a, col]]
                                + grad.y * jac.jacobian[[3 * a + 1, col]]
                                + grad.z * jac.jacobian[[3 * a + 2, col]];
                        }
                    }
                    let base = k * b;
                    for x in 0..b {
                        if row[x] == 0.0 {
                            continue;
                        }
                        g[base + x] += row[x] * r;
                        // Entries (base + x, base + y), y = x down to 0, lie contiguous from
                        // the diagonal leftwards in the band's row.
                        let at = (base + x) * (h.bw + 1);
                        for (dst, ry) in h.a[at..=at + x].iter_mut().zip(row[..=x].iter().rev()) {
                            *dst += row[x] * ry;
                        }
                    }
                }
            }
        }
        // Smoothness and prior.
        let ws2 = self.s.clear_smooth_weight.powi(2);
        for w in self.chain.windows(3) {
            let coef = [1.0, -2.0, 1.0];
            for i in 0..b {
                let r: f64 = (0..3).map(|t| coef[t] * w[t].map_or(0.0, |k| delta[k * b + i])).sum();
                for t in 0..3 {
                    let Some(kt) = w[t] else { continue };
                    g[kt * b + i] += ws2 * coef[t] * r;
                    for u in 0..3 {
                        let Some(ku) = w[u] else { continue };
                        // Each unordered pair once (the band holds the lower half).
                        if kt * b + i >= ku * b + i {
                            *h.at(kt * b + i, ku * b + i) += ws2 * coef[t] * coef[u];
                        }
                    }
                }
            }
        }
        let wp2 = self.s.clear_prior_weight.powi(2);
        for (i, d) in delta.iter().enumerate() {
            g[i] += wp2 * d;
            *h.at(i, i) += wp2;
        }
        Ok((h, g))
    }
}

/// Where a Levenberg–Marquardt run stopped: the offsets, the damping, steps that lowered the
/// cost, the cost before and after.
struct Solved {
    delta: Vec<f64>,
    lambda: f64,
    steps: usize,
    cost_before: f64,
    cost_after: f64,
}

/// Levenberg–Marquardt over one problem's offsets, `iterations` at most, from zero or from
/// where an earlier run stopped.
fn solve(problem: &Problem, from: Option<&Solved>, iterations: usize) -> anyhow::Result<Solved> {
    let n = problem.block() * problem.vars.len();
    let (mut delta, mut lambda) = match from {
        Some(f) => (f.delta.clone(), f.lambda),
        None => (vec![0.0; n], 1e-3),
    };
    let (mut cost, mut terms) = problem.cost(&delta)?;
    let cost_before = cost;
    let mut steps = 0usize;
    for _ in 0..iterations {
        if cost <= 1e-12 {
            break;
        }
        let (h, g) = problem.normal(&delta, &terms)?;
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = Band { n: h.n, bw: h.bw, a: h.a.clone() };
            for i in 0..n {
                let d = damped.get(i, i);
                *damped.at(i, i) = d + lambda * d.max(1e-6);
            }
            let rhs: Vec<f64> = g.iter().map(|x| -x).collect();
            let Some(step) = damped.solve(&rhs) else {
                lambda *= 10.0;
                continue;
            };
            let trial: Vec<f64> = delta.iter().zip(&step).map(|(a, b)| a + b).collect();
            let (c, at) = problem.cost(&trial)?;
            if c < cost {
                delta = trial;
                cost = c;
                terms = at;
                lambda = (lambda / 3.0).max(1e-7);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        steps += 1;
    }
    Ok(Solved { delta, lambda, steps, cost_before, cost_after: cost })
}

/// `motion` with each problem's offsets added to its joints (the problems move disjoint
/// joints) in its variable frames.
fn apply<'a>(motion: &Motion, problems: &[Problem], solved: impl IntoIterator<Item = &'a Solved>) -> Motion {
    let mut out = motion.clone();
    for (problem, r) in problems.iter().zip(solved) {
        let b = problem.block();
        for (k, &f) in problem.vars.iter().enumerate() {
            for (i, &j) in problem.joints.iter().enumerate() {
                for c in 0..3 {
                    out.poses[f][3 * j + c] = (problem.poses[k][3 * j + c] + r.delta[k * b + 3 * i + c]) as f32;
                }
            }
        }
    }
    out
}

/// The filter's measures over `frames` of `motion`.
pub fn measure(
    motion: &Motion,
    frames: Range<usize>,
    body: &ClearBody,
    geo: &dyn Clearance,
) -> anyhow::Result<ClearMeasures> {
    let mut m = ClearMeasures::default();
    let nv = body.model.num_vertices();
    for f in frames {
        let pose: Vec<f64> = motion.poses[f].iter().map(|&x| x as f64).collect();
        let t = motion.transl[f].map(f64::from);
        let (v, _) = body.model.forward(body.shaped, &pose, t)?;
        let at = |i: usize| DVec3::new(v[3 * i], v[3 * i + 1], v[3 * i + 2]);
        let mut occupied = 0usize;
        let mut inside = vec![false; nv];
        for (i, flag) in inside.iter_mut().enumerate() {
            let p = at(i);
            if geo.occupied(p) {
                occupied += 1;
            }
            let d = geo.object_distance(p);
            if d < 0.0 {
                *flag = true;
                m.depth_max_cm = m.depth_max_cm.max(-100.0 * d);
            }
        }
        m.scene_max_pct = m.scene_max_pct.max(100.0 * occupied as f64 / nv.max(1) as f64);
        let hands: Vec<&[u32]> = match body.hand {
            Some((h, _)) => vec![h],
            None => body.hands.to_vec(),
        };
        for h in hands {
            let n = h.iter().filter(|&&v| inside[v as usize]).count();
            m.hand_max_pct = m.hand_max_pct.max(100.0 * n as f64 / h.len().max(1) as f64);
        }
    }
    Ok(m)
}

/// Runs the pass over the transition frames `transition` of `motion` (the frames between the
/// last walk frame and the first held frame); only frames with `known` false move.
pub fn clear_transition(
    motion: &Motion,
    known: &[bool],
    transition: Range<usize>,
    body: &ClearBody,
    geo: &dyn Clearance,
    s: &ClearSettings,
) -> anyhow::Result<(Motion, ClearReport)> {
    s.check()?;
    ensure!(
        known.len() == motion.frames(),
        "the known-frame mask has {} entries for {} frames",
        known.len(),
        motion.frames()
    );
    ensure!(
        transition.start >= 1 && transition.end < motion.frames(),
        "the transition {transition:?} needs a known frame on each side within {} frames",
        motion.frames()
    );
    ensure!(body.model.num_joints() == body::SMPLX_NUM_JOINTS, "the clearance pass needs the SMPL-X joint layout");
    let before = measure(motion, transition.clone(), body, geo)?;
    let mut report = ClearReport { before, after: before, ..Default::default() };
    let vars: Vec<usize> = transition.clone().filter(|&f| !known[f]).collect();
    let score = before.score(s);
    if !s.clear_transition || vars.is_empty() || score == 0.0 || score < s.clear_min_score {
        return Ok((motion.clone(), report));
    }
    let mut chain = Vec::new();
    let mut slot = 0usize;
    for f in transition.start - 1..=transition.end {
        if known[f] || !transition.contains(&f) {
            chain.push(None);
        } else {
            chain.push(Some(slot));
            slot += 1;
        }
    }
    let poses: Vec<[f64; 165]> = vars.iter().map(|&f| std::array::from_fn(|i| motion.poses[f][i] as f64)).collect();
    let transl: Vec<[f64; 3]> = vars.iter().map(|&f| motion.transl[f].map(f64::from)).collect();
    // The legs and the torso each join when any of their samples is in an occupied voxel as
    // interpolated.
    let stride = s.clear_vertex_stride.max(1);
    let in_scene = |samples: &[usize]| -> anyhow::Result<bool> {
        for k in 0..vars.len() {
            let pts = body.model.forward_vertices(body.shaped, &poses[k], transl[k], samples)?;
            if pts.iter().any(|&p| geo.occupied(p)) {
                return Ok(true);
            }
        }
        Ok(false)
    };
    let leg_samples: Vec<usize> = leg_vertices(body.model, body.soles, stride);
    let torso_samples: Vec<usize> = torso_vertices(body.model, stride);
    let with_legs = s.clear_legs && !leg_samples.is_empty() && in_scene(&leg_samples)?;
    let with_torso = s.clear_torso && !torso_samples.is_empty() && in_scene(&torso_samples)?;
    report.legs = with_legs;
    report.torso = with_torso;
    let problem = |joints: Vec<usize>, samples: Vec<usize>, sole: Vec<bool>| -> anyhow::Result<Problem> {
        let mut p = Problem {
            body,
            geo,
            s,
            joints,
            samples,
            sole,
            rest: Vec::new(),
            poses: poses.clone(),
            transl: transl.clone(),
            vars: vars.clone(),
            chain: chain.clone(),
        };
        if p.sole.iter().any(|&x| x) {
            let zero = vec![0.0; p.block() * p.vars.len()];
            p.rest = (0..p.vars.len()).map(|k| p.points(k, &zero)).collect::<anyhow::Result<_>>()?;
        }
        Ok(p)
    };
    // The legs' samples, then the soles' (which hold the feet).
    let legs = || {
        let mut samples = leg_samples.clone();
        let mut sole = vec![false; samples.len()];
        for v in body.soles.iter().flat_map(|f| f.iter().step_by(stride)) {
            samples.push(*v as usize);
            sole.push(true);
        }
        (samples, sole)
    };
    let mut arm_joints = moved_joints(body.hand.map(|(_, side)| side));
    let mut arm_samples = sampled_vertices(body.model, s.clear_vertex_stride);
    let mut problems = Vec::with_capacity(2);
    if with_torso {
        // The spine, neck and head move the arms too, and leg vertices near the waist carry
        // some of the spine's skinning weight: one problem over every joint that joined.
        arm_joints.extend(TORSO_JOINTS);
        arm_samples.extend(&torso_samples);
        let mut sole = vec![false; arm_samples.len()];
        if with_legs {
            let (ls, lsole) = legs();
            arm_joints.extend(LEG_JOINTS);
            arm_samples.extend(ls);
            sole.extend(lsole);
        }
        problems.push(problem(arm_joints, arm_samples, sole)?);
    } else {
        // With the root and the spine fixed, no arm vertex depends on a leg joint nor a leg
        // vertex on an arm joint, so the two sets of offsets do not interact: solving them
        // apart is exact (and a band of 24 offsets a frame beside the arms' 69 costs far less
        // than one of 93).
        let n = arm_samples.len();
        problems.push(problem(arm_joints, arm_samples, vec![false; n])?);
        if with_legs {
            let (ls, lsole) = legs();
            problems.push(problem(LEG_JOINTS.to_vec(), ls, lsole)?);
        }
    }
    let mut solved = Vec::with_capacity(problems.len());
    for problem in &problems {
        let r = solve(problem, None, s.clear_iterations)?;
        report.steps += r.steps;
        report.cost_before += r.cost_before;
        report.cost_after += r.cost_after;
        solved.push(r);
    }
    if report.steps == 0 {
        return Ok((motion.clone(), report));
    }
    let mut out = apply(motion, &problems, &solved);
    let mut after = measure(&out, transition.clone(), body, geo)?;
    // Still failing a threshold, with a problem that used every iteration: it goes on from
    // where it stopped, and the longer run replaces the first where it scores lower. Most
    // transitions are cleared in the first iterations; this spends more only on the few an
    // arm is still deep in.
    if s.clear_extra_iterations > 0 && after.score(s) >= 1.0 && solved.iter().any(|r| r.steps == s.clear_iterations) {
        // The longer run of each problem that used every iteration; the others stay as solved.
        let mut more: Vec<Option<Solved>> = Vec::with_capacity(problems.len());
        let mut extra_steps = 0;
        for (problem, r) in problems.iter().zip(&solved) {
            more.push(if r.steps == s.clear_iterations {
                let m = solve(problem, Some(r), s.clear_extra_iterations)?;
                extra_steps += m.steps;
                Some(m)
            } else {
                None
            });
        }
        let latest = || more.iter().zip(&solved).map(|(m, r)| m.as_ref().unwrap_or(r));
        let longer = apply(motion, &problems, latest());
        let measured = measure(&longer, transition.clone(), body, geo)?;
        if measured.score(s) < after.score(s) {
            report.steps += extra_steps;
            report.cost_after = latest().map(|r| r.cost_after).sum();
            out = longer;
            after = measured;
        }
    }
    if after.keeps_over(&before, s) {
        report.after = after;
        report.kept = true;
        Ok((out, report))
    } else {
        Ok((motion.clone(), report))
    }
}

#[cfg(test)]
mod tests {
    use super::{dot, edt, Band, ClearMeasures, ClearSettings, FAR};
    use rand::{Rng, SeedableRng};

    /// The row-by-row factorisation (each entry after the one before it in its row).
    fn factor_by_rows(m: &mut Band) -> Option<()> {
        let (n, bw) = (m.n, m.bw);
        for i in 0..n {
            let lo = i.saturating_sub(bw);
            for j in lo..=i {
                let first = lo.max(j.saturating_sub(bw));
                let (ri, rj) = (i * (bw + 1), j * (bw + 1));
                let s = m.a[ri + i - j] - dot(&m.a[ri + i - j + 1..=ri + i - first], &m.a[rj + 1..=rj + j - first]);
                if i == j {
                    if s.is_nan() || s <= 0.0 {
                        return None;
                    }
                    *m.at(i, i) = s.sqrt();
                } else {
                    *m.at(i, j) = s / m.get(j, j);
                }
            }
        }
        Some(())
    }

    /// The keep rule: a lower score, and no measure raised past its threshold (scene 2 %, hand
    /// 2 %, depth 0.5 cm by default), nor further past it where it was already beyond.
    #[test]
    fn the_keep_rule_allows_rises_within_the_thresholds_only() {
        let s = ClearSettings::default();
        let m = |scene, hand, depth| ClearMeasures { scene_max_pct: scene, hand_max_pct: hand, depth_max_cm: depth };
        // A third of the body in the table top cleared, the hand nearer the object: kept.
        assert!(m(0.6, 0.8, 0.3).keeps_over(&m(30.2, 0.0, 0.0), &s));
        // ...but not when the hand goes past its threshold, or the depth past its own.
        assert!(!m(0.6, 2.1, 0.3).keeps_over(&m(30.2, 0.0, 0.0), &s));
        assert!(!m(0.6, 0.8, 0.86).keeps_over(&m(30.2, 0.0, 0.0), &s));
        // A measure already beyond its threshold may fall, not rise.
        assert!(m(1.0, 2.5, 0.0).keeps_over(&m(30.2, 3.0, 0.0), &s));
        assert!(!m(1.0, 3.1, 0.0).keeps_over(&m(30.2, 3.0, 0.0), &s));
        // No lower score, nothing kept, even with every measure within its threshold.
        assert!(!m(1.0, 0.5, 0.1).keeps_over(&m(1.0, 0.5, 0.1), &s));
        assert!(!m(1.5, 0.1, 0.1).keeps_over(&m(1.2, 0.5, 0.1), &s));
        // The score is the largest measure over its threshold: lowered from 2.0 to 1.5 here.
        assert!(m(3.0, 0.1, 0.1).keeps_over(&m(4.0, 0.1, 0.1), &s));
    }

    /// The distance transform's squares are the brute-force minimum over every site, bit for
    /// bit (FAR without a site), on grids with lines of one voxel and without any site.
    #[test]
    fn the_distance_transform_is_the_brute_force_minimum() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for (dims, density) in
            [([7, 5, 6], 0.05), ([1, 9, 4], 0.2), ([12, 1, 1], 0.1), ([6, 6, 6], 0.0), ([9, 4, 11], 0.6)]
        {
            let n = dims[0] * dims[1] * dims[2];
            let site: Vec<bool> = (0..n).map(|_| rng.random_range(0.0..1.0) < density).collect();
            let at = |c: usize| [c % dims[0], c / dims[0] % dims[1], c / (dims[0] * dims[1])];
            let fast = edt(&site, dims);
            for c in 0..n {
                let p = at(c);
                let brute = (0..n)
                    .filter(|&s| site[s])
                    .map(|s| {
                        let q = at(s);
                        (0..3).map(|k| (p[k] as f64 - q[k] as f64).powi(2)).sum::<f64>()
                    })
                    .fold(FAR, f64::min);
                assert_eq!(fast[c].to_bits(), brute.to_bits(), "{dims:?} voxel {p:?}: {} vs {brute}", fast[c]);
            }
        }
    }

    /// Column by column gives the row-by-row order's bits, on bands as wide as the pass's
    /// (138 over 27 frames of 69 offsets) and on narrow and full ones.
    #[test]
    fn the_column_order_has_the_row_order_bits() {
        let mut seed = 7u64;
        let mut next = move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for (n, bw) in [(1usize, 0usize), (5, 4), (9, 2), (40, 39), (27 * 69, 138)] {
            let mut m = Band::new(n, bw);
            for i in 0..n {
                for j in i.saturating_sub(bw)..=i {
                    *m.at(i, j) = if i == j { 2.0 * bw as f64 + 1.0 + next().abs() } else { next() };
                }
            }
            let b: Vec<f64> = (0..n).map(|_| next()).collect();
            let mut rows = Band { n, bw, a: m.a.clone() };
            factor_by_rows(&mut rows).expect("diagonally dominant");
            let mut cols = Band { n, bw, a: m.a.clone() };
            cols.factor().expect("diagonally dominant");
            assert!(cols.a.iter().zip(&rows.a).all(|(p, q)| p.to_bits() == q.to_bits()), "factor, n {n}, bw {bw}");
            let x = m.solve(&b).expect("diagonally dominant");
            assert!(x.iter().zip(&cols.substitute(&b)).all(|(p, q)| p.to_bits() == q.to_bits()), "n {n}, bw {bw}");
        }
    }

    /// The banded factorisation against a dense Gaussian elimination of the same system.
    #[test]
    fn the_banded_solve_agrees_with_a_dense_one_and_refuses_an_indefinite_matrix() {
        let (n, bw) = (12usize, 3usize);
        let mut dense = vec![vec![0.0f64; n]; n];
        let mut band = Band::new(n, bw);
        for i in 0..n {
            for j in i.saturating_sub(bw)..=i {
                let v = if i == j { 10.0 + i as f64 } else { ((i * 7 + j * 3) % 5) as f64 * 0.4 - 0.8 };
                dense[i][j] = v;
                dense[j][i] = v;
                *band.at(i, j) = v;
            }
        }
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
        let x = band.solve(&b).unwrap();
        // Dense elimination with partial pivoting.
        let mut a: Vec<Vec<f64>> = dense.iter().zip(&b).map(|(r, y)| r.iter().copied().chain([*y]).collect()).collect();
        for c in 0..n {
            let p = (c..n).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs())).unwrap();
            a.swap(c, p);
            for r in c + 1..n {
                let f = a[r][c] / a[c][c];
                for k in c..=n {
                    a[r][k] -= f * a[c][k];
                }
            }
        }
        let mut y = vec![0.0; n];
        for r in (0..n).rev() {
            y[r] = (a[r][n] - (r + 1..n).map(|k| a[r][k] * y[k]).sum::<f64>()) / a[r][r];
        }
        for i in 0..n {
            assert!((x[i] - y[i]).abs() < 1e-12, "{i}: {} vs {}", x[i], y[i]);
        }
        let mut bad = Band::new(2, 1);
        *bad.at(0, 0) = 1.0;
        *bad.at(1, 0) = 2.0;
        *bad.at(1, 1) = 1.0;
        assert!(bad.solve(&[1.0, 1.0]).is_none());
    }
}
