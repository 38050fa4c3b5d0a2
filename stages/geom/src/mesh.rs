//! The triangle mesh every reader produces and every writer and query consumes.
//!
//! Attributes are per vertex. A UV seam or a colour discontinuity is kept by splitting the
//! vertex (the same position appears several times), which is what glTF needs and what the
//! OBJ reader produces; geometric queries that must see the surface as connected weld by
//! position themselves (see [`Mesh::weld_map`]).

/// A triangle mesh with optional per-vertex attributes. Every `Some` attribute has exactly
/// one entry per position ([`Mesh::validate`] checks this).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions in metres, in the frame of the source file.
    pub positions: Vec<[f32; 3]>,
    /// Counter-clockwise triangles (outward normal by the right-hand rule), indices into
    /// `positions`.
    pub triangles: Vec<[u32; 3]>,
    /// Unit vertex normals.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Vertex colours, sRGB RGBA8.
    pub colors: Option<Vec<[u8; 4]>>,
    /// Texture coordinates with v pointing up (OBJ/PLY convention); the glTF reader and
    /// writer flip v at the boundary.
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Semantic label per vertex (NYU40 id for ScanNet scenes, 0 = unlabelled).
    pub labels: Option<Vec<u32>>,
    /// Instance id per vertex (0 = no instance).
    pub instances: Option<Vec<u32>>,
}

