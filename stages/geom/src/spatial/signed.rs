//! Signed distance to a triangle mesh by angle-weighted pseudo-normals (Bærentzen and
//! Aanæs 2005), and a precomputed grid of it with trilinear lookup for hot loops.
//!
//! The sign is exact for a closed, consistently oriented (outward) mesh. On open scans
//! (ScanNet) it says on which side of the nearest surface the point lies, which is what
//! contact and penetration terms use. Vertices split at UV or colour seams are welded by
//! position first, so seams do not bias the pseudo-normals.

use super::bvh::{Closest, TriangleBvh};
use glam::Vec3A;
use rayon::prelude::*;
use std::collections::HashMap;

/// A signed-distance oracle: negative inside, positive outside.
#[derive(Debug, Clone)]
pub struct SignedDistance {
    bvh: TriangleBvh,
    face_normals: Vec<Vec3A>,
    /// Per triangle, the pseudo-normals of its edges (ab, bc, ca).
    edge_normals: Vec<[Vec3A; 3]>,
    /// Per triangle, the pseudo-normals of its corners.
    corner_normals: Vec<[Vec3A; 3]>,
}

/// The result of a signed query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignedClosest {
    /// Signed distance: negative inside.
    pub distance: f32,
    pub closest: Closest,
}

impl SignedDistance {
    pub fn new(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> SignedDistance {
        let n = positions.len();
        let weld = crate::mesh::weld_map(positions);
        let valid = |t: &[u32; 3]| t.iter().all(|&i| (i as usize) < n);
        let p = |i: u32| Vec3A::from(positions[i as usize]);
        let mut face_normals = Vec::with_capacity(triangles.len());
        let mut vertex_acc = vec![Vec3A::ZERO; n];
        let mut edge_acc: HashMap<(u32, u32), Vec3A> = HashMap::with_capacity(triangles.len() * 2);
        for t in triangles {
            if !valid(t) {
                face_normals.push(Vec3A::ZERO);
                continue;
            }
            let [a, b, c] = t.map(p);
            let fnrm = (b - a).cross(c - a).normalize_or_zero();
            face_normals.push(fnrm);
            let w = t.map(|i| weld[i as usize]);
            let corners = [a, b, c];
            for k in 0..3 {
                let here = corners[k];
                let e1 = (corners[(k + 1) % 3] - here).normalize_or_zero();
                let e2 = (corners[(k + 2) % 3] - here).normalize_or_zero();
                let angle = e1.dot(e2).clamp(-1.0, 1.0).acos();
                vertex_acc[w[k] as usize] += fnrm * angle;
                let (u, v) = (w[k], w[(k + 1) % 3]);
                *edge_acc.entry((u.min(v), u.max(v))).or_insert(Vec3A::ZERO) += fnrm;
            }
        }
        let mut edge_normals = Vec::with_capacity(triangles.len());
        let mut corner_normals = Vec::with_capacity(triangles.len());
        for t in triangles {
            if !valid(t) {
                edge_normals.push([Vec3A::ZERO; 3]);
                corner_normals.push([Vec3A::ZERO; 3]);
                continue;
            }
            let w = t.map(|i| weld[i as usize]);
            let edge = |k: usize| {
                let (u, v) = (w[k], w[(k + 1) % 3]);
                edge_acc.get(&(u.min(v), u.max(v))).copied().unwrap_or(Vec3A::ZERO)
            };
            edge_normals.push([edge(0), edge(1), edge(2)]);
            corner_normals.push(w.map(|i| vertex_acc[i as usize]));
        }
        SignedDistance { bvh: TriangleBvh::new(positions, triangles), face_normals, edge_normals, corner_normals }
    }

    /// The unsigned BVH inside, for callers that also need plain closest points.
    pub fn bvh(&self) -> &TriangleBvh {
        &self.bvh
    }

    /// Signed distance and closest point; `None` for a mesh without triangles.
    pub fn query(&self, p: [f32; 3]) -> Option<SignedClosest> {
        self.query_within(p, f32::INFINITY)
    }

    /// As [`SignedDistance::query`], but only looks for surface points nearer than
    /// `sqrt(max_dist_sq)` (`None` when there is none), which prunes the search when a
    /// bound is known.
    pub fn query_within(&self, p: [f32; 3], max_dist_sq: f32) -> Option<SignedClosest> {
        let closest = self.bvh.closest_within(p, max_dist_sq)?;
        let t = closest.triangle as usize;
        let b = closest.bary;
        let normal = match (b[0] == 0.0, b[1] == 0.0, b[2] == 0.0) {
            (false, true, true) => self.corner_normals[t][0],
            (true, false, true) => self.corner_normals[t][1],
            (true, true, false) => self.corner_normals[t][2],
            (false, false, true) => self.edge_normals[t][0],
            (true, false, false) => self.edge_normals[t][1],
            (false, true, false) => self.edge_normals[t][2],
            _ => self.face_normals[t],
        };
        let d = closest.dist_sq.sqrt();
        let side = (Vec3A::from(p) - Vec3A::from(closest.point)).dot(normal);
        Some(SignedClosest { distance: if side < 0.0 { -d } else { d }, closest })
    }

    /// Signed distance (infinite for a mesh without triangles).
    pub fn distance(&self, p: [f32; 3]) -> f32 {
        self.query(p).map_or(f32::INFINITY, |q| q.distance)
    }
}

/// Signed distance sampled on a regular grid of nodes, looked up by trilinear
/// interpolation. Between nodes the value is an interpolation, not the exact distance:
/// the error is below about half the node spacing near the surface.
#[derive(Debug, Clone)]
pub struct SdfGrid {
    pub min: [f32; 3],
    pub spacing: f32,
    /// Nodes per axis.
    pub dims: [usize; 3],
    /// Values, x fastest, then y, then z.
    pub values: Vec<f32>,
}

impl SdfGrid {
    /// Samples `sdf` at the nodes of a grid covering `[min, max]` with the given node
    /// spacing (in parallel).
    pub fn new(sdf: &SignedDistance, min: [f32; 3], max: [f32; 3], spacing: f32) -> SdfGrid {
        let spacing = if spacing > 0.0 && spacing.is_finite() { spacing } else { 1.0 };
        let dims = [0, 1, 2].map(|k| (((max[k] - min[k]).max(0.0) / spacing).ceil() as usize + 1).max(2));
        let (nx, ny) = (dims[0], dims[1]);
        let mut values = vec![0f32; dims[0] * dims[1] * dims[2]];
        // Rows along x in parallel. Distance is 1-Lipschitz, so the previous node's
        // distance plus the spacing bounds the next one; searching only within that bound
        // skips most of the tree for nodes far from the surface.
        values.par_chunks_mut(nx).enumerate().for_each(|(row, out)| {
            let (y, z) = (row % ny, row / ny);
            let mut bound = f32::INFINITY;
            for (x, v) in out.iter_mut().enumerate() {
                let p = [min[0] + x as f32 * spacing, min[1] + y as f32 * spacing, min[2] + z as f32 * spacing];
                let r = (bound * 1.001 + 1e-6).powi(2);
                let d = match sdf.query_within(p, r) {
                    Some(q) => q.distance,
                    None => sdf.distance(p),
                };
                *v = d;
                bound = d.abs() + spacing;
            }
        });
        SdfGrid { min, spacing, dims, values }
    }

