//! Where the pipeline's bodies and hands touch a scene, as per-vertex importance for FA-QEM
//! (thesis chapter 5, "interaction regions"; `MeshView::importance`), computed before any
//! placement or walk exists, so that the collision copy `placement` reads is already finer
//! there.
//!
//! The proxy follows what the later stages do:
//! - objects are set on the receptacles' **support surfaces** (the upward-facing faces of
//!   receptacle instances within the reach band, as `placement` extracts them), and the hand
//!   that grasps them moves in the space just around those surfaces: a vertex of a support face
//!   weighs `support_importance`, and any scene vertex within `reach_m` of a support surface
//!   weighs from `support_importance` (on it) down to 1 (at `reach_m`), linearly;
//!   downward-facing vertices (furniture undersides) stay at 1, since a hand reaching for an
//!   object on top never touches them;
//! - walks end next to the receptacle (`placement` looks for standing spots up to 0.75 m
//!   from the object): a floor vertex within `approach_m` (in xy) of a support surface's
//!   footprint, but not under it, weighs `foot_importance`;
//! - everything else (walls, ceiling, far floor, furniture undersides and legs) weighs 1.
//!
//! Where regions overlap the larger weight wins. The function is pure: the mesh, the
//! receptacle instance ids and the settings in, the weights out.

use geom::spatial::TriangleBvh;
use geom::Mesh;
use serde::{Deserialize, Serialize};

/// A vertex whose area-weighted normal points within this angle of −z faces down (the
/// underside of a table top or shelf): outside the hand region. cos(60°).
const DOWNWARD_COS: f32 = 0.5;

/// The proxy's regions and weights (the `decimate` stage's params of the same names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InteractionSettings {
    /// Importance of the receptacles' support surfaces (where objects are placed and hands
    /// grasp them), the peak of the hand region; >= 1 (1 switches the hand region off).
    pub support_importance: f32,
    /// Radius of the hand region around a support surface, metres: importance falls linearly
    /// from `support_importance` on the surface to 1 at this distance (3-D, any scene vertex
    /// that does not face down: the top's edge and sides, clutter on it, a wall behind it).
    pub reach_m: f32,
    /// Importance of the floor where walks end next to a receptacle; >= 1 (1 switches the
    /// foot region off).
    pub foot_importance: f32,
    /// Floor vertices within this xy distance of a support surface's footprint (not under
    /// it) are in the foot region, metres (`placement` looks for standing spots 0.35–0.75 m
    /// from the object).
    pub approach_m: f32,
    /// A support face's normal is within this angle of +z, degrees (`placement`'s
    /// `max_tilt_deg`).
    pub support_max_tilt_deg: f32,
    /// Height band of support faces (their centroid's z, floor at 0), metres (`placement`'s
    /// reach band).
    pub support_min_height_m: f32,
    pub support_max_height_m: f32,
    /// NYU40 labels of the floor (for the foot region).
    pub floor_labels: Vec<u32>,
}

impl Default for InteractionSettings {
    fn default() -> Self {
        use items::grids::nyu40::{FLOOR, FLOOR_MAT};
        InteractionSettings {
            support_importance: 4.0,
            reach_m: 0.15,
            foot_importance: 2.0,
            approach_m: 0.75,
            support_max_tilt_deg: 15.0,
            support_min_height_m: 0.4,
            support_max_height_m: 1.6,
            floor_labels: vec![FLOOR, FLOOR_MAT],
        }
    }
}

