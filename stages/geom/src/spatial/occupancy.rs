//! Voxel occupancy of a triangle mesh over a box.
//!
//! A voxel is occupied when a triangle touches it (exact triangle–box overlap by the
//! separating-axis test of Akenine-Möller), so thin surfaces such as table tops and walls
//! are never missed between samples. With `fill_below`, every voxel under an occupied one
//! (towards −z, the up axis of ScanNet and AMASS) is occupied as well: the space under a
//! table is not walkable for a torso (thesis 4.5.3).

use glam::Vec3A;
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// Where and how finely to voxelise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccupancySettings {
    /// Lower corner of the box.
    pub min: [f32; 3],
    /// Upper corner of the box.
    pub max: [f32; 3],
    /// Voxel edge length (same units as the mesh, metres).
    pub voxel: f32,
    /// Mark every voxel below an occupied voxel (−z) as occupied.
    pub fill_below: bool,
}

/// A dense bit grid of occupied voxels.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    pub min: [f32; 3],
    pub voxel: f32,
    /// Voxels per axis.
    pub dims: [usize; 3],
    /// One bit per voxel, x fastest, then y, then z.
    bits: Vec<u64>,
}

impl OccupancyGrid {
    fn empty(min: [f32; 3], voxel: f32, dims: [usize; 3]) -> Self {
        let n = dims[0] * dims[1] * dims[2];
        OccupancyGrid { min, voxel, dims, bits: vec![0; n.div_ceil(64)] }
    }

    #[inline]
    fn linear(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.dims[1] + j) * self.dims[0] + i
    }

    /// Whether voxel `(i, j, k)` is occupied; `false` outside the grid.
    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> bool {
        if i >= self.dims[0] || j >= self.dims[1] || k >= self.dims[2] {
            return false;
        }
        let l = self.linear(i, j, k);
        self.bits[l >> 6] >> (l & 63) & 1 == 1
    }

    fn set(&mut self, i: usize, j: usize, k: usize) {
        let l = self.linear(i, j, k);
        self.bits[l >> 6] |= 1 << (l & 63);
    }

    /// The voxel holding `p`, if inside the grid.
    #[inline]
    pub fn voxel_of(&self, p: [f32; 3]) -> Option<[usize; 3]> {
        let mut out = [0usize; 3];
        for k in 0..3 {
            let g = (p[k] - self.min[k]) / self.voxel;
            // `!(g >= 0.0)` also rejects NaN.
            if !(g >= 0.0) || g >= self.dims[k] as f32 {
                return None;
            }
            out[k] = g as usize;
        }
        Some(out)
    }

    /// Whether the voxel holding `p` is occupied; `false` outside the grid.
    #[inline]
    pub fn is_occupied(&self, p: [f32; 3]) -> bool {
        match self.voxel_of(p) {
            Some([i, j, k]) => self.get(i, j, k),
            None => false,
        }
    }

    /// Number of occupied voxels.
    pub fn count(&self) -> usize {
        self.bits.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Centre of voxel `(i, j, k)`.
    pub fn center(&self, i: usize, j: usize, k: usize) -> [f32; 3] {
        let c = [i, j, k];
        [0, 1, 2].map(|a| self.min[a] + (c[a] as f32 + 0.5) * self.voxel)
    }

    fn fill_below(&mut self) {
        for j in 0..self.dims[1] {
            for i in 0..self.dims[0] {
                if let Some(top) = (0..self.dims[2]).rev().find(|&k| self.get(i, j, k)) {
                    for k in 0..top {
                        self.set(i, j, k);
                    }
                }
            }
        }
    }
}

