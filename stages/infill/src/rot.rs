//! Rotation helpers in f64: axis-angle <-> unit quaternion, the rotation vector (log) of a
//! relative rotation, shortest-arc slerp, and the 6D representation of the diffusion features.

use glam::{DMat3, DQuat, DVec3};

/// The unit quaternion of an axis-angle vector (radians).
pub fn quat_from_aa(aa: [f64; 3]) -> DQuat {
    DQuat::from_scaled_axis(DVec3::from_array(aa))
}

/// The axis-angle vector of a unit quaternion, angle in [0, pi] (the sign of `q` is chosen so
/// that w >= 0, the same canonical form as `body::rotation::matrix_to_axis_angle`).
pub fn aa_from_quat(q: DQuat) -> [f64; 3] {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    // 2 atan2(|v|, w) / |v| tends to 2 / w for tiny rotations, which keeps them exact.
    let scale = if s < 1e-12 { 2.0 / q.w.max(1e-300) } else { 2.0 * s.atan2(q.w) / s };
    (v * scale).to_array()
}

/// The rotation vector of `q` (the log map), angle in [0, pi].
pub fn log(q: DQuat) -> DVec3 {
    DVec3::from_array(aa_from_quat(q))
}

/// The quaternion of a rotation vector (the exp map).
pub fn exp(v: DVec3) -> DQuat {
    DQuat::from_scaled_axis(v)
}

/// Spherical linear interpolation along the shorter arc (q1 is negated when the two lie in
/// opposite hemispheres, so an interpolation never takes the long way round).
pub fn slerp(q0: DQuat, q1: DQuat, t: f64) -> DQuat {
    let mut q1 = q1;
    let mut d = q0.dot(q1);
    if d < 0.0 {
        q1 = -q1;
        d = -d;
    }
    if d > 0.9995 {
        // Nearly parallel: normalised lerp is accurate and avoids dividing by sin(~0).
        return (q0 * (1.0 - t) + q1 * t).normalize();
    }
    let theta = d.clamp(-1.0, 1.0).acos();
    let s = theta.sin();
    (q0 * (((1.0 - t) * theta).sin() / s) + q1 * ((t * theta).sin() / s)).normalize()
}

/// Smoothstep easing: 0 -> 0, 1 -> 1, zero slope at both ends.
pub fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The 6D representation (Zhou et al. 2019) as `pytorch3d.transforms.matrix_to_rotation_6d`
/// writes it: the first two rows of the rotation matrix, row-major.
pub fn to_6d(r: DMat3) -> [f64; 6] {
    let t = r.transpose(); // columns of the transpose are the rows of r
    [t.x_axis.x, t.x_axis.y, t.x_axis.z, t.y_axis.x, t.y_axis.y, t.y_axis.z]
}

/// The rotation of a 6D vector by Gram-Schmidt (`rotation_6d_to_matrix`); `None` when the two
/// rows are degenerate (zero or parallel), which a caller reports as a bad prediction.
pub fn from_6d(d: [f64; 6]) -> Option<DMat3> {
    let a1 = DVec3::new(d[0], d[1], d[2]);
    let a2 = DVec3::new(d[3], d[4], d[5]);
    let b1 = a1.try_normalize()?;
    let b2 = (a2 - b1.dot(a2) * b1).try_normalize()?;
    let b3 = b1.cross(b2);
    // Rows b1, b2, b3.
    Some(DMat3::from_cols(b1, b2, b3).transpose())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_angle_round_trips_and_agrees_with_the_body_crate() {
        for aa in [[0.3, -1.2, 0.7], [1e-9, 0.0, 2e-9], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]] {
            let back = aa_from_quat(quat_from_aa(aa));
            for k in 0..3 {
                assert!((back[k] - aa[k]).abs() < 1e-9, "{aa:?} -> {back:?}");
            }
            let m = body::rotation::axis_angle_to_matrix(DVec3::from_array(aa));
            let q = DQuat::from_mat3(&m);
            assert!(q.dot(quat_from_aa(aa)).abs() > 1.0 - 1e-12);
        }
    }

    #[test]
    fn slerp_takes_the_short_arc() {
        let a = DQuat::from_rotation_z(0.1);
        let b = -DQuat::from_rotation_z(0.5); // the same rotation, other hemisphere
        let m = slerp(a, b, 0.5);
        assert!((log(m) - DVec3::new(0.0, 0.0, 0.3)).length() < 1e-9, "{:?}", log(m));
        assert!((log(slerp(a, b, 0.0)) - log(a)).length() < 1e-12);
        assert!((log(slerp(a, b, 1.0)) - DVec3::new(0.0, 0.0, 0.5)).length() < 1e-9);
    }

    #[test]
    fn six_d_round_trips() {
        let r = body::rotation::axis_angle_to_matrix(DVec3::new(0.4, -2.0, 1.1));
        let back = from_6d(to_6d(r)).unwrap();
        assert!((back - r).to_cols_array().iter().all(|x| x.abs() < 1e-12));
        // pytorch3d's layout: the first row first.
        assert_eq!(to_6d(r)[..3], [r.x_axis.x, r.y_axis.x, r.z_axis.x]);
        assert!(from_6d([0.0; 6]).is_none());
    }
}
