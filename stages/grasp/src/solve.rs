//! The whole-body solve: Levenberg–Marquardt over the root translation and orientation, the 21
//! body joints and the grasping hand's 15 joints, on the body model's analytic Jacobians.
//!
//! Residual terms (each a weighted residual whose Jacobian rows come from
//! `BodyModel::vertex_jacobian` / `joint_jacobian`):
//! - hand target: a sample of hand vertices to the candidate's hand placement (the wrist
//!   transform and the closed fingers at once, as FLEX matches a target hand grasp);
//! - contact: the candidate's contact vertices pulled to the object's surface when they drift
//!   out of the band [0, `contact_band_m`];
//! - object penetration: body and hand vertices with a negative object signed distance;
//! - scene penetration: a body subsample (FLEX: ~625 vertices) and the hand within
//!   `scene_margin_m` of the occupying scene geometry (exact signed distance);
//! - floor support: sole vertices that were on the floor at the end of the walk stay on it (no
//!   sinking, no floating) and near where they were; others only may not go below it;
//! - gaze: the head's forward axis toward the object;
//! - pose prior: each body joint near the final walking pose (stiff legs, soft reaching arm),
//!   joint-angle limits, the hand near the candidate's finger pose, the root near the walk's.
//!
//! Active sets (which vertices penetrate, which contacts are off) are chosen at each accepted
//! step and held fixed while the step is computed, so every Jacobian is exact for the residual
//! it belongs to (checked against finite differences in the tests).

use body::{joint_index, BodyModel, ShapedBody};
use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::{ObjectGeom, SceneGeom};
use crate::hand::HandModel;
use crate::world::World;

pub const NVAR: usize = 3 + 3 + 63 + 45;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SolveWeights {
    pub hand: f64,
    pub contact: f64,
    pub object_penetration: f64,
    pub scene_penetration: f64,
    pub floor: f64,
    pub feet: f64,
    pub gaze: f64,
    pub prior: f64,
    pub limits: f64,
    pub hand_prior: f64,
    pub root: f64,
}

