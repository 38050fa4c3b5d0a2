//! `pen_filter` (per sequence): every metric over every frame of a sequence, and the
//! rejection of sequences over their thresholds (METHOD.md 7; thesis 4.6.1, table 4.3).
//!
//! Definitions (thresholds are params, defaults below):
//! - human–scene penetration: share of body vertices inside occupied voxels of the prepared
//!   scene's grid, per frame; `scene_penetration_pct` is the mean over frames, `..._max_pct`
//!   the worst frame;
//! - human–object penetration: share of body vertices with a negative signed distance to the
//!   placed object mesh (exact point–triangle distance), mean over frames;
//! - human–floor penetration: share of foot vertices more than `floor_tolerance_m` below the
//!   floor height field, over all frames;
//! - floor contact: a foot is in contact in a frame when its lowest vertex is within
//!   `contact_height_m` of the floor and the foot moves less than `contact_speed_mps`;
//!   precision / recall / F1 of the sequence's contacts against the reference contacts of the
//!   source clip (same rule, floor at z = 0 of the clip's own frame);
//! - foot skating: mean horizontal travel per frame of a foot in contact, cm;
//! - jerk: mean norm of the third finite difference of the 22 body joints, m/s³;
//! - root teleport: largest root step between frames, m.
//! - object contact: over the frames that hold the grasp (the last `hold_frames` of the
//!   sequence, as `infill` reports them), a body vertex is in contact when its distance to the
//!   object's surface is at most `object_contact_m`; precision / recall / F1 of those vertices
//!   against the grasp candidate's intended contacts (`contacts.parquet`), summed over the
//!   held frames. Without intended contacts the columns are null.

use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use items::cache::{body_model, body_parts, prepared_scene, DigestCache};
use items::contacts::{read_contact_hand, read_contacts};
use items::grids::{occupying_triangles, GridSettings};

use crate::measures::{measure, Measures, Posed, Segments, Thresholds, World};
use items::{Motion, PlacementRow, SequenceKey};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PenFilterParams {
    pub model_file: String,
    /// Each threshold is named `max_` and the column it bounds. Body vertices in occupied
    /// voxels at the worst frame of each segment, %.
    pub max_walk_scene_penetration_max_pct: f64,
    pub max_transition_scene_penetration_max_pct: f64,
    pub max_held_scene_penetration_max_pct: f64,
    /// The grasping hand's vertices inside the object at the worst frame of the transition and
    /// of the held grasp, % of the hand's vertices.
    pub max_transition_object_penetration_hand_max_pct: f64,
    pub max_held_object_penetration_hand_max_pct: f64,
    /// Deepest body vertex inside the object, cm.
    pub max_object_penetration_depth_max_cm: f64,
    /// Deepest foot vertex below the floor, cm.
    pub max_floor_penetration_max_cm: f64,
    /// Largest travel of a foot's touching vertices between two frames (transition and held), cm.
    pub max_foot_skate_max_cm: f64,
    /// Largest root step between frames at 30 fps, m (scaled to the sequence's frame rate).
    pub max_root_step_max_m: f64,
    /// Mean jerk of the body joints, m/s³.
    pub max_jerk: f64,
    /// Largest foot skate over the walk, cm: the source clip's own (none: reported only).
    pub max_walk_foot_skate_max_cm: Option<f64>,
    /// The thesis's floor penetration counts foot vertices more than this below the floor.
    pub floor_tolerance_m: f64,
    pub contact_height_m: f64,
    /// The thesis's contact rule also asks for a foot slower than this.
    pub contact_speed_mps: f64,
    pub object_contact_m: f64,
}

