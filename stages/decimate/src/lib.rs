//! FA-QEM: feature- and appearance-preserving mesh decimation (thesis chapter 5,
//! `shared/docs/DECIMATION.md`).
//!
//! The library works on flat structure-of-arrays data ([`MeshView`]: positions, triangles and
//! optional per-vertex colours, UVs, discrete labels, importance and locks), so it knows no mesh
//! type and does no I/O. UV (or colour) seams are split vertices sharing a position; they are
//! welded into one geometric vertex with several attribute "wedges", so the surface never tears
//! along a seam. Labels are never blended: vertices with different labels never merge, and the
//! lines between label regions are feature edges.
//!
//! - [`decimate`]: Algorithm 2 on one thread ([`simplify`] reads as its phases); meshes far
//!   larger than the cache first go through cache-sized tiles with locked borders, one after
//!   the other, then one greedy pass over the stitched mesh ([`simplify::decimate_greedy`] is
//!   the untiled pass alone).
//! - [`decimate_parallel`]: the same tiles on rayon's pool (at least one per thread), then the
//!   serial finishing pass.
//! - [`metrics`]: Hausdorff, Chamfer, normal consistency and attribute error between meshes.

pub mod metrics;
mod parallel;
pub mod quadric;
pub mod simplify;
pub mod terms;

pub use metrics::{mesh_metrics, MeshMetrics, MetricsSettings};
pub use parallel::decimate_parallel;
pub use simplify::decimate_greedy;

/// Borrowed input mesh. Every optional array, when present, has one entry per vertex.
#[derive(Clone, Copy, Debug)]
pub struct MeshView<'a> {
    pub positions: &'a [[f32; 3]],
    pub triangles: &'a [[u32; 3]],
    /// RGBA in any consistent scale (0–1 or 0–255); interpolated linearly.
    pub colors: Option<&'a [[f32; 4]]>,
    pub uvs: Option<&'a [[f32; 2]]>,
    /// Discrete labels (NYU40 semantics, instance ids): never blended.
    pub labels: Option<&'a [u32]>,
    /// Per-vertex importance, 1 neutral, > 1 keeps more detail there (receptacle tops,
    /// contact regions); multiplies the vertex's quadrics.
    pub importance: Option<&'a [f32]>,
    /// Vertices that must stay where they are (never removed, never moved).
    pub locked: Option<&'a [bool]>,
}

impl<'a> MeshView<'a> {
    pub fn new(positions: &'a [[f32; 3]], triangles: &'a [[u32; 3]]) -> Self {
        MeshView { positions, triangles, colors: None, uvs: None, labels: None, importance: None, locked: None }
    }
}

/// The FA-QEM term weights (DECIMATION.md, thesis table 5.2). All zero is plain QEM.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// Area-preservation quadric `Q^A` ([`terms::area_preservation_quadric`]).
    pub area: f64,
    /// Lindstrom–Turk planar-area term on feature edges ([`terms::boundary_curvature_quadric`]).
    pub plane_area: f64,
    /// Boundary-curvature stiffness of feature edges ([`terms::boundary_curvature_quadric`]).
    pub boundary: f64,
    /// Normal-alignment tangent planes ([`terms::normal_alignment_quadric`]).
    pub normal: f64,
    /// Dihedral-angle curvature weighting ([`terms::curvature_weight`]).
    pub curvature: f64,
}

impl Weights {
    /// Plain QEM: the base term only (the ablation's first row).
    pub const PLAIN_QEM: Weights = Weights { area: 0.0, plane_area: 0.0, boundary: 0.0, normal: 0.0, curvature: 0.0 };

    /// The defaults, chosen on the public test meshes (docs/decimation.md).
    pub const FA_QEM: Weights = Weights { area: 1.0, plane_area: 1.0, boundary: 3.0, normal: 0.01, curvature: 1.0 };

    /// Parses `area=..,plane_area=..,boundary=..,normal=..,curvature=..` over these weights.
    pub fn parse_over(mut self, spec: &str) -> Result<Weights, DecimateError> {
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| DecimateError::Setting { key: item.to_string(), reason: "expected key=value".into() })?;
            let v: f64 = value.trim().parse().map_err(|_| DecimateError::Setting {
                key: key.to_string(),
                reason: format!("`{value}` is not a number"),
            })?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(DecimateError::Setting {
                    key: key.to_string(),
                    reason: format!("{v} must be finite and >= 0"),
                });
            }
            match key.trim() {
                "area" => self.area = v,
                "plane_area" => self.plane_area = v,
                "boundary" => self.boundary = v,
                "normal" => self.normal = v,
                "curvature" => self.curvature = v,
                other => {
                    return Err(DecimateError::Setting {
                        key: other.to_string(),
                        reason: "unknown weight (expected area, plane_area, boundary, normal, curvature)".into(),
                    })
                }
            }
        }
        Ok(self)
    }
}