impl Default for SolveWeights {
    fn default() -> Self {
        SolveWeights {
            hand: 1.0,
            contact: 1.0,
            object_penetration: 30.0,
            scene_penetration: 10.0,
            floor: 10.0,
            feet: 3.0,
            gaze: 0.1,
            prior: 0.05,
            limits: 1.0,
            hand_prior: 0.01,
            root: 0.05,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SolveSettings {
    pub iterations: usize,
    /// Body vertices in the scene-penetration term (a regular subsample).
    pub body_samples: usize,
    pub scene_margin_m: f64,
    /// Body vertices are pushed to at least this distance outside the object, m.
    pub object_margin_m: f64,
    pub contact_band_m: f64,
    #[serde(flatten)]
    pub weights: SolveWeights,
}

impl Default for SolveSettings {
    fn default() -> Self {
        SolveSettings {
            iterations: 25,
            body_samples: 625,
            scene_margin_m: 0.005,
            object_margin_m: 0.001,
            contact_band_m: 0.004,
            weights: SolveWeights::default(),
        }
    }
}

/// Per body joint (1..=21): prior stiffness (relative) and angle limit (rad), by name. The
/// grasping side's shoulder, elbow and wrist are soft; legs are stiff so the feet stay.
fn joint_prior(name: &str, grasp_side: &str) -> (f64, f64) {
    fn side_of(n: &str) -> &str {
        n.split('_').next().unwrap_or("")
    }
    let part = name.split_once('_').map_or(name, |(_, p)| p);
    let reaching = side_of(name) == grasp_side;
    match part {
        "hip" => (4.0, 1.4),
        "knee" => (3.0, 2.2),
        "ankle" => (4.0, 0.7),
        "foot" => (6.0, 0.5),
        "collar" => (if reaching { 1.0 } else { 3.0 }, 0.5),
        "shoulder" => (if reaching { 0.1 } else { 2.0 }, 2.4),
        "elbow" => (if reaching { 0.1 } else { 2.0 }, 2.5),
        "wrist" => (if reaching { 0.2 } else { 2.0 }, 1.3),
        _ => match name {
            "spine1" | "spine2" | "spine3" => (1.0, 0.6),
            "neck" => (1.0, 0.7),
            "head" => (1.0, 0.7),
            _ => (1.0, 1.0),
        },
    }
}

/// `pose` with the arm of the other side than `grasping` hanging at rest: the shoulder turned
/// so that the rest arm points down (model frame, -y) and 10° out, elbow and wrist straight.
/// A swinging arm frozen mid-swing would reach into furniture next to the object during the
/// transition; a person reaching relaxes the other arm.
pub fn relaxed_free_arm(
    model: &BodyModel,
    shaped: &ShapedBody,
    pose: &[f64; 165],
    grasping: crate::hand::Side,
) -> anyhow::Result<[f64; 165]> {
    let free = match grasping {
        crate::hand::Side::Left => "right",
        crate::hand::Side::Right => "left",
    };
    let j = |n: &str| joint_index(&format!("{free}_{n}")).ok_or_else(|| anyhow::anyhow!("no joint {free}_{n}"));
    let (sh, el, wr) = (j("shoulder")?, j("elbow")?, j("wrist")?);
    let _ = model;
    let rest_dir = (shaped.joints_rest[wr] - shaped.joints_rest[sh]).normalize_or_zero();
    anyhow::ensure!(rest_dir != DVec3::ZERO, "degenerate arm: shoulder and wrist coincide");
    // Outward is the rest arm's own horizontal direction.
    let out = DVec3::new(rest_dir.x, 0.0, rest_dir.z).normalize_or(DVec3::X);
    let down = (-DVec3::Y * 10f64.to_radians().cos() + out * 10f64.to_radians().sin()).normalize();
    let q = DQuat::from_rotation_arc(rest_dir, down);
    let mut p = *pose;
    p[3 * sh..3 * sh + 3].copy_from_slice(&body::rotation::matrix_to_axis_angle(DMat3::from_quat(q)).to_array());
    p[3 * el..3 * el + 3].copy_from_slice(&[0.0; 3]);
    p[3 * wr..3 * wr + 3].copy_from_slice(&[0.0; 3]);
    Ok(p)
}

/// The problem: everything fixed during one solve.
pub struct Problem<'a> {
    pub model: &'a BodyModel,
    pub shaped: &'a ShapedBody,
    pub hand: &'a HandModel,
    pub object: &'a ObjectGeom,
    pub scene: &'a SceneGeom<'a>,
    pub settings: &'a SolveSettings,
    /// The final walking pose (full pose and translation): the prior's centre; also supplies
    /// the values the solve does not change (jaw, eyes, the other hand).
    pub walk_pose: [f64; 165],
    pub walk_transl: [f64; 3],
    /// The prior's centre: the walking pose with the free arm (the one not grasping) at rest
    /// by the side, instead of wherever the walk's swing left it.
    pub prior_pose: [f64; 165],
    /// Hand-target vertices (model indices) and their targets.
    pub hand_targets: Vec<(u32, DVec3)>,
    /// Intended contact vertices (model indices).
    pub contacts: Vec<u32>,
    /// The candidate's finger pose (45).
    pub fingers: [f64; 45],
    /// Vertices checked for penetration (body subsample and the whole hand).
    pub checked: Vec<u32>,
    /// Sole vertices, their position at the end of the walk and whether they were on the floor.
    pub soles: Vec<(u32, DVec3, bool)>,
    prior: Vec<(f64, f64)>,
    /// The vertices [`Problem::select_phase`] poses (checked, contacts, soles and hand
    /// targets, ascending) and, per model vertex, its place among them (`u32::MAX`: not posed).
    posed: Vec<usize>,
    slot: Vec<u32>,
    head: usize,
    eyes: [usize; 2],
}

/// Which residuals are active at the current linearisation point.
#[derive(Clone, Debug, Default)]
pub struct Active {
    pub object: Vec<u32>,
    pub scene: Vec<u32>,
    pub contact: Vec<u32>,
    pub floor_below: Vec<u32>,
    pub limits: Vec<usize>,
    /// The gaze target direction for the head's forward axis (world).
    pub gaze_dir: DVec3,
    /// Where the sets were chosen, and the posed vertices there (those the problem poses, in
    /// its order): residual values at that point reuse them instead of another pass.
    pub at: Vec<f64>,
    pub verts: Vec<DVec3>,
}

/// Result of one solve.
#[derive(Clone, Debug)]
pub struct Solution {
    pub x: Vec<f64>,
    pub cost: f64,
    pub iterations: usize,
}

fn v3(s: &[f64]) -> DVec3 {
    DVec3::new(s[0], s[1], s[2])
}

impl<'a> Problem<'a> {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        world: &World<'a>,
        hand: &'a HandModel,
        settings: &'a SolveSettings,
        walk_pose: [f64; 165],
        walk_transl: [f64; 3],
        hand_targets: Vec<(u32, DVec3)>,
        contacts: Vec<u32>,
        fingers: [f64; 45],
    ) -> anyhow::Result<Problem<'a>> {
        let World { model, shaped, parts, object, scene } = *world;
        let nv = model.num_vertices();
        let step = (nv / settings.body_samples.max(1)).max(1);
        let mut checked: Vec<u32> = (0..nv as u32).step_by(step).collect();
        checked.extend((0..hand.len()).map(|i| hand.vertex(i)));
        checked.sort_unstable();
        checked.dedup();
        let (verts, _) = model.forward(shaped, &walk_pose, walk_transl)?;
        let mut soles = Vec::new();
        for sole in [&parts.left_sole, &parts.right_sole] {
            let stride = (sole.len() / 12).max(1);
            for &v in sole.iter().step_by(stride) {
                let p = v3(&verts[3 * v as usize..]);
                let floor = (scene.floor)(p.x as f32, p.y as f32).unwrap_or(0.0) as f64;
                soles.push((v, p, p.z - floor < 0.03));
            }
        }
        let grasp_side = hand.side.name();
        let prior_pose = relaxed_free_arm(model, shaped, &walk_pose, hand.side)?;
        let prior = (1..22).map(|j| joint_prior(body::SMPLX_JOINT_NAMES[j], grasp_side)).collect();
        let j = |n: &str| joint_index(n).ok_or_else(|| anyhow::anyhow!("no joint {n}"));
        let mut posed: Vec<usize> = checked.iter().chain(&contacts).map(|&v| v as usize).collect();
        posed.extend(soles.iter().map(|s| s.0 as usize));
        posed.extend(hand_targets.iter().map(|t| t.0 as usize));
        posed.sort_unstable();
        posed.dedup();
        let mut slot = vec![u32::MAX; nv];
        for (k, &v) in posed.iter().enumerate() {
            anyhow::ensure!(v < nv, "vertex {v} out of range for {nv} vertices");
            slot[v] = k as u32;
        }
        Ok(Problem {
            model,
            shaped,
            hand,
            object,
            scene,
            settings,
            walk_pose,
            walk_transl,
            prior_pose,
            hand_targets,
            contacts,
            fingers,
            checked,
            soles,
            prior,
            posed,
            slot,
            head: j("head")?,
            eyes: [j("left_eye_smplhf")?, j("right_eye_smplhf")?],
        })
    }

