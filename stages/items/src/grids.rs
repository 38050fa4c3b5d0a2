//! The grids of a prepared scene and how they are derived from its labelled mesh: the
//! occupancy grid (with the below-occupied fill), signed-distance grids around receptacles and
//! the floor height field ([`derive`], which `scene_prep` and `floor_refine` both run), with
//! the NYU40 labels and grid settings every scene-reading stage shares.

use geom::spatial::{occupancy, OccupancyGrid, OccupancySettings, PointIndex, SdfGrid, SignedDistance};
use geom::Mesh;
use serde::{Deserialize, Serialize};

/// NYU40 ids used by the scene stages.
pub mod nyu40 {
    pub const WALL: u32 = 1;
    pub const FLOOR: u32 = 2;
    pub const CABINET: u32 = 3;
    pub const DOOR: u32 = 8;
    pub const WINDOW: u32 = 9;
    pub const BOOKSHELF: u32 = 10;
    pub const COUNTER: u32 = 12;
    pub const TABLE: u32 = 7;
    pub const DESK: u32 = 14;
    pub const SHELVES: u32 = 15;
    pub const FLOOR_MAT: u32 = 20;
    pub const CEILING: u32 = 22;

    pub fn name(id: u32) -> &'static str {
        match id {
            1 => "wall",
            2 => "floor",
            3 => "cabinet",
            4 => "bed",
            5 => "chair",
            6 => "sofa",
            7 => "table",
            8 => "door",
            9 => "window",
            10 => "bookshelf",
            11 => "picture",
            12 => "counter",
            14 => "desk",
            15 => "shelves",
            16 => "curtain",
            20 => "floor mat",
            22 => "ceiling",
            24 => "refrigerator",
            33 => "toilet",
            34 => "sink",
            39 => "otherfurniture",
            40 => "otherprop",
            0 => "unlabelled",
            _ => "other",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridSettings {
    /// Occupancy voxel edge, metres.
    pub voxel_m: f32,
    /// Mark every voxel below an occupied one as occupied (thesis 4.5.3).
    pub fill_below: bool,
    /// Labels that never occupy space (floor, floor mat, ceiling, unlabelled).
    pub free_labels: Vec<u32>,
    /// Height of the occupancy box above the floor, metres.
    pub max_height_m: f32,
    pub floor_labels: Vec<u32>,
    pub receptacle_labels: Vec<u32>,
    /// Node spacing of the signed-distance grids around receptacles, metres.
    pub sdf_spacing_m: f32,
    /// Margin of those grids around a receptacle's bounding box, metres.
    pub sdf_margin_m: f32,
    /// Cell of the floor height field, metres.
    pub floor_cell_m: f32,
    /// Floor height under a point: mean z of this many nearest floor vertices (HUMANISE).
    pub floor_neighbours: usize,
    /// A height-field cell farther than this (xy) from any floor vertex has no floor.
    pub floor_gap_m: f32,
}

impl Default for GridSettings {
    fn default() -> Self {
        use nyu40::*;
        GridSettings {
            voxel_m: 0.04,
            fill_below: true,
            free_labels: vec![0, FLOOR, FLOOR_MAT, CEILING],
            max_height_m: 2.2,
            floor_labels: vec![FLOOR, FLOOR_MAT],
            receptacle_labels: vec![TABLE, DESK, COUNTER, SHELVES, BOOKSHELF, CABINET],
            sdf_spacing_m: 0.03,
            sdf_margin_m: 0.2,
            floor_cell_m: 0.1,
            floor_neighbours: 20,
            floor_gap_m: 0.25,
        }
    }
}

/// A receptacle instance of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Receptacle {
    pub instance: u32,
    pub label: u32,
    pub name: String,
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Index into [`Derived::sdf`].
    pub sdf: usize,
}

/// The floor height field: mean height of the nearest floor vertices per xy cell.
#[derive(Clone, Debug, PartialEq)]
pub struct FloorHeight {
    pub min: [f32; 2],
    pub cell: f32,
    pub dims: [usize; 2],
    /// Row-major (y, x); NaN where there is no floor.
    pub heights: Vec<f32>,
}

impl FloorHeight {
    /// Floor height under (x, y) (nearest cell), `None` where there is no floor.
    pub fn at(&self, x: f32, y: f32) -> Option<f32> {
        let i = ((x - self.min[0]) / self.cell).floor();
        let j = ((y - self.min[1]) / self.cell).floor();
        if i < 0.0 || j < 0.0 || i >= self.dims[0] as f32 || j >= self.dims[1] as f32 {
            return None;
        }
        let h = self.heights[j as usize * self.dims[0] + i as usize];
        h.is_finite().then_some(h)
    }
}

/// Grids derived from a prepared (or refined) scene.
pub struct Derived {
    pub occupancy: OccupancyGrid,
    pub floor: FloorHeight,
    pub receptacles: Vec<Receptacle>,
    pub sdf: Vec<SdfGrid>,
}

#[derive(Debug, thiserror::Error)]
pub enum PrepError {
    #[error("the scene has no vertex labels; scene preparation needs NYU40 labels")]
    NoLabels,
    #[error("the scene has no floor vertices (labels {0:?})")]
    NoFloor(Vec<u32>),
    #[error("invalid scene mesh: {0}")]
    Mesh(#[from] geom::MeshError),
}

/// The floor vertices of a mesh.
pub fn floor_points(mesh: &Mesh, floor_labels: &[u32]) -> Vec<[f32; 3]> {
    let Some(labels) = &mesh.labels else { return Vec::new() };
    mesh.positions.iter().zip(labels).filter(|(_, l)| floor_labels.contains(l)).map(|(p, _)| *p).collect()
}

/// The triangles whose three vertices are occupying geometry (label not in `free_labels`);
/// all triangles when the mesh has no labels.
pub fn occupying_triangles(mesh: &Mesh, free_labels: &[u32]) -> Vec<[u32; 3]> {
    match &mesh.labels {
        Some(labels) => mesh
            .triangles
            .iter()
            .filter(|t| t.iter().all(|&i| !free_labels.contains(&labels[i as usize])))
            .copied()
            .collect(),
        None => mesh.triangles.clone(),
    }
}

/// Occupancy, floor height field, receptacles and their signed-distance grids.
pub fn derive(mesh: &Mesh, s: &GridSettings) -> Result<Derived, PrepError> {
    let labels = mesh.labels.as_ref().ok_or(PrepError::NoLabels)?;
    let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let occupying = occupying_triangles(mesh, &s.free_labels);
    let occ = occupancy(
        &mesh.positions,
        &occupying,
        &OccupancySettings {
            min: [lo[0], lo[1], 0.0],
            max: [hi[0], hi[1], s.max_height_m],
            voxel: s.voxel_m,
            fill_below: s.fill_below,
        },
    );
    let floor = floor_height(mesh, s)?;
    // Receptacles: instances carrying a receptacle label (majority label of the instance).
    let mut receptacles = Vec::new();
    let mut sdf = Vec::new();
    if let Some(inst) = &mesh.instances {
        let mut boxes: std::collections::BTreeMap<u32, ([f32; 3], [f32; 3], std::collections::BTreeMap<u32, usize>)> =
            Default::default();
        for ((p, &i), &l) in mesh.positions.iter().zip(inst).zip(labels) {
            if i == 0 {
                continue;
            }
            let e = boxes.entry(i).or_insert(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3], Default::default()));
            for k in 0..3 {
                e.0[k] = e.0[k].min(p[k]);
                e.1[k] = e.1[k].max(p[k]);
            }
            *e.2.entry(l).or_default() += 1;
        }
        let occupying_sdf = SignedDistance::new(&mesh.positions, &occupying);
        for (instance, (bmin, bmax, counts)) in boxes {
            let label = counts.iter().max_by_key(|(l, c)| (**c, std::cmp::Reverse(**l))).map(|(l, _)| *l).unwrap_or(0);
            if !s.receptacle_labels.contains(&label) {
                continue;
            }
            let m = s.sdf_margin_m;
            let gmin = [bmin[0] - m, bmin[1] - m, bmin[2].max(0.0)];
            let gmax = [bmax[0] + m, bmax[1] + m, bmax[2] + m];
            sdf.push(SdfGrid::new(&occupying_sdf, gmin, gmax, s.sdf_spacing_m));
            receptacles.push(Receptacle {
                instance,
                label,
                name: nyu40::name(label).to_string(),
                min: bmin,
                max: bmax,
                sdf: sdf.len() - 1,
            });
        }
    }
    Ok(Derived { occupancy: occ, floor, receptacles, sdf })
}