/// Per-vertex importance and what it was made of.
#[derive(Clone, Debug, PartialEq)]
pub struct InteractionImportance {
    /// One per vertex: 1 outside the regions, > 1 inside.
    pub importance: Vec<f32>,
    /// Support faces found (upward faces of receptacles within the height band).
    pub support_faces: usize,
    /// Vertices of the hand region (importance from a support surface > 1).
    pub hand_vertices: usize,
    /// Floor vertices of the foot region.
    pub foot_vertices: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InteractionError {
    #[error("setting `{name}` = {value}: {reason}")]
    Setting { name: &'static str, value: f32, reason: &'static str },
    #[error("invalid scene mesh: {0}")]
    Mesh(#[from] geom::MeshError),
    #[error("the scene lists receptacles {0:?} but its mesh has no instance ids")]
    NoInstances(Vec<u32>),
    #[error("the scene lists receptacles but its mesh has no labels (the foot region needs the floor's)")]
    NoLabels,
}

impl InteractionSettings {
    /// Every setting finite and in range.
    pub fn check(&self) -> Result<(), InteractionError> {
        let err = |name, value, reason| Err(InteractionError::Setting { name, value, reason });
        for (name, v) in [("support_importance", self.support_importance), ("foot_importance", self.foot_importance)] {
            if !(v.is_finite() && v >= 1.0) {
                return err(name, v, "must be finite and >= 1 (1: no extra weight)");
            }
        }
        for (name, v) in [("reach_m", self.reach_m), ("approach_m", self.approach_m)] {
            if !(v.is_finite() && v > 0.0) {
                return err(name, v, "must be finite and > 0");
            }
        }
        if !(self.support_max_tilt_deg.is_finite() && (0.0..90.0).contains(&self.support_max_tilt_deg)) {
            return err("support_max_tilt_deg", self.support_max_tilt_deg, "must be in [0, 90)");
        }
        if !(self.support_min_height_m.is_finite() && self.support_max_height_m.is_finite()) {
            return err("support_min_height_m", self.support_min_height_m, "the height band must be finite");
        }
        if self.support_min_height_m > self.support_max_height_m {
            return err("support_max_height_m", self.support_max_height_m, "must be >= support_min_height_m");
        }
        Ok(())
    }
}

/// The support faces of `mesh`: triangles whose three vertices belong to one instance of
/// `receptacles`, facing up within the tilt, with their centroid in the height band.
pub fn support_faces(mesh: &Mesh, receptacles: &[u32], s: &InteractionSettings) -> Vec<[u32; 3]> {
    let Some(inst) = &mesh.instances else { return Vec::new() };
    let cos = s.support_max_tilt_deg.to_radians().cos();
    mesh.triangles
        .iter()
        .filter(|t| {
            let i = inst[t[0] as usize];
            if !receptacles.contains(&i) || inst[t[1] as usize] != i || inst[t[2] as usize] != i {
                return false;
            }
            let [a, b, c] = t.map(|k| glam::Vec3::from(mesh.positions[k as usize]));
            let n = (b - a).cross(c - a);
            let len = n.length();
            let z = (a.z + b.z + c.z) / 3.0;
            len > 1e-12 && n.z / len >= cos && z >= s.support_min_height_m && z <= s.support_max_height_m
        })
        .copied()
        .collect()
}

/// Per-vertex importance of `mesh` from its receptacles (instance ids) by the proxy above.
/// A scene without receptacles, or whose receptacles have no support face, is 1 everywhere.
pub fn interaction_importance(
    mesh: &Mesh,
    receptacles: &[u32],
    s: &InteractionSettings,
) -> Result<InteractionImportance, InteractionError> {
    s.check()?;
    mesh.validate()?;
    let n = mesh.positions.len();
    let mut out =
        InteractionImportance { importance: vec![1.0; n], support_faces: 0, hand_vertices: 0, foot_vertices: 0 };
    if receptacles.is_empty() {
        return Ok(out);
    }
    if mesh.instances.is_none() {
        return Err(InteractionError::NoInstances(receptacles.to_vec()));
    }
    let labels = mesh.labels.as_ref().ok_or(InteractionError::NoLabels)?;
    let support = support_faces(mesh, receptacles, s);
    out.support_faces = support.len();
    if support.is_empty() {
        return Ok(out);
    }

    // Hand region: 3-D distance to the support surface, vertices that do not face down.
    let surface = TriangleBvh::new(&mesh.positions, &support);
    let normals = mesh.compute_normals();
    let on_support = {
        let mut v = vec![false; n];
        for &i in support.iter().flatten() {
            v[i as usize] = true;
        }
        v
    };
    let rise = s.support_importance - 1.0;
    let reach_sq = s.reach_m * s.reach_m;
    if rise > 0.0 {
        for (v, p) in mesh.positions.iter().enumerate() {
            let w = if on_support[v] {
                s.support_importance
            } else if normals[v][2] <= -DOWNWARD_COS {
                continue;
            } else if let Some(c) = surface.closest_within(*p, reach_sq) {
                1.0 + rise * (1.0 - c.dist_sq.sqrt() / s.reach_m).max(0.0)
            } else {
                continue;
            };
            if w > 1.0 {
                out.importance[v] = w;
                out.hand_vertices += 1;
            }
        }
    }

    // Foot region: floor vertices near (xy) the footprint of the support surfaces, not under it.
    if s.foot_importance > 1.0 {
        let flat: Vec<[f32; 3]> = mesh.positions.iter().map(|p| [p[0], p[1], 0.0]).collect();
        let footprint = TriangleBvh::new(&flat, &support);
        let approach_sq = s.approach_m * s.approach_m;
        // A floor vertex closer than this to the footprint counts as under it.
        let under_sq = 1e-6;
        for (v, q) in flat.iter().enumerate() {
            if !s.floor_labels.contains(&labels[v]) {
                continue;
            }
            if footprint.closest_within(*q, approach_sq).is_some_and(|c| c.dist_sq > under_sq) {
                out.foot_vertices += 1;
                out.importance[v] = out.importance[v].max(s.foot_importance);
            }
        }
    }
    Ok(out)
}

/// The faces of `triangles` inside the interaction region: all three vertices weigh more than 1.
pub fn region_faces(triangles: &[[u32; 3]], importance: &[f32]) -> Vec<bool> {
    triangles.iter().map(|t| t.iter().all(|&i| importance[i as usize] > 1.0)).collect()
}

/// One-sided error of a region: distances from area-uniform samples of the original mesh's
/// faces in the region to the decimated surface, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegionError {
    pub samples: usize,
    /// Area of the region's faces, m².
    pub area_m2: f64,
    pub mean: f64,
    pub p95: f64,
    pub max: f64,
}

/// Measures the faces of `triangles` (over `positions`) where `faces` holds against `to`:
/// `samples` points drawn area-uniformly (seeded ChaCha8), each at its exact closest point on
/// `to`'s triangles. `None` when the region has no area or `to` no triangle.
pub fn region_error(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    faces: &[bool],
    to: &TriangleBvh,
    samples: usize,
    seed: u64,
) -> Option<RegionError> {
    use rand::{Rng, SeedableRng};
    use rayon::prelude::*;
    let corner = |t: &[u32; 3]| t.map(|i| glam::DVec3::from(positions[i as usize].map(f64::from)));
    let mut chosen = Vec::new();
    let mut cumulative = Vec::new();
    let mut total = 0.0;
    for (t, _) in triangles.iter().zip(faces).filter(|(_, &f)| f) {
        let [a, b, c] = corner(t);
        let area = 0.5 * (b - a).cross(c - a).length();
        if area > 0.0 {
            total += area;
            chosen.push(*t);
            cumulative.push(total);
        }
    }
    if total <= 0.0 || samples == 0 || to.triangle_count() == 0 {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let points: Vec<[f32; 3]> = (0..samples)
        .map(|_| {
            let r = rng.random::<f64>() * total;
            let k = cumulative.partition_point(|&c| c < r).min(chosen.len() - 1);
            let [a, b, c] = corner(&chosen[k]);
            let (u, v): (f64, f64) = (rng.random(), rng.random());
            let su = u.sqrt();
            let p = a * (1.0 - su) + b * (su * (1.0 - v)) + c * (su * v);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    let mut d: Vec<f64> = points.par_iter().map(|&p| f64::from(to.distance(p))).collect();
    d.sort_by(f64::total_cmp);
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let p95 = d[((d.len() - 1) as f64 * 0.95).round() as usize];
    Some(RegionError { samples, area_m2: total, mean, p95, max: d[d.len() - 1] })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use geom::shapes::{cuboid, grid};
    use items::grids::nyu40;

    fn add(m: &mut Mesh, part: Mesh, label: u32, inst: u32) {
        let k = part.positions.len();
        let mut part = part;
        part.labels = Some(vec![label; k]);
        part.instances = Some(vec![inst; k]);
        m.append(&part);
    }

    /// A 4 m × 3 m room, 2.5 m high: floor (5 cm grid), a wall along y = 3, a ceiling, and a
    /// table (instance 1): a finely tessellated top at 0.75 m over x 1–2, y 1–1.8, the slab
    /// under it (0.70–0.74 m) and four legs set in by 5 cm; a chair (instance 2, not a receptacle) in the far corner.
    pub(crate) fn room() -> Mesh {
        let mut m = grid(4.0, 3.0, 0.0, 80, 60);
        let n = m.positions.len();
        m.labels = Some(vec![nyu40::FLOOR; n]);
        m.instances = Some(vec![0; n]);
        let mut wall = grid(4.0, 2.5, 0.0, 40, 25);
        for p in &mut wall.positions {
            *p = [p[0], 3.0, p[1]];
        }
        add(&mut m, wall, nyu40::WALL, 3);
        let mut ceiling = grid(4.0, 3.0, 2.5, 40, 30);
        for t in &mut ceiling.triangles {
            t.swap(1, 2);
        }
        add(&mut m, ceiling, nyu40::CEILING, 4);
        let mut top = grid(1.0, 0.8, 0.75, 40, 32);
        for p in &mut top.positions {
            p[0] += 1.0;
            p[1] += 1.0;
        }
        add(&mut m, top, nyu40::TABLE, 1);
        add(&mut m, cuboid([1.0, 1.0, 0.70], [2.0, 1.8, 0.74]), nyu40::TABLE, 1);
        for (x, y) in [(1.05, 1.05), (1.9, 1.05), (1.05, 1.7), (1.9, 1.7)] {
            add(&mut m, cuboid([x, y, 0.0], [x + 0.05, y + 0.05, 0.70]), nyu40::TABLE, 1);
        }
        add(&mut m, cuboid([3.3, 0.2, 0.0], [3.7, 0.6, 0.45]), 5, 2);
        m
    }

    fn at(m: &Mesh, w: &[f32], pred: impl Fn(&[f32; 3], u32) -> bool) -> Vec<f32> {
        let labels = m.labels.as_ref().unwrap();
        m.positions.iter().zip(labels).zip(w).filter(|((p, &l), _)| pred(p, l)).map(|(_, &w)| w).collect()
    }

    #[test]
    fn table_top_high_floor_next_to_it_feet_elsewhere_one() {
        let m = room();
        let s = InteractionSettings::default();
        let r = interaction_importance(&m, &[1], &s).unwrap();
        let w = &r.importance;
        assert_eq!(r.support_faces, 2 * 40 * 32 + 2 + 4 * 2, "the top grid, the slab's top and the legs' tops");
        let top = at(&m, w, |p, l| l == nyu40::TABLE && p[2] >= 0.749);
        assert!(!top.is_empty() && top.iter().all(|&v| v == 4.0), "table top: {top:?}");
        let ceiling = at(&m, w, |_, l| l == nyu40::CEILING);
        assert!(ceiling.iter().all(|&v| v == 1.0), "ceiling");
        let wall = at(&m, w, |_, l| l == nyu40::WALL);
        assert!(wall.iter().all(|&v| v == 1.0), "wall (1.2 m behind the table)");
        // The slab's underside (z = 0.70, facing down, 4 cm under the top) stays at 1, and so
        // do the legs' feet.
        let under = at(&m, w, |p, l| l == nyu40::TABLE && (p[2] - 0.70).abs() < 1e-4 && (p[0] == 1.0 || p[0] == 2.0));
        assert_eq!(under, vec![1.0; 4], "the underside's corners");
        let feet = at(&m, w, |p, l| l == nyu40::TABLE && p[2] == 0.0);
        assert_eq!(feet, vec![1.0; 16], "the legs' feet");
        // Floor beside the table: foot weight; under it and far away: 1.
        let near = at(&m, w, |p, l| l == nyu40::FLOOR && p[0] > 2.1 && p[0] < 2.6 && p[1] > 1.1 && p[1] < 1.7);
        assert!(!near.is_empty() && near.iter().all(|&v| v == 2.0), "floor beside the table: {near:?}");
        let below = at(&m, w, |p, l| l == nyu40::FLOOR && p[0] > 1.1 && p[0] < 1.9 && p[1] > 1.1 && p[1] < 1.7);
        assert!(!below.is_empty() && below.iter().all(|&v| v == 1.0), "floor under the table");
        let far = at(&m, w, |p, l| l == nyu40::FLOOR && p[0] > 3.0 && p[1] < 0.2);
        assert!(!far.is_empty() && far.iter().all(|&v| v == 1.0), "far floor");
        assert!(r.foot_vertices > 0 && r.hand_vertices > top.len() / 2);
    }

    #[test]
    fn the_hand_region_falls_off_with_distance() {
        let mut m = room();
        // A vertical board standing across the table top, 0.3 m high.
        const OTHERPROP: u32 = 40;
        let mut board = grid(1.0, 0.3, 0.0, 20, 30);
        for p in &mut board.positions {
            *p = [p[0] + 1.0, 1.4, p[1] + 0.75];
        }
        add(&mut m, board, OTHERPROP, 5);
        let r = interaction_importance(&m, &[1], &InteractionSettings::default()).unwrap();
        let labels = m.labels.as_ref().unwrap();
        let mut by_height: Vec<(f32, f32)> = (0..m.positions.len())
            .filter(|&v| labels[v] == OTHERPROP && (m.positions[v][0] - 1.5).abs() < 0.01)
            .map(|v| (m.positions[v][2] - 0.75, r.importance[v]))
            .collect();
        by_height.sort_by(|a, b| a.0.total_cmp(&b.0));
        for pair in by_height.windows(2) {
            assert!(pair[1].1 <= pair[0].1, "importance falls with height: {by_height:?}");
        }
        for &(h, w) in &by_height {
            let want = if h >= 0.15 { 1.0 } else { 1.0 + 3.0 * (1.0 - h / 0.15) };
            assert!((w - want).abs() < 1e-3, "{h} m above the top: {w}, want {want}");
        }
    }

    #[test]
    fn no_receptacles_or_no_support_is_one_everywhere() {
        let m = room();
        let s = InteractionSettings::default();
        let r = interaction_importance(&m, &[], &s).unwrap();
        assert!(r.importance.iter().all(|&v| v == 1.0));
        // The chair is not a receptacle, and with a support band above the table nothing is one.
        let high = InteractionSettings { support_min_height_m: 1.0, ..s };
        let r = interaction_importance(&m, &[1], &high).unwrap();
        assert_eq!(r.support_faces, 0);
        assert!(r.importance.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn bad_input_is_an_error() {
        let m = room();
        let s = InteractionSettings::default();
        for bad in [
            InteractionSettings { support_importance: 0.5, ..s.clone() },
            InteractionSettings { foot_importance: f32::NAN, ..s.clone() },
            InteractionSettings { reach_m: 0.0, ..s.clone() },
            InteractionSettings { approach_m: -1.0, ..s.clone() },
            InteractionSettings { support_max_tilt_deg: 90.0, ..s.clone() },
            InteractionSettings { support_min_height_m: 2.0, ..s.clone() },
        ] {
            assert!(matches!(interaction_importance(&m, &[1], &bad), Err(InteractionError::Setting { .. })), "{bad:?}");
        }
        let mut no_inst = m.clone();
        no_inst.instances = None;
        assert_eq!(interaction_importance(&no_inst, &[1], &s), Err(InteractionError::NoInstances(vec![1])));
        let mut broken = m.clone();
        broken.triangles.push([0, 1, u32::MAX]);
        assert!(matches!(interaction_importance(&broken, &[1], &s), Err(InteractionError::Mesh(_))));
    }
}
