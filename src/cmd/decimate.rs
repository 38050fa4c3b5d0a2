//! `mogras decimate` and `mogras mesh-metrics`: FA-QEM decimation of a mesh file and the
//! comparison of two meshes (the `decimate` library; file I/O from `geom`).
//!
//! Exit codes: 0 success; 2 invalid command line or settings; 3 a file could not be read or
//! written; 4 a file's content is not a valid mesh (malformed, non-finite values, bad indices).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use decimate::{decimate, decimate_parallel, mesh_metrics, MeshView, MetricsSettings, Settings, Stop, Target, Weights};
use geom::Mesh;

const EXIT_USAGE: i32 = 2;
const EXIT_IO: i32 = 3;
const EXIT_MESH: i32 = 4;

#[derive(Subcommand)]
pub enum DecimateCommand {
    /// Decimates a mesh with FA-QEM (PLY, OBJ or GLB by extension; attributes kept).
    Decimate(DecimateArgs),
    /// Symmetric Hausdorff / Chamfer (normalised by A's bounding-box diagonal), normal
    /// consistency and colour/UV error between two meshes.
    MeshMetrics(MeshMetricsArgs),
}

#[derive(Args)]
pub struct DecimateArgs {
    pub input: PathBuf,
    pub output: PathBuf,
    /// Fraction of the input faces to keep, in (0, 1].
    #[arg(long, group = "target")]
    pub ratio: Option<f64>,
    /// Number of faces to keep.
    #[arg(long, group = "target")]
    pub faces: Option<usize>,
    /// Largest collapse error, as a distance relative to the bounding-box diagonal.
    #[arg(long, group = "target")]
    pub max_error: Option<f64>,
    /// Term weights over the defaults: `area=..,plane_area=..,boundary=..,normal=..,curvature=..`
    /// (all 0 is plain QEM).
    #[arg(long)]
    pub weights: Option<String>,
    /// Drops colours and UVs instead of carrying them (labels are always kept).
    #[arg(long)]
    pub no_attributes: bool,
    /// Largest rotation of any face's normal from its input normal, in degrees.
    #[arg(long, default_value_t = 75.0)]
    pub max_normal_rotation: f64,
    /// Leaves the surviving vertices where the collapses put them (skips the refit towards
    /// the input surface; faster, larger error).
    #[arg(long)]
    pub no_refit: bool,
    /// Spatial blocks decimated in parallel (1 = serial Algorithm 2).
    #[arg(long, default_value_t = 1)]
    pub blocks: usize,
    /// Prints one JSON line instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct MeshMetricsArgs {
    /// The reference mesh (its bounding-box diagonal normalises the distances).
    pub a: PathBuf,
    pub b: PathBuf,
    /// Area-uniform samples per mesh (the vertices are added).
    #[arg(long, default_value_t = 200_000)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

pub fn run(cmd: DecimateCommand) -> i32 {
    let result = match cmd {
        DecimateCommand::Decimate(a) => run_decimate(&a),
        DecimateCommand::MeshMetrics(a) => run_metrics(&a),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            e.downcast_ref::<Failure>().map_or(EXIT_IO, |f| f.code())
        }
    }
}

