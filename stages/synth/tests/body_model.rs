use body::{joint_index, BodyModel, PartOptions};
use std::collections::HashMap;
use synth::humanoid::{model_npz_bytes, synthetic_model_arrays, BODY_HEIGHT, FLOOR_Y};

fn load(tag: &str) -> BodyModel {
    let arrays = synthetic_model_arrays();
    let bytes = model_npz_bytes(&arrays).unwrap();
    let dir = std::env::temp_dir().join(format!("mogras-synth-body-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("SMPLX_NEUTRAL.npz");
    std::fs::write(&path, bytes).unwrap();
    let m = BodyModel::load(&path).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    m
}

#[test]
fn synthetic_model_is_a_closed_humanoid_in_the_official_layout() {
    let m = load("closed");
    let nv = m.num_vertices();
    assert!((3000..20000).contains(&nv), "{nv} vertices");
    assert_eq!(m.num_joints(), 55);
    assert_eq!((m.num_betas(), m.num_expression()), (10, 10));
    assert!(m.hands().is_some());
    // closed 2-manifold of genus 0
    let mut edges: HashMap<(u32, u32), usize> = HashMap::new();
    for f in m.faces().outer_iter() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *edges.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    assert!(edges.values().all(|&c| c == 2), "every edge is shared by two triangles");
    assert_eq!(nv as i64 - edges.len() as i64 + m.faces().nrows() as i64, 2);
    let t = m.v_template();
    let min_y = t.column(1).iter().copied().fold(f64::INFINITY, f64::min);
    let max_y = t.column(1).iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (min_y - FLOOR_Y).abs() < 1e-6 && (max_y - min_y - BODY_HEIGHT).abs() < 1e-6,
        "float32 file: soles {min_y}, height {}",
        max_y - min_y
    );
    // joints where a body has them
    let shaped = m.shape(&[], &[]).unwrap();
    let jr = &shaped.joints_rest;
    let y = |n: &str| jr[joint_index(n).unwrap()].y - FLOOR_Y;
    assert!((0.85..1.0).contains(&y("pelvis")), "pelvis at {}", y("pelvis"));
    assert!(y("left_knee") < y("left_hip") && y("left_ankle") < y("left_knee"));
    assert!(jr[joint_index("left_wrist").unwrap()].x > 0.6 && jr[joint_index("right_wrist").unwrap()].x < -0.6);
}

#[test]
fn part_sets_find_every_part() {
    let m = load("parts");
    let p = m.part_sets(&PartOptions::default()).unwrap();
    for (name, set, min) in [
        ("left_foot", &p.left_foot, 100),
        ("right_foot", &p.right_foot, 100),
        ("left_sole", &p.left_sole, 30),
        ("right_sole", &p.right_sole, 30),
        ("left_hand", &p.left_hand, 300),
        ("right_hand", &p.right_hand, 300),
        ("left_palm", &p.left_palm, 20),
        ("right_palm", &p.right_palm, 20),
        ("left_fingertips", &p.left_fingertips, 20),
        ("right_fingertips", &p.right_fingertips, 20),
        ("head", &p.head, 100),
    ] {
        assert!(set.len() >= min, "{name}: {} vertices", set.len());
    }
    // soles are at the floor, palms face down in the T-pose, fingertips beyond the wrists
    let t = m.v_template();
    assert!(p.left_sole.iter().all(|&v| t[[v as usize, 1]] < FLOOR_Y + 0.03));
    assert!(p.left_fingertips.iter().all(|&v| t[[v as usize, 0]] > 0.7));
    assert!(p.right_fingertips.iter().all(|&v| t[[v as usize, 0]] < -0.7));
    let n = m.template_normals();
    assert!(p.left_palm.iter().chain(&p.right_palm).all(|&v| n[v as usize].y < -0.4));
    // the jaw moves the lower face
    let jaw = joint_index("jaw").unwrap();
    let on_jaw = m.dominant_joints().iter().filter(|&&d| d == jaw).count();
    assert!(on_jaw >= 20, "{on_jaw} vertices follow the jaw");
    assert!(p.head.len() > 100);
}

#[test]
fn hand_pca_is_orthonormal_and_mirrored() {
    let m = load("pca");
    let h = m.hands().unwrap();
    for c in [&h.hands_componentsl, &h.hands_componentsr] {
        let g = c.dot(&c.t());
        for i in 0..45 {
            for k in 0..45 {
                assert!((g[[i, k]] - if i == k { 1.0 } else { 0.0 }).abs() < 1e-5);
            }
        }
    }
    for k in 0..45 {
        let sign = if k % 3 == 0 { 1.0 } else { -1.0 };
        assert!((h.hands_componentsr[[0, k]] - sign * h.hands_componentsl[[0, k]]).abs() < 1e-6);
        assert!((h.hands_meanr[k] - sign * h.hands_meanl[k]).abs() < 1e-6);
    }
    // the first component curls the fingers toward the palm: fingertips move down (-y)
    let curl = m.hand_pose_from_pca(body::Hand::Left, &[1.0], true).unwrap();
    let mut pose = vec![0.0; 165];
    pose[75..120].copy_from_slice(&curl);
    let shaped = m.shape(&[], &[]).unwrap();
    let (v, _) = m.forward(&shaped, &pose, [0.0; 3]).unwrap();
    let tips = m.part_sets(&PartOptions::default()).unwrap().left_fingertips;
    let t = m.v_template();
    let drop: f64 = tips.iter().map(|&i| t[[i as usize, 1]] - v[3 * i as usize + 1]).sum::<f64>() / tips.len() as f64;
    assert!(drop > 0.01, "fingertips drop by {drop} m");
}

#[test]
fn skinning_weights_blend_smoothly_and_shape_directions_mean_something() {
    let m = load("weights");
    let w = m.weights();
    let mut worst: f64 = 0.0;
    for f in m.faces().outer_iter() {
        for k in 0..3 {
            let (a, b) = (f[k] as usize, f[(k + 1) % 3] as usize);
            let d = (0..55).map(|j| (w[[a, j]] - w[[b, j]]).abs()).fold(0.0, f64::max);
            worst = worst.max(d);
        }
    }
    assert!(worst < 0.35, "largest weight change across an edge: {worst}");
    let height = |betas: &[f64]| {
        let s = m.shape(betas, &[]).unwrap();
        let ys: Vec<f64> = s.v_shaped.chunks(3).map(|c| c[1]).collect();
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max) - ys.iter().copied().fold(f64::INFINITY, f64::min)
    };
    let h0 = height(&[]);
    assert!(height(&[1.0]) > h0 * 1.04, "beta 0 makes the body taller");
    assert!((height(&[0.0, 2.0]) - h0).abs() < 0.02, "beta 1 (girth) keeps the height");
    let leg = |betas: &[f64]| {
        let s = m.shape(betas, &[]).unwrap();
        let a = joint_index("left_ankle").unwrap();
        let h = joint_index("left_hip").unwrap();
        s.joints_rest[h].distance(s.joints_rest[a])
    };
    assert!(leg(&[0.0, 0.0, 1.0]) > leg(&[]) * 1.04, "beta 2 lengthens the legs");
}

