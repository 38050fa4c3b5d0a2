//! `decimate` (map over scenes): the collision copy of each scene by FA-QEM, kept finer where
//! the pipeline's bodies and hands will touch the scene: the receptacles' support surfaces and
//! the space a hand reaches around them, and the floor where walks end beside them
//! ([`crate::interaction`], a proxy computed before any placement exists, since `placement`
//! reads this copy).

use geom::Mesh;
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::interaction::{interaction_importance, InteractionSettings};

/// `decimate` (map over scenes): an FA-QEM-decimated collision copy of each scene, keeping
/// its labels and instances, with per-vertex importance from the interaction proxy; the scene
/// itself and its grids pass through unchanged, and `placement` uses the copy for its signed
/// distance.
pub struct DecimateStage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecimateParams {
    /// Fraction of the scene's faces to keep.
    pub ratio: f64,
    /// FA-QEM weights over the defaults: `area=..,plane_area=..,boundary=..,normal=..,curvature=..`.
    pub weights: String,
    /// The interaction proxy's regions and weights (`support_importance` 4, `reach_m` 0.15,
    /// `foot_importance` 2, `approach_m` 0.75, `support_max_tilt_deg` 15,
    /// `support_min_height_m` 0.4, `support_max_height_m` 1.6, `floor_labels` [2, 20]; see
    /// [`InteractionSettings`]); both importances 1 decimate unweighted.
    #[serde(flatten)]
    pub interaction: InteractionSettings,
}

impl Default for DecimateParams {
    fn default() -> Self {
        DecimateParams { ratio: 0.1, weights: String::new(), interaction: InteractionSettings::default() }
    }
}

/// The stage's decimation of a scene mesh: labels never blended, colours and UVs dropped,
/// `importance` per vertex, FA-QEM `weights`.
pub fn decimate_scene(
    mesh: &Mesh,
    importance: &[f32],
    target: decimate::Target,
    weights: decimate::Weights,
) -> Result<decimate::Decimated, decimate::DecimateError> {
    let mut view = decimate::MeshView::new(&mesh.positions, &mesh.triangles);
    view.labels = mesh.labels.as_deref();
    view.importance = Some(importance);
    let mut settings = decimate::Settings::new(target);
    settings.attributes = false;
    settings.weights = weights;
    decimate::decimate(&view, &settings)
}

