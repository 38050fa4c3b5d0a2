//! `placement` (fan-out: scene × object of the same split): each object set on a receptacle
//! top of each scene of its split (thesis 4.2.3; the algorithm is [`crate::support`]):
//! receptacles in seeded order, the first placement that passes support, clearance, edge
//! margin and reachability is kept. With `sample_poses`, each placement first draws one of
//! the object's stable resting poses (`object_poses`) by its probability and places the object
//! tilted onto it; a stable pose on a level top does not tip, and the tilted object is checked
//! for support, clearance and edge margin like any other.

use geom::spatial::SignedDistance;
use geom::Mesh;
use items::cache::DigestCache;
use items::grids::{occupying_triangles, GridSettings};
use items::placement::{tilt_points, NO_TILT};
use items::poses::read_poses;
use items::split::read_split;
use items::{PlacementRow, PreparedScene};
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use rand::seq::SliceRandom;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::support::{others_bvh, place, top_surface, PlacedObjectShape, PlacementSettings, SceneQueries};

/// Collision geometry of a scene for placement: (mesh, occupying triangles, signed distance).
static PLACEMENT_SCENES: DigestCache<(Mesh, Vec<[u32; 3]>, SignedDistance)> = DigestCache::new(2);
/// Per (scene, receptacle): the scene's occupying geometry without that receptacle.
static PLACEMENT_OTHERS: DigestCache<geom::spatial::TriangleBvh> = DigestCache::new(16);

/// `placement` (fan-out: scene × object of the same split).
pub struct PlacementStage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlacementParams {
    /// Placements tried per (scene, object) pair.
    pub per_pair: usize,
    /// Use the scene's decimated collision copy for the signed distance when it has one.
    pub use_collision_copy: bool,
    /// Draw a resting pose per placement by its probability (false: the object as written).
    pub sample_poses: bool,
    #[serde(flatten)]
    pub settings: PlacementSettings,
}

impl Default for PlacementParams {
    fn default() -> Self {
        PlacementParams {
            per_pair: 2,
            use_collision_copy: true,
            sample_poses: false,
            settings: PlacementSettings::default(),
        }
    }
}