/// Errors that are not file I/O, with their exit code.
#[derive(Debug)]
enum Failure {
    Usage(String),
    Mesh(String),
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Failure::Usage(s) | Failure::Mesh(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for Failure {}

impl Failure {
    fn code(&self) -> i32 {
        match self {
            Failure::Usage(_) => EXIT_USAGE,
            Failure::Mesh(_) => EXIT_MESH,
        }
    }
}

fn extension(path: &Path) -> String {
    path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()).unwrap_or_default()
}

pub fn read_mesh(path: &Path) -> Result<Mesh> {
    let mesh = match extension(path).as_str() {
        "ply" => geom::ply::read_ply(path),
        "obj" => geom::obj::read_obj(path),
        "glb" | "gltf" => geom::gltf_io::read_gltf(path),
        other => {
            return Err(Failure::Usage(format!(
                "{}: unknown mesh extension `{other}` (expected ply, obj, glb)",
                path.display()
            ))
            .into())
        }
    };
    // The readers name the file in their errors. A file that could be read but is no valid
    // mesh is the mesh's failure (exit 4), not an I/O one.
    mesh.map_err(|e| match e {
        geom::Error::Io { .. } => anyhow::Error::from(e).context("reading mesh"),
        other => Failure::Mesh(format!("reading mesh: {other}")).into(),
    })
}

pub fn write_mesh(path: &Path, mesh: &Mesh) -> Result<()> {
    let r = match extension(path).as_str() {
        "ply" => geom::ply::write_ply(path, mesh, geom::ply::PlyLayout::Full),
        "obj" => geom::obj::write_obj(path, mesh),
        "glb" => geom::gltf_io::write_glb(path, mesh),
        other => {
            return Err(Failure::Usage(format!(
                "{}: unknown mesh extension `{other}` (expected ply, obj, glb)",
                path.display()
            ))
            .into())
        }
    };
    r.context("writing mesh")
}

/// The library's view of a `geom::Mesh`. Labels and instances are both discrete: their pairs
/// become one dense label so that neither is ever blended.
struct Flat {
    colors: Option<Vec<[f32; 4]>>,
    labels: Option<Vec<u32>>,
}

fn flatten(mesh: &Mesh, attributes: bool) -> Flat {
    let colors =
        if attributes { mesh.colors.as_ref().map(|c| c.iter().map(|x| x.map(|v| v as f32)).collect()) } else { None };
    let labels = match (&mesh.labels, &mesh.instances) {
        (None, None) => None,
        (l, i) => {
            let mut ids = std::collections::HashMap::new();
            Some(
                (0..mesh.positions.len())
                    .map(|v| {
                        let key = (l.as_ref().map_or(0, |l| l[v]), i.as_ref().map_or(0, |i| i[v]));
                        let n = ids.len() as u32;
                        *ids.entry(key).or_insert(n)
                    })
                    .collect(),
            )
        }
    };
    Flat { colors, labels }
}

fn view<'a>(mesh: &'a Mesh, flat: &'a Flat, attributes: bool) -> MeshView<'a> {
    MeshView {
        colors: flat.colors.as_deref(),
        uvs: if attributes { mesh.uvs.as_deref() } else { None },
        labels: flat.labels.as_deref(),
        ..MeshView::new(&mesh.positions, &mesh.triangles)
    }
}

fn run_decimate(a: &DecimateArgs) -> Result<()> {
    let target = match (a.ratio, a.faces, a.max_error) {
        (Some(r), None, None) => Target::Ratio(r),
        (None, Some(n), None) => Target::Faces(n),
        (None, None, Some(e)) => Target::MaxError(e),
        _ => return Err(Failure::Usage("give exactly one of --ratio, --faces, --max-error".into()).into()),
    };
    let weights = match &a.weights {
        Some(spec) => Weights::FA_QEM.parse_over(spec).map_err(|e| Failure::Usage(format!("--weights: {e}")))?,
        None => Weights::FA_QEM,
    };
    if a.blocks == 0 {
        return Err(Failure::Usage("--blocks must be at least 1".into()).into());
    }
    let attributes = !a.no_attributes;
    let settings =
        Settings { target, weights, attributes, max_normal_rotation_deg: a.max_normal_rotation, refit: !a.no_refit };
    let mesh = read_mesh(&a.input)?;
    let flat = flatten(&mesh, attributes);
    let input = view(&mesh, &flat, attributes);
    let t0 = Instant::now();
    let out = if a.blocks > 1 { decimate_parallel(&input, &settings, a.blocks) } else { decimate(&input, &settings) }
        .map_err(|e| match e {
        decimate::DecimateError::Setting { .. } => Failure::Usage(e.to_string()),
        _ => Failure::Mesh(format!("{}: {e}", a.input.display())),
    })?;
    let time_ms = t0.elapsed().as_secs_f64() * 1e3;
    let src = &out.source_vertex;
    let mut result = Mesh {
        positions: out.positions,
        triangles: out.triangles,
        normals: None,
        colors: out.colors.map(|c| c.iter().map(|x| x.map(|v| v.round().clamp(0.0, 255.0) as u8)).collect()),
        uvs: out.uvs,
        labels: mesh.labels.as_ref().map(|l| src.iter().map(|&s| l[s as usize]).collect()),
        instances: mesh.instances.as_ref().map(|l| src.iter().map(|&s| l[s as usize]).collect()),
    };
    if mesh.normals.is_some() {
        result.normals = Some(result.compute_normals());
    }
    write_mesh(&a.output, &result)?;
    let r = &out.report;
    let w = settings.weights;
    if a.json {
        let target_json = match target {
            Target::Ratio(x) => serde_json::json!({ "ratio": x }),
            Target::Faces(n) => serde_json::json!({ "faces": n }),
            Target::MaxError(e) => serde_json::json!({ "max_error": e }),
        };
        let line = serde_json::json!({
            "input": a.input.display().to_string(),
            "output": a.output.display().to_string(),
            "input_faces": r.input_faces,
            "output_faces": r.output_faces,
            "target_faces": r.target_faces,
            "time_ms": time_ms,
            "stop": r.stop.as_str(),
            "collapses": r.collapses,
            "degenerate_faces_dropped": r.degenerate_faces_dropped,
            "max_error": r.max_error,
            "settings": {
                "target": target_json,
                "weights": { "area": w.area, "plane_area": w.plane_area, "boundary": w.boundary, "normal": w.normal, "curvature": w.curvature },
                "attributes": attributes,
                "max_normal_rotation_deg": settings.max_normal_rotation_deg,
                "refit": settings.refit,
                "blocks": a.blocks,
            },
        });
        println!("{line}");
    } else {
        println!(
            "{} -> {}: {} -> {} faces (target {}) in {:.1} ms; stop: {}; max error {:.2e} of the diagonal",
            a.input.display(),
            a.output.display(),
            r.input_faces,
            r.output_faces,
            r.target_faces,
            time_ms,
            r.stop.as_str(),
            r.max_error
        );
        println!(
            "settings: weights area={} plane_area={} boundary={} normal={} curvature={}; attributes {}; max normal rotation {}°; refit {}; blocks {}",
            w.area,
            w.plane_area,
            w.boundary,
            w.normal,
            w.curvature,
            attributes,
            settings.max_normal_rotation_deg,
            settings.refit,
            a.blocks
        );
    }
    if r.stop == Stop::ConstraintLimit {
        eprintln!(
            "note: stopped at {} faces, above the target {}: no remaining collapse keeps the topology, boundaries, labels and normal-rotation limit",
            r.output_faces, r.target_faces
        );
    }
    Ok(())
}

fn run_metrics(a: &MeshMetricsArgs) -> Result<()> {
    if a.samples == 0 {
        bail!(Failure::Usage("--samples must be at least 1".into()));
    }
    let (ma, mb) = (read_mesh(&a.a)?, read_mesh(&a.b)?);
    let (fa, fb) = (flatten(&ma, true), flatten(&mb, true));
    let settings = MetricsSettings { samples: a.samples, seed: a.seed };
    let m = mesh_metrics(&view(&ma, &fa, true), &view(&mb, &fb, true), &settings)
        .map_err(|e| Failure::Mesh(e.to_string()))?;
    if a.json {
        let line = serde_json::json!({
            "a": a.a.display().to_string(),
            "b": a.b.display().to_string(),
            "hausdorff": m.hausdorff,
            "chamfer": m.chamfer,
            "hausdorff_ab": m.hausdorff_ab,
            "hausdorff_ba": m.hausdorff_ba,
            "chamfer_ab": m.chamfer_ab,
            "chamfer_ba": m.chamfer_ba,
            "normal_consistency": m.normal_consistency,
            "color_error": m.color_error,
            "uv_error": m.uv_error,
            "diagonal": m.diagonal,
            "f32_resolution": m.resolution,
            "points_ab": m.points_ab,
            "points_ba": m.points_ba,
            "settings": { "samples": a.samples, "seed": a.seed, "normalised_by": "bounding-box diagonal of a", "chamfer": "mean of the two one-sided mean distances, not squared", "color_scale": "0-255" },
        });
        println!("{line}");
    } else {
        println!(
            "{} vs {}: samples {} per mesh + vertices, seed {}, distances / diagonal of A ({:.6})",
            a.a.display(),
            a.b.display(),
            a.samples,
            a.seed,
            m.diagonal
        );
        println!("hausdorff {:.6e} (A→B {:.6e}, B→A {:.6e})", m.hausdorff, m.hausdorff_ab, m.hausdorff_ba);
        println!(
            "chamfer   {:.6e} (A→B {:.6e}, B→A {:.6e}; mean of one-sided means, not squared)",
            m.chamfer, m.chamfer_ab, m.chamfer_ba
        );
        println!(
            "f32 resolution {:.2e} (f32 epsilon x largest |coordinate| of A / diagonal: figures at or below it are rounding)",
            m.resolution
        );
        println!("normal consistency {:.5}", m.normal_consistency);
        if let Some(c) = m.color_error {
            println!("colour error {c:.4} (RGBA 0-255, mean Euclidean)");
        }
        if let Some(u) = m.uv_error {
            println!("uv error {u:.6} (mean Euclidean)");
        }
    }
    Ok(())
}