    /// The upper corner of the grid.
    pub fn max(&self) -> [f32; 3] {
        [0, 1, 2].map(|k| self.min[k] + (self.dims[k] - 1) as f32 * self.spacing)
    }

    /// An interval that holds the exact signed distance at `p`, from the nearest node alone:
    /// `[v - r, v + r]` with `v` the node's value and `r` the distance to the node, widened by
    /// 0.1 mm plus 1e-6 of the coordinates for the rounding of `f32` queries. It holds
    /// wherever the signed distance is 1-Lipschitz, which it is for a closed, consistently
    /// oriented mesh (the unsigned distance always is; on an open mesh the sign can flip
    /// away from the surface, so callers use this for closed meshes only). Outside the grid
    /// the interval widens with the distance to it.
    pub fn interval(&self, p: [f32; 3]) -> (f64, f64) {
        let mut idx = [0usize; 3];
        let mut r2 = 0.0f64;
        for k in 0..3 {
            let g = ((p[k] - self.min[k]) / self.spacing).round();
            let i = (g.max(0.0) as usize).min(self.dims[k] - 1);
            idx[k] = i;
            let node = self.min[k] as f64 + i as f64 * self.spacing as f64;
            r2 += (p[k] as f64 - node).powi(2);
        }
        let v = self.values[(idx[2] * self.dims[1] + idx[1]) * self.dims[0] + idx[0]] as f64;
        let slack = 1e-4 + 1e-6 * p.iter().fold(0.0f64, |m, c| m.max(c.abs() as f64));
        let r = r2.sqrt() + slack;
        (v - r, v + r)
    }