/// What is wrong with a mesh.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    #[error("vertex {vertex} has a non-finite coordinate {value}")]
    NonFinitePosition { vertex: usize, value: f32 },
    #[error("triangle {triangle} refers to vertex {index} but there are {vertex_count} vertices")]
    IndexOutOfRange { triangle: usize, index: u32, vertex_count: usize },
    #[error("{attribute} has {len} entries for {vertex_count} vertices")]
    AttributeLength { attribute: &'static str, len: usize, vertex_count: usize },
    #[error("vertex {vertex} has a non-finite {attribute}")]
    NonFiniteAttribute { attribute: &'static str, vertex: usize },
    #[error("the mesh has no triangles")]
    NoTriangles,
    #[error("the mesh has {0} vertices, more than 32-bit indices can address")]
    TooManyVertices(usize),
}

impl Mesh {
    /// A mesh with positions and triangles only.
    pub fn new(positions: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>) -> Self {
        Mesh { positions, triangles, ..Default::default() }
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Checks finite coordinates, in-range indices, attribute lengths and that there is at
    /// least one triangle. Readers call it before returning a mesh.
    pub fn validate(&self) -> Result<(), MeshError> {
        let n = self.positions.len();
        if n > u32::MAX as usize {
            return Err(MeshError::TooManyVertices(n));
        }
        for (vertex, p) in self.positions.iter().enumerate() {
            if let Some(&value) = p.iter().find(|c| !c.is_finite()) {
                return Err(MeshError::NonFinitePosition { vertex, value });
            }
        }
        if self.triangles.is_empty() {
            return Err(MeshError::NoTriangles);
        }
        for (triangle, t) in self.triangles.iter().enumerate() {
            if let Some(&index) = t.iter().find(|&&i| i as usize >= n) {
                return Err(MeshError::IndexOutOfRange { triangle, index, vertex_count: n });
            }
        }
        let check_len = |attribute, len: Option<usize>| match len {
            Some(len) if len != n => Err(MeshError::AttributeLength { attribute, len, vertex_count: n }),
            _ => Ok(()),
        };
        check_len("normals", self.normals.as_ref().map(Vec::len))?;
        check_len("colors", self.colors.as_ref().map(Vec::len))?;
        check_len("uvs", self.uvs.as_ref().map(Vec::len))?;
        check_len("labels", self.labels.as_ref().map(Vec::len))?;
        check_len("instances", self.instances.as_ref().map(Vec::len))?;
        if let Some(normals) = &self.normals {
            if let Some(vertex) = normals.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
                return Err(MeshError::NonFiniteAttribute { attribute: "normal", vertex });
            }
        }
        if let Some(uvs) = &self.uvs {
            if let Some(vertex) = uvs.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
                return Err(MeshError::NonFiniteAttribute { attribute: "uv", vertex });
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds `(min, max)`; `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        bounds_of(&self.positions)
    }

    /// Applies `p' = M·p` with a row-major 4×4 matrix (the ScanNet `axisAlignment`
    /// convention) to positions, and its linear part to normals.
    pub fn transform(&mut self, m: &[[f32; 4]; 4]) {
        for p in &mut self.positions {
            let [x, y, z] = *p;
            let w = m[3][0] * x + m[3][1] * y + m[3][2] * z + m[3][3];
            let w = if w != 0.0 { w } else { 1.0 };
            *p = [
                (m[0][0] * x + m[0][1] * y + m[0][2] * z + m[0][3]) / w,
                (m[1][0] * x + m[1][1] * y + m[1][2] * z + m[1][3]) / w,
                (m[2][0] * x + m[2][1] * y + m[2][2] * z + m[2][3]) / w,
            ];
        }
        if let Some(normals) = &mut self.normals {
            // The inverse transpose keeps normals perpendicular under non-uniform scale.
            let a = glam::Mat3::from_cols_array_2d(&[
                [m[0][0], m[1][0], m[2][0]],
                [m[0][1], m[1][1], m[2][1]],
                [m[0][2], m[1][2], m[2][2]],
            ]);
            let nm = a.inverse().transpose();
            for n in normals.iter_mut() {
                *n = (nm * glam::Vec3::from(*n)).normalize_or_zero().to_array();
            }
        }
    }

    /// Area-weighted vertex normals from the triangles.
    pub fn compute_normals(&self) -> Vec<[f32; 3]> {
        let mut acc = vec![glam::Vec3::ZERO; self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| glam::Vec3::from(self.positions[i as usize]));
            let n = (b - a).cross(c - a);
            for &i in t {
                acc[i as usize] += n;
            }
        }
        acc.into_iter().map(|n| n.normalize_or(glam::Vec3::Z).to_array()).collect()
    }

    /// For each vertex, the index of the first vertex with bit-identical position, so that
    /// vertices split at UV or colour seams count as one for topology.
    pub fn weld_map(&self) -> Vec<u32> {
        weld_map(&self.positions)
    }

    /// Appends another mesh, offsetting its indices. An attribute survives only if both
    /// meshes have it, except labels and instances, which default to 0 where missing.
    pub fn append(&mut self, other: &Mesh) {
        let offset = self.positions.len() as u32;
        let (n_self, n_other) = (self.positions.len(), other.positions.len());
        let self_empty = n_self == 0;
        fn merge<T: Clone>(
            a: &mut Option<Vec<T>>,
            b: &Option<Vec<T>>,
            self_empty: bool,
            fill: Option<T>,
            n_self: usize,
            n_other: usize,
        ) {
            match (a.as_mut(), b) {
                (Some(a), Some(b)) => a.extend_from_slice(b),
                (None, Some(b)) if self_empty => *a = Some(b.clone()),
                (None, Some(b)) => {
                    if let Some(f) = fill {
                        let mut v = vec![f; n_self];
                        v.extend_from_slice(b);
                        *a = Some(v);
                    }
                }
                (Some(a_vec), None) => match fill {
                    Some(f) => a_vec.extend(std::iter::repeat_n(f, n_other)),
                    None => *a = None,
                },
                (None, None) => {}
            }
        }
        merge(&mut self.normals, &other.normals, self_empty, None, n_self, n_other);
        merge(&mut self.colors, &other.colors, self_empty, None, n_self, n_other);
        merge(&mut self.uvs, &other.uvs, self_empty, None, n_self, n_other);
        merge(&mut self.labels, &other.labels, self_empty, Some(0), n_self, n_other);
        merge(&mut self.instances, &other.instances, self_empty, Some(0), n_self, n_other);
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + offset)));
    }
}

pub(crate) fn bounds_of(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *points.first()?;
    let mut lo = first;
    let mut hi = first;
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    Some((lo, hi))
}

pub(crate) fn weld_map(positions: &[[f32; 3]]) -> Vec<u32> {
    let mut first: std::collections::HashMap<[u32; 3], u32> = std::collections::HashMap::with_capacity(positions.len());
    positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            // -0.0 and 0.0 are the same point.
            let key = p.map(|c| if c == 0.0 { 0 } else { c.to_bits() });
            *first.entry(key).or_insert(i as u32)
        })
        .collect()
}

