//! Classical infill on the synthetic world's walking clips: time per sequence and the
//! transition's foot skating and jerk against the walk's own.
//!
//! `cargo run --profile fast -p mogras-infill --example bench_infill [WORLD] [CLIPS] [MODEL.onnx]`
//! (WORLD: a `mogras synth` folder, default data/synth; run with RAYON_NUM_THREADS=1 for one core;
//! with MODEL.onnx, e.g. from tools/onnx/tiny_denoiser.py, and ORT_DYLIB_PATH set, the onnx
//! backend is timed too, 50 steps).
//! Each BABEL walking segment is resampled to 30 fps as `walk_clips` does; its grasp pose is the
//! synthetic reaching pose standing 15 cm ahead of the walk's last pelvis position, facing the
//! walk's last heading, with the walk's betas. The floor is z = 0 (the clips' own frame).

use std::path::PathBuf;
use std::time::Instant;

use body::BodyModel;
use infill::classical::{infill_classical, BodyContext, ClassicalSettings};
use infill::metrics::{quality, ContactRule, Spans};
use infill::stage::assemble;
use items::Motion;
use synth::motion::{generate, MotionKind, MotionSpec};

fn grasp_for(model: &BodyModel, walk: &Motion) -> anyhow::Result<Motion> {
    let betas: Vec<f64> = walk.betas.iter().map(|&b| b as f64).collect();
    let shaped = model.shape(&betas, &[])?;
    let last = walk.frames() - 1;
    let go = walk.poses[last];
    let r = body::rotation::axis_angle_to_matrix(glam::DVec3::new(go[0] as f64, go[1] as f64, go[2] as f64));
    let fwd = r * glam::DVec3::Z;
    let heading = fwd.y.atan2(fwd.x);
    let t = walk.transl[last];
    let pelvis = glam::DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64) + shaped.pelvis();
    let start = [pelvis.x + 0.15 * heading.cos(), pelvis.y + 0.15 * heading.sin()];
    let c = generate(
        model,
        &MotionSpec {
            kind: MotionKind::Reach,
            duration: 2.0,
            start,
            heading,
            betas: betas.iter().take(10).copied().collect(),
        },
    )?;
    let mid = c.poses.len() / 2;
    Ok(Motion {
        fps: walk.fps,
        poses: vec![std::array::from_fn(|k| c.poses[mid][k] as f32)],
        transl: vec![c.trans[mid].map(|x| x as f32)],
        betas: walk.betas,
    })
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let world = PathBuf::from(args.get(1).cloned().unwrap_or_else(|| "data/synth".into()));
    let max_clips: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(usize::MAX);
    let model = BodyModel::load(&world.join("body/SMPLX_NEUTRAL.npz"))?;
    let parts = model.part_sets(&body::PartOptions::default())?;
    let rules = geom::babel::WalkRules::default();
    let mut segments = Vec::new();
    for f in ["train.json", "val.json"] {
        let bytes = std::fs::read(world.join("babel").join(f))?;
        segments.extend(geom::babel::walking_segments(&geom::babel::read_babel_bytes(&bytes, f)?, &rules));
    }
    let floor = |_: f64, _: f64| 0.0;
    let rule = ContactRule { height_m: 0.03, speed_mps: 0.25 };
    let (mut t_infill, mut t_metrics, mut t_onnx) = (Vec::new(), Vec::new(), Vec::new());
    let (mut t_onnx_lock, mut onnx_skate) = (Vec::new(), Vec::new());
    let mut denoiser = match args.get(3) {
        Some(path) => Some(infill::onnx::OnnxDenoiser::from_bytes(&std::fs::read(path)?, path)?),
        None => None,
    };
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let mut rows = Vec::new();
    for seg in segments.iter().take(max_clips) {
        let amass = geom::npz::read_amass(&world.join("amass").join(&seg.smplx_path))?;
        let walk = Motion::from_amass(&geom::babel::resample(&amass, seg.start_t, seg.end_t, 30.0));
        if walk.frames() < 10 {
            continue;
        }
        let grasp = grasp_for(&model, &walk)?;
        let (seq, known) = assemble(&walk, &grasp, None, None, 30, 10)?;
        let betas: Vec<f64> = walk.betas.iter().map(|&b| b as f64).collect();
        let shaped = model.shape(&betas, &[])?;
        let ctx =
            BodyContext { model: &model, shaped: &shaped, soles: [&parts.left_sole, &parts.right_sole], floor: &floor };
        let feet = [&parts.left_foot[..], &parts.right_foot[..]];
        let t0 = Instant::now();
        let (out, report) = infill_classical(&seq, &known, Some(&ctx), &ClassicalSettings::default())?;
        t_infill.push(t0.elapsed().as_secs_f64() * 1e3);
        let n = walk.frames();
        let t1 = Instant::now();
        let tr =
            quality(&out, &Spans::transition(n - 1, n + 30, out.frames()), &model, &shaped, feet, &floor, None, rule)?;
        t_metrics.push(t1.elapsed().as_secs_f64() * 1e3);
        if let Some(den) = denoiser.as_mut() {
            let t2 = Instant::now();
            let predicted = infill::diffusion::infill_diffusion(
                &seq,
                &known,
                den,
                &infill::diffusion::SamplerSettings::default(),
                &mut rng,
            )?;
            t_onnx.push(t2.elapsed().as_secs_f64() * 1e3);
            // What the stage does after the prediction: the classical foot locking.
            let t3 = Instant::now();
            let (locked, _) = infill::classical::lock_feet(&predicted, &known, &ctx, &ClassicalSettings::default())?;
            t_onnx_lock.push(t3.elapsed().as_secs_f64() * 1e3);
            let spans = Spans::transition(n - 1, n + 30, out.frames());
            onnx_skate.push((
                quality(&locked, &spans, &model, &shaped, feet, &floor, None, rule)?.foot_skate_cm,
                quality(&predicted, &spans, &model, &shaped, feet, &floor, None, rule)?.foot_skate_cm,
            ));
        }
        let (free, _) =
            infill_classical(&seq, &known, Some(&ctx), &ClassicalSettings { foot_lock: false, ..Default::default() })?;
        let fr =
            quality(&free, &Spans::transition(n - 1, n + 30, out.frames()), &model, &shaped, feet, &floor, None, rule)?;
        let wq = quality(&walk, &Spans::whole(n), &model, &shaped, feet, &floor, None, rule)?;
        rows.push((tr, fr, wq, report));
    }
    let k = rows.len();
    println!("{k} walking segments of {}, transition 30 frames, hold 10, 30 fps", world.display());
    println!(
        "classical infill per sequence: median {:.1} ms (metrics {:.1} ms), RAYON_NUM_THREADS={}",
        median(t_infill),
        median(t_metrics),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    if !t_onnx.is_empty() {
        println!(
            "onnx backend per sequence (50 steps): median {:.1} ms, then foot locking {:.1} ms",
            median(t_onnx),
            median(t_onnx_lock)
        );
        println!(
            "onnx backend foot skate, cm per frame in contact (median): {:.3} with the feet locked after the prediction, {:.3} as predicted",
            median(onnx_skate.iter().map(|s| s.0).collect()),
            median(onnx_skate.iter().map(|s| s.1).collect())
        );
    }
    let col = |f: &dyn Fn(
        &(
            infill::metrics::Quality,
            infill::metrics::Quality,
            infill::metrics::Quality,
            infill::classical::ClassicalReport,
        ),
    ) -> f64| median(rows.iter().map(f).collect());
    println!("| measure (median over segments) | transition, feet locked | transition, no locking | the walk itself |");
    println!("|---|---|---|---|");
    println!(
        "| foot skate, cm per frame in contact | {:.3} | {:.3} | {:.3} |",
        col(&|r| r.0.foot_skate_cm),
        col(&|r| r.1.foot_skate_cm),
        col(&|r| r.2.foot_skate_cm)
    );
    println!("| jerk, m/s^3 | {:.1} | {:.1} | {:.1} |", col(&|r| r.0.jerk), col(&|r| r.1.jerk), col(&|r| r.2.jerk));
    println!(
        "| max root speed, m/s | {:.2} | {:.2} | {:.2} |",
        col(&|r| r.0.max_root_speed_mps),
        col(&|r| r.1.max_root_speed_mps),
        col(&|r| r.2.max_root_speed_mps)
    );
    let locked: usize = rows.iter().map(|r| r.3.locked.iter().filter(|&&x| x).count()).sum();
    let steps: usize = rows.iter().map(|r| r.3.steps).sum();
    let lifts: usize = rows.iter().map(|r| r.3.floor_lifts).sum();
    let depth = rows.iter().map(|r| r.3.max_floor_depth_m).fold(0.0, f64::max);
    let short: usize = rows.iter().filter(|r| r.3.root_share < 1.0).count();
    println!("feet locked at the start: {locked} over {k} segments, steps taken: {steps}, frames lifted by the floor guard: {lifts} (deepest {:.1} mm), root at rest early in {short}", depth * 1e3);
    Ok(())
}
