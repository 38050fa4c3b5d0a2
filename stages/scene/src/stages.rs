//! The engine glue: stage kinds `walk_clips`, `scene_prep`, `floor_refine`, `object_prep`,
//! `split` and `placement`, each with typed params, a code version and audit metrics.

use std::collections::BTreeMap;

use geom::scannet::{load_scannet_scene, ScanNetFiles};
use geom::spatial::SignedDistance;
use geom::Mesh;
use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};
use pipeline::{Metric, MetricType, Outcome, PlanView, Registry, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use rand::seq::{IndexedRandom, SliceRandom};
use serde::{Deserialize, Serialize};

use crate::floor::{fit_floor, height_residual, median_edge_change, FloorRefineSettings};
use crate::motion::Motion;
use crate::placement::{place, top_surface, PlacedObjectShape, PlacementSettings, SceneQueries};

/// Collision geometry of a scene for placement: (mesh, occupying triangles, signed distance).
static PLACEMENT_SCENES: crate::cache::DigestCache<(Mesh, Vec<[u32; 3]>, SignedDistance)> = crate::cache::DigestCache::new(2);
/// Per (scene, receptacle): the scene's occupying geometry without that receptacle.
static PLACEMENT_OTHERS: crate::cache::DigestCache<geom::spatial::TriangleBvh> = crate::cache::DigestCache::new(16);
use crate::prep::{align_and_floor, collision_copy, derive, floor_points, GridSettings};
use crate::scene_io::PreparedScene;


/// Registers the scene stage kinds.
pub fn register(r: &mut Registry) {
    r.register(WalkClips).register(ScenePrep).register(FloorRefine).register(ObjectPrep).register(Split).register(PlacementStage).register(WalkAlign).register(crate::filter::PenFilter).register(crate::export::Export).register(DecimateStage);
}

// ---------------------------------------------------------------------------------------
// walk_clips

/// `walk_clips` (source): BABEL walking segments of AMASS SMPL-X motions, resampled.
pub struct WalkClips;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkClipsParams {
    /// BABEL label files inside the `babel` input.
    pub label_files: Vec<String>,
    pub min_seconds: f64,
    pub max_seconds: f64,
    /// AMASS subsets kept (HUMANISE's list by default); empty keeps all.
    pub subsets: Vec<String>,
    pub fps: f64,
    /// Source motions below this frame rate are rejected.
    pub min_source_fps: f64,
    /// A root step larger than this between output frames is a teleport.
    pub max_root_step_m: f32,
    /// A clip whose root travels less than this (xy) is not walking.
    pub min_travel_m: f32,
    /// Keep at most this many clips (0 = all), the first by key.
    pub max_clips: usize,
}

impl Default for WalkClipsParams {
    fn default() -> Self {
        let r = geom::babel::WalkRules::default();
        WalkClipsParams {
            label_files: vec!["train.json".into(), "val.json".into()],
            min_seconds: r.min_s,
            max_seconds: r.max_s,
            subsets: r.subsets,
            fps: 30.0,
            min_source_fps: 30.0,
            max_root_step_m: 0.5,
            min_travel_m: 0.3,
            max_clips: 0,
        }
    }
}

impl Stage for WalkClips {
    type Params = WalkClipsParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "walk_clips",
            code_version: "1",
            shape: Shape::Source,
            description: "BABEL walking segments of AMASS SMPL-X motions, resampled, checked",
            inputs: vec![],
            output: "walk_clip",
            metrics: vec![
                Metric::new("frames", MetricType::I64, "", "frames after resampling"),
                Metric::new("duration_s", MetricType::F64, "s", "segment length"),
                Metric::new("source_fps", MetricType::F64, "Hz", "frame rate of the AMASS file"),
                Metric::new("travel_m", MetricType::F64, "m", "root travel in xy over the clip"),
                Metric::new("max_root_step_m", MetricType::F64, "m", "largest root step between output frames"),
                Metric::new("babel_sid", MetricType::Str, "", "BABEL sequence id"),
                Metric::new("label", MetricType::Str, "", "BABEL processed label"),
            ],
            datasets: vec!["babel", "amass"],
        }
    }
    fn plan(&self, p: &WalkClipsParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let rules = geom::babel::WalkRules { min_s: p.min_seconds, max_s: p.max_seconds, subsets: p.subsets.clone(), ..Default::default() };
        let mut tasks = Vec::new();
        for file in &p.label_files {
            if !view.file_exists("babel", file) {
                continue;
            }
            let bytes = view.read_file("babel", file)?;
            let babel = geom::babel::read_babel_bytes(&bytes, &format!("babel/{file}"))?;
            for seg in geom::babel::walking_segments(&babel, &rules) {
                let key = format!("{}_{:05}", seg.sid, (seg.start_t * 1000.0).round() as i64);
                let t = TaskSpec::new(format!("walk_{key}")).args(serde_json::json!({
                    "sid": seg.sid, "path": seg.smplx_path, "start_t": seg.start_t, "end_t": seg.end_t,
                    "label": seg.proc_label.clone().unwrap_or_default(),
                }));
                // A segment whose AMASS file is absent is planned anyway: it fails with the path.
                tasks.push(t.file("amass", &seg.smplx_path));
            }
        }
        if tasks.is_empty() && !p.label_files.iter().any(|f| view.file_exists("babel", f)) {
            anyhow::bail!("none of the BABEL label files {:?} exists in the `babel` input", p.label_files);
        }
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        tasks.dedup_by(|a, b| a.key == b.key);
        if p.max_clips > 0 {
            tasks.truncate(p.max_clips);
        }
        Ok(tasks)
    }
    fn run(&self, p: &WalkClipsParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let a = task.args;
        let path = a["path"].as_str().unwrap_or_default();
        let (start, end) = (a["start_t"].as_f64().unwrap_or(0.0), a["end_t"].as_f64().unwrap_or(0.0));
        let amass = match geom::npz::read_amass_bytes(task.file("amass", path)?, &format!("amass/{path}")) {
            Ok(m) => m,
            // The reader refuses non-finite arrays (a format error); for clip selection that
            // is a rejection with its reason (METHOD.md 1), not a failure of the run.
            Err(geom::Error::Format { problem, .. }) if problem.contains("not finite") => {
                return Ok(Outcome::rejected(format!("NaN or inf in the motion: {problem}")).metric("babel_sid", a["sid"].as_str().unwrap_or_default()));
            }
            Err(e) => return Err(e.into()),
        };
        let base = Outcome::ok()
            .metric("duration_s", end - start)
            .metric("source_fps", amass.mocap_frame_rate)
            .metric("babel_sid", a["sid"].as_str().unwrap_or_default())
            .metric("label", a["label"].as_str().unwrap_or_default());
        let reject = |reason: String| Outcome { rejected: Some(reason), ..base.clone() };
        if amass.poses.iter().chain(amass.trans.iter()).any(|v| !v.is_finite()) {
            return Ok(reject("NaN or inf in the motion".into()));
        }
        if amass.mocap_frame_rate < p.min_source_fps {
            return Ok(reject(format!("low frame rate: {} Hz < {} Hz", amass.mocap_frame_rate, p.min_source_fps)));
        }
        let res = geom::babel::resample(&amass, start, end, p.fps);
        let motion = Motion::from_amass(&res);
        if (motion.frames() as f64) < p.min_seconds * p.fps - 1.0 {
            return Ok(reject(format!("too short: {} frames after resampling (the motion file ends at {:.2} s)", motion.frames(), amass.frame_count() as f64 / amass.mocap_frame_rate)));
        }
        let mut max_step = 0f32;
        for w in motion.transl.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2) + (w[1][2] - w[0][2]).powi(2)).sqrt();
            max_step = max_step.max(d);
        }
        let (f, l) = (motion.transl[0], motion.transl[motion.frames() - 1]);
        let travel = (l[0] - f[0]).hypot(l[1] - f[1]);
        let out = base.metric("frames", motion.frames()).metric("travel_m", travel as f64).metric("max_root_step_m", max_step as f64);
        if max_step > p.max_root_step_m {
            return Ok(Outcome { rejected: Some(format!("teleporting root: a {max_step:.2} m step between frames (> {} m)", p.max_root_step_m)), ..out });
        }
        if travel < p.min_travel_m {
            return Ok(Outcome { rejected: Some(format!("not walking: the root travels {travel:.2} m (< {} m)", p.min_travel_m)), ..out });
        }
        Ok(out.part("motion.parquet", motion.to_parquet()?))
    }
}