/// Voxelises the triangles over the settings' box. Triangles with out-of-range indices
/// are skipped. An empty or inverted box gives a grid without voxels.
pub fn occupancy(positions: &[[f32; 3]], triangles: &[[u32; 3]], settings: &OccupancySettings) -> OccupancyGrid {
    let v = if settings.voxel > 0.0 && settings.voxel.is_finite() { settings.voxel } else { 1.0 };
    let dims = [0, 1, 2].map(|k| {
        let extent = settings.max[k] - settings.min[k];
        if extent > 0.0 {
            (extent / v).ceil() as usize
        } else {
            0
        }
    });
    let mut grid = OccupancyGrid::empty(settings.min, v, dims);
    if dims.contains(&0) {
        return grid;
    }
    let words: Vec<AtomicU64> = (0..grid.bits.len()).map(|_| AtomicU64::new(0)).collect();
    let n = positions.len();
    let min = Vec3A::from(settings.min);
    let half = Vec3A::splat(v * 0.5);
    triangles.par_chunks(1024).for_each(|chunk| {
        for t in chunk {
            if t.iter().any(|&i| i as usize >= n) {
                continue;
            }
            let [a, b, c] = t.map(|i| Vec3A::from(positions[i as usize]));
            let lo = (a.min(b).min(c) - min) / v;
            let hi = (a.max(b).max(c) - min) / v;
            let mut range = [(0usize, 0usize); 3];
            let mut outside = false;
            for k in 0..3 {
                if !(hi[k] >= 0.0) || lo[k] >= dims[k] as f32 {
                    outside = true;
                    break;
                }
                let l = lo[k].max(0.0).floor() as usize;
                let h = (hi[k].floor() as usize).min(dims[k] - 1);
                range[k] = (l, h);
            }
            if outside {
                continue;
            }
            for kz in range[2].0..=range[2].1 {
                for ky in range[1].0..=range[1].1 {
                    for kx in range[0].0..=range[0].1 {
                        let centre = min + Vec3A::new(kx as f32 + 0.5, ky as f32 + 0.5, kz as f32 + 0.5) * v;
                        if triangle_box_overlap(centre, half, a, b, c) {
                            let l = (kz * dims[1] + ky) * dims[0] + kx;
                            words[l >> 6].fetch_or(1 << (l & 63), Ordering::Relaxed);
                        }
                    }
                }
            }
        }
    });
    grid.bits = words.into_iter().map(AtomicU64::into_inner).collect();
    if settings.fill_below {
        grid.fill_below();
    }
    grid
}

