//! The per-frame quality measures of a sequence over plain geometry (no engine, no files), per
//! segment, and the checks against their thresholds.
//!
//! A sequence has three segments: the walk (the aligned clip's frames), the transition (the
//! infilled frames) and the held grasp (the grasp frame and the frames holding it). Definitions:
//! - scene share of a frame: body vertices in occupied voxels of the prepared scene (every voxel
//!   under an occupied one occupied), % of all body vertices; per segment its mean and its
//!   worst frame;
//! - hand-in-object share of a frame: vertices of the grasping hand (dominant skinning joint
//!   the wrist or a finger of that side) with a negative signed distance to the placed object,
//!   % of the hand's vertices; per segment (transition, held) its mean and worst frame;
//! - object depth: the deepest body vertex inside the object over the sequence, cm;
//! - scene depth: over the sequence, the largest distance from a body vertex in an occupied
//!   voxel to the nearest occupying surface, cm (for a vertex in the fill under furniture, the
//!   distance to that furniture); reported, not thresholded;
//! - floor depth: the deepest foot vertex below the floor height field, cm (0 when none is);
//! - foot skate: per frame and foot, the mean horizontal travel since the previous frame of the
//!   foot's vertices that are within `contact_height_m` of the floor in both frames (contact by
//!   height alone); its largest value over the frames the pipeline made (transition and held
//!   grasp), cm, and separately over the walk, whose frames are the source clip moved rigidly
//!   (the clip's own skating: reported, thresholded only when `max_walk_foot_skate_frame_cm`
//!   is set). The travel is that of the
//!   touching vertices, not of the foot's centre: a foot rolling over its toes or heels moves
//!   its centre while what touches the floor stays put;
//! - root step: the largest root translation between consecutive frames, m; its threshold is
//!   per frame at 30 fps and scales with the frame rate;
//! - jerk: mean norm of the third finite difference of the 22 body joints, m/s³;
//! - the thesis's table 4.3 measures, with its definitions (means over all frames and all body
//!   vertices; foot skate with contact also requiring a foot speed below `contact_speed_mps`),
//!   computed by the stage beside these.

use std::ops::Range;

use geom::spatial::SignedDistance;

/// The frames of each segment.
#[derive(Clone, Debug, PartialEq)]
pub struct Segments {
    pub walk: Range<usize>,
    pub transition: Range<usize>,
    pub held: Range<usize>,
}

impl Segments {
    /// From the infill's frame counts (walk, transition, hold); without them, or when they do
    /// not add up to the sequence, the whole sequence is the walk.
    pub fn new(frames: usize, counts: Option<(usize, usize, usize)>) -> Segments {
        match counts {
            Some((w, t, h)) if w + t + h == frames => {
                Segments { walk: 0..w, transition: w..w + t, held: w + t..frames }
            }
            _ => Segments { walk: 0..frames, transition: frames..frames, held: frames..frames },
        }
    }
}

/// What the measures look at: the scene, the placed object and the body parts.
pub struct World<'a> {
    pub occupied: &'a dyn Fn([f32; 3]) -> bool,
    /// Floor height under (x, y); `None` where there is no floor (taken as z = 0).
    pub floor: &'a dyn Fn(f32, f32) -> Option<f32>,
    /// The occupying scene geometry, for scene depths (none: depths are 0).
    pub scene_surface: Option<&'a SignedDistance>,
    /// The object in its resting frame, with its bounds, and the map from the scene frame.
    pub object: &'a SignedDistance,
    pub object_bounds: ([f32; 3], [f32; 3]),
    pub to_object: &'a dyn Fn([f32; 3]) -> [f32; 3],
    /// Vertex indices of the left and right foot.
    pub feet: [&'a [u32]; 2],
    /// Vertex indices of the grasping hand.
    pub hand: &'a [u32],
}

/// A posed sequence: `vertex(f, v)` is vertex `v` at frame `f`.
pub struct Posed<'a> {
    pub frames: usize,
    pub vertices: usize,
    pub vertex: &'a dyn Fn(usize, usize) -> [f64; 3],
    pub transl: &'a [[f32; 3]],
    pub fps: f64,
    /// `joint(f, j)`: body joint `j` (of the first `joints`) at frame `f`, for the jerk.
    pub joints: usize,
    pub joint: &'a dyn Fn(usize, usize) -> [f64; 3],
}

