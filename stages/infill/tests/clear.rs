//! The clearance pass (`infill::clear`) on the synthetic humanoid: an obstacle put where the
//! interpolated hand passes is left, and one where only the legs pass is not touched.

mod fixture;

use fixture::{grasp, model, walk};
use geom::spatial::SignedDistance;
use glam::DVec3;
use infill::classical::{infill_classical, ClassicalSettings};
use infill::clear::{clear_transition, measure, ClearBody, ClearSettings, MeshClearance, Side};
use infill::stage::assemble;
use items::Motion;

struct World {
    model: body::BodyModel,
    motion: Motion,
    known: Vec<bool>,
    parts: body::PartSets,
    walk_frames: usize,
}

fn world() -> World {
    let model = model();
    let w = walk(&model);
    let g = grasp(&model, &w);
    let (seq, known) = assemble(&w, &g, None, None, 30, 10).unwrap();
    let (motion, _) = infill_classical(&seq, &known, None, &ClassicalSettings::default()).unwrap();
    let parts = model.part_sets(&body::PartOptions::default()).unwrap();
    World { model, motion, known, parts, walk_frames: w.frames() }
}

/// Posed vertex `v` of frame `f`.
fn vertex(w: &World, f: usize, v: usize) -> DVec3 {
    let shaped = w.model.shape(&[], &[]).unwrap();
    let pose: Vec<f64> = w.motion.poses[f].iter().map(|&x| x as f64).collect();
    let (verts, _) = w.model.forward(&shaped, &pose, w.motion.transl[f].map(f64::from)).unwrap();
    DVec3::new(verts[3 * v], verts[3 * v + 1], verts[3 * v + 2])
}

/// The first vertex whose largest skinning weight is joint `j`.
fn first_vertex_of(w: &World, j: usize) -> usize {
    let dom = w.model.dominant_joints();
    (0..w.model.num_vertices()).find(|&v| dom[v] == j).unwrap()
}

/// Runs the pass with a 14 cm box obstacle (occupied inside) centred at `c`.
fn run_with_box(w: &World, c: DVec3, s: &ClearSettings) -> (Motion, infill::clear::ClearReport) {
    let h = 0.07f32;
    let (lo, hi) = ([c.x as f32 - h, c.y as f32 - h, c.z as f32 - h], [c.x as f32 + h, c.y as f32 + h, c.z as f32 + h]);
    let mesh = geom::shapes::cuboid(lo, hi);
    let sdf = SignedDistance::new(&mesh.positions, &mesh.triangles);
    let occupied = move |p: [f32; 3]| (0..3).all(|k| p[k] > lo[k] && p[k] < hi[k]);
    let geo = MeshClearance { grid: None, scene: Some(&sdf), occupied: &occupied, object: None, reach_m: 0.05 };
    let shaped = w.model.shape(&[], &[]).unwrap();
    let body = ClearBody {
        model: &w.model,
        shaped: &shaped,
        hand: Some((&w.parts.right_hand, Side::Right)),
        hands: [&w.parts.left_hand, &w.parts.right_hand],
        soles: [&w.parts.left_sole, &w.parts.right_sole],
    };
    let n = w.walk_frames;
    clear_transition(&w.motion, &w.known, n..n + 30, &body, &geo, s).unwrap()
}

#[test]
fn an_obstacle_in_the_reaching_hands_path_is_avoided_smoothly_with_the_legs_untouched() {
    let w = world();
    let n = w.walk_frames;
    // The right hand's centre at the middle of the transition.
    let hand = &w.parts.right_hand;
    let mid = n + 15;
    let centre = hand.iter().map(|&v| vertex(&w, mid, v as usize)).sum::<DVec3>() / hand.len() as f64;
    let (out, report) = run_with_box(&w, centre, &ClearSettings::default());
    eprintln!("{report:?}");
    assert!(report.before.scene_max_pct > 2.0, "the obstacle must hold the hand at first: {:?}", report.before);
    assert!(report.kept && !report.legs, "{report:?}");
    assert!(
        report.after.scene_max_pct < 0.25 * report.before.scene_max_pct,
        "the worst frame's share went from {} to {} %",
        report.before.scene_max_pct,
        report.after.scene_max_pct
    );
    // Known frames, the root, the spine and the legs are as they were, bit for bit.
    let moved: Vec<usize> = [13, 14, 16, 17, 18, 19, 20, 21].into_iter().chain(40..55).collect();
    for f in 0..out.frames() {
        assert_eq!(out.transl[f], w.motion.transl[f]);
        for j in 0..55 {
            if w.known[f] || !moved.contains(&j) {
                assert_eq!(out.poses[f][3 * j..3 * j + 3], w.motion.poses[f][3 * j..3 * j + 3], "frame {f} joint {j}");
            }
        }
    }
    // Smooth: no joint angle of the offset jumps between frames by more than the offset's
    // own size over a few frames would give.
    let step = |m: &Motion, f: usize| -> f64 {
        (0..165).map(|i| ((m.poses[f + 1][i] - m.poses[f][i]) as f64).abs()).fold(0.0, f64::max)
    };
    let worst_before = (n - 1..n + 30).map(|f| step(&w.motion, f)).fold(0.0, f64::max);
    let worst_after = (n - 1..n + 30).map(|f| step(&out, f)).fold(0.0, f64::max);
    assert!(worst_after < worst_before + 0.15, "largest per-frame joint change {worst_before} -> {worst_after} rad");
}

