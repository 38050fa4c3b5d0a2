//! The symmetric quadric of Garland–Heckbert: the squared distance to a weighted set of planes,
//! `cost(p) = pᵀ A p + 2 bᵀ p + c`, stored as its ten distinct coefficients plus the weight sum
//! (used to turn a cost back into a distance for the `--max-error` stop).
//!
//! Kept in f64: the area weights of a 10⁶-triangle scan span many decades, and summing
//! thousands of plane quadrics in f32 loses the small ones that hold flat regions in place.

/// `repr(C)`: the eleven f64 in this order, which the four-lane planner reads as rows.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Quadric {
    pub a00: f64,
    pub a01: f64,
    pub a02: f64,
    pub a11: f64,
    pub a12: f64,
    pub a22: f64,
    pub b0: f64,
    pub b1: f64,
    pub b2: f64,
    pub c: f64,
    /// Sum of the weights of the planes in this quadric (area for face planes).
    pub w: f64,
}

impl Quadric {
    /// `weight · (n·p + d)²` for the plane `n·p + d = 0`; `n` need not be unit length (its
    /// length squared then scales the weight, which the rank-1 area term relies on).
    #[inline]
    pub fn from_plane(n: [f64; 3], d: f64, weight: f64) -> Quadric {
        let [x, y, z] = n;
        Quadric {
            a00: weight * x * x,
            a01: weight * x * y,
            a02: weight * x * z,
            a11: weight * y * y,
            a12: weight * y * z,
            a22: weight * z * z,
            b0: weight * d * x,
            b1: weight * d * y,
            b2: weight * d * z,
            c: weight * d * d,
            w: weight,
        }
    }

    /// The plane through `point` with normal `n`.
    #[inline]
    pub fn from_point_normal(point: [f64; 3], n: [f64; 3], weight: f64) -> Quadric {
        Quadric::from_plane(n, -dot(n, point), weight)
    }

    #[inline]
    pub fn add(&mut self, o: &Quadric) {
        self.a00 += o.a00;
        self.a01 += o.a01;
        self.a02 += o.a02;
        self.a11 += o.a11;
        self.a12 += o.a12;
        self.a22 += o.a22;
        self.b0 += o.b0;
        self.b1 += o.b1;
        self.b2 += o.b2;
        self.c += o.c;
        self.w += o.w;
    }

    #[inline]
    pub fn sum(&self, o: &Quadric) -> Quadric {
        let mut q = *self;
        q.add(o);
        q
    }

    #[inline]
    pub fn scale(&mut self, s: f64) {
        self.a00 *= s;
        self.a01 *= s;
        self.a02 *= s;
        self.a11 *= s;
        self.a12 *= s;
        self.a22 *= s;
        self.b0 *= s;
        self.b1 *= s;
        self.b2 *= s;
        self.c *= s;
        self.w *= s;
    }

    #[inline]
    pub fn eval(&self, p: [f64; 3]) -> f64 {
        let [x, y, z] = p;
        let ax = self.a00 * x + self.a01 * y + self.a02 * z;
        let ay = self.a01 * x + self.a11 * y + self.a12 * z;
        let az = self.a02 * x + self.a12 * y + self.a22 * z;
        let e = x * ax + y * ay + z * az + 2.0 * (self.b0 * x + self.b1 * y + self.b2 * z) + self.c;
        // Rounding can push a true zero slightly below it; a negative cost would sort first.
        e.max(0.0)
    }

    /// The cost at the quadric's minimiser `p` (from [`Quadric::minimizer`]): there `A p = −b`,
    /// so `pᵀAp + 2bᵀp + c = bᵀp + c`, a fifth of the work of [`Quadric::eval`].
    #[inline]
    pub fn eval_at_minimizer(&self, p: [f64; 3]) -> f64 {
        (self.b0 * p[0] + self.b1 * p[1] + self.b2 * p[2] + self.c).max(0.0)
    }

    /// The minimiser of the quadric, `A p = −b`, or `None` when `A` is ill-conditioned (flat or
    /// straight neighbourhoods, where the minimiser is a plane or a line and any choice along it
    /// is as good: the caller then falls back to the endpoints and the midpoint).
    #[inline]
    pub fn minimizer(&self) -> Option<[f64; 3]> {
        let (a00, a01, a02, a11, a12, a22) = (self.a00, self.a01, self.a02, self.a11, self.a12, self.a22);
        let c00 = a11 * a22 - a12 * a12;
        let c01 = a02 * a12 - a01 * a22;
        let c02 = a01 * a12 - a02 * a11;
        let det = a00 * c00 + a01 * c01 + a02 * c02;
        // Relative test: the determinant scales with the cube of the matrix, so compare with the
        // cube of its trace (all eigenvalues are >= 0, so the trace bounds the largest one).
        let tr = a00 + a11 + a22;
        // Written so that a NaN determinant also counts as ill-conditioned.
        if det.abs().partial_cmp(&(1e-9 * tr * tr * tr)) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let c11 = a00 * a22 - a02 * a02;
        let c12 = a01 * a02 - a00 * a12;
        let c22 = a00 * a11 - a01 * a01;
        let inv = -1.0 / det;
        let (b0, b1, b2) = (self.b0, self.b1, self.b2);
        let p = [
            inv * (c00 * b0 + c01 * b1 + c02 * b2),
            inv * (c01 * b0 + c11 * b1 + c12 * b2),
            inv * (c02 * b0 + c12 * b1 + c22 * b2),
        ];
        if p.iter().all(|x| x.is_finite()) {
            Some(p)
        } else {
            None
        }
    }
}

#[inline]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

#[inline]
pub fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

#[inline]
pub fn normalize(a: [f64; 3]) -> Option<[f64; 3]> {
    let l = norm(a);
    if l > 0.0 && l.is_finite() {
        Some(scale(a, 1.0 / l))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_planes_meet_at_their_corner() {
        let mut q = Quadric::from_point_normal([1.0, 2.0, 3.0], [1.0, 0.0, 0.0], 1.0);
        q.add(&Quadric::from_point_normal([1.0, 2.0, 3.0], [0.0, 1.0, 0.0], 2.0));
        q.add(&Quadric::from_point_normal([1.0, 2.0, 3.0], [0.0, 0.0, 1.0], 0.5));
        let p = q.minimizer().expect("three independent planes");
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 2.0).abs() < 1e-12 && (p[2] - 3.0).abs() < 1e-12);
        assert!(q.eval(p) < 1e-20);
        assert!(q.eval_at_minimizer(p) < 1e-12);
        let mut r = q;
        r.add(&Quadric::from_point_normal([0.0, 0.0, 1.0], [0.6, 0.0, 0.8], 1.5));
        let m = r.minimizer().expect("well conditioned");
        assert!((r.eval_at_minimizer(m) - r.eval(m)).abs() < 1e-12 * (1.0 + r.eval(m)));
        assert!((q.eval([2.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        assert!((q.w - 3.5).abs() < 1e-12);
    }

    #[test]
    fn two_planes_have_no_unique_minimiser() {
        let mut q = Quadric::from_point_normal([0.0; 3], [1.0, 0.0, 0.0], 1.0);
        q.add(&Quadric::from_point_normal([0.0; 3], [0.0, 1.0, 0.0], 1.0));
        assert!(q.minimizer().is_none());
    }
}