fn floor_height(mesh: &Mesh, s: &GridSettings) -> Result<FloorHeight, PrepError> {
    let pts = floor_points(mesh, &s.floor_labels);
    if pts.is_empty() {
        return Err(PrepError::NoFloor(s.floor_labels.clone()));
    }
    let flat: Vec<[f32; 3]> = pts.iter().map(|p| [p[0], p[1], 0.0]).collect();
    let index = PointIndex::new(&flat).map_err(|_| PrepError::NoFloor(s.floor_labels.clone()))?;
    let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let cell = s.floor_cell_m.max(1e-3);
    let dims = [((hi[0] - lo[0]) / cell).ceil().max(1.0) as usize, ((hi[1] - lo[1]) / cell).ceil().max(1.0) as usize];
    let gap_sq = s.floor_gap_m * s.floor_gap_m;
    let mut heights = vec![f32::NAN; dims[0] * dims[1]];
    for j in 0..dims[1] {
        for i in 0..dims[0] {
            let q = [lo[0] + (i as f32 + 0.5) * cell, lo[1] + (j as f32 + 0.5) * cell, 0.0];
            let near = index.nearest_n(q, s.floor_neighbours.max(1));
            if near.first().is_some_and(|n| n.dist_sq <= gap_sq) {
                heights[j * dims[0] + i] =
                    near.iter().map(|n| pts[n.index as usize][2]).sum::<f32>() / near.len() as f32;
            }
        }
    }
    Ok(FloorHeight { min: [lo[0], lo[1]], cell, dims, heights })
}

