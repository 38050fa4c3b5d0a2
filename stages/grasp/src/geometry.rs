//! The object and the scene as every grasp step reads them: signed distances right at any
//! depth, the object's normal and grasp quality, and sphere tracing onto the object.

use geom::spatial::{LazyDistanceBound, SdfGrid, SignedDistance};
use glam::{DMat3, DVec3};

use crate::quality::{Contact, QualitySettings};

/// The object in the scene frame (z up).
pub struct ObjectGeom {
    pub sdf: SignedDistance,
    pub center: DVec3,
    /// Bounding-sphere radius about `center`.
    pub radius: f64,
    pub min: DVec3,
    pub max: DVec3,
    /// Exact signed distances at the nodes of a coarse grid over the box grown by
    /// [`FAR_MARGIN_M`], for a closed mesh only (see [`SdfGrid::interval`]). A query whose
    /// nearest node proves it farther than its bound, or on a known side, skips the tree
    /// search: the grasp's queries are mostly of hand vertices centimetres from the object,
    /// and only those within the bound need the exact value. Results are the same as
    /// without it.
    far: Option<SdfGrid>,
}

/// How far beyond the object's box the far-field grid reaches, m.
const FAR_MARGIN_M: f64 = 0.03;
/// Nodes along the grid's longest side (its spacing is at least 4 mm).
const FAR_NODES: f64 = 20.0;

impl ObjectGeom {
    /// From object-frame vertices and triangles and the placement (translation, yaw about z).
    pub fn placed(
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        translation: [f32; 3],
        yaw: f32,
    ) -> anyhow::Result<ObjectGeom> {
        anyhow::ensure!(!triangles.is_empty(), "the object mesh has no triangles");
        let r = DMat3::from_rotation_z(yaw as f64);
        let t = DVec3::new(translation[0] as f64, translation[1] as f64, translation[2] as f64);
        let world: Vec<DVec3> =
            positions.iter().map(|p| r * DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64) + t).collect();
        let (mut min, mut max) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for p in &world {
            min = min.min(*p);
            max = max.max(*p);
        }
        anyhow::ensure!(min.is_finite() && max.is_finite(), "the object mesh has non-finite vertices");
        let center = 0.5 * (min + max);
        let radius = world.iter().map(|p| p.distance(center)).fold(0.0, f64::max);
        let pos32: Vec<[f32; 3]> = world.iter().map(|p| p.as_vec3().to_array()).collect();
        let sdf = SignedDistance::new(&pos32, triangles);
        let far = geom::mesh::topology(&pos32, triangles).watertight().then(|| {
            let (lo, hi) = (min - FAR_MARGIN_M, max + FAR_MARGIN_M);
            let spacing = ((hi - lo).max_element() / FAR_NODES).max(0.004);
            SdfGrid::new(&sdf, lo.as_vec3().to_array(), hi.as_vec3().to_array(), spacing as f32)
        });
        Ok(ObjectGeom { sdf, center, radius, min, max, far })
    }

    /// Signed distance (negative inside), right at any depth. Within `bound` of the surface it
    /// is the exact signed distance; a point farther than `bound` from the surface is outside
    /// (`bound`) or inside (the exact negative distance of an unbounded query, so at least
    /// `bound` deep and with a gradient for the solver). Points outside the box grown by
    /// `bound` are outside without a query. The sign is that of the angle-weighted
    /// pseudo-normal at the closest point: exact for a watertight mesh; for an open scan, the
    /// side of the nearest surface.
    pub fn distance(&self, p: DVec3, bound: f64) -> f64 {
        if (p - self.max).max_element() > bound || (self.min - p).max_element() > bound {
            return bound;
        }
        let q = p.as_vec3().to_array();
        // The exact distance lies in [lo, hi].
        let (lo, hi) = self.far.as_ref().map_or((f64::NEG_INFINITY, f64::INFINITY), |g| g.interval(q));
        if lo > bound {
            return bound;
        }
        match self.sdf.query_within(q, (bound * bound) as f32) {
            Some(c) => c.distance as f64,
            None if lo > 0.0 => bound,
            None => {
                // Farther than `bound`: inside (exact depth wanted) or outside. The surface
                // is within max(|lo|, |hi|), so the search can be bounded by it.
                let reach = lo.abs().max(hi.abs());
                let d = match self.sdf.query_within(q, (reach * reach).min(f32::MAX as f64) as f32) {
                    Some(c) => c.distance as f64,
                    None => self.sdf.distance(q) as f64,
                };
                if d < 0.0 {
                    d
                } else {
                    bound
                }
            }
        }
    }

    /// Whether the far-field grid is in use (the mesh is closed).
    pub fn has_far_field(&self) -> bool {
        self.far.is_some()
    }

    /// The Ferrari–Canny ε of `contacts` on this object (`crate::quality`), torques about the
    /// box centre scaled by the bounding radius.
    pub fn epsilon(&self, contacts: &[Contact]) -> f64 {
        crate::quality::epsilon(contacts, self.center, self.radius, &QualitySettings::default())
    }

    /// Outward normal by central differences of the signed distance.
    pub fn normal(&self, p: DVec3) -> DVec3 {
        let h = 1e-3;
        let d = |q: DVec3| self.sdf.distance(q.as_vec3().to_array()) as f64;
        DVec3::new(
            d(p + DVec3::X * h) - d(p - DVec3::X * h),
            d(p + DVec3::Y * h) - d(p - DVec3::Y * h),
            d(p + DVec3::Z * h) - d(p - DVec3::Z * h),
        )
        .normalize_or_zero()
    }
}

