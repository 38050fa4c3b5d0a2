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
use items::contacts::read_contacts;
use items::{Motion, PlacementRow, SequenceKey};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PenFilterParams {
    pub model_file: String,
    pub max_scene_penetration_pct: f64,
    pub max_object_penetration_pct: f64,
    pub max_floor_penetration_pct: f64,
    pub max_foot_skate_cm: f64,
    pub max_root_step_m: f64,
    pub max_jerk: f64,
    pub floor_tolerance_m: f64,
    pub contact_height_m: f64,
    pub contact_speed_mps: f64,
    pub object_contact_m: f64,
}

impl Default for PenFilterParams {
    fn default() -> Self {
        PenFilterParams {
            model_file: "SMPLX_NEUTRAL.npz".into(),
            max_scene_penetration_pct: 3.0,
            max_object_penetration_pct: 1.5,
            max_floor_penetration_pct: 1.0,
            max_foot_skate_cm: 2.0,
            max_root_step_m: 0.5,
            max_jerk: 500.0,
            floor_tolerance_m: 0.01,
            contact_height_m: 0.03,
            contact_speed_mps: 0.25,
            object_contact_m: 0.005,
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
            code_version: "2",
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
                Metric::new("scene_penetration_pct", MetricType::F64, "%", "body vertices in occupied voxels, mean over frames"),
                Metric::new("scene_penetration_max_pct", MetricType::F64, "%", "the same, worst frame"),
                Metric::new("object_penetration_pct", MetricType::F64, "%", "body vertices inside the object, mean over frames"),
                Metric::new("floor_penetration_pct", MetricType::F64, "%", "foot vertices below the floor by more than the tolerance, all frames"),
                Metric::new("floor_contact_precision", MetricType::F64, "", "foot contacts against the source clip's"),
                Metric::new("floor_contact_recall", MetricType::F64, "", "foot contacts against the source clip's"),
                Metric::new("floor_contact_f1", MetricType::F64, "", "foot contacts against the source clip's"),
                Metric::new("object_contact_precision", MetricType::F64, "", "body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("object_contact_recall", MetricType::F64, "", "body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("object_contact_f1", MetricType::F64, "", "body-object contacts over the held grasp frames against the grasp's intended contacts"),
                Metric::new("foot_skate_cm", MetricType::F64, "cm", "horizontal foot travel per frame while in contact"),
                Metric::new("jerk", MetricType::F64, "m/s^3", "mean norm of the third difference of the body joints"),
                Metric::new("max_root_step_m", MetricType::F64, "m", "largest root step between frames"),
                Metric::new("frames", MetricType::I64, "", "frames"),
                Metric::new("end_distance_m", MetricType::F64, "m", "from walk_align: last-frame pelvis to object, xy"),
                Metric::new("facing_deg", MetricType::F64, "deg", "from walk_align: last-frame heading to object angle"),
                Metric::new("fingertip_contacts", MetricType::I64, "", "from grasp: fingers with a tip within 5 mm of the object at the grasp frame"),
                Metric::new("palm_contact", MetricType::Bool, "", "from grasp: a palm vertex within 5 mm of the object at the grasp frame"),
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
        let object = OBJECTS.get_or_try(&obj_item.digest, || -> anyhow::Result<_> {
            let mesh = geom::gltf_io::read_gltf_bytes(obj_item.part("object.glb")?, &obj_item.key)?;
            let sdf = geom::spatial::SignedDistance::new(&mesh.positions, &mesh.triangles);
            let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
            Ok((sdf, lo, hi))
        })?;
        let model = body_model(task, &p.model_file)?;
        let parts = body_parts(task, &p.model_file)?;
        let feet = [&parts.left_foot, &parts.right_foot];
        let posed = motion.pose(&model)?.1;
        let src = source.pose(&model)?.1;
        let (n, nv) = (motion.frames(), model.num_vertices());
        let (sy, cy) = pl.yaw.sin_cos();
        let to_object = |v: [f32; 3]| {
            let (x, y, z) = (v[0] - pl.translation[0], v[1] - pl.translation[1], v[2] - pl.translation[2]);
            [cy * x + sy * y, -sy * x + cy * y, z]
        };
        let (mut scene_sum, mut scene_max, mut obj_sum) = (0.0f64, 0.0f64, 0.0f64);
        let (mut foot_below, mut foot_total) = (0usize, 0usize);
        let mut lowest = vec![[0f64; 2]; n];
        let mut centre = vec![[[0f64; 3]; 2]; n];
        for f in 0..n {
            let mut inside_scene = 0usize;
            let mut inside_obj = 0usize;
            for v in 0..nv {
                let q = [0, 1, 2].map(|c| posed.vertices[[f, v, c]] as f32);
                if scene.occupied(q) {
                    inside_scene += 1;
                }
                let o = to_object(q);
                let (lo, hi) = (object.1, object.2);
                if (0..3).all(|k| o[k] >= lo[k] - 1e-3 && o[k] <= hi[k] + 1e-3) && object.0.distance(o) < 0.0 {
                    inside_obj += 1;
                }
            }
            let s = 100.0 * inside_scene as f64 / nv as f64;
            scene_sum += s;
            scene_max = scene_max.max(s);
            obj_sum += 100.0 * inside_obj as f64 / nv as f64;
            for (k, foot) in feet.iter().enumerate() {
                let mut low = f64::INFINITY;
                let mut c = [0f64; 3];
                for &v in foot.iter() {
                    let q = [0, 1, 2].map(|cc| posed.vertices[[f, v as usize, cc]]);
                    let floor = scene.floor.at(q[0] as f32, q[1] as f32).unwrap_or(0.0) as f64;
                    foot_total += 1;
                    if q[2] < floor - p.floor_tolerance_m {
                        foot_below += 1;
                    }
                    low = low.min(q[2] - floor);
                    for cc in 0..3 {
                        c[cc] += q[cc] / foot.len().max(1) as f64;
                    }
                }
                lowest[f][k] = low;
                centre[f][k] = c;
            }
        }
        // The reference: the source clip's own contacts (floor at z = 0 of its frame).
        let mut src_lowest = vec![[0f64; 2]; n];
        let mut src_centre = vec![[[0f64; 3]; 2]; n];
        // Past the end of the source clip (transition, held grasp) the reference keeps the
        // clip's last frame.
        for f in 0..n {
            let f_src = f.min(source.frames().saturating_sub(1));
            for (k, foot) in feet.iter().enumerate() {
                let mut low = f64::INFINITY;
                let mut c = [0f64; 3];
                for &v in foot.iter() {
                    let q = [0, 1, 2].map(|cc| src.vertices[[f_src, v as usize, cc]]);
                    low = low.min(q[2]);
                    for cc in 0..3 {
                        c[cc] += q[cc] / foot.len().max(1) as f64;
                    }
                }
                src_lowest[f][k] = low;
                src_centre[f][k] = c;
            }
        }
        let pred = contacts(&lowest, &centre, motion.fps, p);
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
        let mut jerk = 0.0;
        let mut jerk_n = 0usize;
        for f in 3..n {
            for j in 0..22 {
                let d = [0, 1, 2].map(|c| {
                    posed.joints[[f, j, c]] - 3.0 * posed.joints[[f - 1, j, c]] + 3.0 * posed.joints[[f - 2, j, c]]
                        - posed.joints[[f - 3, j, c]]
                });
                jerk += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * motion.fps.powi(3);
                jerk_n += 1;
            }
        }
        let jerk = if jerk_n > 0 { jerk / jerk_n as f64 } else { 0.0 };
        let max_step = motion
            .transl
            .windows(2)
            .map(|w| (0..3).map(|c| ((w[1][c] - w[0][c]) as f64).powi(2)).sum::<f64>().sqrt())
            .fold(0.0, f64::max);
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
        let mut out = Outcome::ok()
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
        for k in ["end_distance_m", "facing_deg", "fingertip_contacts", "palm_contact"] {
            if let Some(v) = seq_item.metrics.get(k) {
                out.metrics.insert(k.to_string(), v.clone());
            }
        }
        let checks = [
            ("scene_penetration_pct", scene_pen, p.max_scene_penetration_pct),
            ("object_penetration_pct", obj_pen, p.max_object_penetration_pct),
            ("floor_penetration_pct", floor_pen, p.max_floor_penetration_pct),
            ("foot_skate_cm", foot_skate_cm, p.max_foot_skate_cm),
            ("max_root_step_m", max_step, p.max_root_step_m),
            ("jerk", jerk, p.max_jerk),
        ];
        let failing: Vec<String> =
            checks.iter().filter(|(_, v, t)| v > t).map(|(name, v, t)| format!("{name} = {v:.4} > {t}")).collect();
        if !failing.is_empty() {
            out.rejected = Some(failing.join(", "));
            return Ok(out);
        }
        Ok(out.part("motion.parquet", seq_item.part("motion.parquet")?.to_vec()))
    }
}

static OBJECTS: DigestCache<(geom::spatial::SignedDistance, [f32; 3], [f32; 3])> = DigestCache::new(16);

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