    /// Trilinear signed distance. Outside the grid the value at the nearest point of the
    /// grid plus the distance to the grid is returned, which never underestimates how far
    /// outside a point is.
    #[inline]
    pub fn sample(&self, p: [f32; 3]) -> f32 {
        let mut f = [0f32; 3];
        let mut i = [0usize; 3];
        let mut outside_sq = 0.0;
        for k in 0..3 {
            let g = (p[k] - self.min[k]) / self.spacing;
            let top = (self.dims[k] - 1) as f32;
            let gc = g.clamp(0.0, top);
            if g != gc {
                outside_sq += ((g - gc) * self.spacing).powi(2);
            }
            let cell = (gc.floor() as usize).min(self.dims[k] - 2);
            i[k] = cell;
            f[k] = gc - cell as f32;
        }
        let (nx, ny) = (self.dims[0], self.dims[1]);
        let at = |x: usize, y: usize, z: usize| self.values[(z * ny + y) * nx + x];
        let [x, y, z] = i;
        let c00 = at(x, y, z) * (1.0 - f[0]) + at(x + 1, y, z) * f[0];
        let c10 = at(x, y + 1, z) * (1.0 - f[0]) + at(x + 1, y + 1, z) * f[0];
        let c01 = at(x, y, z + 1) * (1.0 - f[0]) + at(x + 1, y, z + 1) * f[0];
        let c11 = at(x, y + 1, z + 1) * (1.0 - f[0]) + at(x + 1, y + 1, z + 1) * f[0];
        let c0 = c00 * (1.0 - f[1]) + c10 * f[1];
        let c1 = c01 * (1.0 - f[1]) + c11 * f[1];
        let v = c0 * (1.0 - f[2]) + c1 * f[2];
        if outside_sq > 0.0 {
            v + outside_sq.sqrt()
        } else {
            v
        }
    }

