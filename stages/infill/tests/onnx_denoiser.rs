//! The diffusion inpainting loop around a tiny ONNX denoiser built by
//! `tools/onnx/tiny_denoiser.py` (the `onnx` package) and run by ONNX Runtime (`ORT_DYLIB_PATH`).
//! Skipped with a message when `MOGRAS_PYTHON` or `ORT_DYLIB_PATH` is unset; failing then when
//! `MOGRAS_REQUIRE_TOOLS=1` (`make test` sets all three).

mod fixture;
#[path = "../../../tests/support/mod.rs"]
mod support;
use support::tool;

use std::path::{Path, PathBuf};
use std::process::Command;

use infill::diffusion::{infill_diffusion, SamplerSettings};
use infill::onnx::OnnxDenoiser;
use items::motion::{Motion, BETAS};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn build_model(python: &str, dir: &Path, name: &str, args: &[&str]) -> Vec<u8> {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tools/onnx/tiny_denoiser.py");
    let out = dir.join(name);
    let status = Command::new(python).arg(&script).arg(&out).args(args).status().expect("python runs");
    assert!(status.success(), "{} failed", script.display());
    std::fs::read(&out).unwrap()
}

/// 40 walk frames (root at 1.2 m/s along x, legs and arms swinging), then a 30-frame gap,
/// then 10 frames of a standing, reaching pose: the shape of an infill sequence.
fn sequence() -> (Motion, Vec<bool>) {
    let (walk, gap, hold) = (40, 30, 10);
    let n = walk + gap + hold;
    let mut poses = vec![[0f32; 165]; n];
    let mut transl = vec![[0f32; 3]; n];
    for i in 0..walk {
        let ph = i as f32 / 30.0 * std::f32::consts::TAU;
        poses[i][0..3].copy_from_slice(&[1.2, 1.2, 1.2]);
        poses[i][3] = 0.4 * ph.sin(); // left hip
        poses[i][6] = -0.4 * ph.sin(); // right hip
        poses[i][12] = 0.3 + 0.3 * ph.cos(); // left knee
        poses[i][3 * 16 + 1] = 0.2 * ph.sin(); // left shoulder
        transl[i] = [0.04 * i as f32 + 0.5, 2.0, 0.9];
    }
    for i in walk + gap..n {
        poses[i][0..3].copy_from_slice(&[1.2, 1.2, 1.2]);
        poses[i][3 * 17 + 1] = -1.3; // right shoulder raised: reaching
        poses[i][3 * 19 + 1] = -0.5; // right elbow
        poses[i][120..165].fill(0.3); // right hand closed
        transl[i] = [0.04 * walk as f32 + 0.7, 2.1, 0.88];
    }
    let known = (0..n).map(|i| i < walk || i >= walk + gap).collect();
    (Motion { fps: 30.0, poses, transl, betas: [0.0; BETAS] }, known)
}

