//! `object_prep` (source): the object meshes (PLY or OBJ, metres) moved into their resting
//! frame: xy centred on the bounding box, the lowest point at z = 0.

use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::support::PlacedObjectShape;

/// `object_prep` (source): object meshes, resting frame (xy centred, lowest point at z = 0).
pub struct ObjectPrep;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectPrepParams {
    /// Folder inside the `objects` input.
    pub dir: String,
    /// Only these objects (empty: all).
    pub objects: Vec<String>,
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
        let mut mesh = if file.ends_with(".obj") {
            geom::obj::read_obj_bytes(bytes, &name)?
        } else {
            geom::ply::read_ply_bytes(bytes, &name)?
        };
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
