//! Reruns one grasp of a finished run with diagnostics: which body parts end in occupied
//! voxels or inside the object, per candidate.
//!
//! usage: grasp_item RUN_DIR BODY_MODEL.npz ITEM [--set key=value ...]
//! RUN_DIR is a `mogras run` output with the stages `walks`, `placements`, `floors`, `objects`
//! (as in configs/demo.toml); ITEM is a walk key (scene/object/placement/clip).
use std::collections::BTreeMap;
use std::path::Path;

use grasp::approach::{ObjectGeom, SceneGeom};
use grasp::synth::{evaluate, synthesize, GraspSettings, Outcome};

fn item(run: &Path, stage: &str, key: &str) -> pipeline::ItemData {
    let idx: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("index").join(format!("{stage}.json"))).expect("index"))
            .expect("json");
    let it = idx["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["item"] == key)
        .unwrap_or_else(|| panic!("{stage}: no item {key}"));
    let parts = it["parts"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            let d = v.as_str().unwrap();
            (k.clone(), std::sync::Arc::new(std::fs::read(run.join("store").join(&d[..2]).join(d)).expect("blob")))
        })
        .collect();
    pipeline::ItemData {
        key: key.into(),
        digest: it["result"].as_str().unwrap_or_default().into(),
        parts,
        metrics: BTreeMap::new(),
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() >= 4, "usage: grasp_item RUN_DIR BODY_MODEL.npz ITEM");
    let (run, model_path, key) = (Path::new(&args[1]), Path::new(&args[2]), args[3].as_str());
    let parts_of_key: Vec<&str> = key.split('/').collect();
    let walk = items::Motion::from_parquet(item(run, "walks", key).part("motion.parquet")?)?;
    let pl = items::PlacementRow::from_parquet(
        item(run, "placements", &parts_of_key[..3].join("/")).part("placement.parquet")?,
    )?;
    let ps = items::PreparedScene::decode(&item(run, "floors", parts_of_key[0]))?;
    let mesh = geom::gltf_io::read_gltf_bytes(item(run, "objects", parts_of_key[1]).part("object.glb")?, "object")?;
    let object = ObjectGeom::placed(&pl.tilted(&mesh.positions), &mesh.triangles, pl.translation, pl.yaw)?;
    let model = body::BodyModel::load(model_path)?;
    let parts = model.part_sets(&body::PartOptions::default())?;
    let shaped = model.shape(&walk.betas.iter().map(|&b| b as f64).collect::<Vec<_>>(), &[])?;
    let last = walk.frames() - 1;
    let mut pose = [0f64; 165];
    for (k, v) in walk.poses[last].iter().enumerate() {
        pose[k] = *v as f64;
    }
    let transl = walk.transl[last].map(|v| v as f64);
    let local = grasp::stage::local_scene(&ps, object.center, 1.2);
    let occupied = |q: [f32; 3]| ps.occupied(q);
    let floor = |x: f32, y: f32| ps.floor.at(x, y);
    let scene = SceneGeom {
        occupied: &occupied,
        floor: &floor,
        sdf: local.as_ref().map(|l| &l.sdf),
        far: local.as_ref().map(|l| &l.far),
    };
    let s = GraspSettings::default();
    let dom = model.dominant_joints();
    let world = grasp::World { model: &model, shaped: &shaped, parts: &parts, object: &object, scene: &scene };
    let report = |label: &str, full: &[f64; 165], tr: [f64; 3]| -> anyhow::Result<()> {
        let hand = grasp::hand::HandModel::new(&model, &shaped, &parts, grasp::hand::Side::Right)?;
        let m = evaluate(&world, &hand, full, tr, &s)?;
        let (v, _) = model.forward(&shaped, full, tr)?;
        let mut by_joint: BTreeMap<&str, usize> = BTreeMap::new();
        for i in 0..model.num_vertices() {
            if ps.occupied([v[3 * i] as f32, v[3 * i + 1] as f32, v[3 * i + 2] as f32]) {
                *by_joint.entry(body::SMPLX_JOINT_NAMES[dom[i]]).or_default() += 1;
            }
        }
        println!("{label}: {m:?}\n  in occupied voxels by dominant joint: {by_joint:?}");
        Ok(())
    };
    report("final walking pose", &pose, transl)?;
    // The infilled sequence, when the run has one for this item: per frame of the transition,
    // the body vertices in occupied voxels by dominant joint.
    if let Ok(idx) = std::fs::read(run.join("index").join("infill.json")) {
        let idx: serde_json::Value = serde_json::from_slice(&idx)?;
        if idx["items"].as_array().is_some_and(|a| a.iter().any(|i| i["item"] == key && i["outcome"] == "ok")) {
            let seq = items::Motion::from_parquet(item(run, "infill", key).part("motion.parquet")?)?;
            let (_, posed) = seq.pose(&model)?;
            for f in walk.frames().saturating_sub(1)..seq.frames() {
                let mut by_joint: BTreeMap<&str, usize> = BTreeMap::new();
                for i in 0..model.num_vertices() {
                    if ps.occupied([0, 1, 2].map(|c| posed.vertices[[f, i, c]] as f32)) {
                        *by_joint.entry(body::SMPLX_JOINT_NAMES[dom[i]]).or_default() += 1;
                    }
                }
                println!("frame {f}: {by_joint:?}");
            }
        }
    }
    match synthesize(&world, pose, transl, &s)? {
        Outcome::Accepted(g) => report("grasp", &g.full_pose, g.transl)?,
        Outcome::Rejected { reason, metrics } => println!("rejected: {reason}\n  {metrics:?}"),
    }
    println!("object at {:?}, radius {:.3}; pelvis at end of walk {:?}", object.center, object.radius, transl);
    Ok(())
}
