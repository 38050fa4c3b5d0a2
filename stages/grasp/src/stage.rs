//! The `grasp` stage kind (map over aligned walks).
//!
//! Reads the walk's last frame, the placed object and the scene; writes
//! - `motion.parquet`: the aligned walk, unchanged (smplx_motion);
//! - `grasp.parquet`: the whole-body grasp pose, one smplx_motion row (same betas);
//! - `pregrasp.parquet` (unless `pregrasp_m = 0`): the pre-grasp pose, one smplx_motion row,
//!   the hand retracted along the approach, a waypoint for the transition;
//! - `contacts.parquet`: the candidate's intended hand contacts (`grasp_contacts`), the
//!   reference of the object-contact metrics downstream.
//!
//! Metrics are part of an item's result, so none of them is a time: the audit's `wall_ms`
//! (the engine's) is the task's time.

use std::collections::BTreeMap;

use geom::spatial::{LazyDistanceBound, SignedDistance};
use items::cache::{body_model, body_parts, prepared_scene, DigestCache};
use items::contacts::write_contacts;
use items::Motion;
use items::PreparedScene;
use items::{PlacementRow, SequenceKey};
use pipeline::{Metric, MetricType, Outcome, PlanView, Registry, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::approach::{ObjectGeom, SceneGeom};
use crate::synth::GraspSettings;

pub fn register(r: &mut Registry) {
    r.register(GraspStage);
}

/// Where hand candidates come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CandidateBackend {
    /// Approach directions around the object, fingers closed on its signed distance.
    Analytic,
    /// An ONNX grasp model (contract: `grasp::onnx`), its proposals checked like analytic ones.
    Onnx,
}

/// The dataset input that holds ONNX grasp models.
pub const MODEL_INPUT: &str = "grasp_model";

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspParams {
    pub model_file: String,
    pub backend: CandidateBackend,
    /// The grasp model (onnx backend): a path inside the dataset input `grasp_model`.
    pub model: String,
    /// Onnx backend: close the proposed fingers further onto the object.
    pub refine_fingers: bool,
    /// Scene geometry within this distance (xy) of the object enters the solver's signed
    /// distance, m.
    pub scene_crop_m: f32,
    #[serde(flatten)]
    pub settings: GraspSettings,
}

impl Default for GraspParams {
    fn default() -> Self {
        GraspParams {
            model_file: "SMPLX_NEUTRAL.npz".into(),
            backend: CandidateBackend::Analytic,
            model: "grasp.onnx".into(),
            refine_fingers: true,
            scene_crop_m: 1.2,
            settings: GraspSettings::default(),
        }
    }
}

pub struct GraspStage;

static OBJECTS: DigestCache<geom::Mesh> = DigestCache::new(16);
static LOCAL_SCENES: DigestCache<Option<LocalScene>> = DigestCache::new(8);
static PLACED_OBJECTS: DigestCache<ObjectGeom> = DigestCache::new(8);

/// The occupying scene near an object: its exact signed distance, and lower bounds of the
/// distance to it that settle the bounded queries of points far from it without a search.
pub struct LocalScene {
    pub sdf: SignedDistance,
    pub far: LazyDistanceBound,
}

/// Node spacing of [`LocalScene::far`], m: a point is proven farther than a bound when it is
/// at least the bound plus twice the half-diagonal (1.7 cm) from the mesh.
const FAR_SPACING_M: f32 = 0.02;
/// The nodes' distances are searched within this, m: above the largest bound the grasp asks
/// the scene (5 cm) plus the half-diagonal.
const FAR_CAP_M: f32 = 0.1;
/// Height of the bounds' grid above the lowest near vertex, m (a body's height and more).
const FAR_HEIGHT_M: f32 = 2.5;