    /// Full-pose column of variable `k`.
    fn column(&self, k: usize) -> usize {
        match k {
            0..3 => 165 + k,
            3..69 => k - 3,
            _ => self.hand.side.pose_offset() + (k - 69),
        }
    }

    /// RMS distance of the hand-target vertices to their targets at `x`, m.
    pub fn hand_target_rms(&self, x: &[f64]) -> anyhow::Result<f64> {
        let (pose, transl) = self.full_pose(x);
        self.hand_target_rms_at(&pose, transl)
    }

    /// The same at a full pose and translation (e.g. after post-processing).
    pub fn hand_target_rms_at(&self, pose: &[f64; 165], transl: [f64; 3]) -> anyhow::Result<f64> {
        let (verts, _) = self.model.forward(self.shaped, pose, transl)?;
        let sum: f64 = self.hand_targets.iter().map(|(v, t)| v3(&verts[3 * *v as usize..]).distance_squared(*t)).sum();
        Ok((sum / self.hand_targets.len().max(1) as f64).sqrt())
    }

    pub fn initial(&self) -> Vec<f64> {
        let mut x = vec![0.0; NVAR];
        x[0..3].copy_from_slice(&self.walk_transl);
        x[3..69].copy_from_slice(&self.prior_pose[0..66]);
        x[69..].copy_from_slice(&self.fingers);
        x
    }

    pub fn full_pose(&self, x: &[f64]) -> ([f64; 165], [f64; 3]) {
        let mut p = self.walk_pose;
        p[0..66].copy_from_slice(&x[3..69]);
        let o = self.hand.side.pose_offset();
        p[o..o + 45].copy_from_slice(&x[69..114]);
        (p, [x[0], x[1], x[2]])
    }

    /// Signed distance and its gradient from a closest-point query (exact where the closest
    /// point is not the query point itself; central differences otherwise).
    fn sdf_grad(sdf: &geom::spatial::SignedDistance, p: DVec3) -> (f64, DVec3) {
        match sdf.query(p.as_vec3().to_array()) {
            Some(q) => {
                let c = DVec3::new(q.closest.point[0] as f64, q.closest.point[1] as f64, q.closest.point[2] as f64);
                let d = q.distance as f64;
                let g = (p - c) * d.signum();
                if g.length() > 1e-6 {
                    (d, g.normalize())
                } else {
                    let h = 1e-4;
                    let f = |o: DVec3| sdf.distance((p + o).as_vec3().to_array()) as f64;
                    (
                        d,
                        DVec3::new(
                            f(DVec3::X * h) - f(-DVec3::X * h),
                            f(DVec3::Y * h) - f(-DVec3::Y * h),
                            f(DVec3::Z * h) - f(-DVec3::Z * h),
                        )
                        .normalize_or_zero(),
                    )
                }
            }
            None => (f64::INFINITY, DVec3::ZERO),
        }
    }

