//! Lower bounds of the distance to a mesh, from exact distances at the nodes of a regular
//! grid that are each computed the first time a query needs them.
//!
//! A bounded closest-point search (`TriangleBvh::closest_within`) that finds nothing still
//! walks every tree node whose box is within the bound, which for a point between pieces of
//! furniture is most of the top of the tree. The unsigned distance is 1-Lipschitz, so the
//! exact distance `v` at the nearest grid node, `r` away, proves the point at least `v - r`
//! from the mesh: where that exceeds the bound, the search can be skipped, and its answer
//! (nothing within the bound) is known. Filling nodes lazily pays only for the nodes near
//! where queries fall, which for a body about an object is a small part of a room.

use std::sync::atomic::{AtomicU32, Ordering};

use super::bvh::TriangleBvh;

/// The bits of a node not yet computed (a NaN pattern that no distance has).
const UNSET: u32 = u32::MAX;

/// Lazily filled lower bounds of the unsigned distance to one mesh (see the module
/// documentation). Safe to share between threads: a node's value is a pure function of the
/// node, so two threads filling it at once store the same bits.
#[derive(Debug)]
pub struct LazyDistanceBound {
    min: [f32; 3],
    spacing: f32,
    inv_spacing: f32,
    dims: [usize; 3],
    /// Nodes farther than this from the mesh store it instead (their search is bounded by it).
    cap: f32,
    /// Triangles of the tree the bounds are of, to catch a query against another mesh.
    triangles: usize,
    values: Vec<AtomicU32>,
}

impl LazyDistanceBound {
    /// Bounds for the mesh of `bvh` over the box `[min, max]` with nodes `spacing` apart.
    /// A node's value is its exact distance to the mesh, or `cap` where that is farther, so
    /// the bounds prove at most `cap - r` for a point `r` from its nearest node.
    pub fn new(bvh: &TriangleBvh, min: [f32; 3], max: [f32; 3], spacing: f32, cap: f32) -> LazyDistanceBound {
        let spacing = if spacing > 0.0 && spacing.is_finite() { spacing } else { 1.0 };
        let dims = [0, 1, 2].map(|k| (((max[k] - min[k]).max(0.0) / spacing).ceil() as usize + 1).max(1));
        let count = dims[0] * dims[1] * dims[2];
        let values = (0..count).map(|_| AtomicU32::new(UNSET)).collect();
        LazyDistanceBound {
            min,
            spacing,
            inv_spacing: 1.0 / spacing,
            dims,
            cap: cap.max(0.0),
            triangles: bvh.triangle_count(),
            values,
        }
    }

    /// A lower bound of the distance from `p` to the mesh of `bvh` (which must be the tree the
    /// bounds were made for): the nearest node's value less the distance to the node, less
    /// 0.1 mm plus 1e-6 of the coordinates for the rounding of `f32` searches. It is never
    /// above the exact distance; it can be negative (nothing is proven). Outside the grid the
    /// nearest node is on its boundary, so the bound weakens with the distance to the grid.
    pub fn lower_bound(&self, bvh: &TriangleBvh, p: [f32; 3]) -> f64 {
        let (v, r2) = self.nearest_node(bvh, p);
        v - r2.sqrt()
    }

    /// Whether `p` is proven farther than `bound` from the mesh of `bvh`:
    /// [`LazyDistanceBound::lower_bound`] above `bound`, decided without a square root (the
    /// grasp asks this tens of millions of times a run).
    #[inline]
    pub fn farther_than(&self, bvh: &TriangleBvh, p: [f32; 3], bound: f64) -> bool {
        let (v, r2) = self.nearest_node(bvh, p);
        let m = v - bound;
        m > 0.0 && m * m > r2
    }

