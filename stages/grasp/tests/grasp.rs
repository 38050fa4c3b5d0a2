//! Grasp synthesis on the synthetic SMPL-X model: free-space grasps reach contact without
//! penetration, a blocked approach is rejected with its reason, and the solver's Jacobian is
//! the derivative of its residuals.

use std::sync::OnceLock;

#[path = "../../../tests/support/mod.rs"]
mod support;
use support::tool;

use body::{BodyModel, PartOptions, PartSets, ShapedBody};
use geom::spatial::SignedDistance;
use glam::{DMat3, DVec3};
use grasp::approach::{ObjectGeom, SceneGeom};
use grasp::hand::{HandModel, Side};
use grasp::solve::{Problem, SolveSettings, NVAR};
use grasp::synth::{synthesize, GraspSettings, Outcome};
use grasp::World;

struct Body {
    model: BodyModel,
    shaped: ShapedBody,
    parts: PartSets,
}

fn body() -> &'static Body {
    static B: OnceLock<Body> = OnceLock::new();
    B.get_or_init(|| {
        let model = BodyModel::from_arrays(synth::humanoid::synthetic_model_arrays()).expect("synthetic model");
        let shaped = model.shape(&[], &[]).expect("shape");
        let parts = model.part_sets(&PartOptions::default()).expect("parts");
        Body { model, shaped, parts }
    })
}

/// A standing pose, z up, facing -y, pelvis over the origin, arms relaxed 60 degrees down.
fn standing(b: &Body) -> ([f64; 165], [f64; 3]) {
    let mut pose = [0.0; 165];
    let go = body::rotation::matrix_to_axis_angle(DMat3::from_rotation_x(std::f64::consts::FRAC_PI_2));
    pose[0..3].copy_from_slice(&go.to_array());
    for (name, angle) in [("left_shoulder", -1.0), ("right_shoulder", 1.0)] {
        let j = body::joint_index(name).unwrap();
        // Rest arms lie along x (model frame); rotating about the model's z lowers them.
        pose[3 * j + 2] = angle;
    }
    // Pelvis over the origin, the lowest vertex on the floor.
    let p = b.shaped.pelvis();
    let (verts, _) = b.model.forward(&b.shaped, &pose, [0.0; 3]).unwrap();
    let lowest = verts.chunks(3).map(|v| v[2]).fold(f64::INFINITY, f64::min);
    (pose, [-p.x, -p.y, -lowest])
}

fn object(name: &str, at: [f32; 3]) -> ObjectGeom {
    let m = synth::objects::object_mesh(name).expect("object");
    ObjectGeom::placed(&m.positions, &m.triangles, at, 0.3).expect("object")
}

/// The grasp of `obj` in `scene` from the pose, with the default settings.
fn grasp_in(b: &Body, obj: &ObjectGeom, scene: &SceneGeom, pose: [f64; 165], transl: [f64; 3]) -> Outcome {
    let world = World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: obj, scene };
    synthesize(&world, pose, transl, &GraspSettings::default()).unwrap()
}

fn no_floor_below(_: f32, _: f32) -> Option<f32> {
    Some(0.0)
}

#[test]
fn free_space_grasp_reaches_contact_without_penetration() {
    let b = body();
    let (pose, transl) = standing(b);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: None, far: None };
    let s = GraspSettings::default();
    let mut times = Vec::new();
    for (name, at) in [("can", [0.15f32, -0.42, 0.85]), ("bottle", [0.2, -0.4, 0.75]), ("box", [0.1, -0.45, 0.9])] {
        let obj = object(name, at);
        let t = std::time::Instant::now();
        let out = synthesize(
            &World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene },
            pose,
            transl,
            &s,
        )
        .unwrap();
        times.push(t.elapsed().as_secs_f64());
        let g = match out {
            Outcome::Accepted(g) => g,
            Outcome::Rejected { reason, metrics } => panic!("{name}: rejected: {reason} ({metrics:?})"),
        };
        let m = &g.metrics;
        eprintln!("{name}: {m:?}");
        assert_eq!(m.object_penetration_pct, 0.0, "{name}: no body vertex inside the object");
        assert_eq!((m.hand_in_object_pct, m.object_depth_cm), (0.0, 0.0), "{name}");
        assert!(
            m.fingertip_contacts >= 3 && m.palm_contact,
            "{name}: {} fingertips in contact, palm {}",
            m.fingertip_contacts,
            m.palm_contact
        );
        assert_eq!(m.floor_penetration_pct, 0.0, "{name}");
        assert!(m.hand_target_rms_m < 0.02, "{name}: hand {} m from its candidate", m.hand_target_rms_m);
        assert!(!g.intended_contacts.is_empty());
    }
    eprintln!("grasp wall times (s): {times:?}");
}