// ---------------------------------------------------------------------------------------
// scene_prep

/// `scene_prep` (source, per scene): alignment, floor at z = 0, grids.
pub struct ScenePrep;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenePrepParams {
    /// Folder of scene folders inside the `scannet` input.
    pub scans_dir: String,
    /// Only these scenes (empty: all).
    pub scenes: Vec<String>,
    /// Keep at most this many scenes (0 = all), the first by id.
    pub max_scenes: usize,
    /// FA-QEM ratio of the decimated collision copy (none when absent).
    pub collision_ratio: Option<f64>,
    #[serde(flatten)]
    pub grids: GridSettings,
}

impl Default for ScenePrepParams {
    fn default() -> Self {
        ScenePrepParams { scans_dir: "scans".into(), scenes: vec![], max_scenes: 0, collision_ratio: None, grids: GridSettings::default() }
    }
}

fn scene_metrics() -> Vec<Metric> {
    vec![
        Metric::new("vertices", MetricType::I64, "", "scene vertices"),
        Metric::new("triangles", MetricType::I64, "", "scene triangles"),
        Metric::new("receptacles", MetricType::I64, "", "receptacle instances"),
        Metric::new("occupied_voxels", MetricType::I64, "", "occupied voxels of the occupancy grid"),
    ]
}

fn scene_files(dir: &str, id: &str) -> [(String, bool); 5] {
    [
        (format!("{dir}/{id}/{id}_vh_clean_2.ply"), true),
        (format!("{dir}/{id}/{id}_vh_clean_2.labels.ply"), true),
        (format!("{dir}/{id}/{id}_vh_clean_2.0.010000.segs.json"), false),
        (format!("{dir}/{id}/{id}.aggregation.json"), false),
        (format!("{dir}/{id}/{id}.txt"), false),
    ]
}

impl Stage for ScenePrep {
    type Params = ScenePrepParams;
    fn info(&self) -> StageInfo {
        let mut metrics = scene_metrics();
        metrics.push(Metric::new("floor_offset_m", MetricType::F64, "m", "z translation that put the floor's mean at z = 0"));
        metrics.push(Metric::new("collision_triangles", MetricType::I64, "", "triangles of the decimated collision copy"));
        StageInfo {
            kind: "scene_prep",
            code_version: "1",
            shape: Shape::Source,
            description: "ScanNet scene: axis alignment, floor to z = 0, occupancy, receptacle SDF, floor height field",
            inputs: vec![],
            output: "scene",
            metrics,
            datasets: vec!["scannet"],
        }
    }
    fn plan(&self, p: &ScenePrepParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let files = view.list_files("scannet", &p.scans_dir)?;
        let mut ids: Vec<String> = files
            .iter()
            .filter_map(|f| f.strip_suffix("_vh_clean_2.labels.ply"))
            .filter_map(|f| f.rsplit('/').next().map(|s| s.to_string()))
            .filter(|id| p.scenes.is_empty() || p.scenes.contains(id))
            .collect();
        ids.sort();
        ids.dedup();
        if p.max_scenes > 0 {
            ids.truncate(p.max_scenes);
        }
        let label_map = view.file_exists("scannet", "scannetv2-labels.combined.tsv");
        Ok(ids
            .into_iter()
            .map(|id| {
                let mut t = TaskSpec::new(id.clone());
                for (f, required) in scene_files(&p.scans_dir, &id) {
                    if required || view.file_exists("scannet", &f) {
                        t = t.file("scannet", &f);
                    }
                }
                if label_map {
                    t = t.file("scannet", "scannetv2-labels.combined.tsv");
                }
                t
            })
            .collect())
    }
    fn run(&self, p: &ScenePrepParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let id = task.key;
        let [mesh_f, labels_f, segs_f, agg_f, txt_f] = scene_files(&p.scans_dir, id);
        let opt = |f: &(String, bool)| task.file("scannet", &f.0).ok();
        let files = ScanNetFiles {
            scene_id: id,
            mesh_ply: task.file("scannet", &mesh_f.0)?,
            labels_ply: opt(&labels_f),
            segs_json: opt(&segs_f),
            aggregation_json: opt(&agg_f),
            scene_txt: opt(&txt_f),
            label_map_tsv: task.file("scannet", "scannetv2-labels.combined.tsv").ok(),
        };
        let scene = load_scannet_scene(&files)?;
        let mut mesh = scene.mesh;
        let alignment = scene.axis_alignment;
        let dz = align_and_floor(&mut mesh, alignment, &p.grids.floor_labels)?;
        let mut transform = alignment.unwrap_or([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]);
        for c in 0..4 {
            transform[2][c] += dz * transform[3][c];
        }
        let collision = match p.collision_ratio {
            Some(r) => Some(collision_copy(&mesh, r)?),
            None => None,
        };
        let derived = derive(&mesh, &p.grids)?;
        let ps = PreparedScene::new(id, transform, dz, mesh, collision, derived, false);
        let mut out = scene_outcome(&ps)?.metric("floor_offset_m", dz as f64);
        if let Some(c) = &ps.collision {
            out = out.metric("collision_triangles", c.triangles.len());
        }
        Ok(out)
    }
}