/// Largest distance between the sole vertices of `a` and `b` over the frames.
fn sole_shift(w: &World, a: &Motion, b: &Motion) -> f64 {
    let shaped = w.model.shape(&[], &[]).unwrap();
    let soles: Vec<usize> = w.parts.left_sole.iter().chain(&w.parts.right_sole).map(|&v| v as usize).collect();
    let mut worst = 0.0f64;
    for f in 0..a.frames() {
        let pose = |m: &Motion| -> [f64; 165] { std::array::from_fn(|i| m.poses[f][i] as f64) };
        let t = a.transl[f].map(f64::from);
        let pa = w.model.forward_vertices(&shaped, &pose(a), t, &soles).unwrap();
        let pb = w.model.forward_vertices(&shaped, &pose(b), t, &soles).unwrap();
        worst = pa.iter().zip(&pb).map(|(p, q)| p.distance(*q)).fold(worst, f64::max);
    }
    worst
}

#[test]
fn an_obstacle_the_legs_pass_through_is_avoided_by_the_legs_about_held_feet() {
    let w = world();
    let n = w.walk_frames;
    // Around a vertex of the left knee (joint 4) early in the transition: no arm joint moves it.
    // In front of the knee, off the line from the hip to the ankle: with the root fixed and
    // the feet held, a leg can swing its knee about that line (a box around the whole knee
    // it could not leave).
    let posed = |j: usize| vertex(&w, n + 2, first_vertex_of(&w, j));
    let (knee, hip, ankle) = (posed(4), posed(1), posed(7));
    let at = knee + (knee - 0.5 * (hip + ankle)).normalize() * 0.06;
    // The knee's box holds under a quarter of the threshold: run the pass whatever the score.
    let s = ClearSettings { clear_min_score: 0.0, ..Default::default() };
    let (out, report) = run_with_box(&w, at, &s);
    assert!(report.before.scene_max_pct > 0.0, "{report:?}");
    assert!(report.kept && report.legs, "{report:?}");
    assert!(
        report.after.scene_max_pct < report.before.scene_max_pct,
        "the worst frame's share went from {} to {} %",
        report.before.scene_max_pct,
        report.after.scene_max_pct
    );
    // Only the leg joints of unknown frames moved, the root not at all, and the feet stayed.
    let legs = [1, 4, 7, 10, 2, 5, 8, 11];
    for f in 0..out.frames() {
        assert_eq!(out.transl[f], w.motion.transl[f]);
        for j in 0..55 {
            if w.known[f] || !legs.contains(&j) {
                assert_eq!(out.poses[f][3 * j..3 * j + 3], w.motion.poses[f][3 * j..3 * j + 3], "frame {f} joint {j}");
            }
        }
    }
    assert!(out.poses != w.motion.poses);
    let shift = sole_shift(&w, &out, &w.motion);
    assert!(shift < 0.003, "the soles moved by up to {shift} m");
    // With the legs left out, the same obstacle stays where the legs pass.
    let (same, unmoved) = run_with_box(&w, at, &ClearSettings { clear_legs: false, ..s.clone() });
    assert!(!unmoved.kept, "{unmoved:?}");
    assert_eq!(same.poses, w.motion.poses);
    // Without the hold the legs clear the box further, by moving the feet: the hold is what
    // keeps them.
    let (loose, free) = run_with_box(&w, at, &ClearSettings { clear_lock_weight: 0.0, ..s.clone() });
    let loose_shift = sole_shift(&w, &loose, &w.motion);
    eprintln!("held: {report:?}, soles {shift} m; not held: {free:?}, soles {loose_shift} m");
    assert!(free.kept && free.after.scene_max_pct < report.after.scene_max_pct, "{free:?}");
    assert!(loose_shift > 3.0 * shift.max(1e-4), "soles held {shift} m, not held {loose_shift} m");
}