/// The scene as the grasp sees it (z up, floor at its height field).
pub struct SceneGeom<'a> {
    /// Voxel occupancy (the filter's definition of scene penetration).
    pub occupied: &'a (dyn Fn([f32; 3]) -> bool + Sync),
    /// Floor height under (x, y).
    pub floor: &'a (dyn Fn(f32, f32) -> Option<f32> + Sync),
    /// Exact signed distance of the occupying geometry near the object (no floor), for the
    /// solver's smooth penetration term.
    pub sdf: Option<&'a SignedDistance>,
    /// Lower bounds of the distance to `sdf`'s mesh (made for that mesh), which settle most
    /// bounded queries of points far from the furniture without a tree search. Results are
    /// the same as without it.
    pub far: Option<&'a LazyDistanceBound>,
}

impl SceneGeom<'_> {
    /// Signed distance to the occupying scene geometry, right at any depth. Within `bound` of
    /// a surface of the local scene it is that surface's exact signed distance (sign from its
    /// pseudo-normal); farther than `bound` from every surface, the inside test is the
    /// occupancy grid with its fill below (the filter's definition of being in the scene): an
    /// occupied point reads as inside, at least `bound` deep (the exact distance to the nearest
    /// surface when there is a local scene, `bound` otherwise), any other point as `bound`.
    pub fn distance(&self, p: DVec3, bound: f64) -> f64 {
        let q = p.as_vec3().to_array();
        let proven_far = match (self.sdf, self.far) {
            (Some(s), Some(f)) => f.farther_than(s.bvh(), q, bound),
            _ => false,
        };
        if let Some(c) = self.sdf.filter(|_| !proven_far).and_then(|s| s.query_within(q, (bound * bound) as f32)) {
            return c.distance as f64;
        }
        if !(self.occupied)(q) {
            return bound;
        }
        let depth = self.sdf.and_then(|s| s.query(q)).map_or(bound, |c| (c.distance.abs() as f64).max(bound));
        -depth
    }
}