fn scene_outcome(ps: &PreparedScene) -> anyhow::Result<Outcome> {
    let mut out = Outcome::ok()
        .metric("vertices", ps.mesh.positions.len())
        .metric("triangles", ps.mesh.triangles.len())
        .metric("receptacles", ps.meta.receptacles.len())
        .metric("occupied_voxels", ps.occupancy.iter().filter(|&&v| v != 0).count());
    for (name, bytes) in ps.encode()? {
        out = out.part(&name, bytes);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------
// floor_refine

/// `floor_refine` (map, per scene): piecewise-rigid refinement, grids recomputed.
pub struct FloorRefine;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FloorRefineParams {
    #[serde(flatten)]
    pub refine: FloorRefineSettings,
    /// Grid settings for the refined scene (as `scene_prep`'s).
    pub grids: GridSettings,
    /// Floor ground truth inside the `scannet` input, `{scene}` replaced by the scene id;
    /// used for the residual metrics when the file exists (synthetic worlds have it).
    pub truth_file: String,
}

impl Default for FloorRefineParams {
    fn default() -> Self {
        FloorRefineParams { refine: FloorRefineSettings::default(), grids: GridSettings::default(), truth_file: "scans/{scene}/floor_truth.json".into() }
    }
}

/// Ground truth of a synthetic floor (`mogras synth`'s `floor_truth.json`, format
/// "mogras synthetic floor truth v1"): the warped floor's height on a grid, in the aligned
/// frame (the scene file after its axisAlignment).
#[derive(Clone, Debug, Deserialize)]
pub struct FloorTruth {
    pub format: String,
    pub frame: String,
    pub grid: FloorTruthGrid,
    /// The room's floor outline (xy); grid points outside it are not floor.
    #[serde(default)]
    pub floor_polygon: Vec<[f32; 2]>,
}

/// Even-odd point-in-polygon test.
fn inside_polygon(poly: &[[f32; 2]], x: f32, y: f32) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a[1] > y) != (b[1] > y) && x < (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
    }
    inside
}

#[derive(Clone, Debug, Deserialize)]
pub struct FloorTruthGrid {
    pub origin: [f32; 2],
    pub spacing: f32,
    pub nx: usize,
    pub ny: usize,
    /// `heights[iy][ix]` = floor height at (origin + ix·spacing, origin + iy·spacing).
    pub heights: Vec<Vec<f32>>,
}

impl Stage for FloorRefine {
    type Params = FloorRefineParams;
    fn info(&self) -> StageInfo {
        let mut metrics = scene_metrics();
        metrics.extend([
            Metric::new("residual_rms_m", MetricType::F64, "m", "RMS floor height after refinement, on the known floor truth"),
            Metric::new("residual_max_m", MetricType::F64, "m", "largest |floor height| after refinement, on the known floor truth"),
            Metric::new("residual_rms_before_m", MetricType::F64, "m", "the same before refinement"),
            Metric::new("residual_max_before_m", MetricType::F64, "m", "the same before refinement"),
            Metric::new("nonfloor_edge_change_median", MetricType::F64, "", "median relative edge-length change of non-floor triangles"),
            Metric::new("windows", MetricType::I64, "", "refinement windows"),
            Metric::new("windows_fitted", MetricType::I64, "", "windows with enough floor to fit their own plane"),
        ]);
        StageInfo {
            kind: "floor_refine",
            code_version: "3",
            shape: Shape::Map,
            description: "piecewise-rigid floor refinement: robust plane per window, transforms blended",
            inputs: vec![Slot { name: "scenes", accepts: "scene", description: "prepared scenes" }],
            output: "scene",
            metrics,
            datasets: vec!["scannet"],
        }
    }
    fn plan(&self, p: &FloorRefineParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        Ok(view
            .upstream("scenes")?
            .iter()
            .map(|u| {
                let t = TaskSpec::new(u.key.clone()).item("scenes", &u.key);
                let truth = p.truth_file.replace("{scene}", &u.key);
                if !p.truth_file.is_empty() && view.file_exists("scannet", &truth) {
                    t.file("scannet", &truth).args(serde_json::json!({ "truth": truth }))
                } else {
                    t
                }
            })
            .collect())
    }
    fn run(&self, p: &FloorRefineParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let ps = PreparedScene::decode(task.one("scenes")?)?;
        let floor = floor_points(&ps.mesh, &p.grids.floor_labels);
        let field = fit_floor(&floor, &p.refine)?;
        let mut mesh = ps.mesh.clone();
        for v in &mut mesh.positions {
            *v = field.apply(*v);
        }
        let labels = ps.mesh.labels.clone().unwrap_or_default();
        let nonfloor = |i: usize| !p.grids.floor_labels.contains(&labels[i]);
        let edge = median_edge_change(&ps.mesh.positions, &mesh.positions, &ps.mesh.triangles, nonfloor);
        let collision = ps.collision.as_ref().map(|c| {
            let mut c = c.clone();
            for v in &mut c.positions {
                *v = field.apply(*v);
            }
            c
        });
        let derived = derive(&mesh, &p.grids)?;
        let refined = PreparedScene::new(task.key, ps.meta.transform, ps.meta.floor_offset, mesh, collision, derived, true);
        let mut out = scene_outcome(&refined)?
            .metric("windows", field.planes.len())
            .metric("windows_fitted", field.fitted)
            .metric("nonfloor_edge_change_median", edge.unwrap_or(f64::NAN));
        if let Some(truth) = truth_points(task, p)? {
            // Truth in the aligned frame → prepared frame (the floor offset) → refined.
            let before: Vec<[f32; 3]> = truth.iter().map(|&q| [q[0], q[1], q[2] + ps.meta.floor_offset]).collect();
            let after: Vec<[f32; 3]> = before.iter().map(|&q| field.apply(q)).collect();
            let (r0, m0) = height_residual(&before);
            let (r1, m1) = height_residual(&after);
            out = out.metric("residual_rms_before_m", r0).metric("residual_max_before_m", m0).metric("residual_rms_m", r1).metric("residual_max_m", m1);
        }
        Ok(out)
    }
}

fn truth_points(task: &TaskCtx<'_>, _p: &FloorRefineParams) -> anyhow::Result<Option<Vec<[f32; 3]>>> {
    let Some(path) = task.args["truth"].as_str() else { return Ok(None) };
    let t: FloorTruth = serde_json::from_slice(task.file("scannet", path)?).map_err(|e| anyhow::anyhow!("scannet/{path}: {e}"))?;
    anyhow::ensure!(t.format.starts_with("mogras synthetic floor truth v1"), "scannet/{path}: unknown format `{}`", t.format);
    anyhow::ensure!(t.frame.starts_with("aligned"), "scannet/{path}: the truth must be in the aligned frame, found `{}`", t.frame);
    let g = &t.grid;
    anyhow::ensure!(g.heights.len() == g.ny && g.heights.iter().all(|r| r.len() == g.nx), "scannet/{path}: heights are not {} x {}", g.ny, g.nx);
    let mut pts = Vec::with_capacity(g.nx * g.ny);
    for (j, row) in g.heights.iter().enumerate() {
        for (i, &h) in row.iter().enumerate() {
            let (x, y) = (g.origin[0] + i as f32 * g.spacing, g.origin[1] + j as f32 * g.spacing);
            if h.is_finite() && (t.floor_polygon.len() < 3 || inside_polygon(&t.floor_polygon, x, y)) {
                pts.push([x, y, h]);
            }
        }
    }
    Ok(Some(pts))
}

