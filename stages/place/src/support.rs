//! Receptacle top surfaces and object placement (thesis 4.2.3).
//!
//! A receptacle's top surface is its upward-facing triangles within a height band. Candidate
//! support points are drawn from that surface; a KD-tree (kiddo) over the surface points finds
//! the surface under the object's footprint, and the object is set at the highest surface
//! point there, resting on its lowest points. A candidate is kept when the object does not
//! intersect the scene (exact signed distance at its vertices), keeps a margin from the
//! surface edge, has free space above it (the support is the highest surface over its
//! footprint: no lower shelf board under another), and is reachable: its height is within the
//! reach band and there is free floor next to the receptacle where a person can stand.

use geom::spatial::{PointIndex, SignedDistance, TriangleBvh};
use geom::Mesh;
use rand::Rng;
use serde::{Deserialize, Serialize};

use items::grids::FloorHeight;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlacementSettings {
    /// A top-surface triangle's normal is within this angle of +z, degrees.
    pub max_tilt_deg: f32,
    /// Reach band of the support height above the floor, metres.
    pub min_height_m: f32,
    pub max_height_m: f32,
    /// Free surface kept around the object's footprint, metres.
    pub edge_margin_m: f32,
    /// Smallest distance from the object to scene geometry other than its support, metres.
    pub clearance_m: f32,
    /// Largest penetration of the support surface tolerated at any object vertex, metres.
    pub max_penetration_m: f32,
    /// Gap between the object's lowest point and the support, metres.
    pub rest_gap_m: f32,
    /// Free space required above the object, metres: the occupancy grid (the filter's
    /// definition of being in the scene) is empty over the object's footprint from a voxel
    /// above its top to this height above it (0 turns the check off). With the grid's fill
    /// below, every voxel under a shelf board is occupied, so an object on a lower board of
    /// a bookcase sits inside the scene and no hand reaching it passes the filter: on the
    /// `mogras` preset, 508 of 1991 aligned walks ended at such objects and 17 of them were
    /// accepted. 25 cm is a hand over the object with room for its approach.
    pub headroom_m: f32,
    /// Standing spots are looked for at these distances from the object (xy), metres.
    pub stand_min_m: f32,
    pub stand_max_m: f32,
    /// Radius of the body column that must be free at a standing spot, metres.
    pub stand_radius_m: f32,
    /// Height of that column above the floor, metres.
    pub stand_height_m: f32,
    /// Candidates tried per placement.
    pub attempts: usize,
}

impl Default for PlacementSettings {
    fn default() -> Self {
        PlacementSettings {
            max_tilt_deg: 15.0,
            min_height_m: 0.4,
            max_height_m: 1.6,
            edge_margin_m: 0.03,
            clearance_m: 0.01,
            max_penetration_m: 0.002,
            rest_gap_m: 0.001,
            headroom_m: 0.25,
            stand_min_m: 0.35,
            stand_max_m: 0.75,
            stand_radius_m: 0.18,
            stand_height_m: 1.6,
            attempts: 200,
        }
    }
}

/// The upward-facing top surface of one receptacle instance.
pub struct TopSurface {
    pub instance: u32,
    /// Centroids of the top triangles (area-weighted sampling uses `areas`).
    pub points: Vec<[f32; 3]>,
    pub areas: Vec<f32>,
    /// The same points with z = 0, for xy neighbour queries.
    index: PointIndex,
    /// Typical spacing of the points (for support checks), metres.
    pub spacing: f32,
}