/// A transition still failing after `clear_iterations` goes on for `clear_extra_iterations`;
/// one cleared in the first round does not.
#[test]
fn only_a_transition_still_failing_gets_more_iterations() {
    let w = world();
    let n = w.walk_frames;
    let hand = &w.parts.right_hand;
    let centre = hand.iter().map(|&v| vertex(&w, n + 15, v as usize)).sum::<DVec3>() / hand.len() as f64;
    let short = ClearSettings { clear_iterations: 1, clear_extra_iterations: 0, ..Default::default() };
    let (_, one) = run_with_box(&w, centre, &short);
    assert!(one.steps == 1 && one.after.scene_max_pct >= 2.0, "one iteration must leave it failing: {one:?}");
    let (_, more) = run_with_box(&w, centre, &ClearSettings { clear_extra_iterations: 5, ..short.clone() });
    assert!(more.steps > 1 && more.kept, "{more:?}");
    assert!(more.after.scene_max_pct < one.after.scene_max_pct, "{one:?} vs {more:?}");
    // Cleared in the first round: the extra iterations change nothing.
    let (a, ra) = run_with_box(&w, centre, &ClearSettings::default());
    let (b, rb) = run_with_box(&w, centre, &ClearSettings { clear_extra_iterations: 0, ..Default::default() });
    assert!(ra.after.scene_max_pct < 2.0, "{ra:?}");
    assert_eq!((a.poses, ra.steps), (b.poses, rb.steps));
}

#[test]
fn an_obstacle_at_the_chest_is_avoided_by_the_spine_with_the_root_and_legs_untouched() {
    let w = world();
    let n = w.walk_frames;
    // Around a vertex of the chest (spine3, joint 9) in the middle of the transition.
    let at = vertex(&w, n + 15, first_vertex_of(&w, 9));
    let s = ClearSettings { clear_min_score: 0.0, clear_torso: true, ..Default::default() };
    let (out, report) = run_with_box(&w, at, &s);
    assert!(report.before.scene_max_pct > 0.0, "{report:?}");
    assert!(report.kept && report.torso && !report.legs, "{report:?}");
    assert!(report.after.scene_max_pct < report.before.scene_max_pct, "{report:?}");
    // The root and the legs are as they were; a spine joint moved.
    for f in 0..out.frames() {
        assert_eq!(out.transl[f], w.motion.transl[f]);
        for j in [0, 1, 2, 4, 5, 7, 8, 10, 11] {
            assert_eq!(out.poses[f][3 * j..3 * j + 3], w.motion.poses[f][3 * j..3 * j + 3], "frame {f} joint {j}");
        }
    }
    assert!((0..out.frames()).any(|f| out.poses[f][27..30] != w.motion.poses[f][27..30]), "spine3 never moved");
    // Without the torso, the arms alone leave the chest where it was.
    let (same, arms_only) = run_with_box(&w, at, &ClearSettings { clear_torso: false, ..s.clone() });
    assert!(!arms_only.torso, "{arms_only:?}");
    if arms_only.kept {
        assert!(arms_only.after.scene_max_pct > report.after.scene_max_pct, "{arms_only:?} vs {report:?}");
    } else {
        assert_eq!(same.poses, w.motion.poses);
    }
}

#[test]
fn the_pass_switched_off_or_without_geometry_changes_nothing() {
    let w = world();
    let n = w.walk_frames;
    let far = DVec3::new(-50.0, -50.0, -50.0);
    let (out, report) = run_with_box(&w, far, &ClearSettings::default());
    assert_eq!(report.before.scene_max_pct, 0.0);
    assert!(!report.kept && report.steps == 0);
    assert_eq!(out.poses, w.motion.poses);
    let hand = &w.parts.right_hand;
    let centre = hand.iter().map(|&v| vertex(&w, n + 15, v as usize)).sum::<DVec3>() / hand.len() as f64;
    let off = ClearSettings { clear_transition: false, ..Default::default() };
    let (out, report) = run_with_box(&w, centre, &off);
    assert!(!report.kept);
    assert_eq!(out.poses, w.motion.poses);
    // A transition under `clear_min_score` is left as it is (and, with 0, the same one moves).
    let high = ClearSettings { clear_min_score: 1e9, ..Default::default() };
    let (out, report) = run_with_box(&w, centre, &high);
    assert!(!report.kept && report.steps == 0 && out.poses == w.motion.poses);
    let (_, report) = run_with_box(&w, centre, &ClearSettings { clear_min_score: 0.0, ..Default::default() });
    assert!(report.kept);
    // Bad settings are errors.
    let bad = ClearSettings { clear_smooth_weight: 0.0, clear_prior_weight: 0.0, ..Default::default() };
    let shaped = w.model.shape(&[], &[]).unwrap();
    let body = ClearBody {
        model: &w.model,
        shaped: &shaped,
        hand: None,
        hands: [&w.parts.left_hand, &w.parts.right_hand],
        soles: [&w.parts.left_sole, &w.parts.right_sole],
    };
    let occupied = |_: [f32; 3]| false;
    let geo = MeshClearance { grid: None, scene: None, occupied: &occupied, object: None, reach_m: 0.05 };
    assert!(clear_transition(&w.motion, &w.known, n..n + 30, &body, &geo, &bad).is_err());
    assert!(clear_transition(&w.motion, &w.known, 0..n, &body, &geo, &ClearSettings::default()).is_err());
    let m = measure(&w.motion, n..n + 30, &body, &geo).unwrap();
    assert_eq!(m.scene_max_pct, 0.0);
}