impl Stage for DecimateStage {
    type Params = DecimateParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "decimate",
            code_version: "3",
            shape: Shape::Map,
            description:
                "FA-QEM collision copy of each scene (labels never blended, finer where bodies and hands touch it)",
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
                Metric::new("support_faces", MetricType::I64, "", "receptacle support faces found (hand region)"),
                Metric::new(
                    "weighted_share",
                    MetricType::F64,
                    "",
                    "share of the scene's vertices with importance > 1 (hand and foot regions)",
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
        let receptacles: Vec<u32> = meta.receptacles.iter().map(|r| r.instance).collect();
        let weights = decimate::Weights::FA_QEM.parse_over(&p.weights)?;
        let w = interaction_importance(&mesh, &receptacles, &p.interaction)
            .map_err(|e| anyhow::anyhow!("{}/scene.glb: interaction weights: {e}", item.key))?;
        let d = decimate_scene(&mesh, &w.importance, decimate::Target::Ratio(p.ratio), weights)?;
        let weighted = w.importance.iter().filter(|&&v| v > 1.0).count();
        let mut copy = Mesh::new(d.positions, d.triangles);
        copy.labels = d.labels;
        if let Some(inst) = &mesh.instances {
            copy.instances = Some(d.source_vertex.iter().map(|&v| inst[v as usize]).collect());
        }
        let mut out = Outcome::ok()
            .metric("input_faces", d.report.input_faces)
            .metric("output_faces", d.report.output_faces)
            .metric("max_error", d.report.max_error)
            .metric("support_faces", w.support_faces)
            .metric("weighted_share", weighted as f64 / w.importance.len().max(1) as f64)
            .metric("stop", d.report.stop.as_str());
        for (name, bytes) in &item.parts {
            if name != "collision.glb" {
                out = out.part(name, bytes.to_vec());
            }
        }
        Ok(out.part("collision.glb", geom::gltf_io::write_glb_bytes(&copy)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interaction::{region_error, region_faces};
    use geom::spatial::TriangleBvh;

    /// The test room with a smooth waviness of a few mm along every vertex normal (a product
    /// of sines, 0.4 m wavelength), so that decimating it costs error wherever faces are
    /// removed, less where more are kept, and the budget has to be shared.
    fn wavy_room() -> Mesh {
        let mut m = crate::interaction::tests::room();
        let normals = m.compute_normals();
        let k = std::f32::consts::TAU / 0.4;
        for (p, n) in m.positions.iter_mut().zip(&normals) {
            let a = 0.003 * (k * p[0]).sin() * (k * p[1]).sin() * (k * p[2]).cos();
            for i in 0..3 {
                p[i] += a * n[i];
            }
        }
        m
    }

    #[test]
    fn weights_keep_the_interaction_region_finer_at_the_same_face_count() {
        let m = wavy_room();
        let w = interaction_importance(&m, &[1], &InteractionSettings::default()).unwrap();
        let target = decimate::Target::Faces(m.triangles.len() / 10);
        let weighted = decimate_scene(&m, &w.importance, target, decimate::Weights::FA_QEM).unwrap();
        let ones = vec![1.0; m.positions.len()];
        let plain = decimate_scene(&m, &ones, target, decimate::Weights::FA_QEM).unwrap();
        let (fw, fp) = (weighted.triangles.len() as i64, plain.triangles.len() as i64);
        assert!((fw - fp).abs() <= 2, "the same face count: {fw} vs {fp}");
        let inside = region_faces(&m.triangles, &w.importance);
        assert!(inside.iter().filter(|&&f| f).count() > 1000);
        let outside: Vec<bool> =
            m.triangles.iter().map(|t| t.iter().all(|&i| w.importance[i as usize] == 1.0)).collect();
        let err = |d: &decimate::Decimated, region: &[bool]| {
            let bvh = TriangleBvh::new(&d.positions, &d.triangles);
            region_error(&m.positions, &m.triangles, region, &bvh, 20_000, 7).unwrap()
        };
        let (ew, ep) = (err(&weighted, &inside), err(&plain, &inside));
        assert!(ew.mean < ep.mean * 0.95, "mean inside: weighted {ew:?}, unweighted {ep:?}");
        assert!(ew.max < ep.max * 0.75, "max inside: weighted {ew:?}, unweighted {ep:?}");
        // The faces kept inside come from outside: the same budget, moved.
        let (ow, op) = (err(&weighted, &outside), err(&plain, &outside));
        assert!(ow.mean > op.mean, "mean outside: weighted {ow:?}, unweighted {op:?}");
    }

    #[test]
    fn params_read_flat_with_unknown_keys_refused() {
        let p: DecimateParams =
            serde_json::from_value(serde_json::json!({"ratio": 0.2, "reach_m": 0.3, "foot_importance": 1.5})).unwrap();
        assert_eq!((p.ratio, p.interaction.reach_m, p.interaction.foot_importance), (0.2, 0.3, 1.5));
        assert_eq!(p.interaction.support_importance, InteractionSettings::default().support_importance);
        for bad in [serde_json::json!({"ratio": 0.2, "reach": 0.3}), serde_json::json!({"receptacle_importance": 4.0})]
        {
            let e = serde_json::from_value::<DecimateParams>(bad.clone()).expect_err(&bad.to_string());
            assert!(e.to_string().contains("unknown field"), "{bad}: {e}");
        }
    }

    #[test]
    fn unit_importances_decimate_unweighted() {
        let m = wavy_room();
        let s = InteractionSettings { support_importance: 1.0, foot_importance: 1.0, ..Default::default() };
        let w = interaction_importance(&m, &[1], &s).unwrap();
        assert!(w.importance.iter().all(|&v| v == 1.0));
    }
}