impl Default for Weights {
    fn default() -> Self {
        Weights::FA_QEM
    }
}

/// When to stop collapsing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    /// Fraction of the input faces to keep, in (0, 1].
    Ratio(f64),
    /// Number of faces to keep.
    Faces(usize),
    /// Largest collapse error allowed, as a distance relative to the bounding-box diagonal.
    MaxError(f64),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    pub target: Target,
    pub weights: Weights,
    /// Carry colours and UVs (and treat their seams as feature edges); `false` drops them.
    pub attributes: bool,
    /// A collapse is rejected when it turns any remaining face's normal by more than this.
    pub max_normal_rotation_deg: f64,
    /// After the collapses, move the surviving vertices towards the input surface
    /// ([`simplify`]'s refit phase); `false` leaves them where the collapses put them. It
    /// lowers the mean distance to the input; the largest distance may grow, and
    /// [`Report::max_error`] stays the collapses' own bound (docs/decimation.md).
    pub refit: bool,
}

impl Settings {
    pub fn new(target: Target) -> Self {
        Settings { target, weights: Weights::FA_QEM, attributes: true, max_normal_rotation_deg: 75.0, refit: true }
    }
}

/// Why the collapse loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    /// The face-count target was reached.
    Target,
    /// The next collapse would exceed the error bound.
    MaxError,
    /// No remaining collapse satisfies the constraints (topology, boundaries, labels, normal
    /// rotation) before the target; the output is as small as they allow.
    ConstraintLimit,
}

impl Stop {
    pub fn as_str(self) -> &'static str {
        match self {
            Stop::Target => "target",
            Stop::MaxError => "max_error",
            Stop::ConstraintLimit => "constraint_limit",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    pub input_faces: usize,
    pub target_faces: usize,
    pub output_faces: usize,
    pub collapses: usize,
    /// Faces dropped before decimation because two corners were the same welded vertex.
    pub degenerate_faces_dropped: usize,
    /// Largest collapse error performed, relative to the bounding-box diagonal.
    pub max_error: f64,
    pub stop: Stop,
}

/// The decimated mesh. Attributes are present exactly when they were given (and kept).
#[derive(Clone, Debug)]
pub struct Decimated {
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub colors: Option<Vec<[f32; 4]>>,
    pub uvs: Option<Vec<[f32; 2]>>,
    pub labels: Option<Vec<u32>>,
    /// For each output vertex, the input vertex whose attribute wedge it continues.
    pub source_vertex: Vec<u32>,
    pub report: Report,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecimateError {
    #[error("vertex {vertex}: position {value:?} is not finite")]
    NonFinitePosition { vertex: usize, value: [f32; 3] },
    #[error("vertex {vertex}: {attribute} is not finite")]
    NonFiniteAttribute { attribute: &'static str, vertex: usize },
    #[error("vertex {vertex}: importance {value} must be >= 0")]
    NegativeImportance { vertex: usize, value: f32 },
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {vertex_count} vertices")]
    IndexOutOfRange { triangle: usize, index: u32, vertex_count: usize },
    #[error("{attribute} has {len} entries, expected one per vertex ({vertex_count})")]
    AttributeLength { attribute: &'static str, len: usize, vertex_count: usize },
    #[error("the mesh has {0} vertices; at most 2^32 - 2 are supported")]
    TooManyVertices(usize),
    #[error("setting `{key}`: {reason}")]
    Setting { key: String, reason: String },
}

/// Decimates `mesh` on the calling thread: meshes far larger than the cache go through
/// cache-sized tiles first ([`decimate_parallel`]'s tiling on one thread), the rest straight
/// through [`decimate_greedy`] (thesis Algorithm 2, [`simplify`]).
pub fn decimate(mesh: &MeshView, settings: &Settings) -> Result<Decimated, DecimateError> {
    parallel::decimate_tiled(mesh, settings, 1, false)
}