impl Default for PenFilterParams {
    fn default() -> Self {
        PenFilterParams {
            model_file: "SMPLX_NEUTRAL.npz".into(),
            max_walk_scene_penetration_max_pct: 2.0,
            max_transition_scene_penetration_max_pct: 2.0,
            max_held_scene_penetration_max_pct: 2.0,
            max_transition_object_penetration_hand_max_pct: 2.0,
            max_held_object_penetration_hand_max_pct: 2.0,
            max_object_penetration_depth_max_cm: 0.5,
            max_floor_penetration_max_cm: 1.0,
            max_foot_skate_max_cm: 1.0,
            max_root_step_max_m: 0.1,
            max_jerk: 500.0,
            max_walk_foot_skate_max_cm: None,
            floor_tolerance_m: 0.01,
            contact_height_m: 0.03,
            contact_speed_mps: 0.25,
            object_contact_m: 0.005,
        }
    }
}

impl PenFilterParams {
    fn thresholds(&self) -> Thresholds {
        Thresholds {
            max_walk_scene_pct: self.max_walk_scene_penetration_max_pct,
            max_transition_scene_pct: self.max_transition_scene_penetration_max_pct,
            max_held_scene_pct: self.max_held_scene_penetration_max_pct,
            max_transition_hand_in_object_pct: self.max_transition_object_penetration_hand_max_pct,
            max_held_hand_in_object_pct: self.max_held_object_penetration_hand_max_pct,
            max_object_depth_cm: self.max_object_penetration_depth_max_cm,
            max_floor_depth_cm: self.max_floor_penetration_max_cm,
            max_foot_skate_frame_cm: self.max_foot_skate_max_cm,
            max_root_step_m: self.max_root_step_max_m,
            max_jerk: self.max_jerk,
            max_walk_foot_skate_frame_cm: self.max_walk_foot_skate_max_cm,
        }
    }
}

pub struct PenFilter;

/// Per-frame foot contacts (left, right) from the lowest foot vertex height above the floor
/// and the foot's speed.
fn contacts(lowest: &[[f64; 2]], centre: &[[[f64; 3]; 2]], fps: f64, p: &PenFilterParams) -> Vec<[bool; 2]> {
    let n = lowest.len();
    (0..n)
        .map(|f| {
            [0, 1].map(|k| {
                let g = if f + 1 < n { f + 1 } else { f.saturating_sub(1) };
                let d = ((centre[g][k][0] - centre[f][k][0]).powi(2)
                    + (centre[g][k][1] - centre[f][k][1]).powi(2)
                    + (centre[g][k][2] - centre[f][k][2]).powi(2))
                .sqrt();
                let speed = if g == f { 0.0 } else { d * fps };
                lowest[f][k] < p.contact_height_m && speed < p.contact_speed_mps
            })
        })
        .collect()
}

/// Precision, recall and F1 of predicted against reference boolean labels.
pub fn prf(pred: &[[bool; 2]], reference: &[[bool; 2]]) -> (f64, f64, f64) {
    let (mut tp, mut fp, mut fneg) = (0.0, 0.0, 0.0);
    for (a, b) in pred.iter().zip(reference) {
        for k in 0..2 {
            match (a[k], b[k]) {
                (true, true) => tp += 1.0,
                (true, false) => fp += 1.0,
                (false, true) => fneg += 1.0,
                _ => {}
            }
        }
    }
    let precision = if tp + fp > 0.0 { tp / (tp + fp) } else { 1.0 };
    let recall = if tp + fneg > 0.0 { tp / (tp + fneg) } else { 1.0 };
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    (precision, recall, f1)
}

/// Precision, recall and F1 of per-frame contact sets against one reference set, summed over
/// the frames (a frame touching nothing adds the whole reference to the misses).
pub fn set_prf(
    frames: &[std::collections::BTreeSet<u32>],
    reference: &std::collections::BTreeSet<u32>,
) -> (f64, f64, f64) {
    let (mut tp, mut fp, mut fneg) = (0usize, 0usize, 0usize);
    for touching in frames {
        tp += touching.intersection(reference).count();
        fp += touching.difference(reference).count();
        fneg += reference.difference(touching).count();
    }
    let precision = if tp + fp > 0 { tp as f64 / (tp + fp) as f64 } else { 0.0 };
    let recall = tp as f64 / (tp + fneg).max(1) as f64;
    let f1 = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    (precision, recall, f1)
}