/// Extracts the top surface of `instance` (triangles whose three vertices belong to it).
pub fn top_surface(scene: &Mesh, instance: u32, s: &PlacementSettings) -> Option<TopSurface> {
    let inst = scene.instances.as_ref()?;
    let cos = s.max_tilt_deg.to_radians().cos();
    let mut points = Vec::new();
    let mut areas = Vec::new();
    for t in &scene.triangles {
        if !t.iter().all(|&i| inst[i as usize] == instance) {
            continue;
        }
        let [a, b, c] = t.map(|i| glam::Vec3::from(scene.positions[i as usize]));
        let n = (b - a).cross(c - a);
        let area2 = n.length();
        if area2 <= 1e-12 || n.z / area2 < cos {
            continue;
        }
        let m = (a + b + c) / 3.0;
        if m.z < s.min_height_m || m.z > s.max_height_m {
            continue;
        }
        // Large triangles are split into a few samples so support checks see their extent.
        let subdiv = ((area2 * 0.5).sqrt() / 0.02).ceil().clamp(1.0, 16.0) as usize;
        for u in 0..subdiv {
            for v in 0..subdiv - u {
                let (fu, fv) = ((u as f32 + 1.0 / 3.0) / subdiv as f32, (v as f32 + 1.0 / 3.0) / subdiv as f32);
                let p = a + (b - a) * fu + (c - a) * fv;
                points.push(p.to_array());
                areas.push(area2 * 0.5 / ((subdiv * (subdiv + 1) / 2) as f32));
            }
        }
    }
    if points.is_empty() {
        return None;
    }
    let flat: Vec<[f32; 3]> = points.iter().map(|p| [p[0], p[1], 0.0]).collect();
    let index = PointIndex::new(&flat).ok()?;
    let mean_area = areas.iter().sum::<f32>() / areas.len() as f32;
    Some(TopSurface { instance, points, areas, index, spacing: mean_area.sqrt().max(0.005) })
}

impl TopSurface {
    /// The highest surface point within `radius` (xy) of (x, y), if any.
    pub fn support_under(&self, x: f32, y: f32, radius: f32) -> Option<f32> {
        let near = self.index.within([x, y, 0.0], radius);
        near.iter()
            .map(|n| self.points[n.index as usize][2])
            .fold(None, |m: Option<f32>, z| Some(m.map_or(z, |m| m.max(z))))
    }

    /// Whether the surface continues at (x, y) at height `z` (within a tolerance).
    fn supported_at(&self, x: f32, y: f32, z: f32) -> bool {
        let r = self.spacing * 1.5 + 0.01;
        self.index.within([x, y, 0.0], r).iter().any(|n| (self.points[n.index as usize][2] - z).abs() < 0.02)
    }

    /// Distance from (x, y) to the surface's edge, probed on rings (0.01 m steps, ≤ `max`).
    fn edge_distance(&self, x: f32, y: f32, z: f32, max: f32) -> f32 {
        let mut r = 0.0;
        while r < max {
            let next = r + 0.01;
            let ok = (0..16).all(|k| {
                let a = k as f32 * std::f32::consts::TAU / 16.0;
                self.supported_at(x + next * a.cos(), y + next * a.sin(), z)
            });
            if !ok {
                break;
            }
            r = next;
        }
        r
    }
}

/// An object mesh in its own frame, with what placement needs.
pub struct PlacedObjectShape<'a> {
    pub mesh: &'a Mesh,
    /// Radius of the footprint in xy about the object's xy origin.
    pub radius: f32,
    pub min_z: f32,
    pub max_z: f32,
}

impl<'a> PlacedObjectShape<'a> {
    pub fn new(mesh: &'a Mesh) -> Self {
        let radius = mesh.positions.iter().map(|p| p[0].hypot(p[1])).fold(0.0, f32::max);
        let min_z = mesh.positions.iter().map(|p| p[2]).fold(f32::INFINITY, f32::min);
        let max_z = mesh.positions.iter().map(|p| p[2]).fold(f32::NEG_INFINITY, f32::max);
        PlacedObjectShape { mesh, radius, min_z, max_z }
    }
}