    fn head_forward(&self, world_rot: &[DMat3]) -> DVec3 {
        // The model faces +z in its rest frame (SMPL-X convention).
        world_rot[self.head] * DVec3::Z
    }

    /// Chooses the active sets at `x`.
    pub fn select(&self, x: &[f64]) -> anyhow::Result<Active> {
        self.select_phase(x, true)
    }

    /// [`Problem::select`]; without `object_terms` the object's contact and penetration
    /// terms stay inactive (the first phase of [`Problem::solve`]).
    pub fn select_phase(&self, x: &[f64], object_terms: bool) -> anyhow::Result<Active> {
        let (pose, transl) = self.full_pose(x);
        // Only the vertices tested below (and the residuals' vertices) are posed: the same
        // values as the full pass's, bit for bit, at the cost of those vertices alone.
        let (verts, joints) = self.model.forward_subset(self.shaped, &pose, transl, &self.posed)?;
        let p = |v: u32| verts[self.slot[v as usize] as usize];
        let s = self.settings;
        let mut a = Active::default();
        for &v in &self.checked {
            let q = p(v);
            // Bounded queries: only whether a vertex is within the margin matters here. The
            // object's bound only has to exceed the margin (a distance beyond the bound reads
            // as the bound, or exactly where negative); the scene's is part of its answer
            // (beyond it the occupancy grid decides), so it stays.
            if object_terms && self.object.distance(q, s.object_margin_m + 1e-4) < s.object_margin_m {
                a.object.push(v);
            }
            if self.scene.distance(q, s.scene_margin_m + 0.01) < s.scene_margin_m {
                a.scene.push(v);
            }
        }
        for &v in self.contacts.iter().filter(|_| object_terms) {
            if self.object.distance(p(v), s.contact_band_m + 1e-4) > s.contact_band_m {
                a.contact.push(v);
            }
        }
        for (v, _, planted) in &self.soles {
            let q = p(*v);
            let floor = (self.scene.floor)(q.x as f32, q.y as f32).unwrap_or(0.0) as f64;
            if !planted && q.z < floor {
                a.floor_below.push(*v);
            }
        }
        for j in 1..22 {
            if v3(&pose[3 * j..]).length() > self.prior[j - 1].1 {
                a.limits.push(j);
            }
        }
        let eye = 0.5 * (joints[self.eyes[0]] + joints[self.eyes[1]]);
        a.gaze_dir = (self.object.center - eye).normalize_or(DVec3::Z);
        a.at = x.to_vec();
        a.verts = verts;
        Ok(a)
    }

