//! The `infill` stage kind on a synthetic walk and grasp (detached task contexts).

mod fixture;

use fixture::{grasp, model, run, scene_item, sequence_item, walk, KEY};
use infill::{Backend, Infill, InfillParams};
use items::Motion;
use pipeline::stage::UpstreamItem;
use pipeline::{Metric, MetricType, MetricValue, PlanView, Stage};

fn f64_metric(o: &pipeline::Outcome, name: &str) -> f64 {
    match o.metrics.get(name) {
        Some(MetricValue::F64(x)) => *x,
        other => panic!("metric {name}: {other:?}"),
    }
}

#[test]
fn the_sequence_is_walk_transition_held_grasp_with_known_frames_bit_exact() {
    let model = model();
    let (w, g) = (walk(&model), grasp(&model, &walk(&model)));
    let p = InfillParams::default();
    let out = run(&Infill::default(), &p, sequence_item(&w, &g, "a"), vec![]).unwrap();
    assert!(out.rejected.is_none());
    let m = Motion::from_parquet(&out.parts["motion.parquet"]).unwrap();
    let (n, t, h) = (w.frames(), p.transition_frames, p.hold_frames);
    assert_eq!(m.frames(), n + t + h);
    assert_eq!(m.fps, w.fps);
    for i in 0..n {
        assert_eq!(m.poses[i].map(f32::to_bits), w.poses[i].map(f32::to_bits), "walk frame {i}");
        assert_eq!(m.transl[i].map(f32::to_bits), w.transl[i].map(f32::to_bits), "walk frame {i}");
    }
    for i in n + t..n + t + h {
        assert_eq!(m.poses[i].map(f32::to_bits), g.poses[0].map(f32::to_bits), "held frame {i}");
        assert_eq!(m.transl[i].map(f32::to_bits), g.transl[0].map(f32::to_bits), "held frame {i}");
    }
    assert!(m.poses[n..n + t].iter().flatten().all(|x| x.is_finite()));
    assert_eq!(out.parts["contacts.parquet"], fixture::contacts_bytes());
    assert_eq!(out.metrics["walk_frames"], MetricValue::I64(n as i64));
    assert_eq!(out.metrics["transition_frames"], MetricValue::I64(30));
    assert_eq!(out.metrics["hold_frames"], MetricValue::I64(10));
    for k in ["foot_skate_cm", "jerk", "max_root_speed_mps", "scene_penetration_pct"] {
        let v = f64_metric(&out, k);
        assert!(v.is_finite() && v >= 0.0, "{k} = {v}");
    }
    // The walk arrives at 1.2 m/s; nothing in the transition is faster than a brisk walk.
    let speed = f64_metric(&out, "max_root_speed_mps");
    assert!(speed > 1.0 && speed < 2.0, "{speed}");
    assert_eq!(f64_metric(&out, "scene_penetration_pct"), 0.0, "the table is out of reach of the transition");
    // walk_align's metric comes through; an undeclared upstream metric does not.
    assert_eq!(out.metrics["end_distance_m"], MetricValue::F64(0.42));
    assert!(!out.metrics.contains_key("grasp_loss"));
    let declared: Vec<&str> = Infill::default().info().metrics.iter().map(|m| m.name).collect();
    assert!(out.metrics.keys().all(|k| declared.contains(&k.as_str())), "{:?}", out.metrics.keys());
    // Declared at registration, it is passed.
    let passing = Infill::passing(vec![
        Metric { name: "grasp_loss", ty: MetricType::F64, unit: "", description: "from grasp" },
        Metric { name: "jerk", ty: MetricType::F64, unit: "", description: "grasp's own jerk, shadowed" },
    ]);
    assert_eq!(passing.info().metrics.iter().filter(|m| m.name == "jerk").count(), 1);
    let out2 = run(&passing, &p, sequence_item(&w, &g, "a"), vec![]).unwrap();
    assert_eq!(out2.metrics["grasp_loss"], MetricValue::F64(1.5));
    assert_eq!(out2.parts["motion.parquet"], out.parts["motion.parquet"], "deterministic");
}

