//! `scene_prep` (source, per scene): a ScanNet scene read from its files, axis-aligned, its
//! floor moved to z = 0, an optional FA-QEM collision copy, and the grids every later stage
//! queries (occupancy, floor height field, receptacle signed distances), written as the
//! prepared-scene artifact (`items::scene`).

use geom::scannet::{load_scannet_scene, ScanNetFiles};
use items::grids::{derive, GridSettings};
use items::PreparedScene;
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::align::{align_and_floor, collision_copy};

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
        ScenePrepParams {
            scans_dir: "scans".into(),
            scenes: vec![],
            max_scenes: 0,
            collision_ratio: None,
            grids: GridSettings::default(),
        }
    }
}

pub(crate) fn scene_metrics() -> Vec<Metric> {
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
        metrics.push(Metric::new(
            "floor_offset_m",
            MetricType::F64,
            "m",
            "z translation that put the floor's mean at z = 0",
        ));
        metrics.push(Metric::new(
            "collision_triangles",
            MetricType::I64,
            "",
            "triangles of the decimated collision copy",
        ));
        StageInfo {
            kind: "scene_prep",
            code_version: "2",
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
        let mut transform = alignment.unwrap_or([
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]);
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

pub(crate) fn scene_outcome(ps: &PreparedScene) -> anyhow::Result<Outcome> {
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