/// Boxes as one closed mesh.
fn boxes(list: &[([f32; 3], [f32; 3])]) -> geom::Mesh {
    let mut out = geom::Mesh::default();
    for (lo, hi) in list {
        let c = geom::shapes::cuboid(*lo, *hi);
        let base = out.positions.len() as u32;
        out.positions.extend(&c.positions);
        out.triangles.extend(c.triangles.iter().map(|t| t.map(|i| i + base)));
    }
    out
}

#[test]
fn a_grasp_whose_only_approach_is_blocked_by_a_shelf_is_rejected() {
    let b = body();
    let (pose, transl) = standing(b);
    // A can in a shelf compartment: bottom, top, both sides and a back panel toward the
    // person, open only on the far side, which the forearm cannot reach through the panel.
    let (cx, cy, z0) = (0.15f32, -0.45f32, 0.8f32);
    let panels = [
        ([cx - 0.15, cy - 0.15, z0 - 0.03], [cx + 0.15, cy + 0.15, z0]), // bottom
        ([cx - 0.15, cy - 0.15, z0 + 0.3], [cx + 0.15, cy + 0.15, z0 + 0.33]), // top
        ([cx - 0.15, cy - 0.15, z0], [cx - 0.12, cy + 0.15, z0 + 0.3]),  // left
        ([cx + 0.12, cy - 0.15, z0], [cx + 0.15, cy + 0.15, z0 + 0.3]),  // right
        ([cx - 0.15, cy + 0.12, z0], [cx + 0.15, cy + 0.15, z0 + 0.3]),  // toward the person
    ];
    let shelf = boxes(&panels);
    let sdf = SignedDistance::new(&shelf.positions, &shelf.triangles);
    let inside = move |p: [f32; 3]| panels.iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    let obj = object("can", [cx, cy, z0]);
    let out = grasp_in(b, &obj, &scene, pose, transl);
    match out {
        Outcome::Rejected { reason, .. } => {
            assert!(reason.contains("blocked by the scene"), "{reason}");
            let blocked: usize =
                reason.split(" blocked by the scene").next().and_then(|p| p.rsplit(' ').next()?.parse().ok()).unwrap();
            assert!(blocked > 0, "{reason}");
        }
        Outcome::Accepted(g) => panic!("a grasp through the shelf was accepted: {:?}", g.metrics),
    }
    // The same can without the panel toward the person is reachable.
    let open = boxes(&panels[..4]);
    let sdf = SignedDistance::new(&open.positions, &open.triangles);
    let inside = move |p: [f32; 3]| panels[..4].iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    match grasp_in(b, &obj, &scene, pose, transl) {
        Outcome::Accepted(g) => assert!(g.metrics.scene_penetration_pct <= 3.0, "{:?}", g.metrics),
        Outcome::Rejected { reason, .. } => panic!("the open shelf was rejected: {reason}"),
    }
}

