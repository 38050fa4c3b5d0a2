//! The forward pass against an independent numpy implementation (`lbs_reference.py`), run by
//! the interpreter in `MOGRAS_PYTHON` (a Python with numpy). Without it the test says that it
//! skipped and why, unless `MOGRAS_REQUIRE_TOOLS=1`, which makes the skip a failure.
mod support;
use body::BodyModel;
use ndarray::{Array1, Array3};
use ndarray_npy::{NpzReader, NpzWriter};
use std::fs::File;
use std::path::PathBuf;
use support::random_model::{random_model_arrays, random_poses, RandomModelOptions};

fn python() -> Option<PathBuf> {
    match std::env::var_os("MOGRAS_PYTHON") {
        Some(p) if !p.is_empty() => Some(PathBuf::from(p)),
        _ => {
            let why = "MOGRAS_PYTHON is not set (point it at a Python with numpy, as `make test` does)";
            if std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() == Ok("1") {
                panic!("numpy cross-check cannot run: {why}, and MOGRAS_REQUIRE_TOOLS=1");
            }
            eprintln!("skipped: numpy cross-check: {why}");
            None
        }
    }
}

#[test]
fn forward_matches_numpy_reference() {
    let Some(py) = python() else { return };
    let dir = std::env::temp_dir().join(format!("mogras-body-numpy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The package folder as cargo gives it when running the test (the compile-time path can
    // be another checkout's when a target directory is shared).
    let root = std::env::var_os("CARGO_MANIFEST_DIR").map_or(PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    let script = root.join("tests/lbs_reference.py");
    let mut worst: f64 = 0.0;
    for (case, dense) in [(0u64, false), (1, true)] {
        let arrays =
            random_model_arrays(&RandomModelOptions { num_vertices: 700, dense_posedirs: dense, seed: 40 + case });
        let model_path = dir.join(format!("model{case}.npz"));
        let mut w = NpzWriter::new(File::create(&model_path).unwrap());
        w.add_array("v_template", &arrays.v_template).unwrap();
        w.add_array("f", &arrays.f).unwrap();
        w.add_array("shapedirs", &arrays.shapedirs).unwrap();
        w.add_array("posedirs", &arrays.posedirs).unwrap();
        w.add_array("J_regressor", &arrays.j_regressor).unwrap();
        w.add_array("kintree_table", &arrays.kintree_table).unwrap();
        w.add_array("weights", &arrays.weights).unwrap();
        w.finish().unwrap();
        let model = BodyModel::load(&model_path).unwrap();

        let (poses, transl) = random_poses(8, 1.2, 100 + case);
        let betas = Array1::from(vec![1.5, -2.0, 0.7, 0.3, -0.9, 2.2, 0.0, 0.4, -1.1, 0.8]);
        let expression = Array1::from(vec![0.5, -0.5, 1.0]);
        let inputs = dir.join(format!("inputs{case}.npz"));
        let mut w = NpzWriter::new(File::create(&inputs).unwrap());
        w.add_array("betas", &betas).unwrap();
        w.add_array("expression", &expression).unwrap();
        w.add_array("poses", &poses).unwrap();
        w.add_array("transl", &transl).unwrap();
        w.finish().unwrap();
        let out = dir.join(format!("out{case}.npz"));
        let status = std::process::Command::new(&py)
            .arg(&script)
            .arg(&model_path)
            .arg(&inputs)
            .arg(&out)
            .status()
            .unwrap_or_else(|e| panic!("running {}: {e}", py.display()));
        assert!(status.success(), "{} {} failed: {status}", py.display(), script.display());
        let mut r = NpzReader::new(File::open(&out).unwrap()).unwrap();
        let ref_v: Array3<f64> = r.by_name("vertices").unwrap();
        let ref_j: Array3<f64> = r.by_name("joints").unwrap();

        let shaped = model.shape(betas.as_slice().unwrap(), expression.as_slice().unwrap()).unwrap();
        let ours = model.forward_batch(&shaped, poses.view(), transl.view()).unwrap();
        let dv = (&ours.vertices - &ref_v).iter().map(|x| x.abs()).fold(0.0, f64::max);
        let dj = (&ours.joints - &ref_j).iter().map(|x| x.abs()).fold(0.0, f64::max);
        eprintln!(
            "numpy cross-check ({} posedirs): max |dv| = {dv:.2e} m, max |dj| = {dj:.2e} m",
            if dense { "dense" } else { "sparse" }
        );
        worst = worst.max(dv).max(dj);
    }
    std::fs::remove_dir_all(&dir).ok();
    assert!(worst < 1e-5, "largest deviation from numpy: {worst} m");
}
