//! The `infill` stage kind (map, one task per sequence): the aligned walk, then
//! `transition_frames` infilled frames, then the grasp pose held for `hold_frames` frames.
//!
//! Inputs: slot `sequences` (type `grasp`: parts `motion.parquet`, the aligned walk;
//! `grasp.parquet`, one row, the whole-body grasp pose with the walk's betas; optionally
//! `pregrasp.parquet`, one row, a waypoint two thirds into the transition (the grasp with the
//! hand retracted along its approach, so the reach comes in along a path checked clear);
//! `contacts.parquet`, passed through), slot `scenes` (the item of the key's first segment:
//! floor height for foot contacts, occupancy for the penetration metric), the dataset input
//! `body` (`model_file`) and, for `backend = "onnx"`, the dataset input `infill_model` with
//! the denoiser at the path `model` inside it (a dataset input, so that the model's content
//! is part of every task's action key and a new model reruns the stage).
//!
//! Metrics over the transition (the steps from the last walk frame to the first held frame,
//! the frames between them, every jerk window touching them), defined as `pen_filter`
//! defines them: `foot_skate_cm`, `jerk`, `max_root_speed_mps`, `scene_penetration_pct`.

use std::sync::Mutex;

use anyhow::{bail, ensure, Context};
use geom::spatial::SignedDistance;
use items::cache::{body_model, body_parts, prepared_scene, DigestCache};
use items::contacts::read_contact_hand;
use items::grids::{occupying_triangles, GridSettings};
use items::{Motion, PlacementRow, SequenceKey};
use pipeline::{Metric, MetricType, Outcome, PlanView, Registry, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::classical::{infill_classical, lock_feet, BodyContext, ClassicalSettings};
use crate::clear::{clear_transition, ClearBody, ClearReport, ClearSettings, MeshClearance, Side, VoxelSdf};
use crate::diffusion::{infill_diffusion, SamplerSettings};
use crate::metrics::{quality, ContactRule, Spans};
use crate::onnx::OnnxDenoiser;

/// Registers the `infill` stage kind, passing through `end_distance_m` and `facing_deg`.
pub fn register(r: &mut Registry) {
    r.register(Infill::default());
}

/// The dataset input that holds ONNX denoisers.
pub const MODEL_INPUT: &str = "infill_model";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    Classical,
    Onnx,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InfillParams {
    pub backend: Backend,
    /// The denoiser (onnx backend): a path inside the dataset input `infill_model`.
    pub model: String,
    /// Frames between the last walk frame and the first grasp frame.
    pub transition_frames: usize,
    /// Frames the grasp pose is held at the end.
    pub hold_frames: usize,
    /// The SMPL-X model file inside the `body` input.
    pub model_file: String,
    /// Classical backend: foot locking, contacts, steps, root share (flat keys); the onnx
    /// backend's prediction gets the same foot locking and floor guard unless `foot_lock`
    /// is false.
    #[serde(flatten)]
    pub classical: ClassicalSettings,
    /// Onnx backend: `steps`, `train_steps`, `eta` (flat keys).
    #[serde(flatten)]
    pub sampler: SamplerSettings,
    /// Either backend: the clearance pass over the transition (`clear_*` flat keys; see
    /// [`crate::clear`]).
    #[serde(flatten)]
    pub clear: ClearSettings,
}

impl Default for InfillParams {
    fn default() -> Self {
        InfillParams {
            backend: Backend::Classical,
            model: "denoiser.onnx".into(),
            transition_frames: 30,
            hold_frames: 10,
            model_file: "SMPLX_NEUTRAL.npz".into(),
            classical: ClassicalSettings::default(),
            sampler: SamplerSettings::default(),
            clear: ClearSettings::default(),
        }
    }
}

impl InfillParams {
    fn check(&self) -> anyhow::Result<()> {
        let c = &self.classical;
        ensure!(self.transition_frames >= 1, "transition_frames must be at least 1");
        ensure!(self.hold_frames >= 1, "hold_frames must be at least 1 (the sequence ends holding the grasp)");
        ensure!(
            c.contact_height_m > 0.0 && c.contact_speed_mps > 0.0,
            "contact_height_m and contact_speed_mps must be positive"
        );
        ensure!(
            c.release_distance_m > 0.0 && c.max_leg_extension > 0.0 && c.step_height_m >= 0.0,
            "release_distance_m and max_leg_extension must be positive, step_height_m not negative"
        );
        ensure!(c.min_root_share > 0.0 && c.min_root_share <= 1.0, "min_root_share must be in (0, 1]");
        self.clear.check()?;
        if self.backend == Backend::Onnx {
            let s = &self.sampler;
            ensure!(
                s.train_steps >= 1 && (1..=s.train_steps).contains(&s.steps),
                "steps = {} must be between 1 and train_steps = {}",
                s.steps,
                s.train_steps
            );
            ensure!((0.0..=1.0).contains(&s.eta), "eta = {} must be in [0, 1]", s.eta);
            ensure!(
                !self.model.is_empty(),
                "backend = \"onnx\" needs `model`, the denoiser's path inside the `{MODEL_INPUT}` input"
            );
        }
        Ok(())
    }
}

/// The stage kind. Upstream metrics named in `passed` (and not the infill's own) are copied
/// into each outcome; the engine refuses undeclared metrics, so any other is not copied.
pub struct Infill {
    passed: Vec<Metric>,
}

/// The infill's own metrics.
fn own_metrics() -> Vec<Metric> {
    vec![
        Metric::new("walk_frames", MetricType::I64, "", "frames of the aligned walk"),
        Metric::new("transition_frames", MetricType::I64, "", "infilled frames"),
        Metric::new("hold_frames", MetricType::I64, "", "frames holding the grasp pose"),
        Metric::new(
            "foot_skate_cm",
            MetricType::F64,
            "cm",
            "horizontal foot travel per frame while in contact, over the transition",
        ),
        Metric::new(
            "jerk",
            MetricType::F64,
            "m/s^3",
            "mean norm of the third difference of the body joints, over the transition",
        ),
        Metric::new(
            "max_root_speed_mps",
            MetricType::F64,
            "m/s",
            "largest root speed between frames, over the transition",
        ),
        Metric::new(
            "scene_penetration_pct",
            MetricType::F64,
            "%",
            "body vertices in occupied voxels, mean over the transition frames",
        ),
        Metric::new(
            "clear_kept",
            MetricType::Bool,
            "",
            "whether the clearance pass's transition was kept (it lowered the worst frame's score and raised no measure past its threshold)",
        ),
        Metric::new(
            "clear_legs",
            MetricType::Bool,
            "",
            "whether the legs joined the clearance pass (a sampled leg vertex in an occupied voxel as interpolated; the feet held)",
        ),
        Metric::new(
            "clear_torso",
            MetricType::Bool,
            "",
            "whether the spine, neck and head joined the clearance pass (a sampled torso vertex in an occupied voxel as interpolated; the root fixed)",
        ),
        Metric::new("clear_steps", MetricType::I64, "", "clearance pass: Levenberg-Marquardt steps that lowered its cost (the arms' and, where the legs joined, the legs' problem together)"),
        Metric::new(
            "clear_scene_before_pct",
            MetricType::F64,
            "%",
            "transition's worst frame: body vertices in occupied voxels, before the clearance pass",
        ),
        Metric::new("clear_scene_after_pct", MetricType::F64, "%", "the same after the pass (as before when not kept)"),
        Metric::new(
            "clear_hand_before_pct",
            MetricType::F64,
            "%",
            "transition's worst frame: grasping hand's vertices inside the object, before the clearance pass",
        ),
        Metric::new("clear_hand_after_pct", MetricType::F64, "%", "the same after the pass (as before when not kept)"),
        Metric::new(
            "clear_depth_before_cm",
            MetricType::F64,
            "cm",
            "transition: deepest body vertex inside the object, before the clearance pass",
        ),
        Metric::new("clear_depth_after_cm", MetricType::F64, "cm", "the same after the pass (as before when not kept)"),
        Metric::new(
            "waypoint_frame",
            MetricType::I64,
            "",
            "frame of the pre-grasp waypoint within the transition (null: none used)",
        ),
    ]
}

impl Default for Infill {
    /// Passes through what `walk_align` measured (and `grasp` passes on).
    fn default() -> Self {
        Infill::passing(vec![
            Metric::new("end_distance_m", MetricType::F64, "m", "from walk_align: last-frame pelvis to object, xy"),
            Metric::new("facing_deg", MetricType::F64, "deg", "from walk_align: last-frame heading to object angle"),
        ])
    }
}

impl Infill {
    /// The stage passing through `metrics` (e.g. the grasp stage's `info().metrics`); those
    /// named like one of the infill's own are left out.
    pub fn passing(metrics: Vec<Metric>) -> Infill {
        let own = own_metrics();
        let mut passed: Vec<Metric> = Vec::new();
        for x in metrics {
            if !own.iter().any(|o| o.name == x.name) && !passed.iter().any(|p| p.name == x.name) {
                passed.push(x);
            }
        }
        Infill { passed }
    }
}

static DENOISERS: DigestCache<Mutex<OnnxDenoiser>> = DigestCache::new(2);

/// The walk, the transition (unknown) and the held grasp as one motion with its mask.
/// With `pregrasp`, the waypoint goes `waypoint` frames into the transition
/// ([`pregrasp_frame`] when `None`); it is left out when the transition has no room for a gap
/// on both sides of it.
pub fn assemble(
    walk: &Motion,
    grasp: &Motion,
    pregrasp: Option<&Motion>,
    waypoint: Option<usize>,
    transition: usize,
    hold: usize,
) -> anyhow::Result<(Motion, Vec<bool>)> {
    ensure!(walk.frames() >= 1, "the walk has no frames");
    ensure!(grasp.frames() == 1, "grasp.parquet holds {} rows, expected exactly 1 (the grasp pose)", grasp.frames());
    let same_shape = |m: &Motion| m.betas.iter().zip(&walk.betas).all(|(a, b)| a.to_bits() == b.to_bits());
    ensure!(
        same_shape(grasp),
        "the grasp pose's betas differ from the walk's (the grasp must keep the walk's body shape)"
    );
    let mut seq = walk.clone();
    seq.poses.extend(std::iter::repeat_n([0f32; 165], transition));
    seq.transl.extend(std::iter::repeat_n([0f32; 3], transition));
    seq.poses.extend(std::iter::repeat_n(grasp.poses[0], hold));
    seq.transl.extend(std::iter::repeat_n(grasp.transl[0], hold));
    let n = walk.frames();
    let mut known: Vec<bool> = (0..n + transition + hold).map(|i| i < n || i >= n + transition).collect();
    // The pre-grasp waypoint, when there is room for a gap on both sides of it.
    let at = waypoint.or_else(|| pregrasp_frame(transition)).filter(|&a| a >= 1 && a + 1 < transition);
    if let (Some(pre), Some(at)) = (pregrasp, at) {
        ensure!(pre.frames() == 1, "pregrasp.parquet holds {} rows, expected exactly 1", pre.frames());
        ensure!(same_shape(pre), "the pre-grasp pose's betas differ from the walk's");
        seq.poses[n + at] = pre.poses[0];
        seq.transl[n + at] = pre.transl[0];
        known[n + at] = true;
    }
    Ok((seq, known))
}

/// Where in a transition of `transition` frames the pre-grasp waypoint goes by default (two
/// thirds of the way: the reach is slower at its end), `None` when the transition is too short
/// for a gap on both sides.
pub fn pregrasp_frame(transition: usize) -> Option<usize> {
    (transition >= 5).then(|| (2 * transition) / 3)
}

/// The waypoint placements the classical backend tries, in order of preference: two thirds,
/// half, a third of the way, and no waypoint.
pub fn waypoint_options(transition: usize) -> Vec<Option<usize>> {
    let mut v: Vec<Option<usize>> = Vec::new();
    if transition >= 5 {
        for at in [(2 * transition) / 3, transition / 2, transition / 3] {
            if !v.contains(&Some(at)) {
                v.push(Some(at));
            }
        }
    }
    v.push(None);
    v
}

impl Stage for Infill {
    type Params = InfillParams;
    fn info(&self) -> StageInfo {
        let mut metrics = own_metrics();
        metrics.extend(self.passed.iter().cloned());
        StageInfo {
            kind: "infill",
            code_version: "9",
            shape: Shape::Map,
            description: "walk, infilled transition to the grasp pose (classical: Hermite root, eased slerps, foot locking; or diffusion inpainting with an ONNX denoiser), grasp held",
            inputs: vec![
                Slot { name: "sequences", accepts: "grasp", description: "aligned walks with their grasp poses" },
                Slot { name: "scenes", accepts: "scene", description: "their scenes (floor, occupancy)" },
                Slot { name: "placements", accepts: "placement", description: "where each object stands (the clearance pass)" },
                Slot { name: "objects", accepts: "object", description: "the objects' meshes (the clearance pass)" },
            ],
            output: "sequence",
            metrics,
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &InfillParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        p.check()?;
        if p.backend == Backend::Onnx {
            // Both problems are reported before anything runs.
            onnxrt::runtime()?;
            if !view.file_exists(MODEL_INPUT, &p.model) {
                bail!("backend = \"onnx\": the denoiser `{}` is not in the dataset input `{MODEL_INPUT}` (declare `{MODEL_INPUT} = \"FOLDER\"` under [inputs] and set `model` to the file's path inside it)", p.model);
            }
        }
        let mut tasks = Vec::new();
        for s in view.upstream("sequences")? {
            let k = SequenceKey::parse(&s.key)?;
            let mut t = TaskSpec::new(s.key.clone())
                .item("sequences", &s.key)
                .item("scenes", &k.scene)
                .item("placements", &k.placement)
                .item("objects", &k.object)
                .file("body", &p.model_file);
            if p.backend == Backend::Onnx {
                t = t.file(MODEL_INPUT, &p.model);
            }
            tasks.push(t);
        }
        Ok(tasks)
    }
    fn run(&self, p: &InfillParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        p.check()?;
        let item = task.one("sequences")?;
        let walk = Motion::from_parquet(item.part("motion.parquet")?).context("motion.parquet")?;
        let grasp = Motion::from_parquet(item.part("grasp.parquet")?).context("grasp.parquet")?;
        let pregrasp = match item.parts.get("pregrasp.parquet") {
            Some(bytes) => Some(Motion::from_parquet(bytes).context("pregrasp.parquet")?),
            None => None,
        };
        let contacts = item.part("contacts.parquet")?.to_vec();
        // The grasping hand (the clearance pass moves its fingers).
        let contact_hand = read_contact_hand(&contacts)?;
        let upstream = item.metrics.clone();
        let scene_item = task.one("scenes")?;
        let scene = prepared_scene(scene_item)?;
        let scene_digest = scene_item.digest.clone();
        let model = body_model(task, &p.model_file)?;
        let parts = body_parts(task, &p.model_file)?;
        let betas: Vec<f64> = walk.betas.iter().map(|&b| b as f64).collect();
        let shaped = model.shape(&betas, &[])?;
        let floor = |x: f64, y: f64| scene.floor.at(x as f32, y as f32).unwrap_or(0.0) as f64;
        let n = walk.frames();
        let spans = Spans::transition(n - 1, n + p.transition_frames, n + p.transition_frames + p.hold_frames);
        let occupied = |q: [f32; 3]| scene.occupied(q);
        let rule = ContactRule { height_m: p.classical.contact_height_m, speed_mps: p.classical.contact_speed_mps };
        // The classical backend tries the waypoint at a few places (and none) and keeps the
        // transition that penetrates the scene least: interpolation in joint space knows
        // nothing of furniture, the metric does. The onnx backend uses the default place.
        let options = match (&pregrasp, p.backend) {
            (Some(_), Backend::Classical) => waypoint_options(p.transition_frames),
            (Some(_), Backend::Onnx) => vec![pregrasp_frame(p.transition_frames)],
            (None, _) => vec![None],
        };
        let feet = [parts.left_foot.as_slice(), parts.right_foot.as_slice()];
        let quality_of = |m: &Motion| quality(m, &spans, &model, &shaped, feet, &floor, Some(&occupied), rule);
        let mut best: Option<(Motion, crate::metrics::Quality, Option<usize>, Vec<bool>)> = None;
        let soles =
            [sole_or_foot(&parts.left_sole, &parts.left_foot), sole_or_foot(&parts.right_sole, &parts.right_foot)];
        let ctx = BodyContext { model: &model, shaped: &shaped, soles, floor: &floor };
        for at in options {
            let (seq, known) = assemble(
                &walk,
                &grasp,
                pregrasp.as_ref().filter(|_| at.is_some()),
                at,
                p.transition_frames,
                p.hold_frames,
            )?;
            let out = match p.backend {
                Backend::Classical => infill_classical(&seq, &known, Some(&ctx), &p.classical)?.0,
                Backend::Onnx => {
                    let digest = task.file_digest(MODEL_INPUT, &p.model)?.to_string();
                    let bytes = task.file(MODEL_INPUT, &p.model)?;
                    let den = DENOISERS.get_or_try(&digest, || {
                        OnnxDenoiser::from_bytes(bytes, &format!("{MODEL_INPUT}:{}", p.model)).map(Mutex::new)
                    })?;
                    let mut den = den
                        .lock()
                        .map_err(|_| anyhow::anyhow!("the denoiser of `{}` is unusable after a failed run", p.model))?;
                    let filled = infill_diffusion(&seq, &known, &mut *den, &p.sampler, &mut task.rng)?;
                    drop(den);
                    // The model's prediction knows nothing of the floor: its feet are locked and
                    // kept above the floor as the classical backend's are (`foot_lock = false`
                    // keeps the prediction as it is).
                    if p.classical.foot_lock {
                        lock_feet(&filled, &known, &ctx, &p.classical)?.0
                    } else {
                        filled
                    }
                }
            };
            let q = quality_of(&out)?;
            if best.as_ref().is_none_or(|b| q.scene_penetration_pct < b.1.scene_penetration_pct - 1e-9) {
                // The waypoint, where assemble placed one (it leaves it out without room).
                let used = at.filter(|&a| known.get(n + a) == Some(&true));
                best = Some((out, q, used, known));
            }
        }
        let (out, q, waypoint, known) = best.expect("at least one option");
        // The clearance pass over the transition (frames n .. n + transition_frames).
        let (out, q, clear) = if p.clear.clear_transition {
            let pl = PlacementRow::from_parquet(task.one("placements")?.part("placement.parquet")?)
                .context("placement.parquet")?;
            let obj_item = task.one("objects")?;
            let placement_digest = task.one("placements")?.digest.clone();
            let object = PLACED
                .get_or_try(&format!("{}/{}", obj_item.digest, placement_digest), || placed_object(obj_item, &pl))?;
            let scene_surface = SCENE_SURFACES.get_or_try(&scene_digest, || -> anyhow::Result<_> {
                let tris = occupying_triangles(&scene.mesh, &GridSettings::default().free_labels);
                Ok((!tris.is_empty()).then(|| SignedDistance::new(&scene.mesh.positions, &tris)))
            })?;
            let hand = match contact_hand.as_deref() {
                Some("left") => Some((parts.left_hand.as_slice(), Side::Left)),
                Some("right") => Some((parts.right_hand.as_slice(), Side::Right)),
                _ => None,
            };
            let body = ClearBody {
                model: &model,
                shaped: &shaped,
                hand,
                hands: [parts.left_hand.as_slice(), parts.right_hand.as_slice()],
                soles,
            };
            // The occupancy grid's signed distance over a window about the object: 1.3 m each
            // way in x and y (farther than an arm reaches from a walk that ended in reach), all
            // heights.
            let grid = GRIDS.get_or_try(&format!("{scene_digest}/{}", placement_digest), || -> anyhow::Result<_> {
                let g = &scene.meta.occupancy;
                let ix = |a: usize, x: f32| ((x - g.min[a]) / g.spacing).floor().max(0.0) as usize;
                let t = pl.translation;
                let lo = [ix(0, t[0] - 1.3), ix(1, t[1] - 1.3), 0];
                let hi = [ix(0, t[0] + 1.3) + 1, ix(1, t[1] + 1.3) + 1, g.dims[2]];
                let occupied = |i: usize, j: usize, k: usize| scene.occupancy[(k * g.dims[1] + j) * g.dims[0] + i] != 0;
                Ok(VoxelSdf::new(&occupied, g.min, g.spacing, g.dims, lo, hi))
            })?;
            let geo = MeshClearance {
                grid: Some(&grid),
                scene: scene_surface.as_ref().as_ref(),
                occupied: &occupied,
                object: Some((&object.0, object.1, object.2)),
                reach_m: 0.05,
            };
            let (cleared, report) = clear_transition(&out, &known, n..n + p.transition_frames, &body, &geo, &p.clear)?;
            if report.kept {
                let q = quality_of(&cleared)?;
                (cleared, q, Some(report))
            } else {
                (out, q, Some(report))
            }
        } else {
            (out, q, None)
        };
        let mut outcome = Outcome::ok()
            .metric("walk_frames", n)
            .metric("transition_frames", p.transition_frames)
            .metric("hold_frames", p.hold_frames)
            .metric("foot_skate_cm", q.foot_skate_cm)
            .metric("jerk", q.jerk)
            .metric("max_root_speed_mps", q.max_root_speed_mps)
            .metric("scene_penetration_pct", q.scene_penetration_pct);
        if let Some(at) = waypoint {
            outcome = outcome.metric("waypoint_frame", at);
        }
        if let Some(r) = clear {
            outcome = clear_metrics(outcome, &r);
        }
        for metric in &self.passed {
            if let Some(v) = upstream.get(metric.name) {
                outcome.metrics.insert(metric.name.to_string(), v.clone());
            }
        }
        Ok(outcome.part("motion.parquet", out.to_parquet()?).part("contacts.parquet", contacts))
    }
}

/// The clearance pass's figures as metrics.
fn clear_metrics(outcome: Outcome, r: &ClearReport) -> Outcome {
    outcome
        .metric("clear_kept", r.kept)
        .metric("clear_steps", r.steps)
        .metric("clear_legs", r.legs)
        .metric("clear_torso", r.torso)
        .metric("clear_scene_before_pct", r.before.scene_max_pct)
        .metric("clear_scene_after_pct", r.after.scene_max_pct)
        .metric("clear_hand_before_pct", r.before.hand_max_pct)
        .metric("clear_hand_after_pct", r.after.hand_max_pct)
        .metric("clear_depth_before_cm", r.before.depth_max_cm)
        .metric("clear_depth_after_cm", r.after.depth_max_cm)
}

/// The object's mesh placed in the scene (`Rz(yaw) · tilt · p + translation`): its signed
/// distance and bounding box.
fn placed_object(item: &pipeline::ItemData, pl: &PlacementRow) -> anyhow::Result<(SignedDistance, [f32; 3], [f32; 3])> {
    let mesh = geom::gltf_io::read_gltf_bytes(item.part("object.glb")?, &item.key)?;
    let r = pl.rotation();
    let t = glam::DVec3::from(pl.translation.map(f64::from));
    let world: Vec<[f32; 3]> =
        mesh.positions.iter().map(|p| (r * glam::DVec3::from(p.map(f64::from)) + t).as_vec3().to_array()).collect();
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in &world {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    ensure!(!mesh.triangles.is_empty() && lo[0].is_finite(), "{}: the object mesh is empty or not finite", item.key);
    Ok((SignedDistance::new(&world, &mesh.triangles), lo, hi))
}

static GRIDS: DigestCache<VoxelSdf> = DigestCache::new(4);
static PLACED: DigestCache<(SignedDistance, [f32; 3], [f32; 3])> = DigestCache::new(8);
static SCENE_SURFACES: DigestCache<Option<SignedDistance>> = DigestCache::new(4);

/// The sole vertices, or the whole foot for a model whose soles came out empty.
fn sole_or_foot<'a>(sole: &'a [u32], foot: &'a [u32]) -> &'a [u32] {
    if sole.is_empty() {
        foot
    } else {
        sole
    }
}

#[cfg(test)]
mod waypoint_tests {
    use super::*;

    fn motion(frames: usize, x0: f32) -> Motion {
        let poses = (0..frames).map(|i| std::array::from_fn(|k| 0.01 * ((i * 7 + k) % 11) as f32)).collect();
        let transl = (0..frames).map(|i| [x0 + 0.03 * i as f32, 0.1, 0.9]).collect();
        Motion { fps: 30.0, poses, transl, betas: [0.0; items::motion::BETAS] }
    }

    #[test]
    fn the_pregrasp_waypoint_is_a_known_frame_kept_exactly() {
        let walk = motion(12, 0.0);
        let grasp = motion(1, 1.0);
        let mut pre = motion(1, 0.8);
        pre.poses[0][5] = 0.321;
        let (seq, known) = assemble(&walk, &grasp, Some(&pre), None, 30, 10).unwrap();
        let at = 12 + pregrasp_frame(30).unwrap();
        assert_eq!(at, 32);
        assert!(known[at] && !known[at - 1] && !known[at + 1]);
        assert_eq!(known.iter().filter(|k| **k).count(), 12 + 1 + 10);
        let (out, _) = infill_classical(&seq, &known, None, &ClassicalSettings::default()).unwrap();
        assert_eq!(out.poses[at], pre.poses[0]);
        assert_eq!(out.transl[at], pre.transl[0]);
        assert_eq!(out.poses[..12], walk.poses[..]);
        assert_eq!(out.poses[out.frames() - 1], grasp.poses[0]);
        // Without room for two gaps the waypoint is left out.
        let (_, short) = assemble(&walk, &grasp, Some(&pre), None, 3, 2).unwrap();
        let (_, moved) = assemble(&walk, &grasp, Some(&pre), Some(10), 30, 10).unwrap();
        assert!(moved[12 + 10] && !moved[at]);
        assert_eq!(waypoint_options(30), vec![Some(20), Some(15), Some(10), None]);
        assert_eq!(short.iter().filter(|k| **k).count(), 12 + 2);
        // A waypoint of another body shape is refused.
        let mut other = pre.clone();
        other.betas[0] = 1.0;
        assert!(assemble(&walk, &grasp, Some(&other), None, 30, 10).is_err());
    }
}