#[test]
fn rotating_a_joint_moves_only_the_vertices_it_skins() {
    let m = load("locality");
    let shaped = m.shape(&[], &[]).unwrap();
    let (rest, _) = m.forward(&shaped, &[0.0; 165], [0.0; 3]).unwrap();
    let w = m.weights();
    for name in ["left_elbow", "right_knee", "left_index2", "neck"] {
        let k = joint_index(name).unwrap();
        let mut pose = vec![0.0; 165];
        pose[3 * k..3 * k + 3].copy_from_slice(&[0.3, 0.5, -0.4]);
        let (moved, _) = m.forward(&shaped, &pose, [0.0; 3]).unwrap();
        let (mut still, mut moving) = (0, 0);
        for v in 0..m.num_vertices() {
            let below: f64 = (0..55).filter(|&c| m.is_ancestor_or_self(k, c)).map(|c| w[[v, c]]).sum();
            let d = (0..3).map(|c| (moved[3 * v + c] - rest[3 * v + c]).abs()).fold(0.0, f64::max);
            if below == 0.0 {
                assert!(d == 0.0, "{name}: vertex {v} has no weight below the joint but moved {d} m");
                still += 1;
            } else if below > 0.01 {
                assert!(d > 0.0, "{name}: vertex {v} did not move");
                moving += 1;
            }
        }
        assert!(still > 1000 && moving > 10, "{name}: {still} still, {moving} moving");
    }
}