    /// Residuals and (when `jac`) their Jacobian rows over the NVAR variables, for the
    /// active sets `a`. Returns (r, J row-major with NVAR columns).
    pub fn residuals(&self, x: &[f64], a: &Active, jac: bool) -> anyhow::Result<Residuals> {
        let (pose, transl) = self.full_pose(x);
        let s = self.settings;
        let w = &s.weights;
        let mut rows = Rows {
            r: Vec::new(),
            j: Vec::new(),
            kinds: Vec::new(),
            kind: "",
            jac,
            cols: (0..NVAR).map(|k| self.column(k)).collect(),
        };
        // Every vertex used, once, in one Jacobian call.
        let mut used: Vec<u32> = self.hand_targets.iter().map(|t| t.0).collect();
        used.extend(&a.object);
        used.extend(&a.scene);
        used.extend(&a.contact);
        used.extend(self.soles.iter().map(|s| s.0));
        used.sort_unstable();
        used.dedup();
        let used_usize: Vec<usize> = used.iter().map(|&v| v as usize).collect();
        // Values alone at the point the sets were chosen at come from that forward pass.
        let vj = if !jac && a.at.as_slice() == x && !a.verts.is_empty() {
            None
        } else {
            Some(self.model.vertex_jacobian(self.shaped, &pose, transl, &used_usize)?)
        };
        let points: Vec<DVec3> = match &vj {
            Some(vj) => vj.points.clone(),
            None => used.iter().map(|&v| a.verts[self.slot[v as usize] as usize]).collect(),
        };
        let row_of = |v: u32| used.binary_search(&v).expect("vertex listed above");
        let vjm = vj.as_ref().map(|v| &v.jacobian);
        let pt = |v: u32| points[row_of(v)];
        let axes = [DVec3::X, DVec3::Y, DVec3::Z];
        // Hand target.
        rows.kind = "hand";
        for (v, target) in &self.hand_targets {
            let d = pt(*v) - *target;
            for (c, ax) in axes.iter().enumerate() {
                rows.push(w.hand * d[c], &[(row_of(*v), *ax * w.hand)], vjm, &[]);
            }
        }
        // Contact (pull in) and object penetration (push out), along the distance gradient.
        for (list, weight, target, kind) in [
            (&a.contact, w.contact, s.contact_band_m, "contact"),
            (&a.object, w.object_penetration, s.object_margin_m, "object"),
        ] {
            rows.kind = kind;
            for &v in list.iter() {
                let (d, g) = Self::sdf_grad(&self.object.sdf, pt(v));
                if d.is_finite() {
                    rows.push(weight * (d - target), &[(row_of(v), g * weight)], vjm, &[]);
                }
            }
        }
        // Scene penetration.
        rows.kind = "scene";
        if let Some(sdf) = self.scene.sdf {
            for &v in &a.scene {
                let (d, g) = Self::sdf_grad(sdf, pt(v));
                if d.is_finite() {
                    rows.push(
                        w.scene_penetration * (d - s.scene_margin_m),
                        &[(row_of(v), g * w.scene_penetration)],
                        vjm,
                        &[],
                    );
                }
            }
        }
        // Floor support and feet staying where the walk put them.
        rows.kind = "feet";
        for (v, start, planted) in &self.soles {
            let q = pt(*v);
            let floor = (self.scene.floor)(q.x as f32, q.y as f32).unwrap_or(0.0) as f64;
            if *planted || a.floor_below.contains(v) {
                rows.push(w.floor * (q.z - floor), &[(row_of(*v), DVec3::Z * w.floor)], vjm, &[]);
            }
            for (c, ax) in axes.iter().take(2).enumerate() {
                rows.push(w.feet * (q[c] - start[c]), &[(row_of(*v), *ax * w.feet)], vjm, &[]);
            }
        }
        rows.kind = "gaze";
        // Gaze: the head's forward axis f toward the object. Joint j of the head's chain
        // turns f at the angular rate omega_j = W_j J_r(theta_j) e_c per unit of its
        // component c (as in body::jacobian), so df = omega x f.
        {
            let kin = self.model.kinematics(self.shaped, &pose);
            let f = self.head_forward(&kin.world_rot);
            let self_cols: Vec<usize> = (0..NVAR).map(|k| self.column(k)).collect();
            for (c, ax) in axes.iter().enumerate() {
                let row = rows.raw(w.gaze * (f[c] - a.gaze_dir[c]));
                if let Some(row) = row {
                    for k in 0..NVAR {
                        let col = self_cols[k];
                        let joint = col / 3;
                        if col >= 165 || !self.model.is_ancestor_or_self(joint, self.head) {
                            continue;
                        }
                        let rate = kin.world_rot[joint] * body::rotation::right_jacobian(v3(&pose[3 * joint..]));
                        row[k] += w.gaze * rate.col(col % 3).cross(f).dot(*ax);
                    }
                }
            }
        }
        // Pose prior and limits.
        rows.kind = "prior";
        for j in 1..22 {
            let (stiff, _) = self.prior[j - 1];
            let k0 = 3 + 3 * j;
            for c in 0..3 {
                let wt = w.prior * stiff;
                rows.push(wt * (x[k0 + c] - self.prior_pose[3 * j + c]), &[], None, &[(k0 + c, wt)]);
            }
        }
        for &j in &a.limits {
            let th = v3(&x[3 + 3 * j..]);
            let n = th.length();
            let lim = self.prior[j - 1].1;
            let u = th / n.max(1e-12);
            let k0 = 3 + 3 * j;
            rows.push(
                w.limits * (n - lim),
                &[],
                None,
                &[(k0, w.limits * u.x), (k0 + 1, w.limits * u.y), (k0 + 2, w.limits * u.z)],
            );
        }
        for k in 0..45 {
            rows.push(w.hand_prior * (x[69 + k] - self.fingers[k]), &[], None, &[(69 + k, w.hand_prior)]);
        }
        for k in 0..3 {
            rows.push(w.root * (x[3 + k] - self.walk_pose[k]), &[], None, &[(3 + k, w.root)]);
            rows.push(w.root * (x[k] - self.walk_transl[k]), &[], None, &[(k, w.root)]);
        }
        Ok(Residuals { r: rows.r, j: rows.j, kinds: rows.kinds })
    }

    fn cost(r: &[f64]) -> f64 {
        r.iter().map(|v| v * v).sum()
    }

