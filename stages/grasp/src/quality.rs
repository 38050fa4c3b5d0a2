//! Grasp quality: the Ferrari–Canny ε metric (L1 variant) over linearised friction cones.
//!
//! Each contact (a point on the object's surface and the surface's outward normal there)
//! pushes along the inward normal with unit normal force and friction coefficient `mu`; its
//! cone is linearised by `edges` force vectors `f = -n + mu (cos a t1 + sin a t2)`. A force
//! gives the wrench `(f, (p - c) x f / rho)` about the object's centre `c`, the torque scaled
//! by `rho` (the object's bounding radius) so that forces and torques are comparable. ε is the
//! radius of the largest ball about the origin inside the convex hull of all the wrenches: the
//! smallest wrench of unit norm, in any direction, that the grasp resists with a unit sum of
//! normal forces. It is 0 when the origin is not inside the hull (no force closure: two
//! point contacts, or every contact on one side).
//!
//! ε = min over unit directions u of the hull's support h(u) = max_i u·w_i (the distance from
//! the origin to the supporting hyperplane of normal u). It is computed by sampling 512
//! directions of the 6-sphere (a fixed sequence, so the value is reproducible), then refining
//! from the best 24 a facet of the hull is found (the supporting plane rotated about the
//! wrenches it holds until it holds six) and walked, by gift wrapping about its ridges, to the
//! neighbouring facet nearest the origin while one is nearer. Every value is a supporting
//! plane's distance, so at or above the true minimum; the walk ends on a facet. Whether the
//! origin is inside at all is decided exactly first (`origin_inside`): sampled directions can
//! miss the narrow cone of those that separate a flat hull from an origin just outside it. Written here rather than
//! taken from a convex-hull crate: a 6-D hull of up to 128 points is far more work than the
//! ranking needs, and `tests/quality.py` checks these values against qhull's exact facets
//! (scipy.spatial.ConvexHull).

use glam::DVec3;

/// One contact: a surface point and the outward surface normal there.
#[derive(Clone, Copy, Debug)]
pub struct Contact {
    pub point: DVec3,
    pub normal: DVec3,
}

#[derive(Clone, Copy, Debug)]
pub struct QualitySettings {
    /// Friction coefficient (skin on a household object: about 0.5).
    pub mu: f64,
    /// Force vectors per linearised friction cone.
    pub edges: usize,
}

impl Default for QualitySettings {
    fn default() -> Self {
        QualitySettings { mu: 0.5, edges: 8 }
    }
}

/// The wrenches of the linearised friction cones (module docs), 6 values each.
pub fn wrenches(contacts: &[Contact], centre: DVec3, rho: f64, s: &QualitySettings) -> Vec<[f64; 6]> {
    let rho = if rho > 0.0 { rho } else { 1.0 };
    let mut out = Vec::with_capacity(contacts.len() * s.edges.max(1));
    for c in contacts {
        let n = c.normal.normalize_or_zero();
        if n == DVec3::ZERO {
            continue;
        }
        let (t1, t2) = n.any_orthonormal_pair();
        for k in 0..s.edges.max(1) {
            let a = std::f64::consts::TAU * k as f64 / s.edges.max(1) as f64;
            let f = -n + s.mu * (a.cos() * t1 + a.sin() * t2);
            let tau = (c.point - centre).cross(f) / rho;
            out.push([f.x, f.y, f.z, tau.x, tau.y, tau.z]);
        }
    }
    out
}

fn support(w: &[[f64; 6]], u: &[f64; 6]) -> f64 {
    w.iter().map(|x| (0..6).map(|k| x[k] * u[k]).sum::<f64>()).fold(f64::NEG_INFINITY, f64::max)
}

fn normalized(mut u: [f64; 6]) -> Option<[f64; 6]> {
    let n = u.iter().map(|x| x * x).sum::<f64>().sqrt();
    if n.is_nan() || n <= 1e-12 {
        return None;
    }
    u.iter_mut().for_each(|x| *x /= n);
    Some(u)
}

/// A fixed sequence of Gaussian 6-vectors (splitmix64 and Box–Muller), so that ε does not
/// depend on any task's generator.
struct Directions(u64);