/// A small labelled room for tests of the stages that read prepared scenes.
pub mod testscene {
    use super::*;
    use geom::shapes::{cuboid, grid};

    /// A 4 m × 3 m room: a labelled floor (optionally warped), a table (instance 1) and a
    /// chair (instance 2).
    pub fn room(warp: impl Fn(f32, f32) -> f32) -> Mesh {
        let mut floor = grid(4.0, 3.0, 0.0, 80, 60);
        for p in &mut floor.positions {
            p[2] = warp(p[0], p[1]);
        }
        let n = floor.positions.len();
        floor.labels = Some(vec![nyu40::FLOOR; n]);
        floor.instances = Some(vec![0; n]);
        let mut m = floor;
        let add = |part: Mesh, label: u32, inst: u32, m: &mut Mesh| {
            let mut part = part;
            let k = part.positions.len();
            part.labels = Some(vec![label; k]);
            part.instances = Some(vec![inst; k]);
            m.append(&part);
        };
        let base = warp(1.0, 1.0);
        add(cuboid([0.6, 0.6, base + 0.70], [1.4, 1.2, base + 0.75]), nyu40::TABLE, 1, &mut m);
        for (x, y) in [(0.65, 0.65), (1.3, 0.65), (0.65, 1.1), (1.3, 1.1)] {
            add(cuboid([x, y, base], [x + 0.05, y + 0.05, base + 0.70]), nyu40::TABLE, 1, &mut m);
        }
        add(cuboid([3.0, 2.0, warp(3.0, 2.0)], [3.4, 2.4, warp(3.0, 2.0) + 0.45]), 5, 2, &mut m);
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derives_grids() {
        let m = testscene::room(|_, _| 0.0);
        let d = derive(&m, &GridSettings::default()).unwrap();
        // The table top is occupied, and (fill below) so is the space under it.
        assert!(d.occupancy.is_occupied([1.0, 0.9, 0.72]));
        assert!(d.occupancy.is_occupied([1.0, 0.9, 0.3]), "the space under a table is occupied");
        assert!(!d.occupancy.is_occupied([2.5, 1.0, 0.5]), "free floor stays free");
        assert!(!d.occupancy.is_occupied([2.5, 1.0, 0.01]), "the floor itself does not occupy");
        assert_eq!(d.receptacles.len(), 1, "the table is a receptacle, the chair is not");
        assert_eq!(d.receptacles[0].name, "table");
        let sdf = &d.sdf[0];
        assert!(sdf.sample([1.0, 0.9, 0.85]) > 0.05, "above the top is outside");
        assert!(d.floor.at(2.5, 1.0).unwrap().abs() < 1e-3);
        assert!(d.floor.at(10.0, 1.0).is_none());
    }
}