// ---------------------------------------------------------------------------------------
// object_prep

/// `object_prep` (source): object meshes, resting frame (xy centred, lowest point at z = 0).
pub struct ObjectPrep;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectPrepParams {
    /// Folder inside the `objects` input.
    pub dir: String,
    /// Only these objects (empty: all).
    pub objects: Vec<String>,
}

impl Default for ObjectPrepParams {
    fn default() -> Self {
        ObjectPrepParams { dir: String::new(), objects: vec![] }
    }
}

impl Stage for ObjectPrep {
    type Params = ObjectPrepParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "object_prep",
            code_version: "1",
            shape: Shape::Source,
            description: "object meshes (PLY/OBJ, metres) in a resting frame",
            inputs: vec![],
            output: "object",
            metrics: vec![
                Metric::new("vertices", MetricType::I64, "", "object vertices"),
                Metric::new("triangles", MetricType::I64, "", "object triangles"),
                Metric::new("radius_m", MetricType::F64, "m", "footprint radius about the centre"),
                Metric::new("height_m", MetricType::F64, "m", "object height"),
            ],
            datasets: vec!["objects"],
        }
    }
    fn plan(&self, p: &ObjectPrepParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let files = view.list_files("objects", &p.dir)?;
        let mut tasks = Vec::new();
        for f in files {
            let name = f.rsplit('/').next().unwrap_or(&f);
            let Some(stem) = name.strip_suffix(".ply").or_else(|| name.strip_suffix(".obj")) else { continue };
            if f.contains('/') && f.rsplit_once('/').map(|(d, _)| d) != Some(p.dir.trim_end_matches('/')) {
                continue; // only the folder itself
            }
            if !p.objects.is_empty() && !p.objects.iter().any(|o| o == stem) {
                continue;
            }
            tasks.push(TaskSpec::new(stem.to_string()).file("objects", &f).args(serde_json::json!({ "file": f })));
        }
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        if let Some(w) = tasks.windows(2).find(|w| w[0].key == w[1].key) {
            anyhow::bail!("object `{}` exists as both .ply and .obj", w[0].key);
        }
        Ok(tasks)
    }
    fn run(&self, _p: &ObjectPrepParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let file = task.args["file"].as_str().unwrap_or_default().to_string();
        let bytes = task.file("objects", &file)?;
        let name = format!("objects/{file}");
        let mut mesh = if file.ends_with(".obj") { geom::obj::read_obj_bytes(bytes, &name)? } else { geom::ply::read_ply_bytes(bytes, &name)? };
        mesh.validate().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        let (lo, hi) = mesh.bounds().ok_or_else(|| anyhow::anyhow!("{name}: no vertices"))?;
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]];
        for p in &mut mesh.positions {
            for k in 0..3 {
                p[k] -= c[k];
            }
        }
        let shape = PlacedObjectShape::new(&mesh);
        Ok(Outcome::ok()
            .metric("vertices", mesh.positions.len())
            .metric("triangles", mesh.triangles.len())
            .metric("radius_m", shape.radius as f64)
            .metric("height_m", (hi[2] - lo[2]) as f64)
            .part("object.glb", geom::gltf_io::write_glb_bytes(&mesh)?))
    }
}

// ---------------------------------------------------------------------------------------
// split

/// `split` (global): scenes and objects to train/val/test, disjoint in both.
pub struct Split;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitParams {
    /// train, val, test shares of the scenes (thesis table 4.2: 427 / 27 / 53).
    pub scene_ratios: [f64; 3],
    /// train, val, test shares of the objects (thesis table 4.2: 37 / 4 / 6).
    pub object_ratios: [f64; 3],
}

impl Default for SplitParams {
    fn default() -> Self {
        SplitParams { scene_ratios: [427.0, 27.0, 53.0], object_ratios: [37.0, 4.0, 6.0] }
    }
}

pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// The `split` table: one row per scene or object.
pub fn split_schema() -> TableSchema {
    TableSchema::new(
        "split",
        "assignment of scenes and objects to train/val/test (disjoint)",
        vec![
            Field::new("kind", ColumnType::Utf8, "`scene` or `object`"),
            Field::new("id", ColumnType::Utf8, "scene id or object name"),
            Field::new("split", ColumnType::Utf8, "train, val or test"),
        ],
    )
}

/// Counts per split by largest remainder, so that every split with a positive share gets at
/// least one member when there are enough.
fn split_counts(n: usize, ratios: [f64; 3]) -> [usize; 3] {
    let total: f64 = ratios.iter().map(|r| r.max(0.0)).sum();
    if n == 0 || total <= 0.0 {
        return [n, 0, 0];
    }
    let exact: Vec<f64> = ratios.iter().map(|r| r.max(0.0) / total * n as f64).collect();
    let mut c: [usize; 3] = [0, 1, 2].map(|k| exact[k].floor() as usize);
    let positive = ratios.iter().filter(|r| **r > 0.0).count();
    if n >= positive {
        for k in 0..3 {
            if ratios[k] > 0.0 && c[k] == 0 {
                c[k] = 1;
            }
        }
    }
    while c.iter().sum::<usize>() > n {
        let k = (0..3).max_by_key(|&k| c[k]).expect("three splits");
        c[k] -= 1;
    }
    while c.iter().sum::<usize>() < n {
        let k = (0..3).max_by(|&a, &b| (exact[a] - c[a] as f64).total_cmp(&(exact[b] - c[b] as f64))).expect("three splits");
        c[k] += 1;
    }
    c
}

