//! The MOGRAS stages end to end on a small synthetic world, through the `mogras` binary.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use geom::spatial::SignedDistance;
use pipeline::table::Table;

mod support;
use support::files_under;
#[path = "support/run_dir.rs"]
mod run_dir;
use run_dir::{audit, index, info_of, item_data};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_mogras")
}

fn mogras(args: &[&str]) -> std::process::Output {
    Command::new(bin()).args(args).output().expect("runs mogras")
}

fn ok(o: std::process::Output) -> std::process::Output {
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    o
}

const STAGES: &[&str] =
    &["clips", "scenes", "floors", "objects", "split", "placements", "walks", "grasps", "infill", "filter", "export"];

/// A small world and a config pointing at it, made once per test binary.
fn world() -> (PathBuf, PathBuf) {
    static WORLD: std::sync::OnceLock<(PathBuf, PathBuf)> = std::sync::OnceLock::new();
    WORLD
        .get_or_init(|| {
            let d = support::scratch("pipeline");
            let cfg_path = support::demo_world(bin(), &d);
            (d, cfg_path)
        })
        .clone()
}

fn run(cfg: &Path, out: &Path, jobs: &str) {
    ok(mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--jobs", jobs]));
}

#[test]
fn synthetic_world_runs_end_to_end_within_targets() {
    let (d, cfg) = world();
    let out = d.join("run");
    run(&cfg, &out, "2");
    let st: serde_json::Value =
        serde_json::from_slice(&ok(mogras(&["status", out.to_str().unwrap(), "--json"])).stdout).unwrap();
    for s in st["stages"].as_array().unwrap() {
        assert_eq!(s["failed"], 0, "{s}");
        assert_eq!(s["pending"], 0, "{s}");
        assert!(s["total"].as_u64().unwrap() > 0, "{s}");
    }
    let by_name: BTreeMap<String, serde_json::Value> =
        st["stages"].as_array().unwrap().iter().map(|s| (s["name"].as_str().unwrap().to_string(), s.clone())).collect();
    assert!(
        by_name["walks"]["done"].as_u64().unwrap() > by_name["walks"]["rejected"].as_u64().unwrap(),
        "some walks align: {}",
        by_name["walks"]
    );

    // Floor refinement targets on the synthetic warps (1-5 cm): RMS <= 5 mm, max <= 15 mm,
    // median non-floor edge-length change <= 1 %.
    let floors = audit(&out, "floors", info_of("floor_refine"));
    let (rms, max, before, edge) = (
        floors.f64s("residual_rms_m").unwrap(),
        floors.f64s("residual_max_m").unwrap(),
        floors.f64s("residual_max_before_m").unwrap(),
        floors.f64s("nonfloor_edge_change_median").unwrap(),
    );
    for i in 0..floors.rows() {
        assert!(before[i] > 0.01, "the world has a warp to remove: {}", before[i]);
        assert!(rms[i] <= 0.005, "residual RMS {} m", rms[i]);
        assert!(max[i] <= 0.015, "residual max {} m", max[i]);
        assert!(edge[i] <= 0.01, "edge change {}", edge[i]);
    }

    // Every placement is clear of the scene, asserted with the exact signed distance.
    let pl_idx = index(&out, "placements");
    let mut checked = 0;
    for it in pl_idx["items"].as_array().unwrap().iter().filter(|i| i["outcome"] == "ok") {
        let key = it["item"].as_str().unwrap();
        let row =
            items::PlacementRow::from_parquet(item_data(&out, "placements", key).part("placement.parquet").unwrap())
                .unwrap();
        let ps = items::PreparedScene::decode(&item_data(&out, "floors", &row.scene)).unwrap();
        let obj = item_data(&out, "objects", &row.object);
        let object = geom::gltf_io::read_gltf_bytes(obj.part("object.glb").unwrap(), "object").unwrap();
        let tris = items::grids::occupying_triangles(&ps.mesh, &items::grids::GridSettings::default().free_labels);
        let sdf = SignedDistance::new(&ps.mesh.positions, &tris);
        let (s, c) = row.yaw.sin_cos();
        for v in &object.positions {
            let w = [
                c * v[0] - s * v[1] + row.translation[0],
                s * v[0] + c * v[1] + row.translation[1],
                v[2] + row.translation[2],
            ];
            let dist = sdf.distance(w);
            assert!(dist >= -0.002, "{key}: object vertex {w:?} is {dist} m inside the scene");
        }
        checked += 1;
    }
    assert!(checked > 0, "no placement to check");

    // Aligned walks end facing the object within arm's reach.
    let walks = audit(&out, "walks", info_of("walk_align"));
    let (outcome, facing, dist) =
        (walks.strings("outcome").unwrap(), walks.f64s("facing_deg").unwrap(), walks.f64s("end_distance_m").unwrap());
    for i in 0..walks.rows() {
        if outcome[i] == "ok" {
            assert!(
                facing[i] <= 30.0 + 1e-4 && (0.25 - 1e-4..=0.6 + 1e-4).contains(&dist[i]),
                "walk {i}: facing {} deg, end distance {} m",
                facing[i],
                dist[i]
            );
        }
    }

    // Accepted grasps pass their checks at the grasp frame.
    let grasps = audit(&out, "grasps", info_of("grasp"));
    let go = grasps.strings("outcome").unwrap();
    assert!(go.iter().any(|o| o == "ok"), "some grasps succeed");
    let (gs, gob, gfl, gtips) = (
        grasps.f64s("scene_penetration_pct").unwrap(),
        grasps.f64s("object_penetration_pct").unwrap(),
        grasps.f64s("floor_penetration_pct").unwrap(),
        grasps.i64s("fingertip_contacts").unwrap(),
    );
    for i in 0..grasps.rows() {
        if go[i] == "ok" {
            assert!(
                gs[i] <= 3.0 && gob[i] <= 1.5 && gfl[i] <= 1.0 && gtips[i] >= 3,
                "grasp {i}: scene {} %, object {} %, floor {} %, {} fingertips",
                gs[i],
                gob[i],
                gfl[i],
                gtips[i]
            );
        }
    }

    // Infilled sequences: the walk, the transition and the held grasp; known frames exact.
    let infill_idx = index(&out, "infill");
    let seq_key =
        infill_idx["items"].as_array().unwrap().iter().find(|i| i["outcome"] == "ok").expect("an infilled sequence")
            ["item"]
            .as_str()
            .unwrap()
            .to_string();
    let walk = items::Motion::from_parquet(item_data(&out, "walks", &seq_key).part("motion.parquet").unwrap()).unwrap();
    let grasp_pose =
        items::Motion::from_parquet(item_data(&out, "grasps", &seq_key).part("grasp.parquet").unwrap()).unwrap();
    let full =
        items::Motion::from_parquet(item_data(&out, "infill", &seq_key).part("motion.parquet").unwrap()).unwrap();
    assert!(full.frames() > walk.frames() + 1);
    assert_eq!(full.poses[..walk.frames()], walk.poses[..], "the walk's frames are kept exactly");
    assert_eq!(full.poses[full.frames() - 1], grasp_pose.poses[0], "the sequence ends holding the grasp exactly");
    assert_eq!(full.transl[full.frames() - 1], grasp_pose.transl[0]);

    // The penetration filter measured every kept sequence within its thresholds, with the
    // object contacts against the grasp's intended ones.
    let filter = audit(&out, "filter", info_of("pen_filter"));
    let (fo, fpen, ffloor) = (
        filter.strings("outcome").unwrap(),
        filter.f64s("scene_penetration_pct").unwrap(),
        filter.f64s("floor_penetration_pct").unwrap(),
    );
    assert!(fo.iter().any(|o| o == "ok"));
    let of1 = filter.f64s("object_contact_f1").unwrap();
    for i in 0..filter.rows() {
        if fo[i] == "ok" {
            assert!(fpen[i] <= 3.0 && ffloor[i] <= 1.0, "sequence {i}: scene {} %, floor {} %", fpen[i], ffloor[i]);
            assert!(of1[i] > 0.0 && of1[i] <= 1.0, "sequence {i}: object-contact F1 {}", of1[i]);
        }
    }

    // One animated GLB per sequence on request, each valid.
    let out_glb = d.join("run-glb");
    ok(mogras(&[
        "run",
        cfg.to_str().unwrap(),
        "--out",
        out_glb.to_str().unwrap(),
        "-q",
        "--set",
        "stages.export.glb_per_sequence=true",
    ]));
    let seq_glbs: Vec<PathBuf> = ["train", "val", "test"]
        .iter()
        .filter_map(|s| std::fs::read_dir(out_glb.join("dataset").join(s).join("sequences")).ok())
        .flatten()
        .flatten()
        .map(|e| e.path())
        .collect();
    let sequences: u64 = ["train", "val", "test"]
        .iter()
        .map(|s| {
            let bytes = std::fs::read(out_glb.join("dataset").join(s).join("sequences.parquet")).unwrap();
            Table::from_parquet(&bytes, &export::sequences_schema()).unwrap().rows() as u64
        })
        .sum();
    assert_eq!(seq_glbs.len() as u64, sequences, "one GLB per sequence");

    // Reproducible: another run with one job gives the same result digests everywhere.
    let out1 = d.join("run-jobs1");
    run(&cfg, &out1, "1");
    for s in STAGES {
        let (a, b) = (index(&out, s), index(&out1, s));
        let pick = |v: &serde_json::Value| {
            v["items"]
                .as_array()
                .unwrap()
                .iter()
                .map(|i| (i["item"].to_string(), i["result"].to_string()))
                .collect::<Vec<_>>()
        };
        assert_eq!(pick(&a), pick(&b), "stage {s} differs between --jobs 2 and --jobs 1");
    }

    // The published dataset: byte-identical between the two runs, GLBs valid.
    let ds = out.join("dataset");
    let (a, b) = (files_under(&ds), files_under(&out1.join("dataset")));
    assert!(a.keys().any(|p| p.ends_with("sequences.parquet")), "the run exported a dataset: {:?}", a.keys());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>(), "the same files with --jobs 1 and 2");
    for (path, bytes) in &a {
        assert!(bytes == &b[path], "{path} differs between --jobs 2 and --jobs 1");
    }
    let card = std::fs::read_to_string(ds.join("README.md")).unwrap();
    assert!(card.contains("## Splits (as thesis table 4.2)") && card.contains("| train |"), "{card}");
    let glbs: Vec<PathBuf> = ["train", "val", "test"]
        .iter()
        .flat_map(|s| ["scenes", "objects"].map(|k| ds.join(s).join(k)))
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert!(!glbs.is_empty());
    if let Some(v) = support::tool("MOGRAS_GLTF_VALIDATOR", "glTF validation of the dataset") {
        let o = Command::new("node").arg(&v).args(&glbs).args(&seq_glbs).output().unwrap();
        assert!(
            o.status.success(),
            "glTF-Validator: {}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }

    // Every table of the run reads with pyarrow and DuckDB against its published schema.
    if let Some(py) = support::tool("MOGRAS_PYTHON", "the pyarrow/DuckDB table check and the example reader") {
        let schemas = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
        let mut args = Vec::new();
        let kinds = [
            ("clips", "walk_clips"),
            ("scenes", "scene_prep"),
            ("floors", "floor_refine"),
            ("objects", "object_prep"),
            ("split", "split"),
            ("placements", "placement"),
            ("walks", "walk_align"),
            ("grasps", "grasp"),
            ("infill", "infill"),
            ("filter", "pen_filter"),
            ("export", "export"),
        ];
        for split in ["train", "val", "test"] {
            args.push(format!(
                "{}={}",
                ds.join(split).join("sequences.parquet").display(),
                schemas.join("sequences.json").display()
            ));
            args.push(format!(
                "{}={}",
                ds.join(split).join("frames.parquet").display(),
                schemas.join("frames.json").display()
            ));
        }
        for (stage, kind) in kinds {
            args.push(format!(
                "{}={}",
                out.join("audit").join(format!("{stage}.parquet")).display(),
                schemas.join(format!("audit_{kind}.json")).display()
            ));
        }
        for (stage, part, schema) in [
            ("walks", "motion.parquet", "smplx_motion"),
            ("clips", "motion.parquet", "smplx_motion"),
            ("grasps", "grasp.parquet", "smplx_motion"),
            ("grasps", "contacts.parquet", "grasp_contacts"),
            ("infill", "motion.parquet", "smplx_motion"),
            ("placements", "placement.parquet", "placement"),
            ("split", "split.parquet", "split"),
        ] {
            let idx = index(&out, stage);
            if let Some(it) = idx["items"].as_array().unwrap().iter().find(|i| i["parts"].get(part).is_some()) {
                let digest = it["parts"][part].as_str().unwrap();
                args.push(format!(
                    "{}={}",
                    out.join("store").join(&digest[..2]).join(digest).display(),
                    schemas.join(format!("{schema}.json")).display()
                ));
            }
        }
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_tables.py");
        let o = Command::new(&py).arg(script).args(&args).output().unwrap();
        assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        // The example reader loads a split and poses one frame from the published parameters.
        let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/read_dataset.py");
        let model = d.join("world/body/SMPLX_NEUTRAL.npz");
        let o = Command::new(&py).arg(example).arg(&ds).arg("--model").arg(&model).output().unwrap();
        assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        assert!(
            String::from_utf8_lossy(&o.stdout).contains("posed frame 0 of"),
            "{}",
            String::from_utf8_lossy(&o.stdout)
        );
        // The worst-frame columns recomputed by an independent path (numpy SMPL-X, winding
        // numbers, an occupancy rebuilt from the exported scene) agree with the audit's.
        let check = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_quality.py");
        let o = Command::new(&py).arg(check).arg(&ds).arg(&model).args(["--voxel", "0.02"]).output().unwrap();
        assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        eprintln!(
            "{}",
            String::from_utf8_lossy(&o.stdout).lines().filter(|l| !l.starts_with('{')).collect::<Vec<_>>().join("\n")
        );
        // A sequence GLB's skin, evaluated as a viewer would, matches the published parameters.
        let glb = &seq_glbs[0];
        let split = glb.parent().unwrap().parent().unwrap();
        let id = glb.file_stem().unwrap().to_string_lossy().replace("__", "/");
        let check = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_sequence_glb.py");
        let o = Command::new(&py)
            .arg(check)
            .arg(glb)
            .arg(split.join("frames.parquet"))
            .arg(&id)
            .arg(&model)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    }
}