/// Edges of a mesh whose coincident vertices (UV or colour seams) are welded first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Topology {
    /// Edges with one face: open borders (holes).
    pub boundary_edges: usize,
    /// Edges with more than two faces.
    pub nonmanifold_edges: usize,
    /// Two-face edges whose faces run the same way along them (flipped faces).
    pub inconsistent_edges: usize,
}

impl Topology {
    /// Closed, manifold and consistently oriented: inside and outside are well defined.
    pub fn watertight(&self) -> bool {
        *self == Topology::default()
    }
}

/// The topology of a triangle list after welding its vertices by exact position. Faces
/// with an out-of-range index are skipped.
pub fn topology(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Topology {
    let weld = weld_map(positions);
    // Directed edge (a, b) of each face, over welded ids; an edge's two faces run it in
    // opposite directions when they are consistently oriented.
    let mut edges: std::collections::HashMap<(u32, u32), (u32, u32)> = std::collections::HashMap::new();
    for t in triangles {
        if t.iter().any(|&i| i as usize >= positions.len()) {
            continue;
        }
        let w = t.map(|i| weld[i as usize]);
        if w[0] == w[1] || w[1] == w[2] || w[0] == w[2] {
            continue; // a face the weld made degenerate has no edges
        }
        for k in 0..3 {
            let (a, b) = (w[k], w[(k + 1) % 3]);
            let e = edges.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                e.0 += 1;
            } else {
                e.1 += 1;
            }
        }
    }
    let mut t = Topology::default();
    for &(forward, backward) in edges.values() {
        match forward + backward {
            1 => t.boundary_edges += 1,
            2 if forward != 1 => t.inconsistent_edges += 1,
            2 => {}
            _ => t.nonmanifold_edges += 1,
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> Mesh {
        Mesh::new(vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn valid_mesh_passes() {
        assert_eq!(quad().validate(), Ok(()));
    }

    #[test]
    fn nan_and_inf_positions_are_refused() {
        let mut m = quad();
        m.positions[2][1] = f32::NAN;
        assert!(matches!(m.validate(), Err(MeshError::NonFinitePosition { vertex: 2, .. })));
        m.positions[2][1] = f32::INFINITY;
        assert!(matches!(m.validate(), Err(MeshError::NonFinitePosition { vertex: 2, .. })));
    }

    #[test]
    fn out_of_range_index_is_refused() {
        let mut m = quad();
        m.triangles[1][2] = 4;
        assert_eq!(m.validate(), Err(MeshError::IndexOutOfRange { triangle: 1, index: 4, vertex_count: 4 }));
    }

    #[test]
    fn zero_faces_and_wrong_attribute_length_are_refused() {
        let mut m = quad();
        m.triangles.clear();
        assert_eq!(m.validate(), Err(MeshError::NoTriangles));
        let mut m = quad();
        m.colors = Some(vec![[0; 4]; 3]);
        assert!(matches!(m.validate(), Err(MeshError::AttributeLength { attribute: "colors", .. })));
    }

    #[test]
    fn transform_applies_row_major_matrix() {
        let mut m = quad();
        m.normals = Some(vec![[0.0, 0.0, 1.0]; 4]);
        // 90° about z then translate by (10, 0, 0).
        let t = [[0.0, -1.0, 0.0, 10.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        m.transform(&t);
        assert_eq!(m.positions[1], [10.0, 1.0, 0.0]);
        assert_eq!(m.normals.as_ref().unwrap()[0], [0.0, 0.0, 1.0]);
    }

    #[test]
    fn append_offsets_indices_and_fills_labels() {
        let mut a = quad();
        let mut b = quad();
        b.labels = Some(vec![5; 4]);
        a.append(&b);
        assert_eq!(a.triangles[3], [4, 6, 7]);
        assert_eq!(a.labels.as_ref().unwrap(), &[0, 0, 0, 0, 5, 5, 5, 5]);
        assert_eq!(a.validate(), Ok(()));
    }

    #[test]
    fn weld_map_joins_split_vertices() {
        let mut m = quad();
        m.positions.push([1.0, 1.0, 0.0]);
        assert_eq!(m.weld_map(), vec![0, 1, 2, 3, 2]);
    }
}