impl Stage for Split {
    type Params = SplitParams;
    fn info(&self) -> StageInfo {
        let mut metrics = Vec::new();
        for (name, desc) in [
            ("scenes_train", "scenes in train"),
            ("scenes_val", "scenes in val"),
            ("scenes_test", "scenes in test"),
            ("objects_train", "objects in train"),
            ("objects_val", "objects in val"),
            ("objects_test", "objects in test"),
        ] {
            metrics.push(Metric::new(name, MetricType::I64, "", desc));
        }
        StageInfo {
            kind: "split",
            code_version: "1",
            shape: Shape::Global,
            description: "assigns scenes and objects to train/val/test before any pairing",
            inputs: vec![
                Slot { name: "scenes", accepts: "scene", description: "prepared scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
            ],
            output: "split",
            metrics,
            datasets: vec![],
        }
    }
    fn plan(&self, _p: &SplitParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        // Only the ids matter: they travel as args, so a rerun of a scene that keeps its id
        // does not reshuffle the split.
        let scenes: Vec<&str> = view.upstream("scenes")?.iter().map(|u| u.key.as_str()).collect();
        let objects: Vec<&str> = view.upstream("objects")?.iter().map(|u| u.key.as_str()).collect();
        Ok(vec![TaskSpec::new("all").args(serde_json::json!({ "scenes": scenes, "objects": objects }))])
    }
    fn run(&self, p: &SplitParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let list = |k: &str| -> Vec<String> { task.args[k].as_array().map(|a| a.iter().filter_map(|v| v.as_str().map(String::from)).collect()).unwrap_or_default() };
        let (mut scenes, mut objects) = (list("scenes"), list("objects"));
        scenes.shuffle(&mut task.rng);
        objects.shuffle(&mut task.rng);
        let schema = split_schema();
        let mut rows: Vec<(String, String, &str)> = Vec::new();
        let mut out = Outcome::ok();
        for (kind, ids, ratios) in [("scene", &scenes, p.scene_ratios), ("object", &objects, p.object_ratios)] {
            let counts = split_counts(ids.len(), ratios);
            let mut it = ids.iter();
            for (k, n) in counts.iter().enumerate() {
                for id in it.by_ref().take(*n) {
                    rows.push((kind.to_string(), id.clone(), SPLITS[k]));
                }
                let metric = format!("{kind}s_{}", SPLITS[k]);
                out = out.metric(&metric, *n);
            }
        }
        rows.sort();
        let mut b = TableBuilder::new(&schema);
        for (kind, id, split) in rows {
            b.push(vec![Cell::Str(kind), Cell::Str(id), Cell::Str(split.to_string())])?;
        }
        Ok(out.part("split.parquet", b.to_parquet()?))
    }
}

/// Reads the split table: (kind, id) → split.
pub fn read_split(bytes: &[u8]) -> anyhow::Result<BTreeMap<(String, String), String>> {
    let t = Table::from_parquet(bytes, &split_schema())?;
    let (k, i, s) = (t.strings("kind")?, t.strings("id")?, t.strings("split")?);
    Ok(k.into_iter().zip(i).zip(s).map(|((k, i), s)| ((k, i), s)).collect())
}

// ---------------------------------------------------------------------------------------
// placement

/// `placement` (fan-out: scene × object of the same split).
pub struct PlacementStage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlacementParams {
    /// Placements tried per (scene, object) pair.
    pub per_pair: usize,
    /// Use the scene's decimated collision copy for the signed distance when it has one.
    pub use_collision_copy: bool,
    #[serde(flatten)]
    pub settings: PlacementSettings,
}

impl Default for PlacementParams {
    fn default() -> Self {
        PlacementParams { per_pair: 2, use_collision_copy: true, settings: PlacementSettings::default() }
    }
}

/// The `placement` table: one row, the object's pose in the scene.
pub fn placement_schema() -> TableSchema {
    TableSchema::new(
        "placement",
        "an object placed on a receptacle of a scene",
        vec![
            Field::new("scene", ColumnType::Utf8, "scene id"),
            Field::new("object", ColumnType::Utf8, "object name"),
            Field::new("split", ColumnType::Utf8, "train, val or test"),
            Field::new("receptacle_instance", ColumnType::Int64, "instance id of the support"),
            Field::new("receptacle_label", ColumnType::Utf8, "NYU40 name of the support"),
            Field::new("translation", ColumnType::F32Vec(3), "object origin (resting frame) in the scene").unit("m").frame("prepared scene, z up"),
            Field::new("yaw", ColumnType::Float32, "object rotation about +z").unit("rad"),
            Field::new("surface_height_m", ColumnType::Float32, "support height above the floor").unit("m"),
            Field::new("clearance_m", ColumnType::Float32, "distance to scene geometry other than the support").unit("m"),
            Field::new("edge_margin_m", ColumnType::Float32, "free surface around the footprint").unit("m"),
            Field::new("stand_xy", ColumnType::F32Vec(2), "a free standing spot next to the receptacle").unit("m").frame("prepared scene, z up"),
        ],
    )
}

impl Stage for PlacementStage {
    type Params = PlacementParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "placement",
            code_version: "2",
            shape: Shape::FanOut,
            description: "objects on receptacle tops: highest support, collision-free, edge margin, reachable",
            inputs: vec![
                Slot { name: "scenes", accepts: "scene", description: "prepared or refined scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
                Slot { name: "split", accepts: "split", description: "the split assignment" },
            ],
            output: "placement",
            metrics: vec![
                Metric::new("receptacle", MetricType::Str, "", "NYU40 name of the support"),
                Metric::new("surface_height_m", MetricType::F64, "m", "support height above the floor"),
                Metric::new("clearance_m", MetricType::F64, "m", "distance to other scene geometry"),
                Metric::new("edge_margin_m", MetricType::F64, "m", "free surface around the footprint"),
                Metric::new("attempts", MetricType::I64, "", "candidates tried"),
                Metric::new("split", MetricType::Str, "", "train, val or test"),
            ],
            datasets: vec![],
        }
    }
    fn plan(&self, p: &PlacementParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let splits = view.upstream("split")?;
        let Some(s) = splits.first() else { return Ok(vec![]) };
        let table = read_split(view.load("split", &s.key)?.part("split.parquet")?)?;
        let mut tasks = Vec::new();
        for scene in view.upstream("scenes")? {
            let Some(ss) = table.get(&("scene".to_string(), scene.key.clone())) else { continue };
            for object in view.upstream("objects")? {
                if table.get(&("object".to_string(), object.key.clone())) != Some(ss) {
                    continue;
                }
                for k in 0..p.per_pair {
                    tasks.push(
                        TaskSpec::new(format!("{}/{}/p{k}", scene.key, object.key))
                            .item("scenes", &scene.key)
                            .item("objects", &object.key)
                            .args(serde_json::json!({ "split": ss })),
                    );
                }
            }
        }
        Ok(tasks)
    }
    fn run(&self, p: &PlacementParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let split = task.args["split"].as_str().unwrap_or_default().to_string();
        let scene_item = task.one("scenes")?;
        let ps = PreparedScene::decode(scene_item)?;
        let scene_id = scene_item.key.clone();
        let scene_digest = scene_item.digest.clone();
        let obj_item = task.one("objects")?;
        let object = geom::gltf_io::read_gltf_bytes(obj_item.part("object.glb")?, &format!("{}/object.glb", obj_item.key))?;
        let object_id = obj_item.key.clone();
        let shape = PlacedObjectShape::new(&object);
        let use_copy = p.use_collision_copy && ps.collision.is_some();
        let geo = PLACEMENT_SCENES.get_or_try(&format!("{scene_digest}/{use_copy}"), || -> anyhow::Result<_> {
            let collision: &Mesh = if use_copy { ps.collision.as_ref().expect("checked") } else { &ps.mesh };
            let tris = crate::prep::occupying_triangles(collision, &crate::prep::GridSettings::default().free_labels);
            let sdf = SignedDistance::new(&collision.positions, &tris);
            Ok((collision.clone(), tris, sdf))
        })?;
        let (collision, tris, sdf) = (&geo.0, &geo.1, &geo.2);
        let occupied = |q: [f32; 3]| ps.occupied(q);
        let queries = SceneQueries { scene: collision, sdf, occupied: &occupied, voxel: ps.meta.occupancy.spacing, floor: &ps.floor };
        // Receptacles in random order (seeded), each tried in turn.
        let mut tops: Vec<_> = ps.meta.receptacles.iter().filter_map(|r| top_surface(&ps.mesh, r.instance, &p.settings).map(|t| (r, t))).collect();
        if tops.is_empty() {
            return Ok(Outcome::rejected("no receptacle with an upward-facing top in the reach band").metric("split", split));
        }
        tops.shuffle(&mut task.rng);
        let mut reasons = Vec::new();
        let mut attempts = 0;
        for (rec, top) in &tops {
            // The collision mesh may be decimated: support is checked on the full scene's top.
            let others = PLACEMENT_OTHERS.get_or_try(&format!("{scene_digest}/{use_copy}/{}", rec.instance), || -> anyhow::Result<_> { Ok(crate::placement::others_bvh(collision, tris, rec.instance)) })?;
            match place(&queries, top, &others, &shape, &p.settings, &mut task.rng) {
                Ok(pl) => {
                    attempts += pl.attempts;
                    let schema = placement_schema();
                    let mut b = TableBuilder::new(&schema);
                    b.push(vec![
                        Cell::Str(scene_id.clone()),
                        Cell::Str(object_id.clone()),
                        Cell::Str(split.clone()),
                        Cell::I64(rec.instance as i64),
                        Cell::Str(rec.name.clone()),
                        Cell::F32Vec(pl.translation.to_vec()),
                        Cell::F32(pl.yaw),
                        Cell::F32(pl.surface_height_m),
                        Cell::F32(pl.clearance_m),
                        Cell::F32(pl.edge_margin_m),
                        Cell::F32Vec(pl.stand_xy.to_vec()),
                    ])?;
                    return Ok(Outcome::ok()
                        .metric("receptacle", rec.name.as_str())
                        .metric("surface_height_m", pl.surface_height_m as f64)
                        .metric("clearance_m", pl.clearance_m as f64)
                        .metric("edge_margin_m", pl.edge_margin_m as f64)
                        .metric("attempts", attempts)
                        .metric("split", split)
                        .part("placement.parquet", b.to_parquet()?));
                }
                Err(rej) => {
                    attempts += p.settings.attempts;
                    reasons.push(format!("{} {}: {}", rec.name, rec.instance, rej.reason()));
                }
            }
        }
        Ok(Outcome::rejected(reasons.join("; ")).metric("attempts", attempts).metric("split", split))
    }
}