/// The occupying scene triangles (no floor, no ceiling) within `crop` (xy) of `centre`, as
/// an exact signed distance with its distance bounds over the crop (`None` when there are
/// none).
pub fn local_scene(ps: &PreparedScene, centre: glam::DVec3, crop: f32) -> Option<LocalScene> {
    let free = items::grids::GridSettings::default().free_labels;
    let tris = items::grids::occupying_triangles(&ps.mesh, &free);
    let p = &ps.mesh.positions;
    let (cx, cy) = (centre.x as f32, centre.y as f32);
    // A triangle is near when its xy bounding box overlaps the crop square (large triangles,
    // a table top of two, have no vertex near the object).
    let near: Vec<[u32; 3]> = tris
        .into_iter()
        .filter(|t| {
            (0..2).all(|k| {
                let c = [cx, cy][k];
                let lo = t.iter().map(|&i| p[i as usize][k]).fold(f32::INFINITY, f32::min);
                let hi = t.iter().map(|&i| p[i as usize][k]).fold(f32::NEG_INFINITY, f32::max);
                lo < c + crop && hi > c - crop
            })
        })
        .collect();
    if near.is_empty() {
        return None;
    }
    let sdf = SignedDistance::new(p, &near);
    let z_lo = near.iter().flatten().map(|&i| p[i as usize][2]).fold(f32::INFINITY, f32::min);
    let z_hi = near.iter().flatten().map(|&i| p[i as usize][2]).fold(f32::NEG_INFINITY, f32::max);
    let far = LazyDistanceBound::new(
        sdf.bvh(),
        [cx - crop, cy - crop, z_lo - 0.05],
        [cx + crop, cy + crop, z_hi.min(z_lo + FAR_HEIGHT_M) + 0.05],
        FAR_SPACING_M,
        FAR_CAP_M,
    );
    Some(LocalScene { sdf, far })
}

static GRASP_MODELS: DigestCache<std::sync::Mutex<crate::onnx::OnnxGraspModel>> = DigestCache::new(2);

/// The ONNX model's proposals for the object, in the scene frame.
fn proposals(
    task: &TaskCtx<'_>,
    seed: u64,
    p: &GraspParams,
    mesh: &geom::Mesh,
    translation: [f32; 3],
    yaw: f32,
) -> anyhow::Result<Vec<crate::hand::HandPose>> {
    use glam::{DMat3, DVec3};
    let digest = task.file_digest(MODEL_INPUT, &p.model)?.to_string();
    let bytes = task.file(MODEL_INPUT, &p.model)?;
    let name = format!("{MODEL_INPUT}:{}", p.model);
    let model = GRASP_MODELS
        .get_or_try(&digest, || crate::onnx::OnnxGraspModel::from_bytes(bytes, &name).map(std::sync::Mutex::new))?;
    let mut model = model.lock().map_err(|_| anyhow::anyhow!("{name} is unusable after a failed run"))?;
    let (lo, hi) = mesh.bounds().ok_or_else(|| anyhow::anyhow!("the object mesh has no vertices"))?;
    let centre =
        DVec3::new(((lo[0] + hi[0]) / 2.0) as f64, ((lo[1] + hi[1]) / 2.0) as f64, ((lo[2] + hi[2]) / 2.0) as f64);
    let points: Vec<[f32; 3]> = crate::onnx::surface_samples(&mesh.positions, &mesh.triangles, model.points(), seed)?
        .into_iter()
        .map(|q| [q[0] - centre.x as f32, q[1] - centre.y as f32, q[2] - centre.z as f32])
        .collect();
    let r = DMat3::from_rotation_z(yaw as f64);
    let t = DVec3::new(translation[0] as f64, translation[1] as f64, translation[2] as f64);
    Ok(model
        .propose(&points)?
        .into_iter()
        .map(|q| crate::hand::HandPose {
            wrist_rot: r * q.wrist_rot,
            wrist_pos: r * (q.wrist_pos + centre) + t,
            fingers: q.fingers,
        })
        .collect())
}