/// Mean and worst frame of a per-frame share over a segment (`NaN` for an empty segment).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanMax {
    pub mean: f64,
    pub max: f64,
}

impl MeanMax {
    fn over(values: &[f64], range: &Range<usize>) -> MeanMax {
        let v = &values[range.clone()];
        if v.is_empty() {
            return MeanMax { mean: f64::NAN, max: f64::NAN };
        }
        MeanMax { mean: v.iter().sum::<f64>() / v.len() as f64, max: v.iter().copied().fold(0.0, f64::max) }
    }
}

/// The measures of one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct Measures {
    pub walk_scene: MeanMax,
    pub transition_scene: MeanMax,
    pub held_scene: MeanMax,
    pub transition_hand_in_object: MeanMax,
    pub held_hand_in_object: MeanMax,
    pub object_depth_max_cm: f64,
    pub scene_depth_max_cm: f64,
    pub floor_depth_max_cm: f64,
    pub foot_skate_max_cm: f64,
    /// The frame of the largest foot skate.
    pub foot_skate_max_frame: usize,
    /// The same over the walk: the source clip's own skating (its frames are the clip moved
    /// rigidly).
    pub walk_foot_skate_max_cm: f64,
    pub root_step_max_m: f64,
    /// Mean norm of the third finite difference of the body joints, m/s³.
    pub jerk: f64,
    /// Per frame: scene share, share of all body vertices inside the object (the thesis's
    /// object penetration), per foot the lowest vertex's height above the floor and the foot's
    /// centre.
    pub scene_share: Vec<f64>,
    pub object_share: Vec<f64>,
    pub foot_lowest: Vec<[f64; 2]>,
    pub foot_centre: Vec<[[f64; 3]; 2]>,
    /// Foot vertices (all frames) more than `floor_tolerance_m` below the floor, and in all.
    pub feet_below: usize,
    pub feet_total: usize,
}

/// The thresholds (`pen_filter`'s params).
#[derive(Clone, Debug, PartialEq)]
pub struct Thresholds {
    pub max_walk_scene_pct: f64,
    pub max_transition_scene_pct: f64,
    pub max_held_scene_pct: f64,
    pub max_transition_hand_in_object_pct: f64,
    pub max_held_hand_in_object_pct: f64,
    pub max_object_depth_cm: f64,
    pub max_floor_depth_cm: f64,
    pub max_foot_skate_frame_cm: f64,
    /// Per frame at 30 fps.
    pub max_root_step_m: f64,
    pub max_jerk: f64,
    pub max_walk_foot_skate_frame_cm: Option<f64>,
}