#[test]
fn locking_the_feet_reduces_skating_and_keeps_them_above_the_floor() {
    let model = model();
    let (w, g) = (walk(&model), grasp(&model, &walk(&model)));
    let locked = run(&Infill::default(), &InfillParams::default(), sequence_item(&w, &g, "a"), vec![]).unwrap();
    let free = run(
        &Infill::default(),
        &InfillParams {
            classical: infill::classical::ClassicalSettings { foot_lock: false, ..Default::default() },
            ..Default::default()
        },
        sequence_item(&w, &g, "a"),
        vec![],
    )
    .unwrap();
    let (a, b) = (f64_metric(&locked, "foot_skate_cm"), f64_metric(&free, "foot_skate_cm"));
    eprintln!(
        "foot skate over the transition: {a:.3} cm locked, {b:.3} cm free; jerk {:.1} / {:.1}",
        f64_metric(&locked, "jerk"),
        f64_metric(&free, "jerk")
    );
    assert!(a < b, "locking did not reduce skating: {a} vs {b}");
    assert!(a < 1.0, "{a} cm per frame");
    // The floor guard: no sole vertex of a transition frame below the floor (z = 0).
    let m = Motion::from_parquet(&locked.parts["motion.parquet"]).unwrap();
    let (_, posed) = m.pose(&model).unwrap();
    let parts = model.part_sets(&body::PartOptions::default()).unwrap();
    let n = w.frames();
    for f in n..n + 30 {
        for &v in parts.left_sole.iter().chain(&parts.right_sole) {
            assert!(
                posed.vertices[[f, v as usize, 2]] > -1e-3,
                "frame {f}: sole vertex {v} at {}",
                posed.vertices[[f, v as usize, 2]]
            );
        }
    }
}

#[test]
fn bad_input_and_params_are_errors() {
    let model = model();
    let w = walk(&model);
    let mut g = grasp(&model, &w);
    let p = InfillParams::default();
    let mut two = g.clone();
    two.poses.push(g.poses[0]);
    two.transl.push(g.transl[0]);
    let e = run(&Infill::default(), &p, sequence_item(&w, &two, "b"), vec![]).unwrap_err();
    assert!(e.to_string().contains("exactly 1"), "{e}");
    g.betas[0] = 0.5;
    let e = run(&Infill::default(), &p, sequence_item(&w, &g, "c"), vec![]).unwrap_err();
    assert!(e.to_string().contains("betas"), "{e}");
    let e = run(
        &Infill::default(),
        &InfillParams { hold_frames: 0, ..Default::default() },
        sequence_item(&w, &grasp(&model, &w), "d"),
        vec![],
    )
    .unwrap_err();
    assert!(e.to_string().contains("hold_frames"), "{e}");
    let e = run(
        &Infill::default(),
        &InfillParams {
            backend: Backend::Onnx,
            sampler: infill::diffusion::SamplerSettings { steps: 2000, ..Default::default() },
            ..Default::default()
        },
        sequence_item(&w, &grasp(&model, &w), "d"),
        vec![],
    )
    .unwrap_err();
    assert!(e.to_string().contains("steps"), "{e}");
}

/// The planning view of one upstream sequence, no dataset files.
struct View(Vec<UpstreamItem>);

