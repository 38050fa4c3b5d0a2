//! The object and the scene as every grasp step reads them: signed distances right at any
//! depth, the object's normal and grasp quality, and sphere tracing onto the object.

use geom::spatial::SignedDistance;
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
}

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
        Ok(ObjectGeom { sdf: SignedDistance::new(&pos32, triangles), center, radius, min, max })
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
        match self.sdf.query_within(q, (bound * bound) as f32) {
            Some(c) => c.distance as f64,
            None => {
                let d = self.sdf.distance(q) as f64;
                if d < 0.0 {
                    d
                } else {
                    bound
                }
            }
        }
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
        if let Some(c) = self.sdf.and_then(|s| s.query_within(q, (bound * bound) as f32)) {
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
