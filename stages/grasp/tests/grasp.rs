//! Grasp synthesis on the synthetic SMPL-X model: free-space grasps reach contact without
//! penetration, a blocked approach is rejected with its reason, and the solver's Jacobian is
//! the derivative of its residuals.

use std::sync::OnceLock;

use body::{BodyModel, PartOptions, PartSets, ShapedBody};
use geom::spatial::SignedDistance;
use glam::{DMat3, DVec3};
use grasp::approach::{ObjectGeom, SceneGeom};
use grasp::hand::{HandModel, Side};
use grasp::solve::{Problem, SolveSettings, NVAR};
use grasp::synth::{synthesize, GraspSettings, Outcome};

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

fn no_floor_below(_: f32, _: f32) -> Option<f32> {
    Some(0.0)
}

#[test]
fn free_space_grasp_reaches_contact_without_penetration() {
    let b = body();
    let (pose, transl) = standing(b);
    let free = |_: [f32; 3]| false;
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: None };
    let s = GraspSettings::default();
    let mut times = Vec::new();
    for (name, at) in [("can", [0.15f32, -0.42, 0.85]), ("bottle", [0.2, -0.4, 0.75]), ("box", [0.1, -0.45, 0.9])] {
        let obj = object(name, at);
        let t = std::time::Instant::now();
        let out = synthesize(&b.model, &b.shaped, &b.parts, &obj, &scene, pose, transl, &s).unwrap();
        times.push(t.elapsed().as_secs_f64());
        let g = match out {
            Outcome::Accepted(g) => g,
            Outcome::Rejected { reason, metrics } => panic!("{name}: rejected: {reason} ({metrics:?})"),
        };
        let m = &g.metrics;
        eprintln!("{name}: {m:?}");
        assert_eq!(m.object_penetration_pct, 0.0, "{name}: no body vertex inside the object");
        assert!(m.fingertip_contacts >= 3, "{name}: {} fingertips in contact", m.fingertip_contacts);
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
        ([cx - 0.15, cy - 0.15, z0 - 0.03], [cx + 0.15, cy + 0.15, z0])      , // bottom
        ([cx - 0.15, cy - 0.15, z0 + 0.3], [cx + 0.15, cy + 0.15, z0 + 0.33]), // top
        ([cx - 0.15, cy - 0.15, z0], [cx - 0.12, cy + 0.15, z0 + 0.3]),          // left
        ([cx + 0.12, cy - 0.15, z0], [cx + 0.15, cy + 0.15, z0 + 0.3]),          // right
        ([cx - 0.15, cy + 0.12, z0], [cx + 0.15, cy + 0.15, z0 + 0.3]),          // toward the person
    ];
    let shelf = boxes(&panels);
    let sdf = SignedDistance::new(&shelf.positions, &shelf.triangles);
    let inside = move |p: [f32; 3]| panels.iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf) };
    let obj = object("can", [cx, cy, z0]);
    let out = synthesize(&b.model, &b.shaped, &b.parts, &obj, &scene, pose, transl, &GraspSettings::default()).unwrap();
    match out {
        Outcome::Rejected { reason, .. } => {
            assert!(reason.contains("blocked by the scene"), "{reason}");
            let blocked: usize = reason.split(" blocked by the scene").next().and_then(|p| p.rsplit(' ').next()?.parse().ok()).unwrap();
            assert!(blocked > 0, "{reason}");
        }
        Outcome::Accepted(g) => panic!("a grasp through the shelf was accepted: {:?}", g.metrics),
    }
    // The same can without the panel toward the person is reachable.
    let open = boxes(&panels[..4]);
    let sdf = SignedDistance::new(&open.positions, &open.triangles);
    let inside = move |p: [f32; 3]| panels[..4].iter().any(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]));
    let scene = SceneGeom { occupied: &inside, floor: &no_floor_below, sdf: Some(&sdf) };
    match synthesize(&b.model, &b.shaped, &b.parts, &obj, &scene, pose, transl, &GraspSettings::default()).unwrap() {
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
    let scene = SceneGeom { occupied: &free, floor: &no_floor_below, sdf: Some(&sdf) };
    let hand = HandModel::new(&b.model, &b.shaped, &b.parts, Side::Right).unwrap();
    let settings = SolveSettings { scene_margin_m: 0.3, contact_band_m: 0.0, ..Default::default() };
    // Hand targets and contacts: a hand placed on the can.
    let (rot, pos) = hand.place(DVec3::new(0.15, -0.36, 0.9), DVec3::Y, DVec3::Z);
    let hp = grasp::hand::HandPose { wrist_rot: rot, wrist_pos: pos, fingers: [0.1; 45] };
    let sample: Vec<usize> = (0..hand.len()).step_by(20).collect();
    let targets = sample.iter().copied().zip(hand.positions(&hp, sample.iter().copied())).map(|(i, p)| (hand.vertex(i), p)).collect();
    let contacts: Vec<u32> = hand.tips(1).iter().map(|&i| hand.vertex(i)).collect();
    let problem = Problem::new(&b.model, &b.shaped, &b.parts, &hand, &obj, &scene, &settings, pose, transl, targets, contacts, [0.1; 45]).unwrap();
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
