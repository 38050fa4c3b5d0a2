//! Nearest neighbours among points, through kiddo's immutable k-d tree.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZero;

/// A nearest-neighbour index over a fixed point set.
pub struct PointIndex {
    tree: ImmutableKdTree<f32, 3>,
    len: usize,
}

/// One neighbour: the index of the point in the slice the index was built from and its
/// squared distance to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub index: u32,
    pub dist_sq: f32,
}

/// Why an index could not be built.
#[derive(Debug, thiserror::Error)]
#[error("cannot build a nearest-neighbour index over {points} points: {reason}")]
pub struct PointIndexError {
    pub points: usize,
    pub reason: String,
}

impl PointIndex {
    pub fn new(points: &[[f32; 3]]) -> Result<PointIndex, PointIndexError> {
        if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(PointIndexError { points: points.len(), reason: format!("point {i} is not finite") });
        }
        let tree = ImmutableKdTree::new_from_slice(points)
            .map_err(|e| PointIndexError { points: points.len(), reason: format!("{e:?}") })?;
        Ok(PointIndex { tree, len: points.len() })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest point; `None` for an empty index.
    pub fn nearest(&self, q: [f32; 3]) -> Option<Neighbour> {
        if self.len == 0 {
            return None;
        }
        let r = self.tree.query(&q).nearest_one::<SquaredEuclidean<f32>>().execute();
        Some(Neighbour { index: r.item, dist_sq: r.distance })
    }

    /// The `k` nearest points, nearest first.
    pub fn nearest_n(&self, q: [f32; 3], k: usize) -> Vec<Neighbour> {
        let Some(k) = NonZero::new(k.min(self.len)) else { return Vec::new() };
        self.tree
            .query(&q)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute()
            .into_iter()
            .map(|r| Neighbour { index: r.item, dist_sq: r.distance })
            .collect()
    }

    /// All points within `radius` (inclusive), nearest first.
    pub fn within(&self, q: [f32; 3], radius: f32) -> Vec<Neighbour> {
        if self.len == 0 {
            return Vec::new();
        }
        self.tree
            .query(&q)
            .within::<SquaredEuclidean<f32>>(radius * radius)
            .execute()
            .into_iter()
            .map(|r| Neighbour { index: r.item, dist_sq: r.distance })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn nearest_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let pts: Vec<[f32; 3]> = (0..2000).map(|_| [rng.random(), rng.random(), rng.random()]).collect();
        let index = PointIndex::new(&pts).unwrap();
        for _ in 0..200 {
            let q: [f32; 3] = [rng.random(), rng.random(), rng.random()];
            let d2 = |p: &[f32; 3]| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>();
            let mut all: Vec<(f32, u32)> = pts.iter().enumerate().map(|(i, p)| (d2(p), i as u32)).collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0));
            assert_eq!(index.nearest(q).unwrap().dist_sq, all[0].0);
            let five: Vec<f32> = index.nearest_n(q, 5).iter().map(|n| n.dist_sq).collect();
            assert_eq!(five, all[..5].iter().map(|a| a.0).collect::<Vec<_>>());
            let r = 0.1f32;
            assert_eq!(index.within(q, r).len(), all.iter().filter(|a| a.0 <= r * r).count());
        }
    }

    #[test]
    fn flat_and_repeated_points_are_indexed() {
        // A table top (all z equal) plus many copies of one point, as receptacle surfaces
        // and welded scans give.
        let mut pts: Vec<[f32; 3]> =
            (0..100).flat_map(|i| (0..100).map(move |j| [i as f32 * 0.01, j as f32 * 0.01, 0.75])).collect();
        pts.extend(std::iter::repeat_n([0.5, 0.5, 0.75], 500));
        let index = PointIndex::new(&pts).unwrap();
        let n = index.nearest([0.503, 0.502, 0.9]).unwrap();
        assert!((n.dist_sq - (0.003f32.powi(2) + 0.002f32.powi(2) + 0.15f32.powi(2))).abs() < 1e-6);
        assert_eq!(index.within([0.5, 0.5, 0.75], 1e-4).len(), 501);
    }

    #[test]
    fn non_finite_points_are_refused() {
        assert!(PointIndex::new(&[[0.0, f32::NAN, 0.0]]).is_err());
    }
}