/// Every table schema of these stages.
pub fn schemas() -> Vec<TableSchema> {
    vec![crate::motion::motion_schema(), split_schema(), placement_schema(), crate::filter::contacts_schema(), crate::export::sequences_schema(), crate::export::frames_schema()]
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipeline::Dep;

    /// An AMASS motion walking along +x at `speed` m/s (pose zero), `seconds` long.
    fn amass(seconds: f64, fps: f64, speed: f32) -> geom::npz::AmassMotion {
        let n = (seconds * fps) as usize + 1;
        let poses = ndarray::Array2::<f32>::zeros((n, 165));
        let trans = ndarray::Array2::from_shape_fn((n, 3), |(i, k)| if k == 0 { speed * i as f32 / fps as f32 } else if k == 2 { 0.9 } else { 0.0 });
        geom::npz::AmassMotion { poses, trans, betas: vec![0.0; 16], mocap_frame_rate: fps, gender: Some("neutral".into()), surface_model_type: Some("smplx".into()) }
    }

    fn run_clip(m: &geom::npz::AmassMotion, start: f64, end: f64) -> Outcome {
        let bytes = geom::npz::write_amass_bytes(m).unwrap();
        let args = serde_json::json!({ "sid": "1", "path": "S/a_stageii.npz", "start_t": start, "end_t": end, "label": "walk" });
        let deps = vec![Dep::File { input: "amass".into(), path: "S/a_stageii.npz".into() }];
        let mut ctx = TaskCtx::detached("clips", "walk_1_00000", &args, &deps, vec![], vec![("amass".into(), "S/a_stageii.npz".into(), bytes)], 0);
        WalkClips.run(&WalkClipsParams::default(), &mut ctx).unwrap()
    }

    #[test]
    fn walk_clips_rejects_with_reasons() {
        let good = run_clip(&amass(3.0, 120.0, 1.2), 0.5, 2.5);
        assert!(good.rejected.is_none(), "{:?}", good.rejected);
        assert!(good.parts.contains_key("motion.parquet"));
        let mut nan = amass(3.0, 120.0, 1.2);
        nan.trans[[10, 1]] = f32::NAN;
        assert!(run_clip(&nan, 0.5, 2.5).rejected.unwrap().contains("NaN"));
        assert!(run_clip(&amass(3.0, 24.0, 1.2), 0.5, 2.5).rejected.unwrap().contains("low frame rate"));
        let mut jump = amass(3.0, 120.0, 1.2);
        for i in 150..jump.trans.nrows() {
            jump.trans[[i, 1]] += 1.0;
        }
        assert!(run_clip(&jump, 0.5, 2.5).rejected.unwrap().contains("teleporting root"));
        assert!(run_clip(&amass(3.0, 120.0, 0.05), 0.5, 2.5).rejected.unwrap().contains("not walking"));
        // The segment runs past the end of the motion file: too short once resampled.
        assert!(run_clip(&amass(1.2, 120.0, 1.2), 0.9, 2.9).rejected.unwrap().contains("too short"));
    }

    #[test]
    fn split_is_disjoint_deterministic_and_proportional() {
        let scenes: Vec<String> = (0..20).map(|i| format!("scene{i:04}_00")).collect();
        let objects: Vec<String> = (0..9).map(|i| format!("obj{i}")).collect();
        let args = serde_json::json!({ "scenes": scenes, "objects": objects });
        let run = |seed| {
            let mut ctx = TaskCtx::detached("split", "all", &args, &[], vec![], vec![], seed);
            let out = Split.run(&SplitParams::default(), &mut ctx).unwrap();
            read_split(&out.parts["split.parquet"]).unwrap()
        };
        let a = run(1);
        assert_eq!(a, run(1), "deterministic for a seed");
        assert_ne!(a, run(2), "another seed shuffles");
        assert_eq!(a.len(), 29, "each scene and object exactly once");
        let count = |kind: &str, split: &str| a.iter().filter(|((k, _), s)| k == kind && s.as_str() == split).count();
        assert_eq!(count("scene", "train") + count("scene", "val") + count("scene", "test"), 20);
        assert!(count("scene", "train") > count("scene", "test") && count("scene", "test") >= 1 && count("scene", "val") >= 1);
        assert!(count("object", "val") >= 1 && count("object", "test") >= 1);
    }

    #[test]
    fn point_in_an_l_shaped_room() {
        let l = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [2.0, 2.0], [2.0, 4.0], [0.0, 4.0]];
        assert!(inside_polygon(&l, 1.0, 3.0));
        assert!(inside_polygon(&l, 3.0, 1.0));
        assert!(!inside_polygon(&l, 3.0, 3.0));
    }

    #[test]
    fn split_counts_follow_ratios_and_fill_every_split() {
        assert_eq!(split_counts(507, [427.0, 27.0, 53.0]), [427, 27, 53]);
        assert_eq!(split_counts(10, [427.0, 27.0, 53.0]).iter().sum::<usize>(), 10);
        assert!(split_counts(10, [427.0, 27.0, 53.0]).iter().all(|&c| c >= 1));
        assert_eq!(split_counts(3, [1.0, 1.0, 1.0]), [1, 1, 1]);
        assert_eq!(split_counts(2, [1.0, 1.0, 1.0]).iter().sum::<usize>(), 2);
        assert_eq!(split_counts(0, [1.0, 1.0, 1.0]), [0, 0, 0]);
    }
}