/// A valid placement: the object's pose in the scene and its audit figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    pub instance: u32,
    /// Object origin in the scene frame.
    pub translation: [f32; 3],
    /// Rotation about +z, radians.
    pub yaw: f32,
    /// Support height above the floor, metres.
    pub surface_height_m: f32,
    /// Smallest distance to scene geometry other than the support, metres (infinite when
    /// the scene has no other geometry).
    pub clearance_m: f32,
    /// Free surface between the footprint and the surface edge, metres.
    pub edge_margin_m: f32,
    /// Standing spots found next to the receptacle.
    pub stand_spots: usize,
    /// One standing spot (xy) a person can use.
    pub stand_xy: [f32; 2],
    pub attempts: usize,
}

impl Placement {
    /// The object's vertices placed in the scene.
    pub fn transform(&self, p: [f32; 3]) -> [f32; 3] {
        let (s, c) = self.yaw.sin_cos();
        [
            c * p[0] - s * p[1] + self.translation[0],
            s * p[0] + c * p[1] + self.translation[1],
            p[2] + self.translation[2],
        ]
    }
}

/// Why no placement was found: the check that rejected the most candidates.
#[derive(Debug, Clone, Default)]
pub struct Rejections {
    pub edge: usize,
    pub collision: usize,
    pub clearance: usize,
    pub no_stand: usize,
    pub no_support: usize,
    pub covered: usize,
}

impl Rejections {
    pub fn reason(&self) -> String {
        let mut v = [
            (self.edge, "too close to the surface edge"),
            (self.collision, "intersects the scene"),
            (self.clearance, "too close to other geometry"),
            (self.no_stand, "no free floor to stand on"),
            (self.no_support, "no surface under the object"),
            (self.covered, "no free space above the object"),
        ];
        v.sort_by_key(|r| std::cmp::Reverse(r.0));
        format!("no valid placement: {} ({} candidates), then {} ({})", v[0].1, v[0].0, v[1].1, v[1].0)
    }
}

/// The scene queries placement uses.
pub struct SceneQueries<'a> {
    pub scene: &'a Mesh,
    /// Signed distance to those triangles.
    pub sdf: &'a SignedDistance,
    /// Whether a point is in an occupied voxel.
    pub occupied: &'a (dyn Fn([f32; 3]) -> bool + Sync),
    /// Edge of an occupancy voxel, metres.
    pub voxel: f32,
    pub floor: &'a FloorHeight,
}

/// Samples one valid placement of `object` on `top`.
/// `others` holds the occupying triangles that are not the support (for the clearance).
pub fn place(
    q: &SceneQueries,
    top: &TopSurface,
    others: &TriangleBvh,
    object: &PlacedObjectShape,
    s: &PlacementSettings,
    rng: &mut impl Rng,
) -> Result<Placement, Rejections> {
    let mut rej = Rejections::default();
    let total_area: f32 = top.areas.iter().sum();
    for attempt in 1..=s.attempts.max(1) {
        // Area-weighted choice of a surface point, and a yaw.
        let mut pick = rng.random::<f32>() * total_area;
        let mut k = 0;
        while k + 1 < top.areas.len() && pick > top.areas[k] {
            pick -= top.areas[k];
            k += 1;
        }
        let c = top.points[k];
        let yaw = rng.random::<f32>() * std::f32::consts::TAU;
        let Some(support) = top.support_under(c[0], c[1], object.radius.max(top.spacing)) else {
            rej.no_support += 1;
            continue;
        };
        let edge = top.edge_distance(c[0], c[1], support, object.radius + s.edge_margin_m + 0.02);
        let edge_margin = edge - object.radius;
        if edge_margin < s.edge_margin_m {
            rej.edge += 1;
            continue;
        }
        let p = Placement {
            instance: top.instance,
            translation: [c[0], c[1], support - object.min_z + s.rest_gap_m],
            yaw,
            surface_height_m: support - q.floor.at(c[0], c[1]).unwrap_or(0.0),
            clearance_m: 0.0,
            edge_margin_m: edge_margin,
            stand_spots: 0,
            stand_xy: [0.0; 2],
            attempts: attempt,
        };
        if covered(q, object, &p, s.headroom_m) {
            rej.covered += 1;
            continue;
        }
        // Exact signed distance at every object vertex: no penetration anywhere, and a
        // clearance from everything that is not the support.
        let mut min_other = f32::INFINITY;
        let mut penetrates = false;
        for &v in &object.mesh.positions {
            let w = p.transform(v);
            if let Some(hit) = q.sdf.query(w) {
                if hit.distance < -s.max_penetration_m {
                    penetrates = true;
                    break;
                }
            }
            min_other = min_other.min(others.distance(w));
        }
        if penetrates {
            rej.collision += 1;
            continue;
        }
        if min_other < s.clearance_m {
            rej.clearance += 1;
            continue;
        }
        // Standing spots: free floor on a ring around the object.
        let mut spots = Vec::new();
        for ring in 0..3 {
            let d = s.stand_min_m + (s.stand_max_m - s.stand_min_m) * ring as f32 / 2.0;
            for k in 0..24 {
                let a = k as f32 * std::f32::consts::TAU / 24.0;
                let (x, y) = (c[0] + d * a.cos(), c[1] + d * a.sin());
                if standable(q, x, y, s) {
                    spots.push([x, y]);
                }
            }
        }
        if spots.is_empty() {
            rej.no_stand += 1;
            continue;
        }
        return Ok(Placement { clearance_m: min_other, stand_spots: spots.len(), stand_xy: spots[0], ..p });
    }
    Err(rej)
}