    /// The nearest node's value less the rounding slack, filled on first use, and the squared
    /// distance from `p` to the node.
    #[inline]
    fn nearest_node(&self, bvh: &TriangleBvh, p: [f32; 3]) -> (f64, f64) {
        assert_eq!(bvh.triangle_count(), self.triangles, "distance bounds queried against another mesh");
        let mut idx = [0usize; 3];
        let mut node = [0f32; 3];
        for k in 0..3 {
            // Rounded by truncation of a non-negative value (`f32::round` is a library call
            // on the baseline x86-64 target); NaN and negative values go to node 0.
            let g = (p[k] - self.min[k]) * self.inv_spacing + 0.5;
            let i = if g > 0.0 { (g as usize).min(self.dims[k] - 1) } else { 0 };
            idx[k] = i;
            node[k] = self.min[k] + i as f32 * self.spacing;
        }
        let cell = &self.values[(idx[2] * self.dims[1] + idx[1]) * self.dims[0] + idx[0]];
        let mut bits = cell.load(Ordering::Relaxed);
        if bits == UNSET {
            let v = bvh.closest_within(node, self.cap * self.cap).map_or(self.cap, |c| c.dist_sq.sqrt());
            bits = v.to_bits();
            cell.store(bits, Ordering::Relaxed);
        }
        let r2: f64 = (0..3).map(|k| (p[k] as f64 - node[k] as f64).powi(2)).sum();
        let reach = p[0].abs().max(p[1].abs()).max(p[2].abs()) as f64;
        (f32::from_bits(bits) as f64 - 1e-4 - 1e-6 * reach, r2)
    }

    /// Nodes computed so far (for tests and diagnostics).
    pub fn filled(&self) -> usize {
        self.values.iter().filter(|v| v.load(Ordering::Relaxed) != UNSET).count()
    }

    /// Nodes of the grid.
    pub fn nodes(&self) -> usize {
        self.values.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The bound never exceeds the exact distance, inside, near, beyond the cap and outside
    /// the grid; it is tight enough to prove far points far (a bound of minus infinity would
    /// hold too); and only the nodes that queries touched are computed.
    #[test]
    fn the_bound_is_below_the_exact_distance_and_proves_far_points_far() {
        let mut m = crate::shapes::cuboid([0.0, 0.0, 0.0], [1.2, 0.8, 0.75]);
        m.append(&crate::shapes::uv_sphere(0.1, 10, 14));
        let bvh = TriangleBvh::new(&m.positions, &m.triangles);
        let far = LazyDistanceBound::new(&bvh, [-0.5, -0.5, -0.2], [1.7, 1.3, 1.5], 0.02, 0.1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let mut proven = 0;
        for _ in 0..20000 {
            let p: [f32; 3] = [rng.random_range(-0.9..2.1), rng.random_range(-0.9..1.7), rng.random_range(-0.5..1.9)];
            let exact = bvh.distance(p) as f64;
            let lo = far.lower_bound(&bvh, p);
            assert!(lo <= exact, "{p:?}: bound {lo} above the exact {exact}");
            for bound in [0.01, 0.02, 0.05] {
                assert_eq!(far.farther_than(&bvh, p, bound), lo > bound, "{p:?} {bound}: {lo}");
            }
            if exact > 0.06
                && (-0.5..=1.7).contains(&p[0])
                && (-0.5..=1.3).contains(&p[1])
                && (-0.2..=1.5).contains(&p[2])
            {
                // Within the grid the nearest node is at most 1.74 cm away, so a point 6 cm
                // away is proven at least 6 - 2 x 1.74 - 0.01 cm away.
                assert!(lo > 0.025, "{p:?}: bound {lo} for the exact {exact}");
                proven += 1;
            }
        }
        assert!(proven > 5000, "{proven}");
        assert!(far.filled() > 0 && far.filled() < far.nodes());
        // A cube 2 cm about one point touches a handful of nodes only.
        let before = far.filled();
        for k in 0..50 {
            far.lower_bound(&bvh, [0.6 + 0.0004 * k as f32, 0.4, 1.2]);
        }
        assert!(far.filled() - before <= 2, "{}", far.filled() - before);
    }

    #[test]
    #[should_panic(expected = "another mesh")]
    fn a_query_against_another_mesh_is_refused() {
        let a = crate::shapes::uv_sphere(0.1, 8, 8);
        let b = crate::shapes::cuboid([0.0; 3], [1.0; 3]);
        let (ta, tb) = (TriangleBvh::new(&a.positions, &a.triangles), TriangleBvh::new(&b.positions, &b.triangles));
        LazyDistanceBound::new(&ta, [0.0; 3], [1.0; 3], 0.1, 0.2).lower_bound(&tb, [0.5; 3]);
    }
}