#[test]
fn a_subset_forward_pass_matches_the_full_one() {
    let w = world();
    let shaped = w.model.shape(&[], &[]).unwrap();
    let f = w.walk_frames + 10;
    let pose: Vec<f64> = w.motion.poses[f].iter().map(|&x| x as f64).collect();
    let t = w.motion.transl[f].map(f64::from);
    let (all, _) = w.model.forward(&shaped, &pose, t).unwrap();
    let pick: Vec<usize> = (0..w.model.num_vertices()).step_by(97).collect();
    let some = w.model.forward_vertices(&shaped, &pose, t, &pick).unwrap();
    for (p, &v) in some.iter().zip(&pick) {
        let q = DVec3::new(all[3 * v], all[3 * v + 1], all[3 * v + 2]);
        assert!((*p - q).length() < 1e-12, "vertex {v}: {p} vs {q}");
    }
    assert!(w.model.forward_vertices(&shaped, &pose, t, &[w.model.num_vertices()]).is_err());
}

#[test]
fn the_voxel_distance_agrees_with_brute_force_and_points_out_of_the_occupied_voxels() {
    use infill::clear::VoxelSdf;
    // A 0.1 m grid of 30 x 20 x 12 voxels from (-1, -1, 0); occupied: a slab (a table top
    // with the fill below it, x 10..20, y 5..15, z 0..7).
    let (min, h, dims) = ([-1.0f32, -1.0, 0.0], 0.1f32, [30usize, 20, 12]);
    let occ = |i: usize, j: usize, k: usize| (10..20).contains(&i) && (5..15).contains(&j) && k < 7;
    let sdf = VoxelSdf::new(&occ, min, h, dims, [0, 0, 0], dims);
    let centre = |i: usize, j: usize, k: usize| {
        DVec3::new(
            min[0] as f64 + (i as f64 + 0.5) * h as f64,
            min[1] as f64 + (j as f64 + 0.5) * h as f64,
            min[2] as f64 + (k as f64 + 0.5) * h as f64,
        )
    };
    // At voxel centres: brute force over all centres of the other state.
    for (i, j, k) in [(3, 4, 2), (15, 10, 3), (12, 6, 6), (19, 14, 9), (25, 2, 11), (10, 5, 0)] {
        let inside = occ(i, j, k);
        let mut best = f64::INFINITY;
        for c in 0..dims[2] {
            for b in 0..dims[1] {
                for a in 0..dims[0] {
                    if occ(a, b, c) != inside {
                        best = best.min(centre(a, b, c).distance(centre(i, j, k)));
                    }
                }
            }
        }
        let want = if inside { -(best - 0.05) } else { best - 0.05 };
        let (got, _) = sdf.sample(centre(i, j, k)).unwrap();
        assert!((got - want).abs() < 1e-6, "voxel {i},{j},{k}: {got} vs {want}");
    }
    // Under the top (in the fill) the way out is up or sideways, never down into the floor.
    let (d, g) = sdf.sample(DVec3::new(0.5, 0.0, 0.3)).unwrap();
    assert!(d < 0.0 && g.length() > 0.5, "{d} {g}");
    // Above the top: outside, the gradient points up.
    let (d, g) = sdf.sample(DVec3::new(0.5, 0.0, 0.85)).unwrap();
    assert!(d > 0.0 && g.z > 0.9, "{d} {g}");
    // The zero crossing lies on the top face (z = 0.7) to within interpolation.
    let (d, _) = sdf.sample(DVec3::new(0.5, 0.0, 0.7)).unwrap();
    assert!(d.abs() < 0.02, "{d}");
    // Outside the window: no value.
    assert!(sdf.sample(DVec3::new(5.0, 0.0, 0.3)).is_none());
    // A window smaller than the grid reads the same values where it has them.
    let part = VoxelSdf::new(&occ, min, h, dims, [5, 0, 0], [25, 20, 12]);
    let p = DVec3::new(0.33, 0.21, 0.45);
    let (a, b) = (sdf.sample(p).unwrap().0, part.sample(p).unwrap().0);
    assert!((a - b).abs() < 1e-6, "{a} vs {b}");
}