// ---------------------------------------------------------------------------------------
// walk_align

/// `walk_align` (fan-out: placement × clips).
pub struct WalkAlign;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkAlignParams {
    /// Clips paired with each placement (sampled per placement, seeded).
    pub clips_per_placement: usize,
    /// The SMPL-X model file inside the `body` input.
    pub model_file: String,
    /// Body vertices checked against the occupancy per frame.
    pub body_samples: usize,
    #[serde(flatten)]
    pub settings: crate::walk::WalkAlignSettings,
}

impl Default for WalkAlignParams {
    fn default() -> Self {
        WalkAlignParams { clips_per_placement: 4, model_file: "SMPLX_NEUTRAL.npz".into(), body_samples: 400, settings: Default::default() }
    }
}

static PREPARED: crate::cache::DigestCache<PreparedScene> = crate::cache::DigestCache::new(4);
static WALLS: crate::cache::DigestCache<crate::walk::WallDistance> = crate::cache::DigestCache::new(4);
static MODELS: crate::cache::DigestCache<body::BodyModel> = crate::cache::DigestCache::new(2);
static PARTS: crate::cache::DigestCache<body::PartSets> = crate::cache::DigestCache::new(2);

/// A prepared-scene item, decoded once per process and shared by every stage that reads
/// scenes (walk_align, grasp, infill, pen_filter).
pub fn prepared_scene(item: &pipeline::ItemData) -> anyhow::Result<std::sync::Arc<PreparedScene>> {
    PREPARED.get_or_try(&item.digest, || PreparedScene::decode(item))
}

/// The part sets (feet, soles, hands, ...) of a task's body model file, derived once per
/// process.
pub fn body_parts(task: &TaskCtx<'_>, file: &str) -> anyhow::Result<std::sync::Arc<body::PartSets>> {
    let model = body_model(task, file)?;
    PARTS.get_or_try(task.file_digest("body", file)?, || model.part_sets(&body::PartOptions::default()).map_err(anyhow::Error::from))
}

/// The body model file of a task, parsed once per process.
pub fn body_model(task: &TaskCtx<'_>, file: &str) -> anyhow::Result<std::sync::Arc<body::BodyModel>> {
    let digest = task.file_digest("body", file)?.to_string();
    MODELS.get_or_try(&digest, || body::BodyModel::load_bytes(task.file("body", file)?, &format!("body/{file}")).map_err(anyhow::Error::from))
}

/// The parts of a sequence key `scene/object/placement/clip` (the clip key may hold `/`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SequenceKey {
    pub scene: String,
    pub object: String,
    /// The placement item's key, `scene/object/placement`.
    pub placement: String,
    pub clip: String,
}

impl SequenceKey {
    pub fn parse(key: &str) -> anyhow::Result<SequenceKey> {
        let parts: Vec<&str> = key.split('/').collect();
        anyhow::ensure!(parts.len() >= 4, "sequence key `{key}` is not scene/object/placement/clip");
        Ok(SequenceKey { scene: parts[0].into(), object: parts[1].into(), placement: parts[..3].join("/"), clip: parts[3..].join("/") })
    }
}

/// One placement row.
pub struct PlacementRow {
    pub scene: String,
    pub object: String,
    pub split: String,
    pub translation: [f32; 3],
    pub yaw: f32,
    pub receptacle: String,
}

pub fn read_placement(bytes: &[u8]) -> anyhow::Result<PlacementRow> {
    let t = Table::from_parquet(bytes, &placement_schema())?;
    anyhow::ensure!(t.rows() == 1, "a placement table has one row, found {}", t.rows());
    let tr = t.f32_vecs("translation")?;
    Ok(PlacementRow {
        scene: t.strings("scene")?.remove(0),
        object: t.strings("object")?.remove(0),
        split: t.strings("split")?.remove(0),
        translation: [tr[0], tr[1], tr[2]],
        yaw: t.f32s("yaw")?[0],
        receptacle: t.strings("receptacle_label")?.remove(0),
    })
}

