use body::{joint_index, BodyModel, PartOptions};
use ndarray::Array2;
use synth::humanoid::synthetic_model_arrays;
use synth::motion::{generate, MotionKind, MotionSpec, PathShape, FPS};

struct Stats {
    /// knee flexion range (rad) and the worst alignment of the knee axis with the model's x axis
    knee_range: (f64, f64),
    knee_axis_min_cos: f64,
    stance_slide_max: f64,
    stance_slide_mean: f64,
    min_sole_z: f64,
    mean_speed: f64,
    head_above_pelvis: bool,
}

fn measure(model: &BodyModel, spec: &MotionSpec) -> Stats {
    let m = generate(model, spec).unwrap();
    let n = m.poses.len();
    let poses = Array2::from_shape_fn((n, 165), |(i, k)| m.poses[i][k]);
    let trans = Array2::from_shape_fn((n, 3), |(i, k)| m.trans[i][k]);
    let shaped = model.shape(&spec.betas, &[]).unwrap();
    let out = model.forward_batch(&shaped, poses.view(), trans.view()).unwrap();
    let parts = model.part_sets(&PartOptions::default()).unwrap();
    let mut slide = Vec::new();
    let mut min_sole_z = f64::INFINITY;
    for (side, sole) in [(0usize, &parts.left_sole), (1, &parts.right_sole)] {
        for f in 1..n {
            for &v in sole.iter() {
                min_sole_z = min_sole_z.min(out.vertices[[f, v as usize, 2]]);
            }
            if m.stance[f][side] && m.stance[f - 1][side] {
                // horizontal speed of the sole vertices touching the floor in both frames
                // (the heel leaves the floor in late stance; the ball and toes stay)
                let z = |k: usize, v: u32| out.vertices[[k, v as usize, 2]];
                let touching: Vec<u32> =
                    sole.iter().copied().filter(|&v| z(f, v) < 0.012 && z(f - 1, v) < 0.012).collect();
                if touching.is_empty() {
                    continue;
                }
                let speed = touching
                    .iter()
                    .map(|&v| {
                        let (a, b) = (
                            (out.vertices[[f, v as usize, 0]], out.vertices[[f, v as usize, 1]]),
                            (out.vertices[[f - 1, v as usize, 0]], out.vertices[[f - 1, v as usize, 1]]),
                        );
                        (a.0 - b.0).hypot(a.1 - b.1) * FPS
                    })
                    .sum::<f64>()
                    / touching.len() as f64;
                slide.push(speed);
            }
        }
    }
    let p = joint_index("pelvis").unwrap();
    let h = joint_index("head").unwrap();
    let dist =
        (out.joints[[n - 1, p, 0]] - out.joints[[0, p, 0]]).hypot(out.joints[[n - 1, p, 1]] - out.joints[[0, p, 1]]);
    let mut knee_range = (f64::INFINITY, f64::NEG_INFINITY);
    let mut knee_axis_min_cos: f64 = 1.0;
    for pose in &m.poses {
        for k in [joint_index("left_knee").unwrap(), joint_index("right_knee").unwrap()] {
            let aa = glam::DVec3::new(pose[3 * k], pose[3 * k + 1], pose[3 * k + 2]);
            let angle = aa.length();
            let signed = if aa.x >= 0.0 { angle } else { -angle };
            knee_range = (knee_range.0.min(signed), knee_range.1.max(signed));
            if angle > 0.05 {
                knee_axis_min_cos = knee_axis_min_cos.min(aa.x.abs() / angle);
            }
        }
    }
    Stats {
        knee_range,
        knee_axis_min_cos,
        stance_slide_max: slide.iter().copied().fold(0.0, f64::max),
        stance_slide_mean: slide.iter().sum::<f64>() / slide.len().max(1) as f64,
        min_sole_z,
        mean_speed: dist / (n as f64 / FPS),
        head_above_pelvis: (0..n).all(|f| out.joints[[f, h, 2]] > out.joints[[f, p, 2]] + 0.4),
    }
}