/// A BVH over the triangles of `tris` that do not belong to `instance`.
pub fn others_bvh(scene: &Mesh, tris: &[[u32; 3]], instance: u32) -> TriangleBvh {
    let others: Vec<[u32; 3]> = match &scene.instances {
        Some(inst) => tris.iter().filter(|t| inst[t[0] as usize] != instance).copied().collect(),
        None => tris.to_vec(),
    };
    TriangleBvh::new(&scene.positions, &others)
}

/// Whether occupied voxels lie above the object placed at `p`: over its footprint (its
/// centre and up to 64 of its vertices, in xy), from a voxel above its top (the support's own
/// voxel reaches up to a voxel above the support) to `headroom` above it, every voxel.
fn covered(q: &SceneQueries, object: &PlacedObjectShape, p: &Placement, headroom: f32) -> bool {
    if headroom <= 0.0 {
        return false;
    }
    let v = &object.mesh.positions;
    let stride = v.len().div_ceil(64).max(1);
    let footprint: Vec<[f32; 2]> = std::iter::once([p.translation[0], p.translation[1]])
        .chain(v.iter().step_by(stride).map(|&v| {
            let w = p.transform(v);
            [w[0], w[1]]
        }))
        .collect();
    let top_z = p.translation[2] + object.max_z;
    let step = q.voxel.max(1e-3);
    let mut z = top_z + step;
    while z <= top_z + headroom.max(step) {
        if footprint.iter().any(|p| (q.occupied)([p[0], p[1], z])) {
            return true;
        }
        z += step;
    }
    false
}

