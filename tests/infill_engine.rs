//! The `infill` stage in the engine, after the scene stages on a small synthetic world: the
//! grasp stage is stood in for by `grasp_stub` (the walk's last frame with the right arm raised
//! and the fingers curled, as a one-row grasp), so that what is checked is the infill's
//! contract with the engine (slots, types, params, declared metrics, file dependencies).

mod support;

use std::collections::BTreeMap;
use std::path::Path;

use items::Motion;
use pipeline::{
    Config, Metric, MetricType, Outcome, Pipeline, PlanView, Registry, RunOptions, Shape, Slot, Stage, StageInfo,
    TaskCtx, TaskSpec,
};
use serde::{Deserialize, Serialize};

struct GraspStub;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct NoParams {}

impl Stage for GraspStub {
    type Params = NoParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "grasp_stub",
            code_version: "1",
            shape: Shape::Map,
            description: "test stand-in for grasp: the walk's last frame, arm raised, as the grasp",
            inputs: vec![Slot { name: "sequences", accepts: "aligned_walk", description: "aligned walks" }],
            output: "grasp",
            metrics: vec![Metric {
                name: "end_distance_m",
                ty: MetricType::F64,
                unit: "m",
                description: "from walk_align",
            }],
            datasets: vec![],
        }
    }
    fn plan(&self, _: &NoParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        Ok(view.upstream("sequences")?.iter().map(|s| TaskSpec::new(s.key.clone()).item("sequences", &s.key)).collect())
    }
    fn run(&self, _: &NoParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let item = task.one("sequences")?;
        let walk = Motion::from_parquet(item.part("motion.parquet")?)?;
        let last = walk.frames() - 1;
        let mut pose = walk.poses[last];
        pose[3 * 17 + 2] = 1.2; // right shoulder raised forward
        pose[3 * 19 + 1] = -0.6; // right elbow
        pose[120..165].fill(0.25); // right fingers curled
        let grasp = Motion { fps: walk.fps, poses: vec![pose], transl: vec![walk.transl[last]], betas: walk.betas };
        let mut out = Outcome::ok()
            .part("motion.parquet", item.part("motion.parquet")?.to_vec())
            .part("grasp.parquet", grasp.to_parquet()?)
            .part("contacts.parquet", items::contacts::write_contacts("right", &[1, 2])?);
        if let Some(v) = item.metrics.get("end_distance_m") {
            out.metrics.insert("end_distance_m".into(), v.clone());
        }
        Ok(out)
    }
}

fn blob(out: &Path, digest: &str) -> Vec<u8> {
    std::fs::read(out.join("store").join(&digest[..2]).join(digest)).unwrap()
}

/// (item key, part name -> bytes) of every ok item of a stage.
fn items(out: &Path, stage: &str) -> Vec<(String, BTreeMap<String, Vec<u8>>)> {
    let idx: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("index").join(format!("{stage}.json"))).unwrap()).unwrap();
    idx["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["outcome"] == "ok")
        .map(|i| {
            (
                i["item"].as_str().unwrap().to_string(),
                i["parts"]
                    .as_object()
                    .unwrap()
                    .iter()
                    .map(|(k, v)| (k.clone(), blob(out, v.as_str().unwrap())))
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn infill_runs_in_the_engine_after_the_scene_stages() {
    let d = support::scratch("infill-pipeline");
    let world = d.join("world");
    synth::generate(
        &synth::SynthOptions { preset: synth::Preset::Demo, scenes: 1, clips: 8, objects: 2, seed: 5 },
        &world,
    )
    .unwrap();
    let w = world.display();
    let text = format!(
        r#"seed = 1
[inputs]
babel = "{w}/babel"
amass = "{w}/amass"
scannet = "{w}/scannet"
objects = "{w}/objects"
body = "{w}/body"

[stages.clips]
uses = "walk_clips"
[stages.scenes]
uses = "scene_prep"
[stages.floors]
uses = "floor_refine"
inputs = ["scenes"]
[stages.objects]
uses = "object_prep"
[stages.split]
uses = "split"
inputs = {{ scenes = "floors", objects = "objects" }}
[stages.placements]
uses = "placement"
inputs = {{ scenes = "floors", objects = "objects", split = "split" }}
[stages.walks]
uses = "walk_align"
inputs = {{ placements = "placements", clips = "clips", scenes = "floors" }}
clips_per_placement = 2
[stages.grasps]
uses = "grasp_stub"
inputs = {{ sequences = "walks" }}
[stages.infill]
uses = "infill"
inputs = {{ sequences = "grasps", scenes = "floors", placements = "placements", objects = "objects" }}
transition_frames = 20
hold_frames = 5
"#
    );
    let mut r = Registry::new();
    scene::register(&mut r);
    place::register(&mut r);
    walk::register(&mut r);
    r.register(GraspStub);
    infill::register(&mut r);
    let config = Config::parse("infill.toml", &text, &d, &[]).unwrap_or_else(|e| panic!("{e:?}"));
    let p = Pipeline::build(config, &r).unwrap_or_else(|e| panic!("{e:?}"));
    let out = d.join("run");
    let report =
        pipeline::run(&p, &out, &RunOptions { jobs: 2, progress: pipeline::Progress::Quiet, ..Default::default() })
            .unwrap();
    assert!(report.failures.is_empty(), "{:?}", report.failures);
    let infill = report.stages.iter().find(|s| s.name == "infill").unwrap();
    let walks = items(&out, "walks");
    assert!(!walks.is_empty(), "the world produced no aligned walks");
    assert_eq!(infill.done, walks.len(), "{infill:?}");
    let got = items(&out, "infill");
    for (key, parts) in &got {
        let walk = Motion::from_parquet(&walks.iter().find(|(k, _)| k == key).unwrap().1["motion.parquet"]).unwrap();
        let m = Motion::from_parquet(&parts["motion.parquet"]).unwrap();
        assert_eq!(m.frames(), walk.frames() + 25, "{key}");
        assert_eq!(m.poses[..walk.frames()], walk.poses[..], "{key}: the walk frames are the walk's");
        assert_eq!(parts["contacts.parquet"], items::contacts::write_contacts("right", &[1, 2]).unwrap());
    }
    // The audit table has the infill's columns and the passed-through one.
    let info = r.get("infill").unwrap().info();
    let audit = pipeline::table::Table::from_parquet(
        &std::fs::read(out.join("audit/infill.parquet")).unwrap(),
        &pipeline::run::audit_schema_for("infill", &info),
    )
    .unwrap();
    assert_eq!(audit.rows(), walks.len());
    let skate = audit.f64s("foot_skate_cm").unwrap();
    assert!(skate.iter().all(|x| x.is_finite() && *x >= 0.0), "{skate:?}");
    // A second run finds everything cached.
    let again =
        pipeline::run(&p, &out, &RunOptions { jobs: 2, progress: pipeline::Progress::Quiet, ..Default::default() })
            .unwrap();
    assert_eq!(again.stages.iter().find(|s| s.name == "infill").unwrap().executed_last_run, 0);
    let _ = std::fs::remove_dir_all(&d);
}
