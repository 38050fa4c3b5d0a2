//! Axis-angle rotations and their derivatives, in f64.
use glam::{DMat3, DVec3};

/// Below this angle the closed forms divide by ~0; their Taylor expansions are used instead.
const SMALL_ANGLE: f64 = 1e-6;

pub fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, v.z, -v.y), DVec3::new(-v.z, 0.0, v.x), DVec3::new(v.y, -v.x, 0.0))
}

/// Rodrigues' formula, as `batch_rodrigues` of the reference implementation.
pub fn axis_angle_to_matrix(aa: DVec3) -> DMat3 {
    let angle = aa.length();
    if angle < SMALL_ANGLE {
        let k = skew(aa);
        return DMat3::IDENTITY + k + 0.5 * (k * k);
    }
    let k = skew(aa / angle);
    DMat3::IDENTITY + angle.sin() * k + (1.0 - angle.cos()) * (k * k)
}

/// Inverse of [`axis_angle_to_matrix`], angle in [0, pi].
pub fn matrix_to_axis_angle(r: DMat3) -> DVec3 {
    let q = glam::DQuat::from_mat3(&r).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let s = v.length();
    // 2 atan2(|v|, w) / |v| tends to 2 / w, which keeps tiny rotations exact.
    let scale = if s < 1e-12 { 2.0 / q.w } else { 2.0 * s.atan2(q.w) / s };
    v * scale
}

/// Right Jacobian of SO(3): R(aa + d) = R(aa) * exp(J_r(aa) d) to first order.
pub fn right_jacobian(aa: DVec3) -> DMat3 {
    let t = aa.length();
    let k = skew(aa);
    let (a, b) = if t < 1e-4 {
        (0.5 - t * t / 24.0, 1.0 / 6.0 - t * t / 120.0)
    } else {
        ((1.0 - t.cos()) / (t * t), (t - t.sin()) / (t * t * t))
    };
    DMat3::IDENTITY - a * k + b * (k * k)
}

/// d R / d aa_i for i = 0, 1, 2 (Gallego and Yezzi 2015, eq. 9).
pub fn matrix_derivatives(aa: DVec3) -> [DMat3; 3] {
    let t2 = aa.length_squared();
    let e = [DVec3::X, DVec3::Y, DVec3::Z];
    if t2.sqrt() < SMALL_ANGLE {
        // R = I + [aa]x + [aa]x^2 / 2 + O(t^3)
        return e.map(|ei| {
            let ki = skew(ei);
            let k = skew(aa);
            ki + 0.5 * (ki * k + k * ki)
        });
    }
    let r = axis_angle_to_matrix(aa);
    let k = skew(aa);
    e.map(|ei| {
        let v = aa.cross((DMat3::IDENTITY - r) * ei);
        ((aa.dot(ei) * k + skew(v)) * (1.0 / t2)) * r
    })
}

/// Row-major flattening of a 3x3 matrix, the layout of `posedirs`' pose features.
pub fn row_major(m: DMat3) -> [f64; 9] {
    m.transpose().to_cols_array()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rodrigues_round_trip() {
        for aa in [DVec3::new(0.3, -1.2, 0.7), DVec3::new(1e-9, 0.0, 2e-9), DVec3::new(0.0, 3.0, 0.0)] {
            let back = matrix_to_axis_angle(axis_angle_to_matrix(aa));
            assert!((back - aa).length() < 1e-9, "{aa} -> {back}");
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for aa in [DVec3::new(0.3, -1.2, 0.7), DVec3::new(1e-8, 0.0, 0.0), DVec3::new(0.01, 0.02, -0.01)] {
            let d = matrix_derivatives(aa);
            let jr = right_jacobian(aa);
            let r = axis_angle_to_matrix(aa);
            for i in 0..3 {
                let h = 1e-6;
                let mut p = aa;
                p[i] += h;
                let mut m = aa;
                m[i] -= h;
                let fd = (axis_angle_to_matrix(p) - axis_angle_to_matrix(m)) * (0.5 / h);
                let err = (fd - d[i]).to_cols_array().iter().map(|x| x.abs()).fold(0.0, f64::max);
                assert!(err < 1e-7, "dR/daa_{i} at {aa}: {err}");
                // R * [J_r e_i]x is the same derivative.
                let via_jr = r * skew(jr * [DVec3::X, DVec3::Y, DVec3::Z][i]);
                let err = (fd - via_jr).to_cols_array().iter().map(|x| x.abs()).fold(0.0, f64::max);
                assert!(err < 1e-7, "right Jacobian at {aa}: {err}");
            }
        }
    }

    #[test]
    fn row_major_layout() {
        let m = DMat3::from_cols(DVec3::new(1.0, 4.0, 7.0), DVec3::new(2.0, 5.0, 8.0), DVec3::new(3.0, 6.0, 9.0));
        assert_eq!(row_major(m), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    }
}