impl Stage for WalkAlign {
    type Params = WalkAlignParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "walk_align",
            code_version: "1",
            shape: Shape::FanOut,
            description: "HUMANISE walk alignment: sampled end poses near the object, every check over every frame",
            inputs: vec![
                Slot { name: "placements", accepts: "placement", description: "placed objects" },
                Slot { name: "clips", accepts: "walk_clip", description: "walking clips" },
                Slot { name: "scenes", accepts: "scene", description: "the scenes the placements are in" },
            ],
            output: "aligned_walk",
            metrics: vec![
                Metric::new("candidates", MetricType::I64, "", "candidates sampled"),
                Metric::new("valid_candidates", MetricType::I64, "", "candidates that passed every check (the search stops after `scored_candidates`)"),
                Metric::new("end_distance_m", MetricType::F64, "m", "last-frame pelvis to object, xy"),
                Metric::new("facing_deg", MetricType::F64, "deg", "angle between the last-frame heading and the direction to the object"),
                Metric::new("scene_penetration_pct", MetricType::F64, "%", "body vertices in occupied voxels, worst frame"),
                Metric::new("frames", MetricType::I64, "", "frames of the aligned walk"),
            ],
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &WalkAlignParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let clips: Vec<&str> = view.upstream("clips")?.iter().map(|c| c.key.as_str()).collect();
        let mut tasks = Vec::new();
        for pl in view.upstream("placements")? {
            let scene = pl.key.split('/').next().unwrap_or_default();
            let mut rng = view.rng(&pl.key);
            let chosen: Vec<&&str> = clips.choose_multiple(&mut rng, p.clips_per_placement.min(clips.len())).collect();
            let mut chosen: Vec<&str> = chosen.into_iter().copied().collect();
            chosen.sort();
            for c in chosen {
                tasks.push(
                    TaskSpec::new(format!("{}/{c}", pl.key))
                        .item("placements", &pl.key)
                        .item("clips", c)
                        .item("scenes", scene)
                        .file("body", &p.model_file),
                );
            }
        }
        Ok(tasks)
    }
    fn run(&self, p: &WalkAlignParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        use crate::walk::{align, joints, ClipGeometry, SceneView, WallDistance};
        let placement = read_placement(task.one("placements")?.part("placement.parquet")?)?;
        let clip = Motion::from_parquet(task.one("clips")?.part("motion.parquet")?)?;
        let scene_item = task.one("scenes")?;
        let settings = &p.settings;
        let ps = prepared_scene(scene_item)?;
        // The wall distance depends on the wall labels too.
        let walls = WALLS.get_or_try(&format!("{}/{:?}", scene_item.digest, settings.wall_labels), || Ok::<_, anyhow::Error>(WallDistance::new(&ps.mesh, &settings.wall_labels, 0.05)))?;
        let model = body_model(task, &p.model_file)?;
        let (ps, walls) = (&*ps, &*walls);
        // The clip's joints and a body subsample, per frame.
        let (shaped, posed) = clip.pose(&model)?;
        let n = clip.frames();
        let nv = model.num_vertices();
        let step = (nv / p.body_samples.max(1)).max(1);
        let mut geo = ClipGeometry { joints: Vec::with_capacity(n), body: Vec::with_capacity(n) };
        for f in 0..n {
            let mut j = [[0f32; 3]; joints::BODY];
            for (k, jj) in j.iter_mut().enumerate() {
                *jj = [0, 1, 2].map(|c| posed.joints[[f, k, c]] as f32);
            }
            geo.joints.push(j);
            geo.body.push((0..nv).step_by(step).map(|v| [0, 1, 2].map(|c| posed.vertices[[f, v, c]] as f32)).collect());
        }
        let occupied = |q: [f32; 3]| ps.occupied(q);
        let view = SceneView { floor: &ps.floor, walls, occupied: &occupied };
        let object = [placement.translation[0], placement.translation[1], placement.translation[2]];
        let a = align(&geo, &view, object, settings, &mut task.rng);
        let base = Outcome::ok().metric("candidates", a.candidates).metric("valid_candidates", a.valid).metric("frames", n);
        let Some(best) = a.best else {
            return Ok(Outcome { rejected: Some(a.reason()), ..base });
        };
        // Apply the candidate to the SMPL-X parameters: the root rotates about the pelvis.
        let c = best.candidate;
        let r = glam::DMat3::from_rotation_z(c.yaw as f64);
        let t = glam::DVec3::new(c.end[0] as f64, c.end[1] as f64, 0.0) - r * glam::DVec3::new(c.anchor[0] as f64, c.anchor[1] as f64, 0.0);
        let mut out_motion = clip.clone();
        for f in 0..n {
            let go = glam::DVec3::new(clip.poses[f][0] as f64, clip.poses[f][1] as f64, clip.poses[f][2] as f64);
            let tr = glam::DVec3::new(clip.transl[f][0] as f64, clip.transl[f][1] as f64, clip.transl[f][2] as f64);
            let (go2, tr2) = body::replace_rigidly(shaped.pelvis(), go, tr, r, t);
            out_motion.poses[f][0..3].copy_from_slice(&[go2.x as f32, go2.y as f32, go2.z as f32]);
            out_motion.transl[f] = [tr2.x as f32, tr2.y as f32, tr2.z as f32];
        }
        Ok(base
            .metric("end_distance_m", best.end_distance_m as f64)
            .metric("facing_deg", best.facing_deg as f64)
            .metric("scene_penetration_pct", best.scene_penetration_pct as f64)
            .part("motion.parquet", out_motion.to_parquet()?))
    }
}

// ---------------------------------------------------------------------------------------
// decimate

/// `decimate` (map over scenes): an FA-QEM-decimated collision copy of each scene, keeping
/// its labels and instances; the scene itself and its grids pass through unchanged, and
/// `placement` uses the copy for its signed distance.
pub struct DecimateStage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecimateParams {
    /// Fraction of the scene's faces to keep.
    pub ratio: f64,
    /// FA-QEM weights over the defaults: `area=..,plane_area=..,boundary=..,normal=..,curvature=..`.
    pub weights: String,
    /// Faces of interaction regions (receptacle instances) weigh this much more.
    pub receptacle_importance: f32,
}

impl Default for DecimateParams {
    fn default() -> Self {
        DecimateParams { ratio: 0.1, weights: String::new(), receptacle_importance: 4.0 }
    }
}

impl Stage for DecimateStage {
    type Params = DecimateParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "decimate",
            code_version: "1",
            shape: Shape::Map,
            description: "FA-QEM collision copy of each scene (labels never blended, receptacles kept finer)",
            inputs: vec![Slot { name: "scenes", accepts: "scene", description: "prepared scenes" }],
            output: "scene",
            metrics: vec![
                Metric::new("input_faces", MetricType::I64, "", "faces of the scene"),
                Metric::new("output_faces", MetricType::I64, "", "faces of the collision copy"),
                Metric::new("max_error", MetricType::F64, "", "largest collapse error, relative to the bounding-box diagonal"),
                Metric::new("stop", MetricType::Str, "", "why decimation stopped: target, max_error or constraint_limit"),
            ],
            datasets: vec![],
        }
    }
    fn plan(&self, _p: &DecimateParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        Ok(view.upstream("scenes")?.iter().map(|u| TaskSpec::new(u.key.clone()).item("scenes", &u.key)).collect())
    }
    fn run(&self, p: &DecimateParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let item = task.one("scenes")?;
        let mesh = geom::gltf_io::read_gltf_bytes(item.part("scene.glb")?, &format!("{}/scene.glb", item.key))?;
        let meta: crate::scene_io::SceneMeta = serde_json::from_slice(item.part("scene.json")?)?;
        let receptacles: std::collections::BTreeSet<u32> = meta.receptacles.iter().map(|r| r.instance).collect();
        let importance: Vec<f32> = match &mesh.instances {
            Some(inst) => inst.iter().map(|i| if receptacles.contains(i) { p.receptacle_importance } else { 1.0 }).collect(),
            None => vec![1.0; mesh.positions.len()],
        };
        let mut view = decimate::MeshView::new(&mesh.positions, &mesh.triangles);
        view.labels = mesh.labels.as_deref();
        view.importance = Some(&importance);
        let mut settings = decimate::Settings::new(decimate::Target::Ratio(p.ratio));
        settings.attributes = false;
        settings.weights = decimate::Weights::FA_QEM.parse_over(&p.weights)?;
        let d = decimate::decimate(&view, &settings)?;
        let mut copy = Mesh::new(d.positions, d.triangles);
        copy.labels = d.labels;
        if let Some(inst) = &mesh.instances {
            copy.instances = Some(d.source_vertex.iter().map(|&v| inst[v as usize]).collect());
        }
        let mut out = Outcome::ok()
            .metric("input_faces", d.report.input_faces)
            .metric("output_faces", d.report.output_faces)
            .metric("max_error", d.report.max_error)
            .metric("stop", d.report.stop.as_str());
        for (name, bytes) in &item.parts {
            if name != "collision.glb" {
                out = out.part(name, bytes.to_vec());
            }
        }
        Ok(out.part("collision.glb", geom::gltf_io::write_glb_bytes(&copy)?))
    }
}