#[test]
fn solver_jacobian_matches_finite_differences() {
    let b = body();
    let (pose, transl) = standing(b);
    let obj = object("can", [0.15, -0.42, 0.85]);
    // A table top under the can so that the scene term has active vertices.
    let table = boxes(&[([-0.3, -0.9, 0.6], [0.6, -0.3, 0.85])]);
    let sdf = SignedDistance::new(&table.positions, &table.triangles);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    let hand = HandModel::new(&b.model, &b.shaped, &b.parts, Side::Right).unwrap();
    let settings = SolveSettings { scene_margin_m: 0.3, contact_band_m: 0.0, ..Default::default() };
    // Hand targets and contacts: a hand placed on the can.
    let (rot, pos) = hand.place(DVec3::new(0.15, -0.36, 0.9), DVec3::Y, DVec3::Z);
    let hp = grasp::hand::HandPose { wrist_rot: rot, wrist_pos: pos, fingers: [0.1; 45] };
    let sample: Vec<usize> = (0..hand.len()).step_by(20).collect();
    let targets = sample
        .iter()
        .copied()
        .zip(hand.positions(&hp, sample.iter().copied()))
        .map(|(i, p)| (hand.vertex(i), p))
        .collect();
    let contacts: Vec<u32> = hand.tips(1).iter().map(|&i| hand.vertex(i)).collect();
    let problem = Problem::new(
        &World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene },
        &hand,
        &settings,
        pose,
        transl,
        targets,
        contacts,
        [0.1; 45],
    )
    .unwrap();
    let mut x = problem.reaching_guess(pos, rot);
    for (k, v) in x.iter_mut().enumerate() {
        *v += 0.02 * ((k * 7919 % 13) as f64 / 13.0 - 0.5);
    }
    let active = problem.select(&x).unwrap();
    assert!(!active.scene.is_empty() && !active.contact.is_empty(), "the test exercises the scene and contact terms");
    let res = problem.residuals(&x, &active, true).unwrap();
    // Signed distances are f32 queries: their rows get a larger step and tolerance.
    let mut worst: std::collections::BTreeMap<&str, f64> = Default::default();
    for k in 0..NVAR {
        for (h, f32_terms) in [(1e-6, false), (1e-4, true)] {
            let mut xp = x.clone();
            let mut xm = x.clone();
            xp[k] += h;
            xm[k] -= h;
            let rp = problem.residuals(&xp, &active, false).unwrap().r;
            let rm = problem.residuals(&xm, &active, false).unwrap().r;
            for i in 0..res.r.len() {
                let kind = res.kinds[i];
                if matches!(kind, "object" | "contact" | "scene") != f32_terms {
                    continue;
                }
                let fd = (rp[i] - rm[i]) / (2.0 * h);
                let an = res.j[i * NVAR + k];
                let e = worst.entry(kind).or_default();
                *e = e.max((fd - an).abs() / (1.0 + fd.abs()));
            }
        }
    }
    eprintln!("largest relative Jacobian mismatch per term: {worst:?}");
    for (kind, e) in &worst {
        let tol = if matches!(*kind, "object" | "contact" | "scene") { 2e-2 } else { 1e-5 };
        assert!(*e < tol, "{kind}: Jacobian mismatch {e} (tolerance {tol})");
    }
    for kind in ["hand", "contact", "scene", "feet", "gaze", "prior"] {
        assert!(worst.contains_key(kind), "term {kind} not exercised");
    }
}