impl Stage for GraspStage {
    type Params = GraspParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "grasp",
            code_version: "19",
            shape: Shape::Map,
            description: "scene-aware whole-body grasp at the end of each walk (analytic hand candidates, Levenberg-Marquardt body solve)",
            inputs: vec![
                Slot { name: "sequences", accepts: "aligned_walk", description: "aligned walks ending near their object" },
                Slot { name: "placements", accepts: "placement", description: "object poses" },
                Slot { name: "scenes", accepts: "scene", description: "scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
            ],
            output: "grasp",
            metrics: vec![
                Metric::new("scene_penetration_pct", MetricType::F64, "%", "body vertices in occupied voxels at the grasp frame"),
                Metric::new("object_penetration_pct", MetricType::F64, "%", "body vertices inside the object at the grasp frame"),
                Metric::new("hand_in_object_pct", MetricType::F64, "%", "grasping hand's vertices inside the object at the grasp frame, % of the hand's (the filter's held measure; at most 2)"),
                Metric::new("object_depth_cm", MetricType::F64, "cm", "deepest body vertex inside the object at the grasp frame (at most 0.5)"),
                Metric::new("floor_penetration_pct", MetricType::F64, "%", "foot vertices more than 1 cm below the floor at the grasp frame"),
                Metric::new("fingertip_contacts", MetricType::I64, "", "fingers with a tip vertex within 5 mm of the object"),
                Metric::new("palm_contact", MetricType::Bool, "", "a palm vertex within 5 mm of the object"),
                Metric::new("thumb_contact", MetricType::Bool, "", "a thumb tip vertex within 5 mm of the object"),
                Metric::new("grasp_quality_eps", MetricType::F64, "", "Ferrari-Canny epsilon (L1, friction 0.5, 8-edge cones, torque over the object's bounding radius) of the hand's contact regions; 0 without force closure"),
                Metric::new("grasp_type", MetricType::Str, "", "power (palm and fingers round the object) or pinch (thumb against fingertips)"),
                Metric::new("iterations", MetricType::I64, "", "Levenberg-Marquardt iterations of the kept solution"),
                Metric::new("restarts", MetricType::I64, "", "starting guesses solved for the kept candidate"),
                Metric::new("candidates", MetricType::I64, "", "hand candidates that passed the approach checks (kept for solving)"),
                Metric::new("candidates_solved", MetricType::I64, "", "candidates solved before one passed"),
                Metric::new("hand_target_rms_m", MetricType::F64, "m", "RMS distance of the hand-target vertices to the candidate's"),
                Metric::new("hand", MetricType::Str, "", "the grasping hand"),
                Metric::new("end_distance_m", MetricType::F64, "m", "from walk_align: last-frame pelvis to object, xy"),
                Metric::new("facing_deg", MetricType::F64, "deg", "from walk_align: last-frame heading to object angle"),
            ],
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &GraspParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        if p.backend == CandidateBackend::Onnx {
            // Reported before anything runs: no runtime, or no model file.
            onnxrt::runtime()?;
            anyhow::ensure!(view.file_exists(MODEL_INPUT, &p.model), "backend = \"onnx\": no file `{}` in the dataset input `{MODEL_INPUT}` (add `{MODEL_INPUT} = \"FOLDER\"` under [inputs])", p.model);
            anyhow::ensure!(
                p.settings.hand != crate::synth::HandChoice::Either,
                "backend = \"onnx\" proposes grasps for one hand: set `hand` to \"left\" or \"right\""
            );
        }
        let mut tasks = Vec::new();
        for s in view.upstream("sequences")? {
            let k = SequenceKey::parse(&s.key)?;
            let mut t = TaskSpec::new(s.key.clone())
                .item("sequences", &s.key)
                .item("placements", &k.placement)
                .item("scenes", &k.scene)
                .item("objects", &k.object)
                .file("body", &p.model_file);
            if p.backend == CandidateBackend::Onnx {
                t = t.file(MODEL_INPUT, &p.model);
            }
            tasks.push(t);
        }
        Ok(tasks)
    }
    fn run(&self, p: &GraspParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        // The object's surface samples for an ONNX model come from the task's generator: the
        // same points for the same run seed and item.
        let sample_seed: u64 = rand::Rng::random(&mut task.rng);
        let seq = task.one("sequences")?;
        let walk = Motion::from_parquet(seq.part("motion.parquet")?)?;
        anyhow::ensure!(walk.frames() > 0, "walk `{}` has no frames", seq.key);
        let pl = PlacementRow::from_parquet(task.one("placements")?.part("placement.parquet")?)?;
        let scene_item = task.one("scenes")?;
        let ps = prepared_scene(scene_item)?;
        let ps = &*ps;
        let obj_item = task.one("objects")?;
        let mesh = OBJECTS.get_or_try(&obj_item.digest, || {
            geom::gltf_io::read_gltf_bytes(obj_item.part("object.glb")?, &obj_item.key).map_err(anyhow::Error::from)
        })?;
        // The object on its resting pose (tilted) about its own origin, then placed by the yaw.
        let tilted;
        let mesh: &geom::Mesh = if pl.untilted() {
            &mesh
        } else {
            tilted = geom::Mesh {
                positions: pl.tilted(&mesh.positions),
                normals: mesh.normals.as_ref().map(|n| pl.tilted(n)),
                ..(*mesh).clone()
            };
            &tilted
        };
        // The placed object's geometry (its signed distance and far-field grid) depends on the
        // object and its placement only: one build serves every walk to the same placement.
        let pl_digest = task.one("placements")?.digest.clone();
        let object = PLACED_OBJECTS.get_or_try(&format!("{}/{}", obj_item.digest, pl_digest), || {
            ObjectGeom::placed(&mesh.positions, &mesh.triangles, pl.translation, pl.yaw)
                .map_err(|e| anyhow::anyhow!("object `{}`: {e}", obj_item.key))
        })?;
        let object = &*object;
        let model = body_model(task, &p.model_file)?;
        let parts = body_parts(task, &p.model_file)?;
        let betas: Vec<f64> = walk.betas.iter().map(|&b| b as f64).collect();
        let shaped = model.shape(&betas, &[])?;
        let last = walk.frames() - 1;
        let mut pose = [0f64; 165];
        for (k, v) in walk.poses[last].iter().enumerate() {
            pose[k] = *v as f64;
        }
        let transl = walk.transl[last].map(|v| v as f64);
        // The local scene depends on the scene and where the object is: one build serves every
        // walk to the same placement.
        let local_key = format!("{}/{}/{}", scene_item.digest, pl_digest, p.scene_crop_m);
        let local = LOCAL_SCENES
            .get_or_try(&local_key, || Ok::<_, anyhow::Error>(local_scene(ps, object.center, p.scene_crop_m)))?;
        let occupied = |q: [f32; 3]| ps.occupied(q);
        let floor = |x: f32, y: f32| ps.floor.at(x, y);
        let local = local.as_ref().as_ref();
        let scene =
            SceneGeom { occupied: &occupied, floor: &floor, sdf: local.map(|l| &l.sdf), far: local.map(|l| &l.far) };
        let proposed = match p.backend {
            CandidateBackend::Analytic => None,
            CandidateBackend::Onnx => Some(proposals(task, sample_seed, p, mesh, pl.translation, pl.yaw)?),
        };
        let props = proposed.as_ref().map(|poses| crate::synth::Proposals { poses, refine_fingers: p.refine_fingers });
        let world = crate::world::World { model: &model, shaped: &shaped, parts: &parts, object, scene: &scene };
        let result = crate::synth::synthesize_with(&world, pose, transl, &p.settings, props)?;
        let gm = match &result {
            crate::synth::Outcome::Accepted(g) => g.metrics.clone(),
            crate::synth::Outcome::Rejected { metrics, .. } => metrics.clone(),
        };
        let mut out =
            Outcome::ok().metric("candidates", gm.candidates).metric("candidates_solved", gm.candidates_solved);
        if let Some(kind) = gm.grasp_type {
            out = out.metric("grasp_type", kind.name());
        }
        if gm.candidates_solved > 0 {
            out = out
                .metric("scene_penetration_pct", gm.scene_penetration_pct)
                .metric("object_penetration_pct", gm.object_penetration_pct)
                .metric("hand_in_object_pct", gm.hand_in_object_pct)
                .metric("object_depth_cm", gm.object_depth_cm)
                .metric("floor_penetration_pct", gm.floor_penetration_pct)
                .metric("fingertip_contacts", gm.fingertip_contacts)
                .metric("palm_contact", gm.palm_contact)
                .metric("thumb_contact", gm.thumb_contact)
                .metric("grasp_quality_eps", gm.grasp_quality_eps)
                .metric("iterations", gm.iterations)
                .metric("restarts", gm.restarts)
                .metric("hand_target_rms_m", gm.hand_target_rms_m);
        }
        let passthrough: BTreeMap<String, pipeline::MetricValue> = seq
            .metrics
            .iter()
            .filter(|(k, _)| *k == "end_distance_m" || *k == "facing_deg")
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        out.metrics.extend(passthrough);
        match result {
            crate::synth::Outcome::Accepted(g) => {
                let grasp = Motion {
                    fps: walk.fps,
                    poses: vec![g.full_pose.map(|v| v as f32)],
                    transl: vec![g.transl.map(|v| v as f32)],
                    betas: walk.betas,
                };
                if let Some((pp, pt)) = &g.pregrasp {
                    let pre = Motion {
                        fps: walk.fps,
                        poses: vec![pp.map(|v| v as f32)],
                        transl: vec![pt.map(|v| v as f32)],
                        betas: walk.betas,
                    };
                    out = out.part("pregrasp.parquet", pre.to_parquet()?);
                }
                Ok(out
                    .metric("hand", g.side.name())
                    .part("motion.parquet", seq.part("motion.parquet")?.to_vec())
                    .part("grasp.parquet", grasp.to_parquet()?)
                    .part("contacts.parquet", write_contacts(g.side.name(), &g.intended_contacts)?))
            }
            crate::synth::Outcome::Rejected { reason, .. } => {
                out.rejected = Some(reason);
                Ok(out)
            }
        }
    }
}