impl Stage for PlacementStage {
    type Params = PlacementParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "placement",
            code_version: "5",
            shape: Shape::FanOut,
            description: "objects on receptacle tops: highest support, collision-free, edge margin, reachable",
            inputs: vec![
                Slot { name: "scenes", accepts: "scene", description: "prepared or refined scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
                Slot { name: "split", accepts: "split", description: "the split assignment" },
            ],
            output: "placement",
            metrics: vec![
                Metric::new("receptacle", MetricType::Str, "", "NYU40 name of the support"),
                Metric::new("surface_height_m", MetricType::F64, "m", "support height above the floor"),
                Metric::new("clearance_m", MetricType::F64, "m", "distance to other scene geometry"),
                Metric::new("edge_margin_m", MetricType::F64, "m", "free surface around the footprint"),
                Metric::new("attempts", MetricType::I64, "", "candidates tried"),
                Metric::new("split", MetricType::Str, "", "train, val or test"),
                Metric::new("pose", MetricType::I64, "", "resting pose drawn (object_poses rank; -1: as written)"),
            ],
            datasets: vec![],
        }
    }
    fn plan(&self, p: &PlacementParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let splits = view.upstream("split")?;
        let Some(s) = splits.first() else { return Ok(vec![]) };
        let table = read_split(view.load("split", &s.key)?.part("split.parquet")?)?;
        let mut tasks = Vec::new();
        for scene in view.upstream("scenes")? {
            let Some(ss) = table.get(&("scene".to_string(), scene.key.clone())) else { continue };
            for object in view.upstream("objects")? {
                if table.get(&("object".to_string(), object.key.clone())) != Some(ss) {
                    continue;
                }
                for k in 0..p.per_pair {
                    tasks.push(
                        TaskSpec::new(format!("{}/{}/p{k}", scene.key, object.key))
                            .item("scenes", &scene.key)
                            .item("objects", &object.key)
                            .args(serde_json::json!({ "split": ss })),
                    );
                }
            }
        }
        Ok(tasks)
    }
    fn run(&self, p: &PlacementParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let split = task.args["split"].as_str().unwrap_or_default().to_string();
        // The draw of the resting pose comes first from the task's generator (none without
        // sample_poses, so that placements as written keep their sequence of draws).
        let pose_draw: f64 = if p.sample_poses { task.rng.random() } else { 0.0 };
        let scene_item = task.one("scenes")?;
        let ps = PreparedScene::decode(scene_item)?;
        let scene_id = scene_item.key.clone();
        let scene_digest = scene_item.digest.clone();
        let obj_item = task.one("objects")?;
        let mut object =
            geom::gltf_io::read_gltf_bytes(obj_item.part("object.glb")?, &format!("{}/object.glb", obj_item.key))?;
        let object_id = obj_item.key.clone();
        // The resting pose: its rank, the tilt onto it and the shift that puts the tilted
        // object's footprint centre at its origin and its lowest point at z = 0.
        let (pose, tilt, shift) = if p.sample_poses {
            let poses = read_poses(obj_item.part("poses.parquet")?)?;
            let total: f64 = poses.iter().map(|q| q.probability).sum();
            anyhow::ensure!(total > 0.0, "{}: the object has no resting pose to draw", obj_item.key);
            let mut pick = pose_draw * total;
            let k = poses.iter().position(|q| {
                pick -= q.probability;
                pick < 0.0
            });
            let k = k.unwrap_or(poses.len() - 1);
            let n = glam::DVec3::from(poses[k].normal.map(f64::from)).normalize();
            let q = if n.dot(glam::DVec3::NEG_Z) > 1.0 - 1e-9 {
                glam::DQuat::IDENTITY
            } else {
                glam::DQuat::from_rotation_arc(n, glam::DVec3::NEG_Z)
            };
            let tilt = if q == glam::DQuat::IDENTITY { NO_TILT } else { q.as_quat().to_array() };
            object.positions = tilt_points(tilt, &object.positions);
            object.normals = None;
            let (lo, hi) = object.bounds().ok_or_else(|| anyhow::anyhow!("{}: no vertices", obj_item.key))?;
            let shift = [-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]];
            for v in &mut object.positions {
                for a in 0..3 {
                    v[a] += shift[a];
                }
            }
            (k as i64, tilt, shift)
        } else {
            (-1, NO_TILT, [0.0; 3])
        };
        let shape = PlacedObjectShape::new(&object);
        let (lo, hi) = object.bounds().ok_or_else(|| anyhow::anyhow!("{}: no vertices", obj_item.key))?;
        // The object is xy-centred on its bounding box (object_prep, or the shift above).
        let footprint_half_m = [(hi[0] - lo[0]) / 2.0, (hi[1] - lo[1]) / 2.0];
        let use_copy = p.use_collision_copy && ps.collision.is_some();
        let geo = PLACEMENT_SCENES.get_or_try(&format!("{scene_digest}/{use_copy}"), || -> anyhow::Result<_> {
            let collision: &Mesh = if use_copy { ps.collision.as_ref().expect("checked") } else { &ps.mesh };
            let tris = occupying_triangles(collision, &GridSettings::default().free_labels);
            let sdf = SignedDistance::new(&collision.positions, &tris);
            Ok((collision.clone(), tris, sdf))
        })?;
        let (collision, tris, sdf) = (&geo.0, &geo.1, &geo.2);
        let occupied = |q: [f32; 3]| ps.occupied(q);
        let queries = SceneQueries {
            scene: collision,
            sdf,
            occupied: &occupied,
            voxel: ps.meta.occupancy.spacing,
            floor: &ps.floor,
        };
        // Receptacles in random order (seeded), each tried in turn.
        let mut tops: Vec<_> = ps
            .meta
            .receptacles
            .iter()
            .filter_map(|r| top_surface(&ps.mesh, r.instance, &p.settings).map(|t| (r, t)))
            .collect();
        if tops.is_empty() {
            return Ok(
                Outcome::rejected("no receptacle with an upward-facing top in the reach band").metric("split", split)
            );
        }
        tops.shuffle(&mut task.rng);
        let mut reasons = Vec::new();
        let mut attempts = 0;
        for (rec, top) in &tops {
            // The collision mesh may be decimated: support is checked on the full scene's top.
            let others = PLACEMENT_OTHERS
                .get_or_try(&format!("{scene_digest}/{use_copy}/{}", rec.instance), || -> anyhow::Result<_> {
                    Ok(others_bvh(collision, tris, rec.instance))
                })?;
            match place(&queries, top, &others, &shape, &p.settings, &mut task.rng) {
                Ok(pl) => {
                    attempts += pl.attempts;
                    // The object.glb frame's origin: the tilted object's point p sits at
                    // T + Rz(yaw)(tilt p + shift), so the origin of p is T + Rz(yaw) shift.
                    let (s, c) = pl.yaw.sin_cos();
                    let back = [c * shift[0] - s * shift[1], s * shift[0] + c * shift[1], shift[2]];
                    let translation = if shift == [0.0; 3] {
                        pl.translation
                    } else {
                        [pl.translation[0] + back[0], pl.translation[1] + back[1], pl.translation[2] + back[2]]
                    };
                    let row = PlacementRow {
                        scene: scene_id.clone(),
                        object: object_id.clone(),
                        split: split.clone(),
                        receptacle_instance: rec.instance as i64,
                        receptacle: rec.name.clone(),
                        translation,
                        yaw: pl.yaw,
                        surface_height_m: pl.surface_height_m,
                        clearance_m: pl.clearance_m,
                        edge_margin_m: pl.edge_margin_m,
                        stand_xy: pl.stand_xy,
                        pose,
                        tilt,
                        center: pl.translation,
                        footprint_half_m,
                    };
                    return Ok(Outcome::ok()
                        .metric("receptacle", rec.name.as_str())
                        .metric("surface_height_m", pl.surface_height_m as f64)
                        .metric("clearance_m", pl.clearance_m as f64)
                        .metric("edge_margin_m", pl.edge_margin_m as f64)
                        .metric("attempts", attempts)
                        .metric("split", split)
                        .metric("pose", pose)
                        .part("placement.parquet", row.to_parquet()?));
                }
                Err(rej) => {
                    attempts += p.settings.attempts;
                    reasons.push(format!("{} {}: {}", rec.name, rec.instance, rej.reason()));
                }
            }
        }
        Ok(Outcome::rejected(reasons.join("; "))
            .metric("attempts", attempts)
            .metric("split", split)
            .metric("pose", pose))
    }
}
