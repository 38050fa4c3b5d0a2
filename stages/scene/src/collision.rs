//! `decimate` (map over scenes): the collision copy of each scene by FA-QEM, with the faces
//! of receptacles (where bodies and hands interact) weighted to be kept finer.

use geom::Mesh;
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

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
                Metric::new(
                    "max_error",
                    MetricType::F64,
                    "",
                    "largest collapse error, relative to the bounding-box diagonal",
                ),
                Metric::new(
                    "stop",
                    MetricType::Str,
                    "",
                    "why decimation stopped: target, max_error or constraint_limit",
                ),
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
        let meta: items::scene::SceneMeta = serde_json::from_slice(item.part("scene.json")?)?;
        let receptacles: std::collections::BTreeSet<u32> = meta.receptacles.iter().map(|r| r.instance).collect();
        let importance: Vec<f32> = match &mesh.instances {
            Some(inst) => {
                inst.iter().map(|i| if receptacles.contains(i) { p.receptacle_importance } else { 1.0 }).collect()
            }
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
