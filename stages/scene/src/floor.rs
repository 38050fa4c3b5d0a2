//! Piecewise-rigid floor refinement (thesis 4.2.2 step 3).
//!
//! Reconstructed floors are not flat: they tilt and bulge by centimetres. The floor is cut
//! into overlapping square windows in xy (size `window_m`, centres every `stride_m`); in
//! each window a plane is fitted robustly to the floor vertices (IRLS with a Huber, Tukey or
//! Cauchy loss), and the rigid transform that takes that plane to z = 0 is built. Every
//! vertex of the scene, floor or furniture, is then moved by a blend of the transforms of the
//! windows around its xy position (bilinear weights over the window grid, a partition of
//! unity): the field of transforms is continuous, so the scene is not torn, and furniture
//! moves with the floor under it.

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// The robust loss of the per-window plane fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobustLoss {
    /// Plain least squares.
    L2,
    Huber,
    Tukey,
    Cauchy,
}

impl RobustLoss {
    /// IRLS weight of a residual `r` at scale `c`.
    fn weight(self, r: f64, c: f64) -> f64 {
        let u = (r / c).abs();
        match self {
            RobustLoss::L2 => 1.0,
            RobustLoss::Huber => {
                if u <= 1.0 {
                    1.0
                } else {
                    1.0 / u
                }
            }
            RobustLoss::Tukey => {
                if u < 1.0 {
                    let t = 1.0 - u * u;
                    t * t
                } else {
                    0.0
                }
            }
            RobustLoss::Cauchy => 1.0 / (1.0 + u * u),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FloorRefineSettings {
    /// Edge length of a square window, metres.
    pub window_m: f64,
    /// Spacing of window centres, metres.
    pub stride_m: f64,
    pub loss: RobustLoss,
    /// Residual scale of the robust loss, metres.
    pub loss_scale_m: f64,
    /// IRLS iterations per window.
    pub iterations: usize,
    /// A window with fewer floor vertices takes the plane of its nearest fitted window.
    pub min_points: usize,
}

impl Default for FloorRefineSettings {
    fn default() -> Self {
        FloorRefineSettings {
            window_m: 0.8,
            stride_m: 0.4,
            loss: RobustLoss::Huber,
            loss_scale_m: 0.01,
            iterations: 8,
            min_points: 30,
        }
    }
}

/// The plane fitted in one window: z = h + a·(x − cx) + b·(y − cy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowPlane {
    pub centre: [f64; 2],
    pub h: f64,
    pub a: f64,
    pub b: f64,
    /// Floor vertices the fit used (0 when borrowed from a neighbour).
    pub points: usize,
}

/// A rigid transform p ↦ R·p + t.
#[derive(Clone, Copy, Debug)]
struct Rigid {
    r: DMat3,
    t: DVec3,
}

impl WindowPlane {
    /// The rigid transform taking this plane to z = 0: rotate the plane's normal onto +z
    /// about the plane point above the window centre, then drop that point to z = 0.
    fn to_rigid(self) -> Rigid {
        let n = DVec3::new(-self.a, -self.b, 1.0).normalize();
        let z = DVec3::Z;
        let axis = n.cross(z);
        let s = axis.length();
        let r = if s < 1e-12 { DMat3::IDENTITY } else { DMat3::from_axis_angle(axis / s, s.atan2(n.dot(z))) };
        let q = DVec3::new(self.centre[0], self.centre[1], self.h);
        let q_target = DVec3::new(self.centre[0], self.centre[1], 0.0);
        Rigid { r, t: q_target - r * q }
    }
}

/// The refinement: a grid of window planes and their rigid transforms.
#[derive(Clone, Debug)]
pub struct FloorField {
    pub origin: [f64; 2],
    pub stride: f64,
    pub nx: usize,
    pub ny: usize,
    pub planes: Vec<WindowPlane>,
    rigids: Vec<Rigid>,
    /// Windows fitted from their own points (the rest borrowed a neighbour's plane).
    pub fitted: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum FloorError {
    #[error("the scene has only {found} floor vertices; at least {needed} are needed to refine the floor")]
    TooFewFloorVertices { found: usize, needed: usize },
    #[error("invalid settings: {0}")]
    Settings(String),
}

/// Fits the window planes to `floor` points (x, y, z).
pub fn fit_floor(floor: &[[f32; 3]], s: &FloorRefineSettings) -> Result<FloorField, FloorError> {
    if !(s.window_m > 0.0 && s.stride_m > 0.0 && s.loss_scale_m > 0.0) {
        return Err(FloorError::Settings(format!(
            "window_m, stride_m and loss_scale_m must be positive (got {}, {}, {})",
            s.window_m, s.stride_m, s.loss_scale_m
        )));
    }
    if floor.len() < s.min_points.max(3) {
        return Err(FloorError::TooFewFloorVertices { found: floor.len(), needed: s.min_points.max(3) });
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in floor {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    let nx = ((hi[0] - lo[0]) / s.stride_m).ceil() as usize + 1;
    let ny = ((hi[1] - lo[1]) / s.stride_m).ceil() as usize + 1;
    // Bucket the points by cell of the stride grid so each window visits only nearby cells.
    let cell = |v: f64, o: f64| ((v - o) / s.stride_m).floor() as isize;
    let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
    for (i, p) in floor.iter().enumerate() {
        let cx = cell(p[0] as f64, lo[0]).clamp(0, nx as isize - 1) as usize;
        let cy = cell(p[1] as f64, lo[1]).clamp(0, ny as isize - 1) as usize;
        buckets[cy * nx + cx].push(i as u32);
    }
    let half = s.window_m / 2.0;
    let reach = (half / s.stride_m).ceil() as isize + 1;
    let mut planes: Vec<Option<WindowPlane>> = Vec::with_capacity(nx * ny);
    let mut pts: Vec<[f64; 3]> = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let c = [lo[0] + i as f64 * s.stride_m, lo[1] + j as f64 * s.stride_m];
            pts.clear();
            for dj in -reach..=reach {
                for di in -reach..=reach {
                    let (bi, bj) = (i as isize + di, j as isize + dj);
                    if bi < 0 || bj < 0 || bi >= nx as isize || bj >= ny as isize {
                        continue;
                    }
                    for &k in &buckets[bj as usize * nx + bi as usize] {
                        let p = floor[k as usize];
                        let (dx, dy) = (p[0] as f64 - c[0], p[1] as f64 - c[1]);
                        if dx.abs() <= half && dy.abs() <= half {
                            pts.push([dx, dy, p[2] as f64]);
                        }
                    }
                }
            }
            planes.push(if pts.len() >= s.min_points.max(3) {
                fit_plane(&pts, s).map(|(h, a, b)| WindowPlane { centre: c, h, a, b, points: pts.len() })
            } else {
                None
            });
        }
    }
    let fitted = planes.iter().filter(|p| p.is_some()).count();
    if fitted == 0 {
        return Err(FloorError::TooFewFloorVertices { found: floor.len(), needed: s.min_points });
    }
    // Windows without enough floor (under furniture, outside the room) take a plane blended
    // from the nearest fitted windows (inverse-distance weights over the 4 nearest), each
    // re-expressed about the window's own centre, so the field stays smooth there.
    let fitted_planes: Vec<WindowPlane> = planes.iter().flatten().copied().collect();
    let planes: Vec<WindowPlane> = (0..planes.len())
        .map(|k| match planes[k] {
            Some(p) => p,
            None => {
                let c = [lo[0] + (k % nx) as f64 * s.stride_m, lo[1] + (k / nx) as f64 * s.stride_m];
                let mut near: Vec<(f64, &WindowPlane)> = fitted_planes
                    .iter()
                    .map(|f| ((f.centre[0] - c[0]).powi(2) + (f.centre[1] - c[1]).powi(2), f))
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
                near.truncate(4);
                let (mut h, mut a, mut b, mut wsum) = (0.0, 0.0, 0.0, 0.0);
                for (d2, f) in &near {
                    let w = 1.0 / (d2.sqrt() + 1e-6);
                    h += w * (f.h + f.a * (c[0] - f.centre[0]) + f.b * (c[1] - f.centre[1]));
                    a += w * f.a;
                    b += w * f.b;
                    wsum += w;
                }
                WindowPlane { centre: c, h: h / wsum, a: a / wsum, b: b / wsum, points: 0 }
            }
        })
        .collect();
    let rigids = planes.iter().map(|p| p.to_rigid()).collect();
    Ok(FloorField { origin: lo, stride: s.stride_m, nx, ny, planes, rigids, fitted })
}

/// Robust plane z = h + a·dx + b·dy through points (dx, dy, z), by IRLS.
fn fit_plane(pts: &[[f64; 3]], s: &FloorRefineSettings) -> Option<(f64, f64, f64)> {
    let mut w = vec![1.0f64; pts.len()];
    let mut sol = None;
    let iters = if s.loss == RobustLoss::L2 { 1 } else { s.iterations.max(1) + 1 };
    for _ in 0..iters {
        // Normal equations of the weighted least squares [1 dx dy]·[h a b] = z.
        let mut m = [[0.0f64; 3]; 3];
        let mut v = [0.0f64; 3];
        for (p, &wi) in pts.iter().zip(&w) {
            let row = [1.0, p[0], p[1]];
            for r in 0..3 {
                v[r] += wi * row[r] * p[2];
                for c in 0..3 {
                    m[r][c] += wi * row[r] * row[c];
                }
            }
        }
        let mat = DMat3::from_cols_array_2d(&m).transpose();
        if mat.determinant().abs() < 1e-12 {
            // Degenerate (collinear points): a horizontal plane at the weighted mean height.
            let sw: f64 = w.iter().sum();
            if sw <= 0.0 {
                return sol;
            }
            let h = pts.iter().zip(&w).map(|(p, wi)| wi * p[2]).sum::<f64>() / sw;
            return Some((h, 0.0, 0.0));
        }
        let x = mat.inverse() * DVec3::from_array(v);
        sol = Some((x.x, x.y, x.z));
        for (p, wi) in pts.iter().zip(w.iter_mut()) {
            let r = p[2] - (x.x + x.y * p[0] + x.z * p[1]);
            *wi = s.loss.weight(r, s.loss_scale_m);
        }
    }
    sol
}

impl FloorField {
    /// Bilinear weights of the four windows around (x, y) (clamped at the grid border).
    fn corners(&self, x: f64, y: f64) -> [(usize, f64); 4] {
        let fx = ((x - self.origin[0]) / self.stride).clamp(0.0, (self.nx - 1) as f64);
        let fy = ((y - self.origin[1]) / self.stride).clamp(0.0, (self.ny - 1) as f64);
        let (i0, j0) = (fx.floor() as usize, fy.floor() as usize);
        let (i1, j1) = ((i0 + 1).min(self.nx - 1), (j0 + 1).min(self.ny - 1));
        let (tx, ty) = (fx - i0 as f64, fy - j0 as f64);
        [
            (j0 * self.nx + i0, (1.0 - tx) * (1.0 - ty)),
            (j0 * self.nx + i1, tx * (1.0 - ty)),
            (j1 * self.nx + i0, (1.0 - tx) * ty),
            (j1 * self.nx + i1, tx * ty),
        ]
    }

    /// Moves a point by the blend of the window transforms around its xy position.
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let mut out = DVec3::ZERO;
        for (k, w) in self.corners(q.x, q.y) {
            if w > 0.0 {
                let r = &self.rigids[k];
                out += w * (r.r * q + r.t);
            }
        }
        [out.x as f32, out.y as f32, out.z as f32]
    }

    /// The refined floor's height before refinement at (x, y): the blended planes.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.corners(x, y)
            .iter()
            .map(|&(k, w)| {
                let p = &self.planes[k];
                w * (p.h + p.a * (x - p.centre[0]) + p.b * (y - p.centre[1]))
            })
            .sum()
    }
}

/// Median relative change of edge length over the edges of the triangles whose three
/// vertices satisfy `keep` (non-floor geometry), between two vertex sets.
pub fn median_edge_change(
    before: &[[f32; 3]],
    after: &[[f32; 3]],
    triangles: &[[u32; 3]],
    keep: impl Fn(usize) -> bool,
) -> Option<f64> {
    let mut changes = Vec::new();
    for t in triangles {
        if !t.iter().all(|&i| keep(i as usize)) {
            continue;
        }
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            if a > b {
                continue; // each shared edge once (approximately: each direction once)
            }
            let (a, b) = (a as usize, b as usize);
            let l0 = dist(before[a], before[b]);
            if l0 > 1e-6 {
                changes.push((dist(after[a], after[b]) - l0).abs() / l0);
            }
        }
    }
    if changes.is_empty() {
        return None;
    }
    let mid = changes.len() / 2;
    changes.select_nth_unstable_by(mid, |x, y| x.total_cmp(y));
    Some(changes[mid])
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f64 {
    ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64).hypot((a[2] - b[2]) as f64)
}