impl Stage for PenFilter {
    type Params = PenFilterParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "pen_filter",
            code_version: "4",
            shape: Shape::Map,
            description: "penetration, contact and motion-quality metrics over every frame; rejects sequences over the thresholds",
            inputs: vec![
                Slot { name: "sequences", accepts: "sequence", description: "sequences to filter (walk, transition, held grasp)" },
                Slot { name: "clips", accepts: "walk_clip", description: "their source clips (reference floor contacts)" },
                Slot { name: "placements", accepts: "placement", description: "object poses" },
                Slot { name: "scenes", accepts: "scene", description: "scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
            ],
            output: "sequence",
            metrics: vec![
                Metric::new("walk_scene_penetration_mean_pct", MetricType::F64, "%", "walk: body vertices in occupied voxels, mean over its frames"),
                Metric::new("walk_scene_penetration_max_pct", MetricType::F64, "%", "walk: body vertices in occupied voxels, worst frame "),
                Metric::new("transition_scene_penetration_mean_pct", MetricType::F64, "%", "transition: body vertices in occupied voxels, mean over its frames"),
                Metric::new("transition_scene_penetration_max_pct", MetricType::F64, "%", "transition: body vertices in occupied voxels, worst frame "),
                Metric::new("held_scene_penetration_mean_pct", MetricType::F64, "%", "held grasp: body vertices in occupied voxels, mean over its frames"),
                Metric::new("held_scene_penetration_max_pct", MetricType::F64, "%", "held grasp: body vertices in occupied voxels, worst frame "),
                Metric::new("transition_object_penetration_hand_mean_pct", MetricType::F64, "%", "transition: grasping hand's vertices inside the object, mean over its frames"),
                Metric::new("transition_object_penetration_hand_max_pct", MetricType::F64, "%", "transition: grasping hand's vertices inside the object, worst frame "),
                Metric::new("held_object_penetration_hand_mean_pct", MetricType::F64, "%", "held grasp: grasping hand's vertices inside the object, mean over its frames"),
                Metric::new("held_object_penetration_hand_max_pct", MetricType::F64, "%", "held grasp: grasping hand's vertices inside the object, worst frame "),
                Metric::new("object_penetration_depth_max_cm", MetricType::F64, "cm", "deepest body vertex inside the object over the sequence"),
                Metric::new("scene_penetration_depth_max_cm", MetricType::F64, "cm", "largest distance from a body vertex in an occupied voxel to the nearest occupying surface (no threshold)"),
                Metric::new("floor_penetration_max_cm", MetricType::F64, "cm", "deepest foot vertex below the floor"),
                Metric::new("foot_skate_max_cm", MetricType::F64, "cm", "transition and held grasp: largest mean horizontal travel between two frames of the foot vertices within contact_height_m of the floor in both"),
                Metric::new("foot_skate_max_frame", MetricType::I64, "", "the frame of foot_skate_max_cm"),
                Metric::new("walk_foot_skate_max_cm", MetricType::F64, "cm", "the same over the walk: the source clip's own skating (no threshold by default)"),
                Metric::new("root_step_max_m", MetricType::F64, "m", "largest root step between frames"),
                Metric::new("scene_penetration_pct", MetricType::F64, "%", "thesis table 4.3: body vertices in occupied voxels, mean over all frames"),
                Metric::new("scene_penetration_max_pct", MetricType::F64, "%", "the same, worst frame of the whole sequence"),
                Metric::new("object_penetration_pct", MetricType::F64, "%", "thesis table 4.3: body vertices inside the object, mean over all frames"),
                Metric::new("floor_penetration_pct", MetricType::F64, "%", "thesis table 4.3: foot vertices below the floor by more than floor_tolerance_m, all frames"),
                Metric::new("floor_contact_precision", MetricType::F64, "", "foot contacts against the source clip's own (no threshold)"),
                Metric::new("floor_contact_recall", MetricType::F64, "", "foot contacts against the source clip's own (no threshold)"),
                Metric::new("floor_contact_f1", MetricType::F64, "", "thesis table 4.3: foot contacts against the source clip's own (no threshold)"),
                Metric::new("object_contact_precision", MetricType::F64, "", "body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("object_contact_recall", MetricType::F64, "", "body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("object_contact_f1", MetricType::F64, "", "thesis table 4.3: body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("foot_skate_cm", MetricType::F64, "cm", "thesis table 4.3: mean horizontal foot travel per frame in contact (low and slower than contact_speed_mps)"),
                Metric::new("jerk", MetricType::F64, "m/s^3", "mean norm of the third difference of the body joints"),
                Metric::new("max_root_step_m", MetricType::F64, "m", "largest root step between frames (as root_step_max_m)"),
                Metric::new("frames", MetricType::I64, "", "frames"),
                Metric::new("end_distance_m", MetricType::F64, "m", "from walk_align: last-frame pelvis to object, xy"),
                Metric::new("facing_deg", MetricType::F64, "deg", "from walk_align: last-frame heading to object angle"),
                Metric::new("fingertip_contacts", MetricType::I64, "", "from grasp: fingers with a tip within 5 mm of the object at the grasp frame"),
                Metric::new("palm_contact", MetricType::Bool, "", "from grasp: a palm vertex within 5 mm of the object at the grasp frame"),
                Metric::new("hand", MetricType::Str, "", "from grasp: the grasping hand"),
                Metric::new("walk_frames", MetricType::I64, "", "from infill: frames of the walk segment"),
                Metric::new("transition_frames", MetricType::I64, "", "from infill: frames of the transition segment"),
                Metric::new("hold_frames", MetricType::I64, "", "from infill: frames of the held grasp segment"),
            ],
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &PenFilterParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let mut tasks = Vec::new();
        for s in view.upstream("sequences")? {
            let k = SequenceKey::parse(&s.key)?;
            tasks.push(
                TaskSpec::new(s.key.clone())
                    .item("sequences", &s.key)
                    .item("clips", &k.clip)
                    .item("placements", &k.placement)
                    .item("scenes", &k.scene)
                    .item("objects", &k.object)
                    .file("body", &p.model_file),
            );
        }
        Ok(tasks)
    }
    fn run(&self, p: &PenFilterParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let seq_item = task.one("sequences")?;
        let motion = Motion::from_parquet(seq_item.part("motion.parquet")?)?;
        let source = Motion::from_parquet(task.one("clips")?.part("motion.parquet")?)?;
        let pl = PlacementRow::from_parquet(task.one("placements")?.part("placement.parquet")?)?;
        let scene_item = task.one("scenes")?;
        let scene = prepared_scene(scene_item)?;
        let obj_item = task.one("objects")?;
        // The object on its resting pose (tilted about its origin): the frame `to_object` maps to.
        let object = OBJECTS.get_or_try(&format!("{}/{:?}", obj_item.digest, pl.tilt), || -> anyhow::Result<_> {
            let mut mesh = geom::gltf_io::read_gltf_bytes(obj_item.part("object.glb")?, &obj_item.key)?;
            mesh.positions = pl.tilted(&mesh.positions);
            let sdf = geom::spatial::SignedDistance::new(&mesh.positions, &mesh.triangles);
            let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
            Ok((sdf, lo, hi))
        })?;
        let model = body_model(task, &p.model_file)?;
        let parts = body_parts(task, &p.model_file)?;
        let feet = [&parts.left_foot, &parts.right_foot];
        let posed = motion.pose(&model)?.1;
        let (n, nv) = (motion.frames(), model.num_vertices());
        let (sy, cy) = pl.yaw.sin_cos();
        let to_object = |v: [f32; 3]| {
            let (x, y, z) = (v[0] - pl.translation[0], v[1] - pl.translation[1], v[2] - pl.translation[2]);
            [cy * x + sy * y, -sy * x + cy * y, z]
        };
        let count = |k: &str| match seq_item.metrics.get(k) {
            Some(pipeline::MetricValue::I64(v)) => usize::try_from(*v).ok(),
            _ => None,
        };
        let counts = match (count("walk_frames"), count("transition_frames"), count("hold_frames")) {
            (Some(w), Some(t), Some(h)) => Some((w, t, h)),
            _ => None,
        };
        let segments = Segments::new(n, counts);
        // The grasping hand: the one of the grasp's intended contacts (both hands, the larger
        // share, without a grasp).
        let contact_hand = match seq_item.parts.get("contacts.parquet") {
            Some(bytes) => read_contact_hand(bytes)?,
            None => None,
        };
        let hands: Vec<&[u32]> = match contact_hand.as_deref() {
            Some("left") => vec![&parts.left_hand],
            Some("right") => vec![&parts.right_hand],
            _ => vec![&parts.left_hand, &parts.right_hand],
        };
        let scene_surface = SCENE_SURFACES.get_or_try(&scene_item.digest, || -> anyhow::Result<_> {
            let tris = occupying_triangles(&scene.mesh, &GridSettings::default().free_labels);
            Ok((!tris.is_empty()).then(|| geom::spatial::SignedDistance::new(&scene.mesh.positions, &tris)))
        })?;
        let occupied = |q: [f32; 3]| scene.occupied(q);
        let floor = |x: f32, y: f32| scene.floor.at(x, y);
        let vertex = |f: usize, v: usize| [0, 1, 2].map(|c| posed.vertices[[f, v, c]]);
        let joint = |f: usize, j: usize| [0, 1, 2].map(|c| posed.joints[[f, j, c]]);
        let posed_view = Posed {
            frames: n,
            vertices: nv,
            vertex: &vertex,
            transl: &motion.transl,
            fps: motion.fps,
            joints: 22,
            joint: &joint,
        };
        let mut measured: Option<Measures> = None;
        for hand in hands {
            let world = World {
                occupied: &occupied,
                floor: &floor,
                scene_surface: scene_surface.as_ref().as_ref(),
                object: &object.0,
                object_bounds: (object.1, object.2),
                to_object: &to_object,
                feet: [&parts.left_foot, &parts.right_foot],
                hand,
            };
            let m = measure(&posed_view, &world, &segments, p.contact_height_m, p.floor_tolerance_m);
            let worse = |a: &Measures, b: &Measures| {
                b.held_hand_in_object.max.max(b.transition_hand_in_object.max)
                    > a.held_hand_in_object.max.max(a.transition_hand_in_object.max)
            };
            measured = match measured {
                Some(prev) if !worse(&prev, &m) => Some(prev),
                _ => Some(m),
            };
        }
        let m = measured.expect("at least one hand");
        let lowest = &m.foot_lowest;
        let centre = &m.foot_centre;
        let scene_sum: f64 = m.scene_share.iter().sum();
        let scene_max = m.scene_share.iter().copied().fold(0.0, f64::max);
        let obj_sum: f64 = m.object_share.iter().sum();
        let (foot_below, foot_total) = (m.feet_below, m.feet_total);
        // The reference: the source clip's own contacts (floor at z = 0 of its frame), from its
        // feet alone (only they are posed: the full pass's bits).
        anyhow::ensure!(source.frames() > 0, "the source clip has no frames");
        let foot_ids: Vec<usize> = feet.iter().flat_map(|f| f.iter().map(|&v| v as usize)).collect();
        let src_feet: Vec<Vec<glam::DVec3>> =
            source.pose_subset(&model, &foot_ids)?.1.into_iter().map(|(v, _)| v).collect();
        let mut src_lowest = vec![[0f64; 2]; n];
        let mut src_centre = vec![[[0f64; 3]; 2]; n];
        // Past the end of the source clip (transition, held grasp) the reference keeps the
        // clip's last frame.
        for f in 0..n {
            let f_src = f.min(source.frames().saturating_sub(1));
            let mut first = 0;
            for (k, foot) in feet.iter().enumerate() {
                let mut low = f64::INFINITY;
                let mut c = [0f64; 3];
                for q in &src_feet[f_src][first..first + foot.len()] {
                    low = low.min(q[2]);
                    for cc in 0..3 {
                        c[cc] += q[cc] / foot.len().max(1) as f64;
                    }
                }
                src_lowest[f][k] = low;
                src_centre[f][k] = c;
                first += foot.len();
            }
        }
        let pred = contacts(lowest, centre, motion.fps, p);
        let refc = contacts(&src_lowest, &src_centre, source.fps, p);
        let (fp, fr, ff1) = prf(&pred, &refc);
        // Foot skating: horizontal travel of a foot in contact in two consecutive frames.
        let (mut skate, mut skate_n) = (0.0, 0usize);
        for f in 1..n {
            for k in 0..2 {
                if pred[f][k] && pred[f - 1][k] {
                    skate += (centre[f][k][0] - centre[f - 1][k][0]).hypot(centre[f][k][1] - centre[f - 1][k][1]);
                    skate_n += 1;
                }
            }
        }
        let foot_skate_cm = if skate_n > 0 { 100.0 * skate / skate_n as f64 } else { 0.0 };
        let jerk = m.jerk;

        let max_step = m.root_step_max_m;
        // Object contacts over the held grasp frames against the intended ones.
        let intended: Option<std::collections::BTreeSet<u32>> = match seq_item.parts.get("contacts.parquet") {
            Some(bytes) => Some(read_contacts(bytes)?.into_iter().collect()),
            None => None,
        };
        let held = match seq_item.metrics.get("hold_frames") {
            Some(pipeline::MetricValue::I64(h)) => (*h).max(0) as usize,
            _ => 0,
        };
        let object_prf = match &intended {
            Some(reference) if held > 0 && !reference.is_empty() => {
                let touching: Vec<std::collections::BTreeSet<u32>> = (n.saturating_sub(held)..n)
                    .map(|f| {
                        (0..nv)
                            .filter(|&v| {
                                let o = to_object([0, 1, 2].map(|c| posed.vertices[[f, v, c]] as f32));
                                let (lo, hi) = (object.1, object.2);
                                let t = p.object_contact_m as f32;
                                (0..3).all(|k| o[k] >= lo[k] - t && o[k] <= hi[k] + t)
                                    && object.0.distance(o).abs() <= t
                            })
                            .map(|v| v as u32)
                            .collect()
                    })
                    .collect();
                Some(set_prf(&touching, reference))
            }
            _ => None,
        };
        let scene_pen = scene_sum / n.max(1) as f64;
        let obj_pen = obj_sum / n.max(1) as f64;
        let floor_pen = 100.0 * foot_below as f64 / foot_total.max(1) as f64;
        let mut out = Outcome::ok();
        for (name, mm) in [
            ("walk_scene_penetration", m.walk_scene),
            ("transition_scene_penetration", m.transition_scene),
            ("held_scene_penetration", m.held_scene),
            ("transition_object_penetration_hand", m.transition_hand_in_object),
            ("held_object_penetration_hand", m.held_hand_in_object),
        ] {
            if mm.mean.is_finite() {
                out = out.metric(&format!("{name}_mean_pct"), mm.mean).metric(&format!("{name}_max_pct"), mm.max);
            }
        }
        let mut out = out
            .metric("object_penetration_depth_max_cm", m.object_depth_max_cm)
            .metric("scene_penetration_depth_max_cm", m.scene_depth_max_cm)
            .metric("floor_penetration_max_cm", m.floor_depth_max_cm)
            .metric("foot_skate_max_cm", m.foot_skate_max_cm)
            .metric("foot_skate_max_frame", m.foot_skate_max_frame)
            .metric("walk_foot_skate_max_cm", m.walk_foot_skate_max_cm)
            .metric("root_step_max_m", m.root_step_max_m)
            .metric("scene_penetration_pct", scene_pen)
            .metric("scene_penetration_max_pct", scene_max)
            .metric("object_penetration_pct", obj_pen)
            .metric("floor_penetration_pct", floor_pen)
            .metric("floor_contact_precision", fp)
            .metric("floor_contact_recall", fr)
            .metric("floor_contact_f1", ff1)
            .metric("foot_skate_cm", foot_skate_cm)
            .metric("jerk", jerk)
            .metric("max_root_step_m", max_step)
            .metric("frames", n);
        if let Some((op, or, of1)) = object_prf {
            out = out
                .metric("object_contact_precision", op)
                .metric("object_contact_recall", or)
                .metric("object_contact_f1", of1);
        }
        for k in [
            "end_distance_m",
            "facing_deg",
            "fingertip_contacts",
            "palm_contact",
            "hand",
            "walk_frames",
            "transition_frames",
            "hold_frames",
        ] {
            if let Some(v) = seq_item.metrics.get(k) {
                out.metrics.insert(k.to_string(), v.clone());
            }
        }
        let failing = m.failing(&p.thresholds(), motion.fps);
        if !failing.is_empty() {
            out.rejected = Some(failing.join(", "));
            return Ok(out);
        }
        Ok(out.part("motion.parquet", seq_item.part("motion.parquet")?.to_vec()))
    }
}

static OBJECTS: DigestCache<(geom::spatial::SignedDistance, [f32; 3], [f32; 3])> = DigestCache::new(16);
/// Per scene: the exact signed distance of its occupying geometry (scene depths).
static SCENE_SURFACES: DigestCache<Option<geom::spatial::SignedDistance>> = DigestCache::new(4);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_recall_f1() {
        let pred = [[true, false], [true, true], [false, false]];
        let refc = [[true, true], [false, true], [false, false]];
        let (p, r, f) = prf(&pred, &refc);
        assert!((p - 2.0 / 3.0).abs() < 1e-12 && (r - 2.0 / 3.0).abs() < 1e-12 && (f - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(prf(&[[false, false]], &[[false, false]]), (1.0, 1.0, 1.0));
    }

    #[test]
    fn object_contacts_against_the_intended_set() {
        let set = |v: &[u32]| v.iter().copied().collect::<std::collections::BTreeSet<u32>>();
        let reference = set(&[1, 2, 3, 4]);
        // Frame 1: 3 of 4 intended, 1 extra; frame 2: all 4.
        let (p, r, f) = set_prf(&[set(&[1, 2, 3, 9]), set(&[1, 2, 3, 4])], &reference);
        assert!((p - 7.0 / 8.0).abs() < 1e-12 && (r - 7.0 / 8.0).abs() < 1e-12 && (f - 7.0 / 8.0).abs() < 1e-12);
        // Touching nothing: no precision, no recall.
        assert_eq!(set_prf(&[set(&[])], &reference), (0.0, 0.0, 0.0));
    }

    #[test]
    fn contact_needs_low_and_slow() {
        let p = PenFilterParams::default();
        let lowest = vec![[0.01, 0.2]; 3];
        let still = vec![[[0.0; 3], [0.0; 3]]; 3];
        assert_eq!(contacts(&lowest, &still, 30.0, &p), vec![[true, false]; 3]);
        let moving: Vec<[[f64; 3]; 2]> = (0..3).map(|f| [[f as f64 * 0.05, 0.0, 0.0], [0.0; 3]]).collect();
        assert_eq!(contacts(&lowest, &moving, 30.0, &p)[0], [false, false], "1.5 m/s is not a contact");
    }
}
