//! The artifact of a prepared scene, as `scene_prep` and `floor_refine` write it and the
//! later stages read it:
//! - `scene.glb`: the scene in the prepared frame (z up, floor at z = 0), NYU40 labels and
//!   instance ids as the vertex attributes `_LABEL` and `_INSTANCE`;
//! - `collision.glb` (optional): the FA-QEM-decimated copy;
//! - `occupancy.npy`: uint8 [nz, ny, nx], 1 = occupied;
//! - `floor_height.npy`: float32 [ny, nx], NaN where there is no floor;
//! - `sdf_<k>.npy`: float32 [nz, ny, nx], signed distance around receptacle k;
//! - `scene.json`: [`SceneMeta`], the grids' placement and the receptacles.

use std::io::Cursor;

use geom::spatial::SdfGrid;
use geom::Mesh;
use ndarray::{Array2, Array3};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use serde::{Deserialize, Serialize};

use crate::grids::{Derived, FloorHeight, Receptacle};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridMeta {
    pub min: [f32; 3],
    pub spacing: f32,
    pub dims: [usize; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneMeta {
    pub scene: String,
    /// Row-major 4×4 from the scene file's frame to the prepared frame (alignment, floor
    /// offset and, after `floor_refine`, not the refinement, which is not rigid).
    pub transform: [[f32; 4]; 4],
    /// The z offset that put the floor's mean at z = 0 (after the alignment).
    pub floor_offset: f32,
    pub vertices: usize,
    pub triangles: usize,
    pub occupancy: GridMeta,
    pub floor: GridMeta,
    pub receptacles: Vec<Receptacle>,
    pub sdf: Vec<GridMeta>,
    /// Whether `floor_refine` produced this scene.
    pub refined: bool,
}

/// A prepared scene in memory.
pub struct PreparedScene {
    pub meta: SceneMeta,
    pub mesh: Mesh,
    pub collision: Option<Mesh>,
    /// Dense occupancy, x fastest, then y, then z.
    pub occupancy: Vec<u8>,
    pub floor: FloorHeight,
    pub sdf: Vec<SdfGrid>,
}

impl PreparedScene {
    pub fn new(
        scene: &str,
        transform: [[f32; 4]; 4],
        floor_offset: f32,
        mesh: Mesh,
        collision: Option<Mesh>,
        d: Derived,
        refined: bool,
    ) -> Self {
        let o = &d.occupancy;
        let mut dense = vec![0u8; o.dims[0] * o.dims[1] * o.dims[2]];
        for k in 0..o.dims[2] {
            for j in 0..o.dims[1] {
                for i in 0..o.dims[0] {
                    if o.get(i, j, k) {
                        dense[(k * o.dims[1] + j) * o.dims[0] + i] = 1;
                    }
                }
            }
        }
        let meta = SceneMeta {
            scene: scene.to_string(),
            transform,
            floor_offset,
            vertices: mesh.positions.len(),
            triangles: mesh.triangles.len(),
            occupancy: GridMeta { min: o.min, spacing: o.voxel, dims: o.dims },
            floor: GridMeta {
                min: [d.floor.min[0], d.floor.min[1], 0.0],
                spacing: d.floor.cell,
                dims: [d.floor.dims[0], d.floor.dims[1], 1],
            },
            receptacles: d.receptacles,
            sdf: d.sdf.iter().map(|g| GridMeta { min: g.min, spacing: g.spacing, dims: g.dims }).collect(),
            refined,
        };
        PreparedScene { meta, mesh, collision, occupancy: dense, floor: d.floor, sdf: d.sdf }
    }

    /// Whether the voxel containing `p` is occupied (false outside the grid).
    #[inline]
    pub fn occupied(&self, p: [f32; 3]) -> bool {
        let g = &self.meta.occupancy;
        let mut ix = [0usize; 3];
        for k in 0..3 {
            let f = (p[k] - g.min[k]) / g.spacing;
            // `!(f >= 0.0)` is also true for NaN: a non-finite point is never occupied.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            if !(f >= 0.0) || f >= g.dims[k] as f32 {
                return false;
            }
            ix[k] = f as usize;
        }
        self.occupancy[(ix[2] * g.dims[1] + ix[1]) * g.dims[0] + ix[0]] != 0
    }

    /// Encodes the scene as named parts.
    pub fn encode(&self) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
        let mut parts = Vec::new();
        parts.push(("scene.glb".to_string(), geom::gltf_io::write_glb_bytes(&self.mesh)?));
        if let Some(c) = &self.collision {
            parts.push(("collision.glb".to_string(), geom::gltf_io::write_glb_bytes(c)?));
        }
        let g = &self.meta.occupancy;
        let occ = Array3::from_shape_vec((g.dims[2], g.dims[1], g.dims[0]), self.occupancy.clone())?;
        parts.push(("occupancy.npy".to_string(), npy(&occ)?));
        let f = &self.floor;
        let fh = Array2::from_shape_vec((f.dims[1], f.dims[0]), f.heights.clone())?;
        parts.push(("floor_height.npy".to_string(), npy(&fh)?));
        for (k, s) in self.sdf.iter().enumerate() {
            let a = Array3::from_shape_vec((s.dims[2], s.dims[1], s.dims[0]), s.values.clone())?;
            parts.push((format!("sdf_{k}.npy"), npy(&a)?));
        }
        let mut json = serde_json::to_vec_pretty(&self.meta)?;
        json.push(b'\n');
        parts.push(("scene.json".to_string(), json));
        Ok(parts)
    }

    /// Decodes a scene from its parts.
    pub fn decode(item: &pipeline::ItemData) -> anyhow::Result<PreparedScene> {
        let meta: SceneMeta = serde_json::from_slice(item.part("scene.json")?)
            .map_err(|e| anyhow::anyhow!("scene `{}`: scene.json: {e}", item.key))?;
        let mesh = geom::gltf_io::read_gltf_bytes(item.part("scene.glb")?, &format!("{}/scene.glb", item.key))?;
        let collision = match item.parts.get("collision.glb") {
            Some(b) => Some(geom::gltf_io::read_gltf_bytes(b, &format!("{}/collision.glb", item.key))?),
            None => None,
        };
        let occ = Array3::<u8>::read_npy(Cursor::new(item.part("occupancy.npy")?))?;
        let g = &meta.occupancy;
        anyhow::ensure!(
            occ.shape() == [g.dims[2], g.dims[1], g.dims[0]],
            "scene `{}`: occupancy.npy has shape {:?}, scene.json says {:?}",
            item.key,
            occ.shape(),
            g.dims
        );
        let fh = Array2::<f32>::read_npy(Cursor::new(item.part("floor_height.npy")?))?;
        let floor = FloorHeight {
            min: [meta.floor.min[0], meta.floor.min[1]],
            cell: meta.floor.spacing,
            dims: [meta.floor.dims[0], meta.floor.dims[1]],
            heights: fh.iter().copied().collect(),
        };
        let mut sdf = Vec::new();
        for (k, gm) in meta.sdf.iter().enumerate() {
            let a = Array3::<f32>::read_npy(Cursor::new(item.part(&format!("sdf_{k}.npy"))?))?;
            sdf.push(SdfGrid { min: gm.min, spacing: gm.spacing, dims: gm.dims, values: a.iter().copied().collect() });
        }
        Ok(PreparedScene { occupancy: occ.iter().copied().collect(), meta, mesh, collision, floor, sdf })
    }
}

fn npy<A: WriteNpyExt>(a: &A) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    a.write_npy(&mut out)?;
    Ok(out)
}