#[test]
fn walks_keep_stance_feet_planted_and_move_at_their_speed() {
    let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
    let cases = [
        ("straight", PathShape::Straight, 0.9, 0.0),
        ("curved", PathShape::Curved { curvature: 0.4 }, 0.8, 0.0),
        ("turning", PathShape::Turn { after: 0.8, angle: 1.6, radius: 0.6 }, 0.7, 0.0),
        ("speeding up", PathShape::Straight, 0.6, 0.5),
    ];
    for (name, path, speed, change) in cases {
        let spec = MotionSpec {
            kind: MotionKind::Walk { path, speed, speed_change: change },
            duration: 3.0,
            start: [0.5, -1.0],
            heading: 0.7,
            betas: vec![0.5, -0.3, 0.2],
        };
        let s = measure(&model, &spec);
        eprintln!(
            "{name}: stance sole sliding max {:.4} m/s mean {:.5} m/s, lowest sole z {:.4} m, pelvis speed {:.2} m/s",
            s.stance_slide_max, s.stance_slide_mean, s.min_sole_z, s.mean_speed
        );
        assert!(s.stance_slide_max < 0.03, "{name}: planted feet slide at up to {} m/s", s.stance_slide_max);
        assert!(s.min_sole_z > -0.01 && s.min_sole_z < 0.02, "{name}: soles reach z = {}", s.min_sole_z);
        assert!(s.head_above_pelvis, "{name}: the body stays upright");
        eprintln!(
            "{name}: knee flexion {:.2} to {:.2} rad, knee axis within {:.1} deg of the model x axis",
            s.knee_range.0,
            s.knee_range.1,
            s.knee_axis_min_cos.acos().to_degrees()
        );
        assert!(
            s.knee_range.0 > -0.05 && s.knee_range.1 < 1.4 && s.knee_range.1 > 0.2,
            "{name}: knees bend forward only, within a walking range"
        );
        assert!(s.knee_axis_min_cos > 0.9, "{name}: knees hinge about their lateral axis");
        let expect = speed + 0.5 * change;
        if matches!(spec.kind, MotionKind::Walk { path: PathShape::Straight, .. }) {
            assert!((s.mean_speed - expect).abs() < 0.25 * expect, "{name}: speed {} vs {expect}", s.mean_speed);
        }
    }
}

#[test]
fn standing_clips_stay_in_place() {
    let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
    for kind in [MotionKind::Stand, MotionKind::Wave, MotionKind::Squat, MotionKind::Reach] {
        let spec = MotionSpec { kind: kind.clone(), duration: 2.0, start: [0.0, 0.0], heading: -1.0, betas: vec![] };
        let s = measure(&model, &spec);
        assert!(s.stance_slide_max < 0.02, "{kind:?}: feet slide at {} m/s", s.stance_slide_max);
        assert!(s.min_sole_z > -0.01 && s.min_sole_z < 0.02, "{kind:?}: soles at {}", s.min_sole_z);
    }
}

#[test]
fn waving_raises_the_right_hand_and_reaching_extends_it_forward() {
    let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
    let joints_of = |kind: MotionKind| {
        let spec = MotionSpec { kind, duration: 2.0, start: [0.0, 0.0], heading: 0.5, betas: vec![] };
        let m = generate(&model, &spec).unwrap();
        let n = m.poses.len();
        let poses = Array2::from_shape_fn((n, 165), |(i, k)| m.poses[i][k]);
        let trans = Array2::from_shape_fn((n, 3), |(i, k)| m.trans[i][k]);
        let shaped = model.shape(&[], &[]).unwrap();
        model.forward_batch(&shaped, poses.view(), trans.view()).unwrap().joints
    };
    let (wrist, shoulder, pelvis) =
        (joint_index("right_wrist").unwrap(), joint_index("right_shoulder").unwrap(), joint_index("pelvis").unwrap());
    let j = joints_of(MotionKind::Wave);
    for f in 0..j.shape()[0] {
        assert!(j[[f, wrist, 2]] > j[[f, shoulder, 2]] + 0.1, "frame {f}: the waving hand is above the shoulder");
    }
    let j = joints_of(MotionKind::Reach);
    let mid = j.shape()[0] / 2;
    let forward = glam::DVec2::new(0.5f64.cos(), 0.5f64.sin());
    let reach = |f: usize| {
        glam::DVec2::new(j[[f, wrist, 0]] - j[[f, pelvis, 0]], j[[f, wrist, 1]] - j[[f, pelvis, 1]]).dot(forward)
    };
    assert!(reach(mid) > reach(0) + 0.2, "reaching moves the hand forward: {} -> {}", reach(0), reach(mid));
}