/// Sphere-traces from `from` toward `to` on the object's distance; the first surface point.
pub fn trace(object: &ObjectGeom, from: DVec3, to: DVec3) -> Option<DVec3> {
    let dir = (to - from).normalize();
    let len = from.distance(to);
    let mut t = 0.0;
    for _ in 0..128 {
        let p = from + dir * t;
        let d = object.sdf.distance(p.as_vec3().to_array()) as f64;
        if d < 5e-4 {
            return Some(p);
        }
        t += d.max(2e-4);
        if t > len {
            return None;
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The far-field grid changes no answer: the same object without it gives bit-identical
    /// distances at every bound the grasp uses, inside, near and far from the surface.
    #[test]
    fn the_far_field_grid_changes_no_distance() {
        let cup = geom::shapes::uv_sphere(0.04, 12, 18);
        let mut box_ = geom::shapes::cuboid([-0.05, -0.02, 0.0], [0.05, 0.02, 0.03]);
        box_.append(&geom::shapes::cuboid([0.06, -0.01, 0.0], [0.08, 0.01, 0.12]));
        for (mesh, at) in [(cup, [1.5f32, 2.0, 0.8]), (box_, [3.0, -1.0, 0.75])] {
            let fast = ObjectGeom::placed(&mesh.positions, &mesh.triangles, at, 0.7).unwrap();
            assert!(fast.has_far_field(), "a closed mesh gets the grid");
            let mut slow = ObjectGeom::placed(&mesh.positions, &mesh.triangles, at, 0.7).unwrap();
            slow.far = None;
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let (lo, hi) = (fast.min - 0.06, fast.max + 0.06);
            let mut skipped = 0;
            for _ in 0..6000 {
                let p = DVec3::new(
                    rng.random_range(lo.x..hi.x),
                    rng.random_range(lo.y..hi.y),
                    rng.random_range(lo.z..hi.z),
                );
                for bound in [0.0011, 0.005, 0.03, 0.05] {
                    let (a, b) = (fast.distance(p, bound), slow.distance(p, bound));
                    assert_eq!(a.to_bits(), b.to_bits(), "{p} bound {bound}: {a} vs {b}");
                }
                let q = p.as_vec3().to_array();
                if fast.far.as_ref().unwrap().interval(q).0 > 0.0011 {
                    skipped += 1;
                }
            }
            // Most points of this sample are answered by the grid at the closing bound.
            assert!(skipped > 3000, "{skipped}");
        }
    }

    /// The scene's distance bounds change no answer: with and without them, the distances at
    /// every bound the grasp asks the scene are bit-identical, near the furniture, inside its
    /// occupied fill and far from it, and the bounds do settle most of the far points.
    #[test]
    fn the_scene_distance_bounds_change_no_distance() {
        // A table top on four legs and a seat, as open furniture scans are.
        let mut mesh = geom::shapes::cuboid([1.0, 2.0, 0.72], [2.2, 2.8, 0.75]);
        for (x, y) in [(1.05, 2.05), (2.1, 2.05), (1.05, 2.7), (2.1, 2.7)] {
            mesh.append(&geom::shapes::cuboid([x, y, 0.0], [x + 0.05, y + 0.05, 0.72]));
        }
        mesh.append(&geom::shapes::cuboid([0.4, 2.1, 0.0], [0.8, 2.5, 0.45]));
        let sdf = SignedDistance::new(&mesh.positions, &mesh.triangles);
        let far = LazyDistanceBound::new(sdf.bvh(), [0.2, 1.2, -0.05], [2.6, 3.6, 2.45], 0.02, 0.1);
        // The filter's fill: under the table top and in the seat.
        let occupied = |q: [f32; 3]| {
            (q[0] > 1.0 && q[0] < 2.2 && q[1] > 2.0 && q[1] < 2.8 && q[2] < 0.75)
                || (q[0] > 0.4 && q[0] < 0.8 && q[1] > 2.1 && q[1] < 2.5 && q[2] < 0.45)
        };
        let floor = |_: f32, _: f32| Some(0.0f32);
        let with = SceneGeom { occupied: &occupied, floor: &floor, sdf: Some(&sdf), far: Some(&far) };
        let without = SceneGeom { occupied: &occupied, floor: &floor, sdf: Some(&sdf), far: None };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let (mut proven, mut far_points) = (0, 0);
        for _ in 0..20000 {
            let p = DVec3::new(rng.random_range(0.0..2.8), rng.random_range(1.0..3.8), rng.random_range(-0.1..2.0));
            for bound in [0.011, 0.02, 0.025, 0.03, 0.05] {
                let (a, b) = (with.distance(p, bound), without.distance(p, bound));
                assert_eq!(a.to_bits(), b.to_bits(), "{p} bound {bound}: {a} vs {b}");
            }
            let q = p.as_vec3().to_array();
            let in_grid = (0.2..=2.6).contains(&p.x) && (1.2..=3.6).contains(&p.y) && (-0.05..=2.45).contains(&p.z);
            if in_grid && sdf.bvh().distance(q) > 0.1 {
                far_points += 1;
                if far.lower_bound(sdf.bvh(), q) > 0.05 {
                    proven += 1;
                }
            }
        }
        // Every point 10 cm from the furniture and inside the grid is proven beyond the
        // largest bound (10 - 2 x 1.74 - 0.01 cm > 5 cm).
        assert!(far_points > 10000 && proven == far_points, "{proven} of {far_points}");
    }

    /// An open mesh (a box without its top) gets no grid: its sign can flip off the surface.
    #[test]
    fn an_open_mesh_has_no_far_field() {
        let mut m = geom::shapes::cuboid([0.0; 3], [0.1, 0.1, 0.1]);
        let top: Vec<usize> = (0..m.triangles.len())
            .filter(|&t| m.triangles[t].iter().all(|&i| m.positions[i as usize][2] > 0.05))
            .collect();
        assert!(!top.is_empty());
        for t in top.into_iter().rev() {
            m.triangles.remove(t);
        }
        let o = ObjectGeom::placed(&m.positions, &m.triangles, [0.0; 3], 0.0).unwrap();
        assert!(!o.has_far_field());
    }
}