impl Directions {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gaussian6(&mut self) -> [f64; 6] {
        let mut g = [0.0; 6];
        for k in 0..3 {
            let (a, b) = (self.uniform(), self.uniform());
            let r = (-2.0 * a.ln()).sqrt();
            g[2 * k] = r * (std::f64::consts::TAU * b).cos();
            g[2 * k + 1] = r * (std::f64::consts::TAU * b).sin();
        }
        g
    }
}

/// Sampled directions from which a facet walk starts.
const STARTS: usize = 24;

/// Directions sampled before the refinement.
const SAMPLES: usize = 512;

/// ε of a set of wrenches (module docs): 0 without force closure.
pub fn epsilon_of(w: &[[f64; 6]]) -> f64 {
    if w.len() < 7 {
        // Fewer than 7 points cannot surround the origin in 6 dimensions.
        return 0.0;
    }
    let mut gen = Directions(0x6d6f_6772_6173);
    let mut best: Vec<(f64, [f64; 6])> = Vec::with_capacity(SAMPLES + 12);
    for k in 0..6 {
        for sign in [1.0, -1.0] {
            let mut u = [0.0; 6];
            u[k] = sign;
            best.push((support(w, &u), u));
        }
    }
    for _ in 0..SAMPLES {
        if let Some(u) = normalized(gen.gaussian6()) {
            best.push((support(w, &u), u));
        }
    }
    best.sort_by(|a, b| a.0.total_cmp(&b.0));
    if best[0].0 <= 0.0 {
        // A direction in which no wrench reaches: the origin is outside the hull.
        return 0.0;
    }
    if !origin_inside(w) {
        return 0.0;
    }
    let mut eps = best[0].0;
    let norm = |n: &[f64; 6]| dot6(n, n).sqrt();
    for &(_, u) in best.iter().take(STARTS) {
        // The nearest facet has the longest `n` (its distance is 1/|n|); the walk ends in a
        // local minimum of the distance, hence the many starts.
        match facet_walk(w, u, &norm) {
            Some(n) => eps = eps.min(1.0 / norm(&n)),
            None => return 0.0,
        }
    }
    eps
}

fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (0..6).map(|k| a[k] * b[k]).sum()
}

/// Rotates the plane `n·x = 1` (every wrench on or below it) about the wrenches in `on` by
/// `m` (orthogonal to them): the first wrench it meets, and the step. `None` when none lies
/// ahead (the origin is not strictly inside the hull).
fn pivot(w: &[[f64; 6]], n: &[f64; 6], m: &[f64; 6], on: &[usize]) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (j, x) in w.iter().enumerate() {
        if on.contains(&j) {
            continue;
        }
        let rate = dot6(m, x);
        if rate > 1e-12 {
            let step = ((1.0 - dot6(n, x)) / rate).max(0.0);
            if best.is_none_or(|b| step < b.1) {
                best = Some((j, step));
            }
        }
    }
    best
}