#[test]
fn onnx_grasp_proposals_follow_the_contract_and_reach_contact() {
    let (Some(python), Some(_)) =
        (tool("MOGRAS_PYTHON", "the ONNX grasp-model test"), tool("ORT_DYLIB_PATH", "the ONNX grasp-model test"))
    else {
        return;
    };
    let b = body();
    let hand = HandModel::new(&b.model, &b.shaped, &b.parts, Side::Right).unwrap();
    let mesh = synth::objects::object_mesh("can").unwrap();
    let (lo, hi) = mesh.bounds().unwrap();
    let c = DVec3::new(((lo[0] + hi[0]) / 2.0) as f64, ((lo[1] + hi[1]) / 2.0) as f64, ((lo[2] + hi[2]) / 2.0) as f64);
    let centred: Vec<[f32; 3]> =
        mesh.positions.iter().map(|p| [p[0] - c.x as f32, p[1] - c.y as f32, p[2] - c.z as f32]).collect();
    // Two proposals in the centred frame: palm on the side facing the person (+y), and on +x,
    // placed as the analytic generator would place them on the can's extremes.
    let ext = |v: &[[f32; 3]], k: usize, max: bool| {
        v.iter()
            .map(|p| p[k] as f64)
            .fold(if max { f64::NEG_INFINITY } else { f64::INFINITY }, if max { f64::max } else { f64::min })
    };
    let mean = |v: &[[f32; 3]], k: usize| v.iter().map(|p| p[k] as f64).sum::<f64>() / v.len() as f64;
    let mut spec = Vec::new();
    let mut expected = Vec::new();
    for (anchor, normal) in [(["mean", "max", "mean"], DVec3::Y), (["max", "mean", "mean"], DVec3::X)] {
        let surface = DVec3::new(
            if normal == DVec3::X { ext(&centred, 0, true) } else { 0.0 },
            if normal == DVec3::Y { ext(&centred, 1, true) } else { 0.0 },
            0.0,
        );
        let (rot, wrist) = hand.place(surface + normal * 0.003, normal, DVec3::Z);
        let m = rot.transpose().to_cols_array(); // row-major
        spec.push(serde_json::json!({"anchor": anchor, "offset": (wrist - surface).to_array(), "rotation": m, "hand_pose": vec![0.0; 45]}));
        expected.push((anchor, wrist - surface, rot));
    }
    let dir = std::env::temp_dir().join(format!("mogras-grasp-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("spec.json"), serde_json::to_string(&spec).unwrap()).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/onnx/tiny_grasp.py");
    let out = dir.join("grasp.onnx");
    let st = std::process::Command::new(&python)
        .arg(&script)
        .arg(&out)
        .arg(dir.join("spec.json"))
        .args(["--points", "300"])
        .status()
        .unwrap();
    assert!(st.success(), "{} failed", script.display());
    let mut model = grasp::onnx::OnnxGraspModel::from_bytes(&std::fs::read(&out).unwrap(), "grasp.onnx").unwrap();
    assert_eq!(model.points(), 300);
    let samples = grasp::onnx::surface_samples(&centred, &mesh.triangles, 300, 7).unwrap();
    assert_eq!(
        samples,
        grasp::onnx::surface_samples(&centred, &mesh.triangles, 300, 7).unwrap(),
        "seeded samples repeat"
    );
    let proposals = model.propose(&samples).unwrap();
    assert_eq!(proposals.len(), 2);
    for (p, (anchor, offset, rot)) in proposals.iter().zip(&expected) {
        let pick = |k: usize| match anchor[k] {
            "max" => ext(&samples, k, true),
            "min" => ext(&samples, k, false),
            _ => mean(&samples, k),
        };
        let want = DVec3::new(pick(0), pick(1), pick(2)) + *offset;
        assert!(p.wrist_pos.distance(want) < 1e-5, "{:?} vs {want:?}", p.wrist_pos);
        assert!((p.wrist_rot - *rot).to_cols_array().iter().all(|x| x.abs() < 1e-6));
    }
    // Into the scene frame (object at `at`, no yaw) and through the stage's checks and solve.
    let at = DVec3::new(0.15, -0.42, 0.85);
    let obj = ObjectGeom::placed(&mesh.positions, &mesh.triangles, at.as_vec3().to_array(), 0.0).unwrap();
    let poses: Vec<grasp::hand::HandPose> = proposals
        .iter()
        .map(|p| grasp::hand::HandPose { wrist_rot: p.wrist_rot, wrist_pos: p.wrist_pos + c + at, fingers: p.fingers })
        .collect();
    let (pose, transl) = standing(b);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: None, far: None };
    let props = grasp::Proposals { poses: &poses, refine_fingers: true };
    match grasp::synthesize_with(
        &World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene },
        pose,
        transl,
        &GraspSettings::default(),
        Some(props),
    )
    .unwrap()
    {
        Outcome::Accepted(g) => {
            assert!(g.metrics.fingertip_contacts >= 3 && g.metrics.object_penetration_pct == 0.0, "{:?}", g.metrics);
            assert!(g.metrics.candidates >= 1, "{:?}", g.metrics);
        }
        Outcome::Rejected { reason, .. } => panic!("proposed grasps rejected: {reason}"),
    }
    // Not a model, and a model for both hands at once: clear errors.
    let e = grasp::onnx::OnnxGraspModel::from_bytes(b"not a model", "junk.onnx").err().unwrap().to_string();
    assert!(e.contains("junk.onnx") && e.contains("not a model"), "{e}");
    let either = GraspSettings { hand: grasp::HandChoice::Either, ..Default::default() };
    let props = grasp::Proposals { poses: &poses, refine_fingers: true };
    let e = grasp::synthesize_with(
        &World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene },
        pose,
        transl,
        &either,
        Some(props),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("one hand"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bowl_on_a_table_is_grasped_by_its_rim() {
    let b = body();
    let (pose, transl) = standing(b);
    // A low open bowl on a table: side approaches put the palm into the table top and rays
    // from above fall into the cavity, so only a placement on the rim can grasp it.
    let (cx, cy) = (0.15f32, -0.42f32);
    let obj = object("bowl", [cx, cy, 0.83]);
    let top = obj.min.z as f32;
    let table = [([cx - 0.4, cy - 0.3, top - 0.04], [cx + 0.4, cy + 0.3, top])];
    let mesh = boxes(&table);
    let sdf = SignedDistance::new(&mesh.positions, &mesh.triangles);
    let inside = move |p: [f32; 3]| table.iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    let g = match grasp_in(b, &obj, &scene, pose, transl) {
        Outcome::Accepted(g) => g,
        Outcome::Rejected { reason, metrics } => panic!("the bowl was rejected: {reason} ({metrics:?})"),
    };
    let m = &g.metrics;
    assert!(m.fingertip_contacts >= 3 && m.palm_contact, "{m:?}");
    assert_eq!(m.object_penetration_pct, 0.0, "{m:?}");
    assert!(m.scene_penetration_pct <= 3.0, "{m:?}");
    // The hand is over the rim, not beside the bowl.
    let kin = b.model.kinematics(&b.shaped, &g.full_pose);
    let wrist = kin.world_pos[body::joint_index("right_wrist").unwrap()] + DVec3::from(g.transl);
    assert!(wrist.z > obj.max.z, "wrist at {:.3} m, rim at {:.3} m", wrist.z, obj.max.z);
}

/// A closed box 30 cm across: points 2, 5 and 10 cm inside it read as inside whatever the
/// query's bound, as an object and as scene furniture (with and without a local scene SDF).
#[test]
fn points_deep_inside_an_object_or_thick_furniture_are_inside() {
    let (lo, hi) = ([0.0f32, 0.0, 0.5], [0.3f32, 0.3, 0.8]);
    let cube = boxes(&[(lo, hi)]);
    let obj = ObjectGeom::placed(&cube.positions, &cube.triangles, [0.0; 3], 0.0).unwrap();
    let sdf = SignedDistance::new(&cube.positions, &cube.triangles);
    let occupied = move |p: [f32; 3]| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]);
    let with_sdf = SceneGeom { occupied: &occupied, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    let voxels_only = SceneGeom { occupied: &occupied, floor: &no_floor_below, sdf: None, far: None };
    for depth in [0.02, 0.05, 0.10] {
        // In from the +x face at mid height, and the same distance outside it.
        let inside = DVec3::new(0.3 - depth, 0.15, 0.65);
        let outside = DVec3::new(0.3 + depth, 0.15, 0.65);
        for bound in [0.006, 0.015, 0.05] {
            let d = obj.distance(inside, bound);
            assert!(d < 0.0, "object, {depth} m deep, bound {bound}: {d}");
            assert!(d <= -depth.min(bound) + 1e-4, "object, {depth} m deep: at least the bound or the depth ({d})");
            assert!(obj.distance(outside, bound) > 0.0, "object, {depth} m outside, bound {bound}");
            let d = with_sdf.distance(inside, bound);
            assert!(d < 0.0 && d <= -depth.min(bound) + 1e-4, "furniture, {depth} m deep, bound {bound}: {d}");
            assert!(with_sdf.distance(outside, bound) > 0.0, "furniture, {depth} m outside");
            assert!(voxels_only.distance(inside, bound) <= -bound, "furniture by occupancy, {depth} m deep");
            assert_eq!(voxels_only.distance(outside, bound), bound, "free space by occupancy");
        }
        // Deeper than the bound, the depth is exact (the solver's terms need its gradient).
        assert!((obj.distance(inside, 0.006) + depth).abs() < 1e-4, "{depth}");
    }
}