/// RMS and max of |z| over points (residual height of a floor that should be at z = 0).
pub fn height_residual(points: &[[f32; 3]]) -> (f64, f64) {
    if points.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut sq = 0.0;
    let mut mx = 0.0f64;
    for p in points {
        let z = p[2] as f64;
        sq += z * z;
        mx = mx.max(z.abs());
    }
    ((sq / points.len() as f64).sqrt(), mx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A known warp: a tilt plus two bumps (metres).
    fn warp(x: f64, y: f64) -> f64 {
        let bump =
            |cx: f64, cy: f64, amp: f64, s: f64| amp * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp();
        0.004 * x - 0.003 * y + bump(1.5, 1.2, 0.035, 0.6) + bump(3.2, 2.5, -0.025, 0.5)
    }

    #[test]
    fn recovers_a_known_warp_within_target() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Noisy floor samples (3 mm noise) and a few outliers (mislabelled furniture bottoms).
        let mut floor = Vec::new();
        for _ in 0..40_000 {
            let (x, y) = (rng.random_range(0.0..5.0f64), rng.random_range(0.0..4.0f64));
            let noise = (rng.random::<f64>() - 0.5) * 0.006;
            let outlier = if rng.random::<f64>() < 0.02 { 0.08 } else { 0.0 };
            floor.push([x as f32, y as f32, (warp(x, y) + noise + outlier) as f32]);
        }
        let field = fit_floor(&floor, &FloorRefineSettings::default()).unwrap();
        // Residual on the noise-free truth surface.
        let mut truth = Vec::new();
        for i in 0..100 {
            for j in 0..80 {
                let (x, y) = (i as f64 * 0.05, j as f64 * 0.05);
                truth.push(field.apply([x as f32, y as f32, warp(x, y) as f32]));
            }
        }
        let before: Vec<[f32; 3]> =
            (0..100 * 80).map(|k| [0.0, 0.0, warp((k / 80) as f64 * 0.05, (k % 80) as f64 * 0.05) as f32]).collect();
        let (rms0, max0) = height_residual(&before);
        let (rms, max) = height_residual(&truth);
        assert!(rms0 > 0.008 && max0 > 0.03, "the warp is real: {rms0} {max0}");
        assert!(rms <= 0.005, "rms {rms}");
        assert!(max <= 0.015, "max {max}");
    }

    #[test]
    fn furniture_moves_with_the_floor_and_keeps_its_shape() {
        let mut floor = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (i as f64 * 0.05, j as f64 * 0.05);
                floor.push([x as f32, y as f32, (0.02 + 0.01 * x) as f32]);
            }
        }
        let field = fit_floor(&floor, &FloorRefineSettings::default()).unwrap();
        // A table leg standing on the tilted floor at x = 1.5.
        let foot = [1.5f32, 1.5, (0.02 + 0.015) as f32];
        let top = [1.5f32, 1.5, foot[2] + 0.75];
        let (f2, t2) = (field.apply(foot), field.apply(top));
        assert!(f2[2].abs() < 1e-3, "the foot lands on z = 0: {f2:?}");
        let len = |a: [f32; 3], b: [f32; 3]| dist(a, b);
        assert!((len(f2, t2) - 0.75).abs() < 1e-4, "rigid: the leg keeps its length");
        // A uniform tilt is one rigid motion: all edges keep their length.
        let pts = vec![foot, top, [2.0, 1.0, 0.5]];
        let moved: Vec<_> = pts.iter().map(|&p| field.apply(p)).collect();
        let ch = median_edge_change(&pts, &moved, &[[0, 1, 2]], |_| true).unwrap();
        assert!(ch < 1e-4, "{ch}");
    }

    #[test]
    fn too_few_floor_points_is_an_error() {
        let e = fit_floor(&[[0.0, 0.0, 0.0]; 5], &FloorRefineSettings::default()).unwrap_err();
        assert!(e.to_string().contains("5 floor vertices"), "{e}");
    }

    #[test]
    fn robust_loss_ignores_outliers() {
        let mut pts = Vec::new();
        for i in 0..20 {
            for j in 0..20 {
                let z = if (i + j) % 10 == 0 { 0.1 } else { 0.0 };
                pts.push([i as f64 * 0.02 - 0.2, j as f64 * 0.02 - 0.2, z]);
            }
        }
        let s = FloorRefineSettings { loss: RobustLoss::Tukey, loss_scale_m: 0.02, ..Default::default() };
        let (h, _, _) = fit_plane(&pts, &s).unwrap();
        assert!(h.abs() < 1e-3, "tukey {h}");
        let (h2, _, _) = fit_plane(&pts, &FloorRefineSettings { loss: RobustLoss::L2, ..s }).unwrap();
        assert!(h2 > 0.005, "least squares is pulled by the outliers: {h2}");
    }
}