    /// Levenberg–Marquardt from `x0`, in two phases: first the hand is brought to its
    /// target without the object's terms (an arm starting on the wrong side of the object
    /// would otherwise be trapped by its penetration residuals), then everything.
    pub fn solve(&self, x0: Vec<f64>) -> anyhow::Result<Solution> {
        let first = self.settings.iterations / 2;
        let a = self.lm(x0, false, first)?;
        let b = self.lm(a.x, true, self.settings.iterations - first)?;
        Ok(Solution { x: b.x, cost: b.cost, iterations: a.iterations + b.iterations })
    }

    /// Levenberg–Marquardt without the object's terms (the hand only has to reach its
    /// targets clear of the scene), e.g. for a pre-grasp pose.
    pub fn solve_free(&self, x0: Vec<f64>, iterations: usize) -> anyhow::Result<Solution> {
        self.lm(x0, false, iterations)
    }

    fn lm(&self, x0: Vec<f64>, object_terms: bool, max_iterations: usize) -> anyhow::Result<Solution> {
        let mut x = x0;
        let mut active = self.select_phase(&x, object_terms)?;
        let Residuals { mut r, j: mut jm, .. } = self.residuals(&x, &active, true)?;
        let mut cost = Self::cost(&r);
        let mut lambda = 1e-3;
        let mut iterations = 0;
        for _ in 0..max_iterations {
            iterations += 1;
            let (h, g) = normal_equations(&r, &jm, NVAR);
            let diag: Vec<f64> = (0..NVAR).map(|k| h[k * NVAR + k].max(1e-9)).collect();
            let mut improved = false;
            for _ in 0..10 {
                let mut hh = h.clone();
                for k in 0..NVAR {
                    hh[k * NVAR + k] += lambda * diag[k];
                }
                let Some(step) = cholesky_solve(&mut hh, &g) else {
                    lambda *= 10.0;
                    continue;
                };
                let trial: Vec<f64> = x.iter().zip(&step).map(|(a, d)| a - d).collect();
                let ta = self.select_phase(&trial, object_terms)?;
                let tr = self.residuals(&trial, &ta, false)?.r;
                let tc = Self::cost(&tr);
                if tc < cost {
                    let rel = (cost - tc) / cost.max(1e-30);
                    x = trial;
                    active = ta;
                    cost = tc;
                    lambda = (lambda / 3.0).max(1e-9);
                    improved = rel > 1e-6;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
            let next = self.residuals(&x, &active, true)?;
            r = next.r;
            jm = next.j;
        }
        Ok(Solution { x, cost, iterations })
    }

    /// An initial guess with the grasping arm pointed at the target wrist and the wrist
    /// turned to the target's rotation (the FLEX-style restarts start from several guesses).
    pub fn reaching_guess(&self, wrist_target: DVec3, wrist_rot: DMat3) -> Vec<f64> {
        let mut x = self.initial();
        let s = self.hand.side.name();
        let (Some(sh), Some(el), Some(wr)) = (
            joint_index(&format!("{s}_shoulder")),
            joint_index(&format!("{s}_elbow")),
            joint_index(&format!("{s}_wrist")),
        ) else {
            return x;
        };
        let (pose, transl) = self.full_pose(&x);
        let kin = self.model.kinematics(self.shaped, &pose);
        let t = DVec3::from(transl);
        let parent = self.model.parents()[sh].unwrap_or(0);
        let rest_dir = (self.shaped.joints_rest[wr] - self.shaped.joints_rest[sh]).normalize();
        let want = (wrist_target - (kin.world_pos[sh] + t)).normalize_or_zero();
        if want == DVec3::ZERO {
            return x;
        }
        let local_want = kin.world_rot[parent].transpose() * want;
        let q = DQuat::from_rotation_arc(rest_dir, local_want);
        let shoulder = body::rotation::matrix_to_axis_angle(DMat3::from_quat(q));
        x[3 + 3 * sh..6 + 3 * sh].copy_from_slice(&shoulder.to_array());
        x[3 + 3 * el..6 + 3 * el].copy_from_slice(&[0.0; 3]);
        let (pose, _) = self.full_pose(&x);
        let kin = self.model.kinematics(self.shaped, &pose);
        let local = kin.world_rot[el].transpose() * wrist_rot;
        x[3 + 3 * wr..6 + 3 * wr].copy_from_slice(&body::rotation::matrix_to_axis_angle(local).to_array());
        x
    }
}

/// Residuals, their Jacobian (row-major, NVAR columns) and each row's term.
pub struct Residuals {
    pub r: Vec<f64>,
    pub j: Vec<f64>,
    pub kinds: Vec<&'static str>,
}

/// Residual rows under construction.
struct Rows {
    r: Vec<f64>,
    j: Vec<f64>,
    kinds: Vec<&'static str>,
    kind: &'static str,
    jac: bool,
    /// Full-pose Jacobian column of each variable.
    cols: Vec<usize>,
}

impl Rows {
    /// A row whose Jacobian is a combination of point rows of `jm` (point index, coefficients
    /// of its x, y, z rows) plus direct entries (variable, value).
    fn push(
        &mut self,
        value: f64,
        combo: &[(usize, DVec3)],
        jm: Option<&ndarray::Array2<f64>>,
        extra: &[(usize, f64)],
    ) {
        let cols = std::mem::take(&mut self.cols);
        if let Some(row) = self.raw(value) {
            if let Some(jm) = jm {
                for (point, c) in combo {
                    for (k, &col) in cols.iter().enumerate() {
                        row[k] += c.x * jm[[3 * point, col]]
                            + c.y * jm[[3 * point + 1, col]]
                            + c.z * jm[[3 * point + 2, col]];
                    }
                }
            }
            for &(k, v) in extra {
                row[k] += v;
            }
        }
        self.cols = cols;
    }
    /// A row with a zero Jacobian for the caller to fill (`None` without Jacobians).
    fn raw(&mut self, value: f64) -> Option<&mut [f64]> {
        self.r.push(value);
        self.kinds.push(self.kind);
        if !self.jac {
            return None;
        }
        let base = self.j.len();
        self.j.resize(base + NVAR, 0.0);
        Some(&mut self.j[base..])
    }
}

/// J^T J (row-major NVAR x NVAR) and J^T r.
pub(crate) fn normal_equations(r: &[f64], j: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut h = vec![0.0; n * n];
    let mut g = vec![0.0; n];
    // A row's nonzero columns (a vertex's residual depends on the joints above it only: about
    // a third of the columns). Leaving out the products with a zero entry changes no sum of
    // a finite Jacobian: such a product is +-0, each sum starts at +0 and so is never -0, and
    // x + (+-0) = x for every x but -0.
    let mut nz: Vec<(usize, f64)> = Vec::with_capacity(n);
    for (i, ri) in r.iter().enumerate() {
        let row = &j[i * n..(i + 1) * n];
        nz.clear();
        nz.extend(row.iter().enumerate().filter(|(_, &x)| x != 0.0).map(|(a, &x)| (a, x)));
        for (k, &(a, ja)) in nz.iter().enumerate() {
            g[a] += ja * ri;
            let ha = &mut h[a * n..a * n + n];
            for &(b, jb) in &nz[k..] {
                ha[b] += ja * jb;
            }
        }
    }
    for a in 0..n {
        for b in 0..a {
            h[a * n + b] = h[b * n + a];
        }
    }
    (h, g)
}

/// Solves H x = g for a symmetric positive definite H (overwritten by its Cholesky factor);
/// `None` when H is not positive definite. The damped normal equations are SPD by
/// construction, and at this size (114) a direct factorisation is microseconds, so this small
/// routine is used instead of adding a linear-algebra crate to the build.
///
/// Every entry's sum runs over k in order as one running sum, as in the textbook loop (the
/// same bits); the rows below the diagonal are taken four at a time, so that four
/// independent sums are in flight (a single sum is bound by the latency of its additions,
/// which made this routine a seventh of the grasp's time).
pub(crate) fn cholesky_solve(h: &mut [f64], g: &[f64]) -> Option<Vec<f64>> {
    cholesky_factor(h, g.len())?;
    Some(cholesky_substitute(h, g))
}

/// The lower Cholesky factor of the n x n row-major `h`, in place (see [`cholesky_solve`]).
fn cholesky_factor(h: &mut [f64], n: usize) -> Option<()> {
    let mut rj = Vec::with_capacity(n);
    for j in 0..n {
        let mut d = h[j * n + j];
        for k in 0..j {
            d -= h[j * n + k] * h[j * n + k];
        }
        // Also refuses NaN.
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        h[j * n + j] = d;
        rj.clear();
        rj.extend_from_slice(&h[j * n..j * n + j]);
        let mut i = j + 1;
        while i + 4 <= n {
            let (r0, r1, r2, r3) = (
                &h[i * n..i * n + j],
                &h[(i + 1) * n..(i + 1) * n + j],
                &h[(i + 2) * n..(i + 2) * n + j],
                &h[(i + 3) * n..(i + 3) * n + j],
            );
            let (mut s0, mut s1, mut s2, mut s3) =
                (h[i * n + j], h[(i + 1) * n + j], h[(i + 2) * n + j], h[(i + 3) * n + j]);
            for k in 0..j {
                let b = rj[k];
                s0 -= r0[k] * b;
                s1 -= r1[k] * b;
                s2 -= r2[k] * b;
                s3 -= r3[k] * b;
            }
            h[i * n + j] = s0 / d;
            h[(i + 1) * n + j] = s1 / d;
            h[(i + 2) * n + j] = s2 / d;
            h[(i + 3) * n + j] = s3 / d;
            i += 4;
        }
        for i in i..n {
            let mut s = h[i * n + j];
            for k in 0..j {
                s -= h[i * n + k] * rj[k];
            }
            h[i * n + j] = s / d;
        }
    }
    Some(())
}

/// Solves L L^T x = g by forward and back substitution with the factor in `h`'s lower half.
fn cholesky_substitute(h: &[f64], g: &[f64]) -> Vec<f64> {
    let n = g.len();
    let mut y = g.to_vec();
    for i in 0..n {
        for k in 0..i {
            y[i] -= h[i * n + k] * y[k];
        }
        y[i] /= h[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            y[i] -= h[k * n + i] * y[k];
        }
        y[i] /= h[i * n + i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The textbook factorisation (one running sum per entry, rows one at a time).
    fn factor_reference(h: &mut [f64], n: usize) -> Option<()> {
        for j in 0..n {
            let mut d = h[j * n + j];
            for k in 0..j {
                d -= h[j * n + k] * h[j * n + k];
            }
            if d.is_nan() || d <= 0.0 {
                return None;
            }
            let d = d.sqrt();
            h[j * n + j] = d;
            for i in j + 1..n {
                let mut s = h[i * n + j];
                for k in 0..j {
                    s -= h[i * n + k] * h[j * n + k];
                }
                h[i * n + j] = s / d;
            }
        }
        Some(())
    }

    /// The four-rows-at-a-time factorisation gives the textbook loop's bits on normal
    /// equations of every size up to the solver's (tails of 0 to 3 rows included), solves the
    /// system, and refuses an indefinite matrix as it does.
    /// The normal equations from the rows' nonzero entries have the bits of the dense loop
    /// over every product, on Jacobians with the solver's sparsity (whole zero column blocks,
    /// scattered zeros, negative zeros and rows of zeros).
    #[test]
    fn the_normal_equations_have_the_dense_loop_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for n in [1, 5, 17, NVAR] {
            let rows = 2 * n + 3;
            let j: Vec<f64> = (0..rows * n)
                .map(|e| match (e / n % 5, rng.random_range(0..4)) {
                    (0, _) => 0.0,
                    (_, 0) => -0.0,
                    (_, 1) => 0.0,
                    _ => rng.random_range(-1.0..1.0),
                })
                .collect();
            let r: Vec<f64> = (0..rows).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (h, g) = normal_equations(&r, &j, n);
            let (mut h_ref, mut g_ref) = (vec![0.0f64; n * n], vec![0.0f64; n]);
            for i in 0..rows {
                for a in 0..n {
                    g_ref[a] += j[i * n + a] * r[i];
                    for b in a..n {
                        h_ref[a * n + b] += j[i * n + a] * j[i * n + b];
                    }
                }
            }
            for a in 0..n {
                for b in 0..a {
                    h_ref[a * n + b] = h_ref[b * n + a];
                }
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&h), bits(&h_ref), "n = {n}");
            assert_eq!(bits(&g), bits(&g_ref), "n = {n}");
        }
    }

    #[test]
    fn the_cholesky_solve_has_the_textbook_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for n in (1..=13).chain([NVAR]) {
            let rows = n + 7;
            let j: Vec<f64> = (0..rows * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let r: Vec<f64> = (0..rows).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (mut h, g) = normal_equations(&r, &j, n);
            for k in 0..n {
                h[k * n + k] += 1e-3;
            }
            let (mut a, mut b) = (h.clone(), h.clone());
            let x = cholesky_solve(&mut a, &g).expect("SPD");
            factor_reference(&mut b, n).expect("SPD");
            let y = cholesky_substitute(&b, &g);
            assert_eq!(
                a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "factor, n = {n}"
            );
            assert_eq!(
                x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                y.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "solution, n = {n}"
            );
            // H x = g.
            for i in 0..n {
                let hx: f64 = (0..n).map(|k| h[i * n + k] * x[k]).sum();
                assert!((hx - g[i]).abs() < 1e-6 * (1.0 + g[i].abs()), "n = {n}, row {i}: {hx} vs {}", g[i]);
            }
        }
        // Indefinite: a negative entry on the diagonal after the first pivots.
        let n = 6;
        let mut h = vec![0.0; n * n];
        for k in 0..n {
            h[k * n + k] = if k == 4 { -1.0 } else { 2.0 };
        }
        assert!(cholesky_solve(&mut h.clone(), &[1.0; 6]).is_none());
        assert!(factor_reference(&mut h, n).is_none());
    }
}