/// A can at the centre of a solid cabinet 90 cm across: every approach passes through more
/// than 30 cm of cabinet, so every candidate is blocked (points deeper than the blocking
/// check's bound used to read as free space).
#[test]
fn an_approach_through_a_thick_cabinet_is_blocked() {
    let b = body();
    let (pose, transl) = standing(b);
    let c = [0.15f32, -0.6, 0.85];
    let (lo, hi) = ([c[0] - 0.45, c[1] - 0.45, c[2] - 0.45], [c[0] + 0.45, c[1] + 0.45, c[2] + 0.45]);
    let cabinet = boxes(&[(lo, hi)]);
    let sdf = SignedDistance::new(&cabinet.positions, &cabinet.triangles);
    let occupied = move |p: [f32; 3]| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]);
    let scene = SceneGeom { occupied: &occupied, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    let obj = object("can", c);
    let out = grasp_in(b, &obj, &scene, pose, transl);
    match out {
        Outcome::Rejected { reason, .. } => assert!(reason.contains("blocked by the scene"), "{reason}"),
        Outcome::Accepted(g) => panic!("a grasp inside a solid cabinet was accepted: {:?}", g.metrics),
    }
}

/// The whole-body solve, started with the hand 3 cm inside the object and its targets there
/// too, pushes the hand out: the object's penetration term is active at any depth.
#[test]
fn the_solver_pushes_a_hand_that_starts_deep_inside_out() {
    let b = body();
    let (pose, transl) = standing(b);
    let obj = object("box", [0.1, -0.45, 0.9]);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: None, far: None };
    let hand = HandModel::new(&b.model, &b.shaped, &b.parts, Side::Right).unwrap();
    let settings = SolveSettings::default();
    // The palm 3 cm inside the box's face toward the person (+y), fingers straight.
    let face = (0..200)
        .map(|k| obj.center + DVec3::Y * (0.001 * k as f64))
        .find(|p| obj.distance(*p, 0.2) >= 0.0)
        .expect("the box's face along +y");
    let (rot, pos) = hand.place(face - DVec3::Y * 0.03, DVec3::Y, DVec3::Z);
    let hp = grasp::hand::HandPose { wrist_rot: rot, wrist_pos: pos, fingers: [0.0; 45] };
    let sample: Vec<usize> = (0..hand.len()).step_by(10).collect();
    let targets =
        sample.iter().copied().zip(hand.positions(&hp, sample.iter().copied())).map(|(i, p)| (hand.vertex(i), p));
    let world = World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene };
    let problem =
        Problem::new(&world, &hand, &settings, pose, transl, targets.collect(), Vec::new(), [0.0; 45]).unwrap();
    let deepest = |x: &[f64]| {
        let (p, t) = problem.full_pose(x);
        let (verts, _) = b.model.forward(&b.shaped, &p, t).unwrap();
        (0..hand.len())
            .map(|i| {
                let v = hand.vertex(i) as usize;
                obj.distance(DVec3::new(verts[3 * v], verts[3 * v + 1], verts[3 * v + 2]), 0.001)
            })
            .fold(f64::INFINITY, f64::min)
    };
    // Without the object's terms the solve brings the hand to its targets, deep in the box.
    let x0 = problem.solve_free(problem.reaching_guess(pos, rot), settings.iterations).unwrap().x;
    let start = deepest(&x0);
    assert!(start < -0.02, "the start puts the hand deep inside: {start}");
    // The acceptance's held-frame checks trip on that pose: the hand's share and the depth.
    let (p0, t0) = problem.full_pose(&x0);
    let m = grasp::synth::evaluate(&world, &hand, &p0, t0, &GraspSettings::default()).unwrap();
    assert!(m.hand_in_object_pct > 2.0 && m.object_depth_cm > 2.0, "{m:?}");
    let failed = grasp::synth::failures(&m, &GraspSettings::default());
    for check in ["hand_in_object_pct", "object_depth_cm"] {
        assert!(failed.iter().any(|f| f.starts_with(check)), "{check} not among {failed:?}");
    }
    let sol = problem.solve(x0).unwrap();
    let end = deepest(&sol.x);
    eprintln!("deepest hand vertex: {start:.4} m at the start, {end:.4} m after the solve");
    assert!(end > -0.01, "the solve leaves the hand {end} m deep (started {start} m)");
}

