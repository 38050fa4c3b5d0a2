//! configs/ycb.toml end to end: the small synthetic world's scenes and clips with the five real
//! YCB scans of ../shared/data/objects (`MOGRAS_SHARED_OBJECTS`), which arrive with UV seams, a
//! missing .mtl and in their own orientations. Skipped, with a message naming the folder, when
//! the scans are not there.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "support/run_dir.rs"]
mod run_dir;
mod support;
use run_dir::{audit, index, info_of, item_data};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_mogras")
}

fn objects_dir() -> Option<PathBuf> {
    let dir = std::env::var("MOGRAS_SHARED_OBJECTS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/objects"));
    let has_obj = std::fs::read_dir(&dir)
        .map(|d| d.flatten().any(|e| e.path().extension().is_some_and(|x| x == "obj")))
        .unwrap_or(false);
    if !has_obj {
        eprintln!("skipping: no YCB objects (.obj) in {} (set MOGRAS_SHARED_OBJECTS)", dir.display());
        return None;
    }
    Some(dir)
}

fn rotation_z(yaw: f32) -> glam::DMat3 {
    let (s, c) = (yaw as f64).sin_cos();
    glam::DMat3::from_cols_array(&[c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0])
}

/// The rotation matrix of a quaternion (x, y, z, w), written out.
fn quat_matrix(q: [f32; 4]) -> glam::DMat3 {
    let n = q.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
    let [x, y, z, w] = q.map(|v| v as f64 / n);
    glam::DMat3::from_cols_array(&[
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + z * w),
        2.0 * (x * z - y * w),
        2.0 * (x * y - z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + x * w),
        2.0 * (x * z + y * w),
        2.0 * (y * z - x * w),
        1.0 - 2.0 * (x * x + y * y),
    ])
}