#[test]
fn onnx_inpainting_keeps_known_frames_and_fills_the_gap() {
    let Some(python) = tool("MOGRAS_PYTHON", "the ONNX infill test") else { return };
    let Some(_) = tool("ORT_DYLIB_PATH", "the ONNX infill test") else { return };
    let dir = std::env::temp_dir().join(format!("mogras-infill-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bytes = build_model(&python, &dir, "tiny.onnx", &["--frames", "64"]);
    let mut den = OnnxDenoiser::from_bytes(&bytes, "tiny.onnx").unwrap();
    assert_eq!(infill::diffusion::Denoiser::window(&den), Some(64));
    let (m, known) = sequence();
    let mut input = m.clone();
    for i in 40..70 {
        input.poses[i] = [9.0; 165]; // whatever the gap holds is ignored
        input.transl[i] = [9.0; 3];
    }
    let s = SamplerSettings { train_steps: 1000, steps: 50, eta: 1.0 };
    let out = infill_diffusion(&input, &known, &mut den, &s, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
    for i in 0..m.frames() {
        if known[i] {
            assert_eq!(out.poses[i].map(f32::to_bits), m.poses[i].map(f32::to_bits), "frame {i}");
            assert_eq!(out.transl[i].map(f32::to_bits), m.transl[i].map(f32::to_bits), "frame {i}");
        }
    }
    let gap = 40..70;
    assert!(out.poses[gap.clone()]
        .iter()
        .flatten()
        .chain(out.transl[gap.clone()].iter().flatten())
        .all(|v| v.is_finite()));
    // The gap bridges the walk and the grasp: the root stays within the known frames' range
    // (plus the walk's own step), moves smoothly (the initial noise is N(0, 1) per feature),
    // and the hand closes part of the way.
    let xs: Vec<f32> = known.iter().enumerate().filter(|(_, k)| **k).map(|(i, _)| m.transl[i][0]).collect();
    let (lo, hi) =
        (xs.iter().cloned().fold(f32::INFINITY, f32::min), xs.iter().cloned().fold(f32::NEG_INFINITY, f32::max));
    for i in gap.clone() {
        let x = out.transl[i][0];
        assert!(x >= lo - 0.05 && x <= hi + 0.1, "frame {i}: root x {x} outside [{lo}, {hi}]");
        assert!((out.transl[i][2] - 0.89).abs() < 0.05, "frame {i}: root height {}", out.transl[i][2]);
    }
    let worst_step = (39..70)
        .map(|i| (0..3).map(|c| (out.transl[i + 1][c] - out.transl[i][c]).powi(2)).sum::<f32>().sqrt())
        .fold(0f32, f32::max);
    assert!(worst_step < 0.1, "root steps up to {worst_step} m per frame");
    let hand = |i: usize| out.poses[i][120..165].iter().sum::<f32>() / 45.0;
    assert!(hand(41) < 0.15 && hand(68) > 0.15 && hand(68) < 0.35, "hand closing: {} .. {}", hand(41), hand(68));
    // Seeded: the same seed gives the same motion, another seed another one.
    let again = infill_diffusion(&input, &known, &mut den, &s, &mut ChaCha8Rng::seed_from_u64(7)).unwrap();
    assert_eq!(again, out);
    let other = infill_diffusion(&input, &known, &mut den, &s, &mut ChaCha8Rng::seed_from_u64(8)).unwrap();
    assert_ne!(other, out);
    // A model of another contract is refused with a message that names it.
    let wrong = build_model(&python, &dir, "wrong.onnx", &["--frames", "64", "--features", "10"]);
    let e = OnnxDenoiser::from_bytes(&wrong, "wrong.onnx").err().expect("a 10-feature model is refused");
    assert!(e.to_string().contains("contract"), "{e}");
    assert!(OnnxDenoiser::from_bytes(b"not a model", "junk.onnx").is_err());
    // The stage with the onnx backend: the model comes from the `infill_model` input.
    let model = fixture::model();
    let (w, g) = (fixture::walk(&model), fixture::grasp(&model, &fixture::walk(&model)));
    let p = infill::InfillParams { backend: infill::Backend::Onnx, model: "tiny.onnx".into(), ..Default::default() };
    let files = vec![("infill_model".to_string(), "tiny.onnx".to_string(), bytes.clone())];
    let out = fixture::run(&infill::Infill::default(), &p, fixture::sequence_item(&w, &g, "a"), files.clone()).unwrap();
    let m = Motion::from_parquet(&out.parts["motion.parquet"]).unwrap();
    let n = w.frames();
    assert_eq!(m.frames(), n + 40);
    assert_eq!(m.poses[0].map(f32::to_bits), w.poses[0].map(f32::to_bits));
    assert_eq!(m.poses[n - 1].map(f32::to_bits), w.poses[n - 1].map(f32::to_bits));
    for i in n + 30..n + 40 {
        assert_eq!(m.poses[i].map(f32::to_bits), g.poses[0].map(f32::to_bits), "held frame {i}");
        assert_eq!(m.transl[i].map(f32::to_bits), g.transl[0].map(f32::to_bits), "held frame {i}");
    }
    assert!(m.poses[n..n + 30].iter().flatten().all(|v| v.is_finite()));
    let again = fixture::run(&infill::Infill::default(), &p, fixture::sequence_item(&w, &g, "a"), files).unwrap();
    assert_eq!(again.parts["motion.parquet"], out.parts["motion.parquet"], "seeded by the task");
    let _ = std::fs::remove_dir_all(&dir);
}
