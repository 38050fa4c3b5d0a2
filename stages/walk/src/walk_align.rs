//! `walk_align` (fan-out: placement × clips): HUMANISE walk alignment (METHOD.md 4). Each
//! placement is paired with a seeded sample of the clips; for each pair the candidates of
//! [`crate::humanise`] put the clip's last frame next to the object, every check runs over
//! every frame, and the best valid candidate is applied to the clip's SMPL-X root.

use items::cache::{body_model, prepared_scene, DigestCache};
use items::{Motion, PlacementRow};
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use rand::seq::IndexedRandom;
use serde::{Deserialize, Serialize};

use crate::humanise::{align, joints, ClipGeometry, Footprint, SceneView, WalkAlignSettings, WallDistance};

/// `walk_align` (fan-out: placement × clips).
pub struct WalkAlign;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkAlignParams {
    /// Clips paired with each placement (sampled per placement, seeded).
    pub clips_per_placement: usize,
    /// The SMPL-X model file inside the `body` input.
    pub model_file: String,
    /// Body vertices checked against the occupancy per frame.
    pub body_samples: usize,
    #[serde(flatten)]
    pub settings: WalkAlignSettings,
}

impl Default for WalkAlignParams {
    fn default() -> Self {
        WalkAlignParams {
            clips_per_placement: 4,
            model_file: "SMPLX_NEUTRAL.npz".into(),
            body_samples: 400,
            settings: Default::default(),
        }
    }
}

/// Per scene and wall labels: the distance to walls and windows.
static WALLS: DigestCache<WallDistance> = DigestCache::new(4);

impl Stage for WalkAlign {
    type Params = WalkAlignParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "walk_align",
            code_version: "3",
            shape: Shape::FanOut,
            description: "HUMANISE walk alignment: sampled end poses near the object, every check over every frame",
            inputs: vec![
                Slot { name: "placements", accepts: "placement", description: "placed objects" },
                Slot { name: "clips", accepts: "walk_clip", description: "walking clips" },
                Slot { name: "scenes", accepts: "scene", description: "the scenes the placements are in" },
            ],
            output: "aligned_walk",
            metrics: vec![
                Metric::new("candidates", MetricType::I64, "", "candidates sampled"),
                Metric::new(
                    "valid_candidates",
                    MetricType::I64,
                    "",
                    "candidates that passed every check (the search stops after `scored_candidates`)",
                ),
                Metric::new("end_distance_m", MetricType::F64, "m", "last-frame pelvis to the object's footprint, xy"),
                Metric::new(
                    "facing_deg",
                    MetricType::F64,
                    "deg",
                    "angle between the last-frame heading and the nearest direction into the object's footprint",
                ),
                Metric::new(
                    "scene_penetration_pct",
                    MetricType::F64,
                    "%",
                    "body vertices in occupied voxels, worst frame",
                ),
                Metric::new("frames", MetricType::I64, "", "frames of the aligned walk"),
            ],
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &WalkAlignParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let clips: Vec<&str> = view.upstream("clips")?.iter().map(|c| c.key.as_str()).collect();
        let mut tasks = Vec::new();
        for pl in view.upstream("placements")? {
            let scene = pl.key.split('/').next().unwrap_or_default();
            let mut rng = view.rng(&pl.key);
            let chosen: Vec<&&str> = clips.choose_multiple(&mut rng, p.clips_per_placement.min(clips.len())).collect();
            let mut chosen: Vec<&str> = chosen.into_iter().copied().collect();
            chosen.sort();
            for c in chosen {
                tasks.push(
                    TaskSpec::new(format!("{}/{c}", pl.key))
                        .item("placements", &pl.key)
                        .item("clips", c)
                        .item("scenes", scene)
                        .file("body", &p.model_file),
                );
            }
        }
        Ok(tasks)
    }
    fn run(&self, p: &WalkAlignParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let placement = PlacementRow::from_parquet(task.one("placements")?.part("placement.parquet")?)?;
        let clip = Motion::from_parquet(task.one("clips")?.part("motion.parquet")?)?;
        let scene_item = task.one("scenes")?;
        let settings = &p.settings;
        let ps = prepared_scene(scene_item)?;
        // The wall distance depends on the wall labels too.
        let walls = WALLS.get_or_try(&format!("{}/{:?}", scene_item.digest, settings.wall_labels), || {
            Ok::<_, anyhow::Error>(WallDistance::new(&ps.mesh, &settings.wall_labels, 0.05))
        })?;
        let model = body_model(task, &p.model_file)?;
        let (ps, walls) = (&*ps, &*walls);
        // The clip's joints and a body subsample, per frame.
        let n = clip.frames();
        let nv = model.num_vertices();
        let step = (nv / p.body_samples.max(1)).max(1);
        let samples: Vec<usize> = (0..nv).step_by(step).collect();
        let mut geo = ClipGeometry { joints: Vec::with_capacity(n), body: Vec::with_capacity(n) };
        let f32s = |p: &glam::DVec3| [p.x as f32, p.y as f32, p.z as f32];
        // Only the subsample is posed (the full pass's bits).
        let (shaped, posed) = clip.pose_subset(&model, &samples)?;
        for (verts, joints_world) in &posed {
            let mut j = [[0f32; 3]; joints::BODY];
            for (jj, w) in j.iter_mut().zip(joints_world) {
                *jj = f32s(w);
            }
            geo.joints.push(j);
            geo.body.push(verts.iter().map(f32s).collect());
        }
        let occupied = |q: [f32; 3]| ps.occupied(q);
        let view = SceneView { floor: &ps.floor, walls, occupied: &occupied };
        let object = Footprint {
            center: [placement.center[0], placement.center[1]],
            half: placement.footprint_half_m,
            yaw: placement.yaw,
        };
        let a = align(&geo, &view, &object, settings, &mut task.rng);
        let base =
            Outcome::ok().metric("candidates", a.candidates).metric("valid_candidates", a.valid).metric("frames", n);
        let Some(best) = a.best else {
            return Ok(Outcome { rejected: Some(a.reason()), ..base });
        };
        // Apply the candidate to the SMPL-X parameters: the root rotates about the pelvis.
        let c = best.candidate;
        let r = glam::DMat3::from_rotation_z(c.yaw as f64);
        let t = glam::DVec3::new(c.end[0] as f64, c.end[1] as f64, 0.0)
            - r * glam::DVec3::new(c.anchor[0] as f64, c.anchor[1] as f64, 0.0);
        let mut out_motion = clip.clone();
        for f in 0..n {
            let go = glam::DVec3::new(clip.poses[f][0] as f64, clip.poses[f][1] as f64, clip.poses[f][2] as f64);
            let tr = glam::DVec3::new(clip.transl[f][0] as f64, clip.transl[f][1] as f64, clip.transl[f][2] as f64);
            let (go2, tr2) = body::replace_rigidly(shaped.pelvis(), go, tr, r, t);
            out_motion.poses[f][0..3].copy_from_slice(&[go2.x as f32, go2.y as f32, go2.z as f32]);
            out_motion.transl[f] = [tr2.x as f32, tr2.y as f32, tr2.z as f32];
        }
        Ok(base
            .metric("end_distance_m", best.end_distance_m as f64)
            .metric("facing_deg", best.facing_deg as f64)
            .metric("scene_penetration_pct", best.scene_penetration_pct as f64)
            .part("motion.parquet", out_motion.to_parquet()?))
    }
}