#[test]
fn ycb_scans_are_welded_laid_on_a_stable_pose_and_run_through_the_pipeline() {
    let Some(objects) = objects_dir() else { return };
    let d = support::scratch("ycb");
    let demo_cfg = support::demo_world(bin(), &d);
    let world = demo_cfg.parent().unwrap().join("world");
    let ycb = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/ycb.toml")).unwrap();
    let cfg = d.join("ycb.toml");
    std::fs::write(&cfg, ycb.replace("../data/synth", world.to_str().unwrap())).unwrap();
    let out = d.join("run");
    let set = format!("inputs.objects={}", objects.display());
    let o = Command::new(bin())
        .args(["run", cfg.to_str().unwrap(), "--set", &set, "--out", out.to_str().unwrap(), "-q", "--jobs", "2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));

    // object_prep: every scan welded watertight (the folder's README says each is once its seams
    // are welded), a handful of resting poses, laid on the most probable one.
    let prep = audit(&out, "objects", info_of("object_prep"));
    let items = prep.strings("item").unwrap();
    assert_eq!(items.len(), 5, "{items:?}");
    let watertight = prep.bools("watertight").unwrap();
    let poses = prep.i64s("resting_poses").unwrap();
    let height = prep.f64s("height_m").unwrap();
    let volume = prep.f64s("volume_m3").unwrap();
    let top = prep.f64s("top_pose_probability").unwrap();
    for i in 0..items.len() {
        eprintln!(
            "{}: watertight {}, {} poses, most probable {:.3}, height {:.3} m, volume {:.2e} m3",
            items[i], watertight[i], poses[i], top[i], height[i], volume[i]
        );
        assert!(watertight[i], "{} is watertight once welded", items[i]);
        // A can's curved side splits over the hull's many narrow facets: its cap, ~0.1, leads.
        assert!(poses[i] >= 2 && top[i] > 0.05 && top[i] <= 1.0, "{}: {} poses, top {}", items[i], poses[i], top[i]);
    }
    // The cracker box (0.07 x 0.16 x 0.21 m) lies on its largest face: 7 cm tall.
    let cracker = items.iter().position(|s| s == "crackerbox").expect("crackerbox");
    assert!((height[cracker] - 0.07).abs() < 0.006, "crackerbox height {}", height[cracker]);

    // The poses again by another library (trimesh: its own welding, hull, topple graph).
    if let Some(py) = support::tool("MOGRAS_PYTHON", "the trimesh check of the resting poses") {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_poses.py");
        for (i, item) in items.iter().enumerate() {
            let glb = d.join(format!("{item}.glb"));
            let pq = d.join(format!("{item}.poses.parquet"));
            std::fs::write(&glb, item_data(&out, "objects", item).part("object.glb").unwrap()).unwrap();
            std::fs::write(&pq, item_data(&out, "objects", item).part("poses.parquet").unwrap()).unwrap();
            let o = Command::new(&py)
                .arg(&script)
                .args([glb.to_str().unwrap(), pq.to_str().unwrap(), if watertight[i] { "1" } else { "0" }])
                .arg(volume[i].to_string())
                .output()
                .unwrap();
            eprint!("{}", String::from_utf8_lossy(&o.stdout));
            assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        }
    }

    // Placements drew resting poses: checked by their own rotation arithmetic here, each
    // placed object clear of the scene (exact signed distance), touching its support, and the
    // drawn pose's facet facing straight down.
    let pl_idx = index(&out, "placements");
    let mut drawn: BTreeMap<(String, i64), usize> = BTreeMap::new();
    let mut worst_gap = 0f32;
    for it in pl_idx["items"].as_array().unwrap().iter().filter(|i| i["outcome"] == "ok") {
        let key = it["item"].as_str().unwrap();
        let row =
            items::PlacementRow::from_parquet(item_data(&out, "placements", key).part("placement.parquet").unwrap())
                .unwrap();
        assert!(row.pose >= 0, "{key}: sample_poses draws a pose");
        *drawn.entry((row.object.clone(), row.pose)).or_default() += 1;
        let obj = item_data(&out, "objects", &row.object);
        let object = geom::gltf_io::read_gltf_bytes(obj.part("object.glb").unwrap(), "o").unwrap();
        let poses = items::poses::read_poses(obj.part("poses.parquet").unwrap()).unwrap();
        let r = rotation_z(row.yaw) * quat_matrix(row.tilt);
        let down = r * glam::DVec3::from(poses[row.pose as usize].normal.map(f64::from));
        assert!(down.dot(glam::DVec3::NEG_Z) > 0.999, "{key}: pose {} faces {down:?}", row.pose);
        let scene = items::PreparedScene::decode(&item_data(&out, "floors", &row.scene)).unwrap();
        let tris = items::grids::occupying_triangles(&scene.mesh, &items::grids::GridSettings::default().free_labels);
        let sdf = geom::spatial::SignedDistance::new(&scene.mesh.positions, &tris);
        let t = glam::DVec3::from(row.translation.map(f64::from));
        let placed: Vec<glam::DVec3> =
            object.positions.iter().map(|v| r * glam::DVec3::from(v.map(f64::from)) + t).collect();
        let lowest = placed.iter().copied().min_by(|a, b| a.z.total_cmp(&b.z)).unwrap();
        let gap = sdf.distance(lowest.as_vec3().to_array());
        // The object stands on the highest support point under its footprint; synthetic tops
        // are uneven by up to the 2 cm that placement's support check tolerates.
        assert!((-0.002..0.02).contains(&gap), "{key}: lowest point {lowest:?} is {gap} m from the support");
        worst_gap = worst_gap.max(gap);
        for w in &placed {
            let dist = sdf.distance(w.as_vec3().to_array());
            assert!(dist >= -0.002, "{key}: object vertex {w:?} is {dist} m inside the scene");
        }
    }
    assert!(!drawn.is_empty(), "some placement succeeds");
    eprintln!("placements by (object, pose): {drawn:?}; largest gap under an object {worst_gap:.4} m");

    // The rest of the pipeline ran on them: walks in and sequences out per object, printed.
    let st: serde_json::Value = serde_json::from_slice(
        &Command::new(bin()).args(["status", out.to_str().unwrap(), "--json"]).output().unwrap().stdout,
    )
    .unwrap();
    for s in st["stages"].as_array().unwrap() {
        assert_eq!(s["failed"], 0, "{s}");
    }
    let mut per_object: BTreeMap<String, [usize; 3]> = BTreeMap::new();
    for (stage, kind, col) in [("walks", "walk_align", 0), ("grasps", "grasp", 1), ("filter", "pen_filter", 2)] {
        let t = audit(&out, stage, info_of(kind));
        for (item, outcome) in t.strings("item").unwrap().into_iter().zip(t.strings("outcome").unwrap()) {
            let object = item.split('/').nth(1).unwrap_or_default().to_string();
            if outcome == "ok" {
                per_object.entry(object).or_default()[col] += 1;
            }
        }
    }
    for (object, [walks, grasps, accepted]) in &per_object {
        eprintln!("{object}: {walks} walks aligned, {grasps} grasped, {accepted} accepted");
    }
    let _ = std::fs::remove_dir_all(&d);
}