/// Computes every measure of `posed` in `world` (contact height and floor tolerance in m).
pub fn measure(
    posed: &Posed,
    world: &World,
    seg: &Segments,
    contact_height_m: f64,
    floor_tolerance_m: f64,
) -> Measures {
    let (n, nv) = (posed.frames, posed.vertices);
    let mut in_hand = vec![false; nv];
    for &v in world.hand {
        if let Some(h) = in_hand.get_mut(v as usize) {
            *h = true;
        }
    }
    let hand_len = world.hand.len().max(1) as f64;
    let (lo, hi) = world.object_bounds;
    let (mut scene_share, mut object_share, mut hand_share) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let (mut object_depth, mut scene_depth, mut floor_depth) = (0.0f64, 0.0f64, 0.0f64);
    let mut foot_lowest = vec![[0f64; 2]; n];
    let mut foot_centre = vec![[[0f64; 3]; 2]; n];
    // Per foot, the previous frame's vertex positions and heights above the floor.
    let mut prev_feet: [Vec<([f64; 3], f64)>; 2] = [Vec::new(), Vec::new()];
    // Per frame, the larger of the two feet's skate since the previous frame, m.
    let mut skate = vec![0.0f64; n];
    let (mut feet_below, mut feet_total) = (0usize, 0usize);
    for f in 0..n {
        let (mut in_scene, mut in_object, mut hand_in) = (0usize, 0usize, 0usize);
        for v in 0..nv {
            let q = (posed.vertex)(f, v).map(|c| c as f32);
            if (world.occupied)(q) {
                in_scene += 1;
                if let Some(s) = world.scene_surface {
                    // Only a vertex farther from the surface than the deepest so far can
                    // raise the maximum: a search bounded just under it settles the others
                    // (the same maximum; the bound is shrunk by a part in a million so that
                    // rounding cannot hide a larger value).
                    let bound = scene_depth as f32;
                    if s.query_within(q, bound * bound * (1.0 - 1e-6)).is_none() {
                        scene_depth = scene_depth.max(s.distance(q).abs() as f64);
                    }
                }
            }
            let o = (world.to_object)(q);
            if (0..3).all(|k| o[k] >= lo[k] - 1e-3 && o[k] <= hi[k] + 1e-3) {
                let d = world.object.distance(o) as f64;
                if d < 0.0 {
                    in_object += 1;
                    object_depth = object_depth.max(-d);
                    if in_hand[v] {
                        hand_in += 1;
                    }
                }
            }
        }
        scene_share[f] = 100.0 * in_scene as f64 / nv.max(1) as f64;
        object_share[f] = 100.0 * in_object as f64 / nv.max(1) as f64;
        hand_share[f] = 100.0 * hand_in as f64 / hand_len;
        for (k, foot) in world.feet.iter().enumerate() {
            let mut low = f64::INFINITY;
            let mut c = [0f64; 3];
            let mut now = Vec::with_capacity(foot.len());
            for &v in foot.iter() {
                let q = (posed.vertex)(f, v as usize);
                let floor = (world.floor)(q[0] as f32, q[1] as f32).unwrap_or(0.0) as f64;
                feet_total += 1;
                if q[2] < floor - floor_tolerance_m {
                    feet_below += 1;
                }
                floor_depth = floor_depth.max(floor - q[2]);
                low = low.min(q[2] - floor);
                for cc in 0..3 {
                    c[cc] += q[cc] / foot.len().max(1) as f64;
                }
                now.push((q, q[2] - floor));
            }
            let (mut travel, mut touching) = (0.0, 0usize);
            for ((a, ha), (b, hb)) in now.iter().zip(&prev_feet[k]) {
                if *ha < contact_height_m && *hb < contact_height_m {
                    travel += (a[0] - b[0]).hypot(a[1] - b[1]);
                    touching += 1;
                }
            }
            if touching > 0 {
                skate[f] = skate[f].max(travel / touching as f64);
            }
            prev_feet[k] = now;
            foot_lowest[f][k] = low;
            foot_centre[f][k] = c;
        }
    }
    let root_step = posed
        .transl
        .windows(2)
        .map(|w| (0..3).map(|c| ((w[1][c] - w[0][c]) as f64).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    let (mut jerk, mut jerk_n) = (0.0, 0usize);
    for f in 3..n {
        for j in 0..posed.joints {
            let (a, b, c, d) =
                ((posed.joint)(f, j), (posed.joint)(f - 1, j), (posed.joint)(f - 2, j), (posed.joint)(f - 3, j));
            let t = [0, 1, 2].map(|k| a[k] - 3.0 * b[k] + 3.0 * c[k] - d[k]);
            jerk += (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt() * posed.fps.powi(3);
            jerk_n += 1;
        }
    }
    Measures {
        jerk: if jerk_n > 0 { jerk / jerk_n as f64 } else { 0.0 },
        walk_scene: MeanMax::over(&scene_share, &seg.walk),
        transition_scene: MeanMax::over(&scene_share, &seg.transition),
        held_scene: MeanMax::over(&scene_share, &seg.held),
        transition_hand_in_object: MeanMax::over(&hand_share, &seg.transition),
        held_hand_in_object: MeanMax::over(&hand_share, &seg.held),
        object_depth_max_cm: 100.0 * object_depth,
        scene_depth_max_cm: 100.0 * scene_depth,
        floor_depth_max_cm: 100.0 * floor_depth.max(0.0),
        foot_skate_max_cm: 100.0 * worst(&skate, seg.walk.end..n).0,
        foot_skate_max_frame: worst(&skate, seg.walk.end..n).1,
        walk_foot_skate_max_cm: 100.0 * worst(&skate, seg.walk.clone()).0,
        root_step_max_m: root_step,
        scene_share,
        object_share,
        foot_lowest,
        foot_centre,
        feet_below,
        feet_total,
    }
}

/// The largest value over `range` and its frame (0 and the range's start when empty).
fn worst(values: &[f64], range: Range<usize>) -> (f64, usize) {
    let start = range.start;
    range.fold((0.0, start), |(m, at), f| if values[f] > m { (values[f], f) } else { (m, at) })
}

impl Measures {
    /// The checks: (column, value, threshold) for every thresholded measure. An empty segment
    /// (`NaN`) passes.
    pub fn checks(&self, t: &Thresholds, fps: f64) -> Vec<(&'static str, f64, f64)> {
        vec![
            ("walk_scene_penetration_max_pct", self.walk_scene.max, t.max_walk_scene_pct),
            ("transition_scene_penetration_max_pct", self.transition_scene.max, t.max_transition_scene_pct),
            ("held_scene_penetration_max_pct", self.held_scene.max, t.max_held_scene_pct),
            (
                "transition_object_penetration_hand_max_pct",
                self.transition_hand_in_object.max,
                t.max_transition_hand_in_object_pct,
            ),
            ("held_object_penetration_hand_max_pct", self.held_hand_in_object.max, t.max_held_hand_in_object_pct),
            ("object_penetration_depth_max_cm", self.object_depth_max_cm, t.max_object_depth_cm),
            ("floor_penetration_max_cm", self.floor_depth_max_cm, t.max_floor_depth_cm),
            ("foot_skate_max_cm", self.foot_skate_max_cm, t.max_foot_skate_frame_cm),
            ("root_step_max_m", self.root_step_max_m, t.max_root_step_m * 30.0 / fps.max(1e-9)),
            ("jerk", self.jerk, t.max_jerk),
            (
                "walk_foot_skate_max_cm",
                self.walk_foot_skate_max_cm,
                t.max_walk_foot_skate_frame_cm.unwrap_or(f64::INFINITY),
            ),
        ]
    }

    /// The checks that fail, as `column = value > threshold`.
    pub fn failing(&self, t: &Thresholds, fps: f64) -> Vec<String> {
        self.checks(t, fps)
            .into_iter()
            .filter(|(_, v, max)| *v > *max)
            .map(|(name, v, max)| format!("{name} = {v:.4} > {max:.4}"))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2000 "body" vertices: 0..20 the left foot, 20..40 the right foot, 1000..2000 the hand;
    /// everything stands still on the floor (z = 0.01) at x < 0, away from the object and the
    /// occupied half-space x > 5. Frames 0..10 walk, 10..20 transition, 20..30 held.
    const NV: usize = 2000;
    const HAND: std::ops::Range<u32> = 1000..2000;

    fn thresholds() -> Thresholds {
        Thresholds {
            max_walk_scene_pct: 2.0,
            max_transition_scene_pct: 2.0,
            max_held_scene_pct: 2.0,
            max_transition_hand_in_object_pct: 2.0,
            max_held_hand_in_object_pct: 2.0,
            max_object_depth_cm: 0.5,
            max_floor_depth_cm: 1.0,
            max_foot_skate_frame_cm: 1.0,
            max_root_step_m: 0.1,
            max_jerk: 500.0,
            max_walk_foot_skate_frame_cm: None,
        }
    }

    /// The failing checks of a sequence whose vertex `v` at frame `f` is `place(f, v)` (None:
    /// the resting position) and whose root is at `root(f)`, at `fps`.
    fn failing(
        place: &dyn Fn(usize, usize) -> Option<[f64; 3]>,
        root: &dyn Fn(usize) -> [f32; 3],
        fps: f64,
    ) -> (Measures, Vec<String>) {
        let cube: Vec<[f32; 3]> = vec![
            [0.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.1, 0.1, 0.0],
            [0.0, 0.1, 0.0],
            [0.0, 0.0, 0.1],
            [0.1, 0.0, 0.1],
            [0.1, 0.1, 0.1],
            [0.0, 0.1, 0.1],
        ];
        let tris = [
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ];
        let object = SignedDistance::new(&cube, &tris);
        // The object sits at (2, 0, 0.8) of the scene.
        let to_object = |q: [f32; 3]| [q[0] - 2.0, q[1], q[2] - 0.8];
        let occupied = |q: [f32; 3]| q[0] > 5.0;
        let floor = |_: f32, _: f32| Some(0.0);
        let (left, right, hand): (Vec<u32>, Vec<u32>, Vec<u32>) =
            ((0..20).collect(), (20..40).collect(), HAND.collect());
        let world = World {
            occupied: &occupied,
            floor: &floor,
            scene_surface: None,
            object: &object,
            object_bounds: ([0.0; 3], [0.1; 3]),
            to_object: &to_object,
            feet: [&left, &right],
            hand: &hand,
        };
        let vertex = |f: usize, v: usize| place(f, v).unwrap_or([-1.0 - 0.001 * v as f64, 0.0, 0.01]);
        let transl: Vec<[f32; 3]> = (0..30).map(root).collect();
        let joint = |f: usize, j: usize| {
            let r = root(f);
            [r[0] as f64, r[1] as f64, r[2] as f64 + 0.05 * j as f64]
        };
        let posed =
            Posed { frames: 30, vertices: NV, vertex: &vertex, transl: &transl, fps, joints: 22, joint: &joint };
        let m = measure(&posed, &world, &Segments::new(30, Some((10, 10, 10))), 0.03, 0.01);
        let f = m.failing(&thresholds(), fps);
        (m, f)
    }

    fn still(_: usize) -> [f32; 3] {
        [0.0, 0.0, 0.9]
    }

    /// Asserts that `bad` trips exactly `column` and `good` trips nothing.
    fn trips(column: &str, bad: (Measures, Vec<String>), good: (Measures, Vec<String>)) {
        assert_eq!(bad.1.len(), 1, "{column}: {:?}", bad.1);
        assert!(bad.1[0].starts_with(&format!("{column} = ")), "{column}: {:?}", bad.1);
        assert!(good.1.is_empty(), "{column}, just under: {:?}", good.1);
    }

    #[test]
    fn a_still_body_passes_every_check() {
        let (m, f) = failing(&|_, _| None, &still, 30.0);
        assert!(f.is_empty(), "{f:?}");
        assert_eq!((m.walk_scene.max, m.held_hand_in_object.max, m.object_depth_max_cm), (0.0, 0.0, 0.0));
    }

    #[test]
    fn scene_share_at_any_frame_of_any_segment() {
        // 42 of 2000 vertices (2.1 %) in the scene at one frame of each segment in turn; 38
        // (1.9 %) pass.
        for (frame, column) in [
            (3, "walk_scene_penetration_max_pct"),
            (15, "transition_scene_penetration_max_pct"),
            (27, "held_scene_penetration_max_pct"),
        ] {
            let put = |k: usize| {
                move |f: usize, v: usize| (f == frame && (100..100 + k).contains(&v)).then_some([6.0, 0.0, 1.0])
            };
            trips(column, failing(&put(42), &still, 30.0), failing(&put(38), &still, 30.0));
        }
    }

    #[test]
    fn hand_in_object_share_in_transition_and_held() {
        // 21 of 1000 hand vertices (2.1 %) 2 mm inside the object; 19 pass. Not the rest of
        // the body: the share is of the hand's vertices.
        for (frame, column) in
            [(12, "transition_object_penetration_hand_max_pct"), (25, "held_object_penetration_hand_max_pct")]
        {
            let put = |k: usize| {
                move |f: usize, v: usize| (f == frame && (1000..1000 + k).contains(&v)).then_some([2.05, 0.05, 0.898])
            };
            trips(column, failing(&put(21), &still, 30.0), failing(&put(19), &still, 30.0));
        }
        // Body vertices (not the hand's) inside count for the thesis's share, not this one.
        let (m, f) = failing(&|f, v| (f == 25 && (100..160).contains(&v)).then_some([2.05, 0.05, 0.898]), &still, 30.0);
        assert!(f.is_empty() && m.held_hand_in_object.max == 0.0 && m.object_share[25] > 2.9, "{f:?}");
    }

    #[test]
    fn object_depth() {
        // One vertex 6 mm inside the object trips; 4 mm passes.
        let at = |depth: f64| move |f: usize, v: usize| (f == 22 && v == 1500).then_some([2.05, 0.05, 0.9 - depth]);
        trips("object_penetration_depth_max_cm", failing(&at(0.006), &still, 30.0), failing(&at(0.004), &still, 30.0));
    }

    #[test]
    fn floor_depth() {
        let at = |z: f64| move |f: usize, v: usize| (f == 5 && v == 3).then_some([-1.0, 0.0, z]);
        trips("floor_penetration_max_cm", failing(&at(-0.011), &still, 30.0), failing(&at(-0.009), &still, 30.0));
    }

    #[test]
    fn foot_skate_with_contact_by_height_alone() {
        // The left foot, on the floor, slides 1.1 cm between two frames (0.33 m/s: faster than
        // the thesis rule's 0.25 m/s, still a contact here); 0.9 cm passes.
        let slide = |d: f64, at: usize| {
            move |f: usize, v: usize| {
                (v < 20).then(|| [-1.0 - 0.001 * v as f64 + if f >= at { d } else { 0.0 }, 0.0, 0.01])
            }
        };
        trips("foot_skate_max_cm", failing(&slide(0.011, 14), &still, 30.0), failing(&slide(0.009, 14), &still, 30.0));
        // In the walk it is the source clip's skate: reported, thresholded only when asked.
        let (m, f) = failing(&slide(0.011, 8), &still, 30.0);
        assert!(f.is_empty() && (m.walk_foot_skate_max_cm - 1.1).abs() < 1e-6, "{f:?}");
        let strict = Thresholds { max_walk_foot_skate_frame_cm: Some(1.0), ..thresholds() };
        assert!(m.failing(&strict, 30.0)[0].starts_with("walk_foot_skate_max_cm"));
        // A foot rolling over its toe: the toe vertex stays, the rest rise and move forward.
        let roll = |f: usize, v: usize| {
            (v < 20).then(|| {
                let t = if f >= 14 { 0.05 * v as f64 / 20.0 } else { 0.0 };
                [
                    -1.0 - 0.001 * v as f64 + t,
                    0.0,
                    0.01 + if v == 0 { 0.0 } else { 0.5 * t + if f >= 14 { 0.03 } else { 0.0 } },
                ]
            })
        };
        let (m, f) = failing(&roll, &still, 30.0);
        assert!(f.is_empty() && m.foot_skate_max_cm < 0.01, "a roll is no skate: {f:?}");
        // Lifted off the floor, the same travel is a step, not a skate.
        let lifted = |f: usize, v: usize| (v < 20).then(|| [-1.0 + if f >= 14 { 0.05 } else { 0.0 }, 0.0, 0.1]);
        assert!(failing(&lifted, &still, 30.0).1.is_empty());
    }

    #[test]
    fn root_step_per_frame_at_30_fps_scales_with_the_frame_rate() {
        let jump = |d: f32| move |f: usize| [if f >= 15 { d } else { 0.0 }, 0.0, 0.9];
        trips("root_step_max_m", failing(&|_, _| None, &jump(0.11), 30.0), failing(&|_, _| None, &jump(0.09), 30.0));
        // At 60 fps the same 9 cm step is twice as fast: over the 5 cm limit.
        assert!(failing(&|_, _| None, &jump(0.09), 60.0).1[0].starts_with("root_step_max_m"));
    }

    #[test]
    fn jerk() {
        // The joints follow the root: a root that oscillates by ±d every frame has a third
        // difference of 8d, so jerk = 8·d·30³ over the frames it spans.
        let shake = |d: f32| move |f: usize| [if f.is_multiple_of(2) { d } else { -d }, 0.0, 0.9];
        let (m, f) = failing(&|_, _| None, &shake(0.0025), 30.0);
        assert!((m.jerk - 8.0 * 0.0025 * 27000.0).abs() < 1.0, "{}", m.jerk);
        assert_eq!(f, vec![format!("jerk = {:.4} > 500.0000", m.jerk)]);
        assert!(failing(&|_, _| None, &shake(0.0022), 30.0).1.is_empty(), "475 m/s³ passes");
    }

    #[test]
    fn segments_fall_back_to_one_walk() {
        assert_eq!(Segments::new(30, Some((10, 10, 10))).held, 20..30);
        assert_eq!(Segments::new(30, Some((10, 10, 5))).walk, 0..30, "counts that do not add up");
        assert_eq!(Segments::new(30, None).transition, 30..30);
    }

    /// The scene depth is the largest distance from an occupied vertex to the scene surface,
    /// bit for bit as the unbounded queries of every such vertex give it (the bounded search
    /// only skips vertices that cannot raise it), and 0 without occupied vertices.
    #[test]
    fn the_scene_depth_is_the_largest_of_every_occupied_vertex() {
        // A sphere of furniture, radius 0.3 m about (1, 1, 0.5), occupied inside.
        let ball = geom::shapes::uv_sphere(0.3, 24, 32);
        let centre = [1.0f32, 1.0, 0.5];
        let pos: Vec<[f32; 3]> =
            ball.positions.iter().map(|p| [p[0] + centre[0], p[1] + centre[1], p[2] + centre[2]]).collect();
        let scene = SignedDistance::new(&pos, &ball.triangles);
        let occupied = |q: [f32; 3]| (0..3).map(|k| (q[k] - centre[k]).powi(2)).sum::<f32>() < 0.09;
        let object = SignedDistance::new(&[[0.0; 3], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]], &[[0, 1, 2]]);
        let floor = |_: f32, _: f32| Some(0.0);
        let to_object = |q: [f32; 3]| [q[0] + 50.0, q[1], q[2]];
        let (left, right, hand): (Vec<u32>, Vec<u32>, Vec<u32>) =
            ((0..20).collect(), (20..40).collect(), HAND.collect());
        let world = World {
            occupied: &occupied,
            floor: &floor,
            scene_surface: Some(&scene),
            object: &object,
            object_bounds: ([0.0; 3], [0.01; 3]),
            to_object: &to_object,
            feet: [&left, &right],
            hand: &hand,
        };
        // Vertices on a spiral through the ball and outside it, moving with the frame.
        let vertex = |f: usize, v: usize| {
            let t = v as f64 * 0.37 + f as f64 * 0.11;
            let r = 0.45 * ((v * 7919 + f * 104729) % 1000) as f64 / 1000.0;
            [1.0 + r * t.cos(), 1.0 + r * t.sin(), 0.5 + r * (1.3 * t).sin() * 0.8]
        };
        let transl: Vec<[f32; 3]> = vec![[0.0; 3]; 30];
        let joint = |_: usize, j: usize| [0.0, 0.0, 0.05 * j as f64];
        let posed =
            Posed { frames: 30, vertices: NV, vertex: &vertex, transl: &transl, fps: 30.0, joints: 22, joint: &joint };
        let m = measure(&posed, &world, &Segments::new(30, Some((10, 10, 10))), 0.03, 0.01);
        let mut want = 0.0f64;
        let mut inside = 0;
        for f in 0..30 {
            for v in 0..NV {
                let q = vertex(f, v).map(|c| c as f32);
                if occupied(q) {
                    inside += 1;
                    want = want.max(scene.distance(q).abs() as f64);
                }
            }
        }
        assert!(inside > 1000, "{inside}");
        assert!(want > 0.2, "{want}");
        assert_eq!(m.scene_depth_max_cm.to_bits(), (100.0 * want).to_bits());
        // Nothing occupied: no depth.
        let nothing = |_: [f32; 3]| false;
        let world = World { occupied: &nothing, ..world };
        let m = measure(&posed, &world, &Segments::new(30, Some((10, 10, 10))), 0.03, 0.01);
        assert_eq!(m.scene_depth_max_cm, 0.0);
    }
}