/// A walk over the hull's facets `n·x = 1` (the origin strictly inside): the supporting plane
/// of normal `u` is rotated about the wrenches it holds until it holds six (a facet), then
/// moves to the neighbouring facet (gift wrapping about each ridge) that most raises
/// `objective(n)` while one raises it. Returns the last facet's `n`.
fn facet_walk(w: &[[f64; 6]], u: [f64; 6], objective: &dyn Fn(&[f64; 6]) -> f64) -> Option<[f64; 6]> {
    let h = support(w, &u);
    if h <= 0.0 {
        return None;
    }
    let mut n = u.map(|x| x / h);
    let first = (0..w.len()).max_by(|&a, &b| dot6(&u, &w[a]).total_cmp(&dot6(&u, &w[b])))?;
    let mut on = vec![first];
    while on.len() < 6 {
        // A direction orthogonal to the wrenches held: Gram–Schmidt of them, then the axis
        // with the largest remainder.
        let mut basis: Vec<[f64; 6]> = Vec::new();
        for &i in &on {
            let mut v = w[i];
            for b in &basis {
                let d = dot6(&v, b);
                (0..6).for_each(|k| v[k] -= d * b[k]);
            }
            if let Some(v) = normalized(v) {
                basis.push(v);
            }
        }
        let m = (0..6)
            .map(|a| {
                let mut v = [0.0; 6];
                v[a] = 1.0;
                for b in &basis {
                    let d = dot6(&v, b);
                    (0..6).for_each(|k| v[k] -= d * b[k]);
                }
                v
            })
            .max_by(|a, b| dot6(a, a).total_cmp(&dot6(b, b)))?;
        let (j, step, m) = match pivot(w, &n, &m, &on) {
            Some((j, step)) => (j, step, m),
            None => {
                let neg = m.map(|x| -x);
                let (j, step) = pivot(w, &n, &neg, &on)?;
                (j, step, neg)
            }
        };
        (0..6).for_each(|k| n[k] += step * m[k]);
        on.push(j);
    }
    for _ in 0..500 {
        let rows: [[f64; 6]; 6] = std::array::from_fn(|r| w[on[r]]);
        let Some(inv) = invert6(rows) else { break };
        // n = A^-1 1 holds the six; column k of A^-1 is orthogonal to all but the k-th.
        n = std::array::from_fn(|i| (0..6).map(|k| inv[i][k]).sum());
        let mut best: Option<(usize, usize, [f64; 6])> = None;
        for k in 0..6 {
            let m: [f64; 6] = std::array::from_fn(|i| -inv[i][k]);
            let Some((j, step)) = pivot(w, &n, &m, &on) else { continue };
            let next: [f64; 6] = std::array::from_fn(|i| n[i] + step * m[i]);
            let (now, was) = (objective(&next), best.map_or(objective(&n), |b| objective(&b.2)));
            if now > was + 1e-12 * was.abs().max(1.0) {
                best = Some((k, j, next));
            }
        }
        match best {
            Some((k, j, next)) => {
                on[k] = j;
                n = next;
            }
            None => break,
        }
    }
    n.iter().all(|x| x.is_finite()).then_some(n)
}

/// Whether the origin is strictly inside the hull of `w`. Relative to the wrenches' mean `g`
/// (inside a full-dimensional hull), the facets are `n·(x - g) = 1`, and the origin is inside
/// when every one has `n·(-g) < 1`; the facet that maximises this linear objective is found by
/// the walk (a simplex method over the polar's vertices: a linear objective has no local
/// maxima), started from the direction of the origin.
fn origin_inside(w: &[[f64; 6]]) -> bool {
    let mut g = [0.0; 6];
    w.iter().for_each(|x| (0..6).for_each(|k| g[k] += x[k] / w.len() as f64));
    let shifted: Vec<[f64; 6]> = w.iter().map(|x| std::array::from_fn(|k| x[k] - g[k])).collect();
    let Some(toward) = normalized(g.map(|x| -x)) else { return true };
    let value = |n: &[f64; 6]| -dot6(n, &g);
    match facet_walk(&shifted, toward, &value) {
        Some(n) => value(&n) < 1.0 - 1e-9,
        None => false,
    }
}

/// The inverse of a 6×6 matrix by Gauss–Jordan elimination with partial pivoting; `None`
/// when (nearly) singular.
fn invert6(mut a: [[f64; 6]; 6]) -> Option<[[f64; 6]; 6]> {
    let mut inv = [[0.0f64; 6]; 6];
    (0..6).for_each(|i| inv[i][i] = 1.0);
    let scale = a.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        inv.swap(col, piv);
        let d = a[col][col];
        for k in 0..6 {
            a[col][k] /= d;
            inv[col][k] /= d;
        }
        for row in 0..6 {
            if row != col {
                let f = a[row][col];
                if f != 0.0 {
                    for k in 0..6 {
                        a[row][k] -= f * a[col][k];
                        inv[row][k] -= f * inv[col][k];
                    }
                }
            }
        }
    }
    Some(inv)
}

/// ε of a grasp's contacts on an object centred at `centre` with bounding radius `rho`.
pub fn epsilon(contacts: &[Contact], centre: DVec3, rho: f64, s: &QualitySettings) -> f64 {
    epsilon_of(&wrenches(contacts, centre, rho, s))
}