    /// Central-difference gradient of [`SdfGrid::sample`] (points outward).
    pub fn gradient(&self, p: [f32; 3]) -> [f32; 3] {
        let h = self.spacing * 0.5;
        [0, 1, 2].map(|k| {
            let mut a = p;
            let mut b = p;
            a[k] += h;
            b[k] -= h;
            (self.sample(a) - self.sample(b)) / (2.0 * h)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn sphere(radius: f32, rings: usize, segments: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let m = crate::shapes::uv_sphere(radius, rings, segments);
        (m.positions, m.triangles)
    }

    #[test]
    fn sign_matches_inside_outside_of_a_closed_mesh() {
        let (pos, tris) = sphere(1.0, 16, 24);
        let sdf = SignedDistance::new(&pos, &tris);
        let bvh = TriangleBvh::new(&pos, &tris);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..3000 {
            let p: [f32; 3] = [rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)];
            let r = Vec3A::from(p).length();
            let d = sdf.distance(p);
            assert_eq!(d.abs(), bvh.distance(p));
            // The polygonal sphere lies between the inscribed radius and 1; skip the thin shell.
            if r < 0.97 {
                assert!(d < 0.0, "{p:?} r={r} d={d}");
            } else if r > 1.0 {
                assert!(d > 0.0, "{p:?} r={r} d={d}");
            }
        }
        // Points exactly above a vertex and an edge take the vertex/edge pseudo-normal.
        assert!(sdf.distance([0.0, 0.0, 1.2]) > 0.0);
        assert!(sdf.distance([0.0, 0.0, 0.8]) < 0.0);
    }

    #[test]
    fn seams_do_not_change_the_sign() {
        // Split every vertex of every triangle (as a fully UV-seamed mesh would be).
        let (pos, tris) = sphere(1.0, 10, 12);
        let mut split_pos = Vec::new();
        let mut split_tris = Vec::new();
        for t in &tris {
            let base = split_pos.len() as u32;
            split_pos.extend(t.map(|i| pos[i as usize]));
            split_tris.push([base, base + 1, base + 2]);
        }
        let a = SignedDistance::new(&pos, &tris);
        let b = SignedDistance::new(&split_pos, &split_tris);
        for p in [[0.0, 0.0, 1.1], [0.0, 0.0, 0.9], [0.5, 0.5, 0.5], [0.9, 0.0, 0.0], [1.1, 0.0, 0.0]] {
            assert_eq!(a.distance(p), b.distance(p), "{p:?}");
        }
    }

    /// The interval holds the exact signed distance inside and beyond the grid, and is no
    /// wider than the node spacing requires (a constant interval would hold everywhere too).
    #[test]
    fn the_node_interval_holds_the_exact_distance() {
        let (pos, tris) = sphere(0.05, 16, 24);
        let sdf = SignedDistance::new(&pos, &tris);
        let grid = SdfGrid::new(&sdf, [-0.08; 3], [0.08; 3], 0.01);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut widest = 0.0f64;
        for _ in 0..4000 {
            let p: [f32; 3] =
                [rng.random_range(-0.12..0.12), rng.random_range(-0.12..0.12), rng.random_range(-0.12..0.12)];
            let exact = sdf.distance(p) as f64;
            let (lo, hi) = grid.interval(p);
            assert!(lo <= exact && exact <= hi, "{p:?}: {exact} not in [{lo}, {hi}]");
            if p.iter().all(|c| c.abs() <= 0.08) {
                widest = widest.max(hi - lo);
            }
        }
        // Within the grid: at most the node diagonal (0.0173) plus the slack.
        assert!(widest <= 0.0175, "{widest}");
        // A deep inside point is known to be inside, a far one outside, without a query.
        assert!(grid.interval([0.0, 0.0, 0.0]).1 < 0.0);
        assert!(grid.interval([0.0, 0.0, 0.075]).0 > 0.0);
    }

    #[test]
    fn grid_is_close_to_exact_distance() {
        let (pos, tris) = sphere(1.0, 24, 32);
        let sdf = SignedDistance::new(&pos, &tris);
        let grid = SdfGrid::new(&sdf, [-1.5; 3], [1.5; 3], 0.05);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for _ in 0..2000 {
            let p: [f32; 3] = [rng.random_range(-1.4..1.4), rng.random_range(-1.4..1.4), rng.random_range(-1.4..1.4)];
            let exact = sdf.distance(p);
            assert!((grid.sample(p) - exact).abs() < 0.03, "{p:?}: {} vs {exact}", grid.sample(p));
        }
        // Node values are exact (the bounded search finds the same closest point).
        for (i, &v) in grid.values.iter().enumerate().step_by(97) {
            let (nx, ny) = (grid.dims[0], grid.dims[1]);
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            let p = [-1.5 + x as f32 * 0.05, -1.5 + y as f32 * 0.05, -1.5 + z as f32 * 0.05];
            assert_eq!(v, sdf.distance(p), "node {x},{y},{z}");
        }
        // Outside the grid the value grows with the distance to it.
        assert!(grid.sample([3.0, 0.0, 0.0]) > grid.sample([1.5, 0.0, 0.0]) + 1.4);
        let g = grid.gradient([0.0, 0.0, 0.5]);
        assert!(g[2] > 0.8 && g[0].abs() < 0.1, "{g:?}");
    }
}