/// A flat box (9 x 7 x 2.8 cm, a gelatin box lying down) and a phone-sized plate (14.8 x 7.2
/// x 0.8 cm) on a table: a power grasp would need the fingers under them, through the table
/// top; each is taken by a pinch, the thumb and two fingertips on opposite sides, the palm
/// clear, nothing in the object or the table. With pinch candidates off, the flat box is
/// rejected.
#[test]
fn thin_objects_on_a_table_are_pinched() {
    let b = body();
    let (pose, transl) = standing(b);
    let (cx, cy, top) = (0.15f32, -0.42f32, 0.82f32);
    let table = [([cx - 0.4, cy - 0.3, top - 0.04], [cx + 0.4, cy + 0.3, top])];
    let mesh = boxes(&table);
    let sdf = SignedDistance::new(&mesh.positions, &mesh.triangles);
    let inside = move |p: [f32; 3]| table.iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf), far: None };
    for (name, half) in [("flat box", [0.045f32, 0.035, 0.014]), ("plate", [0.074, 0.036, 0.004])] {
        let m = geom::shapes::cuboid([-half[0], -half[1], 0.0], [half[0], half[1], 2.0 * half[2]]);
        let obj = ObjectGeom::placed(&m.positions, &m.triangles, [cx, cy, top], 0.4).unwrap();
        let world = World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene };
        let t = std::time::Instant::now();
        let out = synthesize(&world, pose, transl, &GraspSettings::default()).unwrap();
        let g = match out {
            Outcome::Accepted(g) => g,
            Outcome::Rejected { reason, metrics } => panic!("{name}: rejected: {reason} ({metrics:?})"),
        };
        let m = &g.metrics;
        eprintln!("{name}: {:.2} s, {m:?}", t.elapsed().as_secs_f64());
        assert_eq!(m.grasp_type, Some(grasp::approach::GraspKind::Pinch), "{name}: {m:?}");
        assert!(m.thumb_contact && m.fingertip_contacts >= 3, "{name}: {m:?}");
        assert_eq!(m.object_penetration_pct, 0.0, "{name}: {m:?}");
        assert!(m.scene_penetration_pct <= 2.0, "{name}: {m:?}");
        // The thumb and the index tip on opposite sides of the object's centre.
        let (verts, _) = b.model.forward(&b.shaped, &g.full_pose, g.transl).unwrap();
        let hand = HandModel::new(&b.model, &b.shaped, &b.parts, Side::Right).unwrap();
        let tip = |f: usize| {
            let t = hand.tips(f);
            t.iter().map(|&i| DVec3::from_slice(&verts[3 * hand.vertex(i) as usize..][..3])).sum::<DVec3>()
                / t.len() as f64
        };
        let (th, ix) = (tip(grasp::hand::THUMB) - obj.center, tip(0) - obj.center);
        assert!(th.x * ix.x + th.y * ix.y < 0.0, "{name}: thumb {th:?} and index {ix:?} on the same side");
    }
    let mut s = GraspSettings::default();
    s.approach.pinch.enabled = false;
    let m = geom::shapes::cuboid([-0.045, -0.035, 0.0], [0.045, 0.035, 0.028]);
    let obj = ObjectGeom::placed(&m.positions, &m.triangles, [cx, cy, top], 0.4).unwrap();
    let world = World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene };
    if let Outcome::Accepted(g) = synthesize(&world, pose, transl, &s).unwrap() {
        panic!("the flat box was grasped without pinch candidates: {:?}", g.metrics);
    }
}

