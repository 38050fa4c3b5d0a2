//! Legs: analytic two-bone IK on the SMPL-X hip-knee-ankle chain, and foot geometry (lowest
//! sole vertex above the floor, sole centre) used for contact detection and the floor guard.

use body::{BodyModel, Kinematics};
use glam::{DMat3, DQuat, DVec3};

/// One leg of the SMPL-X skeleton, by joint index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Leg {
    pub hip: usize,
    pub knee: usize,
    pub ankle: usize,
}

/// Left and right leg (SMPL-X joint order: hips 1, 2; knees 4, 5; ankles 7, 8).
pub const LEGS: [Leg; 2] = [Leg { hip: 1, knee: 4, ankle: 7 }, Leg { hip: 2, knee: 5, ankle: 8 }];

/// World position of joint `j` (the kinematics leave `transl` out).
pub fn joint_world(kin: &Kinematics, transl: DVec3, j: usize) -> DVec3 {
    kin.world_pos[j] + transl
}

fn set_local(pose: &mut [f64], j: usize, r: DMat3) {
    let aa = crate::rot::aa_from_quat(DQuat::from_mat3(&r).normalize());
    pose[3 * j..3 * j + 3].copy_from_slice(&aa);
}

/// Rotation by `angle` about the unit `axis` (identity for a zero angle).
fn about(axis: DVec3, angle: f64) -> DMat3 {
    if angle == 0.0 {
        DMat3::IDENTITY
    } else {
        DMat3::from_axis_angle(axis, angle)
    }
}

fn angle_between(a: DVec3, b: DVec3) -> f64 {
    a.normalize_or_zero().dot(b.normalize_or_zero()).clamp(-1.0, 1.0).acos()
}

/// Two-bone IK: rewrites the hip, knee and ankle rotations of `pose` (a 165-value full pose
/// whose kinematics are `kin`) so that the ankle joint reaches `target` (world) with world
/// rotation `target_rot`. The knee stays in the plane it bends in now (the hip rotates the
/// whole leg about that plane's normal, then swings it onto the target), so the solution is
/// the one closest to the current pose. Targets out of reach are clamped to the leg's length
/// (or its fold); the return value is the distance by which the ankle misses the target.
///
/// Method: the hip angle (between hip->ankle and hip->knee) and the knee angle are set by the
/// law of cosines for the clamped hip-target distance, both about the bend-plane normal, which
/// keeps the hip->ankle direction; a last rotation at the hip turns that direction onto the
/// target. A leg that is straight has no bend plane: the normal then comes from the thigh's
/// rest lateral axis (SMPL-X knees flex about the model x axis).
pub fn solve_leg(
    model: &BodyModel,
    kin: &Kinematics,
    transl: DVec3,
    leg: Leg,
    target: DVec3,
    target_rot: DMat3,
    pose: &mut [f64],
) -> f64 {
    let (a, b, c) =
        (joint_world(kin, transl, leg.hip), joint_world(kin, transl, leg.knee), joint_world(kin, transl, leg.ankle));
    let lab = (b - a).length();
    let lcb = (c - b).length();
    let lat_raw = (target - a).length();
    let lat = lat_raw.clamp((lab - lcb).abs() + 1e-6, lab + lcb - 1e-6);
    let ac_ab_0 = angle_between(c - a, b - a);
    let ba_bc_0 = angle_between(a - b, c - b);
    let ac_at_0 = angle_between(c - a, target - a);
    let ac_ab_1 = ((lcb * lcb - lab * lab - lat * lat) / (-2.0 * lab * lat)).clamp(-1.0, 1.0).acos();
    let ba_bc_1 = ((lat * lat - lab * lab - lcb * lcb) / (-2.0 * lab * lcb)).clamp(-1.0, 1.0).acos();
    let hip_w = kin.world_rot[leg.hip];
    let knee_w = kin.world_rot[leg.knee];
    let n = (c - a).cross(b - a);
    let axis0 = if n.length() > 1e-9 * lab * lcb { n.normalize() } else { (hip_w * DVec3::NEG_X).normalize() };
    let swing = (c - a).cross(target - a);
    let r2 = if swing.length() > 1e-12 { about(swing.normalize(), ac_at_0) } else { DMat3::IDENTITY };
    let r0 = about(axis0, ac_ab_1 - ac_ab_0);
    let r1 = about(axis0, ba_bc_1 - ba_bc_0);
    // New world rotations: the hip bends (r0) then swings (r2); the knee bends (r1) about the
    // same axis, which r0 leaves fixed, and is carried by both.
    let hip_new = r2 * r0 * hip_w;
    let knee_new = r2 * r1 * r0 * knee_w;
    let parent = model.parents()[leg.hip].map(|p| kin.world_rot[p]).unwrap_or(DMat3::IDENTITY);
    set_local(pose, leg.hip, parent.transpose() * hip_new);
    set_local(pose, leg.knee, hip_new.transpose() * knee_new);
    set_local(pose, leg.ankle, knee_new.transpose() * target_rot);
    (lat_raw - lat).max(0.0)
}