/// Separating-axis test between an axis-aligned box and a triangle (Akenine-Möller 2001).
/// Touching counts as overlapping.
pub fn triangle_box_overlap(centre: Vec3A, half: Vec3A, a: Vec3A, b: Vec3A, c: Vec3A) -> bool {
    let v = [a - centre, b - centre, c - centre];
    // Box face normals.
    for k in 0..3 {
        let lo = v[0][k].min(v[1][k]).min(v[2][k]);
        let hi = v[0][k].max(v[1][k]).max(v[2][k]);
        if lo > half[k] || hi < -half[k] {
            return false;
        }
    }
    let e = [v[1] - v[0], v[2] - v[1], v[0] - v[2]];
    // Triangle normal.
    let n = e[0].cross(e[1]);
    let r = half.x * n.x.abs() + half.y * n.y.abs() + half.z * n.z.abs();
    if n.dot(v[0]).abs() > r {
        return false;
    }
    // Edge × box-axis cross products.
    let axes = [Vec3A::X, Vec3A::Y, Vec3A::Z];
    for edge in e {
        for axis in axes {
            let a = axis.cross(edge);
            if a == Vec3A::ZERO {
                continue;
            }
            let p0 = a.dot(v[0]);
            let p1 = a.dot(v[1]);
            let p2 = a.dot(v[2]);
            let r = half.x * a.x.abs() + half.y * a.y.abs() + half.z * a.z.abs();
            if p0.min(p1).min(p2) > r || p0.max(p1).max(p2) < -r {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::bvh::tests::random_mesh;
    use rand::{Rng, SeedableRng};

    /// Reference overlap test: a triangle touches a box iff some point of the triangle is
    /// inside the box, found by dense barycentric sampling plus the box–plane distance. It
    /// is used only where the sampling is conclusive.
    fn sampled_overlap(centre: Vec3A, half: Vec3A, a: Vec3A, b: Vec3A, c: Vec3A, steps: usize) -> bool {
        for i in 0..=steps {
            for j in 0..=steps - i {
                let u = i as f32 / steps as f32;
                let w = j as f32 / steps as f32;
                let p = a + (b - a) * u + (c - a) * w;
                let d = (p - centre).abs();
                if d.x <= half.x && d.y <= half.y && d.z <= half.z {
                    return true;
                }
            }
        }
        false
    }

    #[test]
    fn overlap_agrees_with_sampling() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let half = Vec3A::splat(0.5);
        let mut agree_hits = 0;
        for _ in 0..3000 {
            let mut r =
                || Vec3A::new(rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5));
            let (a, b, c) = (r(), r(), r());
            let exact = triangle_box_overlap(Vec3A::ZERO, half, a, b, c);
            if sampled_overlap(Vec3A::ZERO, half, a, b, c, 60) {
                assert!(exact, "sampling found a point inside, SAT said no: {a} {b} {c}");
                agree_hits += 1;
            }
            // Sampling can miss grazing contacts; where SAT says no, a slightly smaller box
            // must not contain a sample either.
            if !exact {
                assert!(!sampled_overlap(Vec3A::ZERO, half * 0.98, a, b, c, 60));
            }
        }
        assert!(agree_hits > 300);
    }

    #[test]
    fn occupancy_matches_brute_force_on_random_meshes() {
        for seed in 0..3 {
            let (pos, tris) = random_mesh(seed, 150);
            let settings =
                OccupancySettings { min: [-1.1, -1.2, -1.05], max: [1.0, 1.1, 1.2], voxel: 0.13, fill_below: false };
            let grid = occupancy(&pos, &tris, &settings);
            let half = Vec3A::splat(grid.voxel * 0.5);
            let mut count = 0;
            for k in 0..grid.dims[2] {
                for j in 0..grid.dims[1] {
                    for i in 0..grid.dims[0] {
                        let centre = Vec3A::from(grid.center(i, j, k));
                        let expected = tris.iter().any(|t| {
                            let [a, b, c] = t.map(|x| Vec3A::from(pos[x as usize]));
                            triangle_box_overlap(centre, half, a, b, c)
                        });
                        assert_eq!(grid.get(i, j, k), expected, "seed {seed} voxel {i},{j},{k}");
                        count += expected as usize;
                    }
                }
            }
            assert_eq!(grid.count(), count);
            assert!(count > 0);
        }
    }

    #[test]
    fn fill_below_fills_columns_under_a_table_top() {
        // A horizontal square at z = 0.75 over the floor box, off the voxel boundaries.
        let pos = vec![[0.25, 0.25, 0.75], [0.75, 0.25, 0.75], [0.75, 0.75, 0.75], [0.25, 0.75, 0.75]];
        let tris = vec![[0, 1, 2], [0, 2, 3]];
        let mut s = OccupancySettings { min: [0.0; 3], max: [1.0, 1.0, 1.0], voxel: 0.1, fill_below: false };
        let plain = occupancy(&pos, &tris, &s);
        s.fill_below = true;
        let filled = occupancy(&pos, &tris, &s);
        assert!(plain.is_occupied([0.5, 0.5, 0.75]) && !plain.is_occupied([0.5, 0.5, 0.3]));
        assert!(filled.is_occupied([0.5, 0.5, 0.3]) && filled.is_occupied([0.5, 0.5, 0.01]));
        assert!(!filled.is_occupied([0.5, 0.5, 0.9]) && !filled.is_occupied([0.05, 0.05, 0.3]));
        assert_eq!(filled.count(), 6 * 6 * 8);
        assert!(!filled.is_occupied([f32::NAN, 0.5, 0.5]) && !filled.is_occupied([2.0, 0.5, 0.5]));
    }
}