/// `hand = "either"` picks the hand by reachability from the walk's last pose: a can to the
/// body's one side is grasped with the hand on that side (the shoulder nearer the object's
/// surface), and moved to the other side, with the other hand.
#[test]
fn either_hand_picks_the_nearer_shoulder() {
    let b = body();
    let (pose, transl) = standing(b);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: None, far: None };
    let s = GraspSettings { hand: grasp::HandChoice::Either, ..GraspSettings::default() };
    let kin = b.model.kinematics(&b.shaped, &pose);
    let shoulder =
        |side: &str| kin.world_pos[body::joint_index(&format!("{side}_shoulder")).unwrap()] + DVec3::from(transl);
    let mut sides = Vec::new();
    for x in [0.22f32, -0.22] {
        let obj = object("can", [x, -0.4, 0.85]);
        let world = World { model: &b.model, shaped: &b.shaped, parts: &b.parts, object: &obj, scene: &scene };
        let g = match synthesize(&world, pose, transl, &s).unwrap() {
            Outcome::Accepted(g) => g,
            Outcome::Rejected { reason, .. } => panic!("can at x = {x}: rejected: {reason}"),
        };
        let nearer = if shoulder("left").distance(obj.center) < shoulder("right").distance(obj.center) {
            "left"
        } else {
            "right"
        };
        assert_eq!(g.side.name(), nearer, "can at x = {x}");
        sides.push(g.side);
    }
    assert_ne!(sides[0], sides[1], "the same hand on both sides");
}