/// Per foot: the lowest vertex of `verts` (indices into a 3V vertex-major buffer) above the
/// floor, and the centre of those vertices.
pub fn foot_state(vertices: &[f64], verts: &[u32], floor: &dyn Fn(f64, f64) -> f64) -> (f64, DVec3) {
    let points: Vec<DVec3> = verts
        .iter()
        .map(|&v| DVec3::new(vertices[3 * v as usize], vertices[3 * v as usize + 1], vertices[3 * v as usize + 2]))
        .collect();
    foot_state_of(&points, floor)
}

/// [`foot_state`] of a foot's posed vertices themselves, in order.
pub fn foot_state_of(points: &[DVec3], floor: &dyn Fn(f64, f64) -> f64) -> (f64, DVec3) {
    let mut low = f64::INFINITY;
    let mut c = DVec3::ZERO;
    for p in points {
        low = low.min(p.z - floor(p.x, p.y));
        c += *p;
    }
    (low, c / points.len().max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use synth::humanoid::synthetic_model_arrays;

    #[test]
    fn ankle_reaches_the_target_with_the_target_rotation() {
        let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
        let shaped = model.shape(&[], &[]).unwrap();
        let transl = DVec3::new(0.3, -0.2, 0.1);
        // A straight rest leg (no bend plane) and a bent, rotated one.
        let mut bent = vec![0.0; 165];
        bent[0..3].copy_from_slice(&[1.2, 0.3, -0.4]);
        bent[12..15].copy_from_slice(&[0.6, 0.0, 0.0]); // left knee
        bent[3..6].copy_from_slice(&[-0.4, 0.1, 0.2]); // left hip
        for start in [vec![0.0; 165], bent] {
            for leg in LEGS {
                let kin = model.kinematics(&shaped, &start);
                let hip = joint_world(&kin, transl, leg.hip);
                let ankle = joint_world(&kin, transl, leg.ankle);
                let target = hip + (ankle - hip) * 0.85 + DVec3::new(0.05, 0.08, -0.02);
                let target_rot = DMat3::from_axis_angle(DVec3::new(0.2, 1.0, 0.1).normalize(), 0.7);
                let mut pose = start.clone();
                let miss = solve_leg(&model, &kin, transl, leg, target, target_rot, &mut pose);
                assert_eq!(miss, 0.0);
                let after = model.kinematics(&shaped, &pose);
                let reached = joint_world(&after, transl, leg.ankle);
                assert!((reached - target).length() < 1e-9, "{reached} vs {target}");
                let rot_err = (after.world_rot[leg.ankle] - target_rot)
                    .to_cols_array()
                    .iter()
                    .fold(0.0f64, |m, x| m.max(x.abs()));
                assert!(rot_err < 1e-9, "ankle rotation off by {rot_err}");
                // Only this leg's chain changed.
                for j in 0..55 {
                    if ![leg.hip, leg.knee, leg.ankle].contains(&j) {
                        assert_eq!(pose[3 * j..3 * j + 3], start[3 * j..3 * j + 3], "joint {j}");
                    }
                }
                // The knee bends forward (the model's +z of the pelvis frame), not backward.
                let knee = joint_world(&after, transl, leg.knee);
                let fwd = after.world_rot[0] * DVec3::Z;
                let line = (reached - hip).normalize();
                let off = (knee - hip) - line * (knee - hip).dot(line);
                assert!(off.dot(fwd) > 0.0, "knee bends backward");
            }
        }
    }

    #[test]
    fn out_of_reach_targets_are_clamped() {
        let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
        let shaped = model.shape(&[], &[]).unwrap();
        let kin = model.kinematics(&shaped, &[0.0; 165]);
        let leg = LEGS[0];
        let hip = joint_world(&kin, DVec3::ZERO, leg.hip);
        let target = hip + DVec3::new(0.0, -5.0, 0.0);
        let mut pose = vec![0.0; 165];
        let miss = solve_leg(&model, &kin, DVec3::ZERO, leg, target, DMat3::IDENTITY, &mut pose);
        assert!(miss > 4.0 && miss < 5.0, "{miss}");
        assert!(pose.iter().all(|x| x.is_finite()));
    }
}