/// Free floor at (x, y): floor exists there and a body column above it is unoccupied.
pub fn standable(q: &SceneQueries, x: f32, y: f32, s: &PlacementSettings) -> bool {
    let Some(h) = q.floor.at(x, y) else { return false };
    let step = q.voxel.max(0.02);
    let mut z = h + 0.1;
    while z < h + s.stand_height_m {
        for k in 0..9 {
            let (dx, dy) = if k == 0 {
                (0.0, 0.0)
            } else {
                let a = k as f32 * std::f32::consts::TAU / 8.0;
                (s.stand_radius_m * a.cos(), s.stand_radius_m * a.sin())
            };
            if (q.occupied)([x + dx, y + dy, z]) {
                return false;
            }
        }
        z += step;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use items::grids::{derive, testscene, GridSettings};
    use rand::SeedableRng;

    /// Runs `f` on the test room's scene queries and its table's clearance BVH.
    fn with_room(f: impl FnOnce(&Mesh, &SceneQueries, &TriangleBvh)) {
        with_scene(testscene::room(|_, _| 0.0), f)
    }

    fn with_scene(m: Mesh, f: impl FnOnce(&Mesh, &SceneQueries, &TriangleBvh)) {
        let d = derive(&m, &GridSettings::default()).unwrap();
        let tris = items::grids::occupying_triangles(&m, &GridSettings::default().free_labels);
        let sdf = SignedDistance::new(&m.positions, &tris);
        let occ = |p: [f32; 3]| d.occupancy.is_occupied(p);
        let others = others_bvh(&m, &tris, 1);
        let q = SceneQueries { scene: &m, sdf: &sdf, occupied: &occ, voxel: d.occupancy.voxel, floor: &d.floor };
        f(&m, &q, &others);
    }

    #[test]
    fn places_an_object_on_the_table_without_intersection() {
        with_room(|m, q, others| {
            let s = PlacementSettings::default();
            let top = top_surface(m, 1, &s).expect("the table has a top");
            let mut obj = geom::shapes::uv_sphere(0.04, 8, 12);
            for p in &mut obj.positions {
                p[2] += 0.04;
            }
            let shape = PlacedObjectShape::new(&obj);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let p = place(q, &top, others, &shape, &s, &mut rng).expect("a placement");
            assert!((p.surface_height_m - 0.75).abs() < 0.01, "{p:?}");
            assert!(p.edge_margin_m >= s.edge_margin_m);
            // Asserted with the exact signed distance: no object vertex is inside the scene.
            for &v in &obj.positions {
                let w = p.transform(v);
                assert!(q.sdf.distance(w) >= -s.max_penetration_m, "vertex {w:?} penetrates");
            }
            assert!(
                p.translation[0] > 0.6 && p.translation[0] < 1.4 && p.translation[1] > 0.6 && p.translation[1] < 1.2
            );
            assert!(p.stand_spots > 0);
            assert!(standable(q, p.stand_xy[0], p.stand_xy[1], &s));
        });
    }

    /// A board 30 cm over the table (a shelf above a lower one) leaves the table's top inside
    /// the occupied space (the grid's fill below): no placement, and the reason says so; with
    /// the check off, the same draws place the object there.
    #[test]
    fn an_object_is_not_placed_under_a_board() {
        let mut m = testscene::room(|_, _| 0.0);
        let mut board = geom::shapes::cuboid([0.55, 0.55, 1.05], [1.45, 1.25, 1.07]);
        let k = board.positions.len();
        board.labels = Some(vec![15; k]);
        board.instances = Some(vec![3; k]);
        m.append(&board);
        let mut obj = geom::shapes::uv_sphere(0.04, 8, 12);
        for p in &mut obj.positions {
            p[2] += 0.04;
        }
        let shape = PlacedObjectShape::new(&obj);
        with_scene(m, |m, q, others| {
            let s = PlacementSettings { attempts: 50, ..Default::default() };
            let top = top_surface(m, 1, &s).expect("the table has a top");
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let e = place(q, &top, others, &shape, &s, &mut rng).unwrap_err();
            assert!(e.reason().starts_with("no valid placement: no free space above the object"), "{}", e.reason());
            let open = PlacementSettings { headroom_m: 0.0, ..s };
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let p = place(q, &top, others, &shape, &open, &mut rng).expect("placed without the check");
            assert!((p.surface_height_m - 0.75).abs() < 0.01, "{p:?}");
        });
        // Without the board, the default settings place it (the test above).
    }

    #[test]
    fn an_object_larger_than_the_top_is_rejected_with_a_reason() {
        with_room(|m, q, others| {
            let s = PlacementSettings { attempts: 30, ..Default::default() };
            let top = top_surface(m, 1, &s).unwrap();
            let big = geom::shapes::cuboid([-0.6, -0.6, 0.0], [0.6, 0.6, 0.2]);
            let shape = PlacedObjectShape::new(&big);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
            let e = place(q, &top, others, &shape, &s, &mut rng).unwrap_err();
            assert!(e.reason().contains("edge"), "{}", e.reason());
        });
    }
}