impl PlanView for View {
    fn upstream(&self, _slot: &str) -> anyhow::Result<&[UpstreamItem]> {
        Ok(&self.0)
    }
    fn rejected(&self, _slot: &str) -> anyhow::Result<Vec<pipeline::RejectedItem>> {
        Ok(vec![])
    }
    fn load(&self, _slot: &str, key: &str) -> anyhow::Result<pipeline::ItemData> {
        anyhow::bail!("no item {key}")
    }
    fn list_files(&self, _input: &str, _dir: &str) -> anyhow::Result<Vec<String>> {
        Ok(vec![])
    }
    fn read_file(&self, input: &str, path: &str) -> anyhow::Result<std::sync::Arc<Vec<u8>>> {
        anyhow::bail!("no file {input}:{path}")
    }
    fn file_exists(&self, _input: &str, _path: &str) -> bool {
        false
    }
    fn rng(&self, _salt: &str) -> rand_chacha::ChaCha8Rng {
        rand::SeedableRng::seed_from_u64(0)
    }
    fn run_info(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

#[test]
fn planning_one_task_per_sequence_and_refusing_an_onnx_backend_it_cannot_run() {
    let view = View(vec![UpstreamItem { key: KEY.into(), metrics: Default::default() }]);
    let tasks = Infill::default().plan(&InfillParams::default(), &view).unwrap();
    assert_eq!(tasks.len(), 1);
    assert_eq!(tasks[0].key, KEY);
    assert_eq!(tasks[0].deps.len(), 5, "sequence, scene, placement, object, body model");
    // Without the runtime the message says how to install it; with it, that the model is
    // missing from the `infill_model` input (the view has no files).
    let e = Infill::default()
        .plan(&InfillParams { backend: Backend::Onnx, ..Default::default() }, &view)
        .unwrap_err()
        .to_string();
    assert!(e.contains("pip install onnxruntime") || e.contains("infill_model"), "{e}");
    let bad = View(vec![UpstreamItem { key: "scene/object".into(), metrics: Default::default() }]);
    assert!(Infill::default().plan(&InfillParams::default(), &bad).is_err());
    let _ = scene_item();
}

#[test]
fn params_are_flat_keys_with_defaults_and_unknown_keys_are_refused() {
    use pipeline::stage::DynStage;
    let stage = Infill::default();
    let parse = |text: &str| DynStage::parse_params(&stage, toml::from_str::<toml::Value>(text).unwrap());
    let (_, json) = parse("backend = \"onnx\"\nmodel = \"m.onnx\"\nsteps = 20\nfoot_lock = false\nrelease_distance_m = 0.2\ntransition_frames = 45").map_err(|e| e.message).unwrap();
    assert_eq!(json["steps"], 20);
    assert_eq!(json["train_steps"], 1000);
    assert_eq!(json["foot_lock"], false);
    assert_eq!(json["release_distance_m"], 0.2);
    assert_eq!(json["transition_frames"], 45);
    assert_eq!(json["hold_frames"], 10);
    assert_eq!(json["backend"], "onnx");
    let e = parse("stepz = 20").expect_err("an unknown key is refused");
    assert!(e.message.contains("stepz"), "{}", e.message);
    assert!(parse("backend = \"gan\"").is_err());
}

#[test]
fn short_transitions_and_one_frame_walks_run() {
    let model = model();
    let w = walk(&model);
    let g = grasp(&model, &w);
    for t in [1, 2, 5] {
        let p = InfillParams { transition_frames: t, hold_frames: 1, ..Default::default() };
        let out = run(&Infill::default(), &p, sequence_item(&w, &g, "s"), vec![]).unwrap();
        let m = Motion::from_parquet(&out.parts["motion.parquet"]).unwrap();
        assert_eq!(m.frames(), w.frames() + t + 1);
        assert!(m.poses.iter().flatten().all(|x| x.is_finite()), "transition of {t}");
    }
    let one = Motion { fps: 30.0, poses: vec![w.poses[0]], transl: vec![w.transl[0]], betas: w.betas };
    let out = run(&Infill::default(), &InfillParams::default(), sequence_item(&one, &g, "o"), vec![]).unwrap();
    assert_eq!(Motion::from_parquet(&out.parts["motion.parquet"]).unwrap().frames(), 41);
}

#[test]
fn foot_locking_applies_to_a_motion_another_backend_filled() {
    use infill::classical::{infill_classical, lock_feet, BodyContext, ClassicalSettings};
    use infill::metrics::{quality, ContactRule, Spans};
    let model = model();
    let (w, g) = (walk(&model), grasp(&model, &walk(&model)));
    let (seq, known) = infill::stage::assemble(&w, &g, None, None, 30, 10).unwrap();
    // A fill that knows nothing of feet or floor (what a learned model's prediction is to this
    // code): the interpolation alone, its feet sliding with the root.
    let s = ClassicalSettings::default();
    let (free, _) = infill_classical(&seq, &known, None, &s).unwrap();
    let betas: Vec<f64> = w.betas.iter().map(|&b| b as f64).collect();
    let shaped = model.shape(&betas, &[]).unwrap();
    let parts = model.part_sets(&body::PartOptions::default()).unwrap();
    let floor = |_: f64, _: f64| 0.0;
    let ctx =
        BodyContext { model: &model, shaped: &shaped, soles: [&parts.left_sole, &parts.right_sole], floor: &floor };
    let (locked, report) = lock_feet(&free, &known, &ctx, &s).unwrap();
    assert!(report.locked.iter().any(|&l| l), "a foot is planted at the walk's end: {report:?}");
    for i in 0..known.len() {
        if known[i] {
            assert_eq!(locked.poses[i].map(f32::to_bits), free.poses[i].map(f32::to_bits), "frame {i}");
            assert_eq!(locked.transl[i], free.transl[i], "frame {i}");
        } else {
            assert_eq!(locked.transl[i], free.transl[i], "frame {i}: the root path is the fill's");
        }
    }
    let n = w.frames();
    let spans = Spans::transition(n - 1, n + 30, n + 40);
    let rule = ContactRule { height_m: s.contact_height_m, speed_mps: s.contact_speed_mps };
    let feet = [&parts.left_foot[..], &parts.right_foot[..]];
    let skate = |m: &Motion| quality(m, &spans, &model, &shaped, feet, &floor, None, rule).unwrap().foot_skate_cm;
    let (a, b) = (skate(&locked), skate(&free));
    eprintln!("foot skate over the transition: {a:.3} cm with the feet locked after the fill, {b:.3} cm as filled");
    assert!(a < b && a < 1.0, "{a} vs {b}");
    // The same as the classical backend with its own locking over the same interpolation,
    // up to the f32 rounding of the fill it starts from.
    let (classical, _) = infill_classical(&seq, &known, Some(&ctx), &s).unwrap();
    let worst = locked
        .poses
        .iter()
        .flatten()
        .zip(classical.poses.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-3, "joint angles differ by up to {worst} rad");
    // Non-finite values in the fill are an error, not a panic.
    let mut bad = free.clone();
    bad.poses[n + 3][10] = f32::NAN;
    assert!(lock_feet(&bad, &known, &ctx, &s).is_err());
}

#[test]
fn a_foot_sliding_at_the_walks_end_is_stopped_not_carried_along_the_floor() {
    use infill::classical::{infill_classical, BodyContext, ClassicalSettings};
    use infill::legs::foot_state;
    let model = model();
    let mut w = walk(&model);
    let g = grasp(&model, &w);
    // The clip's last four frames slide the whole body (both feet) forward 3 cm per frame
    // more than it walks: a source clip's own foot skate, faster than the contact speed.
    let n = w.frames();
    for (k, f) in (n - 4..n).enumerate() {
        w.transl[f][0] += 0.03 * (k + 1) as f32;
    }
    let (seq, known) = infill::stage::assemble(&w, &g, None, None, 30, 10).unwrap();
    let shaped = model.shape(&[], &[]).unwrap();
    let parts = model.part_sets(&body::PartOptions::default()).unwrap();
    let floor = |_: f64, _: f64| 0.0;
    let ctx =
        BodyContext { model: &model, shaped: &shaped, soles: [&parts.left_sole, &parts.right_sole], floor: &floor };
    // Travel of the lower foot's sole centre from the last walk frame to the first transition
    // frame, for a foot within 3 cm of the floor at the walk's end.
    let first_step = |m: &Motion| -> f64 {
        let at = |f: usize| {
            let pose: Vec<f64> = m.poses[f].iter().map(|&x| x as f64).collect();
            model.forward(&shaped, &pose, m.transl[f].map(f64::from)).unwrap().0
        };
        let (a, b) = (at(n - 1), at(n));
        (0..2)
            .filter_map(|side| {
                let sole = [&parts.left_sole, &parts.right_sole][side];
                let (low, c0) = foot_state(&a, sole, &floor);
                let (_, c1) = foot_state(&b, sole, &floor);
                (low < 0.03).then(|| ((c1 - c0) * glam::DVec3::new(1.0, 1.0, 0.0)).length())
            })
            .fold(0.0, f64::max)
    };
    let locked = infill_classical(&seq, &known, Some(&ctx), &ClassicalSettings::default()).unwrap();
    let sliding = ClassicalSettings { lock_sliding_feet: false, ..Default::default() };
    let carried = infill_classical(&seq, &known, Some(&ctx), &sliding).unwrap();
    let (a, b) = (first_step(&locked.0), first_step(&carried.0));
    eprintln!("first transition frame, low foot travel: {a:.4} m locked, {b:.4} m carried on ({:?})", locked.1.locked);
    assert!(b > 0.01, "the constructed slide must carry the foot on without the lock: {b}");
    assert!(a < 0.005 && a < b, "{a} vs {b}");
}
