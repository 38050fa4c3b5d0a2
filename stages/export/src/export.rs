//! `export` (global): the dataset folder and its card.
//!
//! `dataset/{train,val,test}/` hold `sequences.parquet` (one row per accepted sequence),
//! `frames.parquet` (per frame the SMPL-X parameters under their standard names and the
//! object pose), `scenes/<scene>.glb` and `objects/<object>.glb` (each once per split, z up
//! converted to glTF's y up by the root node), and `dataset/README.md` is the dataset card.
//!
//! The sequences exported today are the aligned walks ending at a placed object; the grasp,
//! infill and penetration-filter stages, when present upstream, extend the same tables.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use pipeline::table::{Cell, ColumnType, Field, TableBuilder, TableSchema};
use pipeline::{Metric, MetricType, MetricValue, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use items::cache::body_model;
use items::motion::BETAS;
use items::split::SPLITS;
use items::{Motion, PlacementRow, SequenceKey};

pub struct Export;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExportParams {
    /// Title of the dataset card.
    pub title: String,
    /// Also write one animated GLB per sequence (skinned body, object, scene) under
    /// `<split>/sequences/<sequence with / as __>.glb`.
    pub glb_per_sequence: bool,
    /// The SMPL-X model file inside the `body` input (for `glb_per_sequence`).
    pub model_file: String,
}

impl Default for ExportParams {
    fn default() -> Self {
        ExportParams { title: String::new(), glb_per_sequence: false, model_file: "SMPLX_NEUTRAL.npz".into() }
    }
}

/// `sequences.parquet`.
pub fn sequences_schema() -> TableSchema {
    TableSchema::new(
        "sequences",
        "one row per accepted sequence of a split",
        vec![
            Field::new("sequence_id", ColumnType::Utf8, "scene/object/placement/clip"),
            Field::new("split", ColumnType::Utf8, "train, val or test"),
            Field::new("scene", ColumnType::Utf8, "scene id (scenes/<scene>.glb)"),
            Field::new("object", ColumnType::Utf8, "object name (objects/<object>.glb)"),
            Field::new("clip", ColumnType::Utf8, "walking clip id (BABEL sequence and segment start)"),
            Field::new("frames", ColumnType::Int64, "frames of the sequence"),
            Field::new("walk_frames", ColumnType::Int64, "frames of the walk segment (first)").nullable(),
            Field::new("transition_frames", ColumnType::Int64, "frames of the transition segment (next)").nullable(),
            Field::new("hold_frames", ColumnType::Int64, "frames of the held grasp segment (last)").nullable(),
            Field::new("hand", ColumnType::Utf8, "the grasping hand, left or right").nullable(),
            Field::new("fps", ColumnType::Float64, "frame rate").unit("Hz"),
            Field::new("receptacle", ColumnType::Utf8, "NYU40 name of the object's support"),
            Field::new("object_translation", ColumnType::F32Vec(3), "object origin (objects/<object>.glb frame)")
                .unit("m")
                .frame("scene, z up"),
            Field::new("object_yaw", ColumnType::Float32, "object rotation about +z, after the tilt").unit("rad"),
            Field::new(
                "object_tilt",
                ColumnType::F32Vec(4),
                "rotation onto the object's resting pose, before the yaw (quaternion x, y, z, w; z-up frame)",
            ),
            Field::new("end_distance_m", ColumnType::Float64, "last-frame pelvis to the object's footprint, xy").unit("m"),
            Field::new("facing_deg", ColumnType::Float64, "last-frame heading to object angle").unit("deg"),
            Field::new(
                "scene_penetration_pct",
                ColumnType::Float64,
                "body vertices in occupied voxels (pen_filter: mean over frames; walk_align: worst frame)",
            )
            .unit("%")
            .nullable(),
            Field::new(
                "object_penetration_pct",
                ColumnType::Float64,
                "body vertices inside the object, mean over frames (pen_filter)",
            )
            .unit("%")
            .nullable(),
            Field::new("floor_penetration_pct", ColumnType::Float64, "foot vertices below the floor (pen_filter)")
                .unit("%")
                .nullable(),
            Field::new("floor_contact_f1", ColumnType::Float64, "foot contacts against the source clip's (pen_filter)")
                .nullable(),
            Field::new(
                "object_contact_f1",
                ColumnType::Float64,
                "hand contacts against the grasp's (pen_filter, with a grasp stage)",
            )
            .nullable(),
            Field::new("floor_contact_precision", ColumnType::Float64, "foot contacts against the source clip's (pen_filter)").nullable(),
            Field::new("floor_contact_recall", ColumnType::Float64, "foot contacts against the source clip's (pen_filter)").nullable(),
            Field::new("object_contact_precision", ColumnType::Float64, "hand contacts against the grasp's (pen_filter)").nullable(),
            Field::new("object_contact_recall", ColumnType::Float64, "hand contacts against the grasp's (pen_filter)").nullable(),
            Field::new("foot_skate_cm", ColumnType::Float64, "foot travel per frame in contact (pen_filter)")
                .unit("cm")
                .nullable(),
            Field::new("walk_scene_penetration_max_pct", ColumnType::Float64, "walk: body vertices in occupied voxels, worst frame (pen_filter)").unit("%").nullable(),
            Field::new("transition_scene_penetration_max_pct", ColumnType::Float64, "transition: body vertices in occupied voxels, worst frame (pen_filter)").unit("%").nullable(),
            Field::new("held_scene_penetration_max_pct", ColumnType::Float64, "held grasp: body vertices in occupied voxels, worst frame (pen_filter)").unit("%").nullable(),
            Field::new("transition_object_penetration_hand_max_pct", ColumnType::Float64, "transition: grasping hand's vertices inside the object, worst frame (pen_filter)").unit("%").nullable(),
            Field::new("held_object_penetration_hand_max_pct", ColumnType::Float64, "held grasp: grasping hand's vertices inside the object, worst frame (pen_filter)").unit("%").nullable(),
            Field::new("object_penetration_depth_max_cm", ColumnType::Float64, "deepest body vertex inside the object (pen_filter)").unit("cm").nullable(),
            Field::new("scene_penetration_depth_max_cm", ColumnType::Float64, "largest distance from a body vertex in an occupied voxel to the nearest occupying surface (pen_filter)").unit("cm").nullable(),
            Field::new("floor_penetration_max_cm", ColumnType::Float64, "deepest foot vertex below the floor (pen_filter)").unit("cm").nullable(),
            Field::new("foot_skate_max_cm", ColumnType::Float64, "largest foot travel between two frames in contact by height (pen_filter)").unit("cm").nullable(),
            Field::new("root_step_max_m", ColumnType::Float64, "largest root step between frames (pen_filter)").unit("m").nullable(),
        ],
    )
}

/// `frames.parquet`: the SMPL-X parameters under their standard names.
pub fn frames_schema() -> TableSchema {
    let r = |name: &str, n: usize, desc: &str| {
        Field::new(name, ColumnType::F32Vec(n), desc).unit("rad").frame("scene, z up")
    };
    TableSchema::new(
        "frames",
        "per frame of every sequence: SMPL-X parameters (smplx naming; axis-angle, no hand PCA) and the object pose",
        vec![
            Field::new("sequence_id", ColumnType::Utf8, "sequence (sequences.parquet)"),
            Field::new("frame", ColumnType::Int64, "frame index from 0"),
            Field::new("transl", ColumnType::F32Vec(3), "root translation").unit("m").frame("scene, z up"),
            r("global_orient", 3, "root orientation"),
            r("body_pose", 63, "21 body joints"),
            r("jaw_pose", 3, "jaw"),
            r("leye_pose", 3, "left eye"),
            r("reye_pose", 3, "right eye"),
            r("left_hand_pose", 45, "15 left-hand joints"),
            r("right_hand_pose", 45, "15 right-hand joints"),
            Field::new("betas", ColumnType::F32Vec(BETAS), "shape coefficients"),
            Field::new("expression", ColumnType::F32Vec(10), "expression coefficients (zero)"),
            Field::new("object_translation", ColumnType::F32Vec(3), "object origin").unit("m").frame("scene, z up"),
            Field::new("object_orient", ColumnType::F32Vec(3), "object rotation, axis-angle")
                .unit("rad")
                .frame("scene, z up"),
        ],
    )
}

fn opt(x: f64) -> Cell {
    if x.is_finite() {
        Cell::F64(x)
    } else {
        Cell::Null
    }
}

/// The columns of thesis table 4.3 (its definitions), with the card's headers.
const TABLE_43: [(&str, &str); 10] = [
    ("scene_penetration_pct", "scene pen. %"),
    ("object_penetration_pct", "object pen. %"),
    ("floor_penetration_pct", "floor pen. %"),
    ("object_contact_precision", "object contact P"),
    ("object_contact_recall", "R"),
    ("object_contact_f1", "F1"),
    ("floor_contact_precision", "floor contact P"),
    ("floor_contact_recall", "R"),
    ("floor_contact_f1", "F1"),
    ("foot_skate_cm", "foot skate cm"),
];

/// A thresholded column `c` is bounded by the `pen_filter` param `max_c`.
const PARAM: bool = true;

/// The worst-frame measures: column, what it is, and whether the filter thresholds it.
const WORST: [(&str, &str, bool); 10] = [
    (
        "walk_scene_penetration_max_pct",
        "walk: body vertices in occupied voxels, worst frame, %",
        PARAM,
    ),
    ("transition_scene_penetration_max_pct", "transition: the same, %", PARAM),
    ("held_scene_penetration_max_pct", "held grasp: the same, %", PARAM),
    (
        "transition_object_penetration_hand_max_pct",
        "transition: grasping hand's vertices inside the object, worst frame, %",
        PARAM,
    ),
    ("held_object_penetration_hand_max_pct", "held grasp: the same, %", PARAM),
    ("object_penetration_depth_max_cm", "deepest body vertex inside the object, cm", PARAM),
    (
        "scene_penetration_depth_max_cm",
        "largest distance of a body vertex in an occupied voxel to the nearest occupying surface, cm",
        false,
    ),
    ("floor_penetration_max_cm", "deepest foot vertex below the floor, cm", PARAM),
    (
        "foot_skate_max_cm",
        "transition and held grasp: largest travel between two frames of the foot vertices within 3 cm of the floor, cm",
        PARAM,
    ),
    ("root_step_max_m", "largest root step between frames, m (threshold per frame at 30 fps)", PARAM),
];

/// The checks of `pen_filter`'s rejections (`column = value > threshold, ...`) and how many
/// rejected sequences failed each.
fn rejections_by_check(rejected: &[pipeline::RejectedItem]) -> BTreeMap<String, usize> {
    let mut by: BTreeMap<String, usize> = BTreeMap::new();
    for r in rejected {
        for part in r.reason.split(", ") {
            if let Some((name, _)) = part.split_once(" = ") {
                *by.entry(name.to_string()).or_default() += 1;
            }
        }
    }
    by
}

fn metric_i64(m: &BTreeMap<String, MetricValue>, k: &str) -> Cell {
    match m.get(k) {
        Some(MetricValue::I64(x)) => Cell::I64(*x),
        _ => Cell::Null,
    }
}

fn metric_f64(m: &BTreeMap<String, MetricValue>, k: &str) -> f64 {
    match m.get(k) {
        Some(MetricValue::F64(x)) => *x,
        Some(MetricValue::I64(x)) => *x as f64,
        _ => f64::NAN,
    }
}

/// The root node that turns the z-up scene frame into glTF's y-up frame (−90° about x).
fn y_up_glb(mesh_glb: &[u8], name: &str) -> anyhow::Result<Vec<u8>> {
    let mesh = geom::gltf_io::read_gltf_bytes(mesh_glb, name)?;
    let mut w = geom::gltf_io::GlbWriter::new();
    let m = w.add_mesh(name, &mesh)?;
    let mut root = geom::gltf_io::NodeDesc::named("z_up");
    let h = std::f32::consts::FRAC_1_SQRT_2;
    root.rotation = [-h, 0.0, 0.0, h];
    let root = w.add_node(root)?;
    let mut node = geom::gltf_io::NodeDesc::named(name);
    node.parent = Some(root);
    node.mesh = Some(m);
    w.add_node(node)?;
    Ok(w.to_bytes())
}

impl Stage for Export {
    type Params = ExportParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "export",
            code_version: "8",
            shape: Shape::Global,
            description: "the dataset folder: per split sequences, frames, scenes and objects, and the dataset card",
            inputs: vec![
                Slot { name: "sequences", accepts: "sequence", description: "accepted sequences" },
                Slot { name: "placements", accepts: "placement", description: "their placements" },
                Slot { name: "scenes", accepts: "scene", description: "their scenes" },
                Slot { name: "objects", accepts: "object", description: "their objects" },
            ],
            output: "dataset",
            metrics: vec![
                Metric::new("sequences", MetricType::I64, "", "sequences exported"),
                Metric::new("frames", MetricType::I64, "", "frames exported"),
            ],
            datasets: vec!["body"],
        }
    }
    fn plan(&self, p: &ExportParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        // What the filter left out, for the card (in the args: the card follows it).
        let rejected = view.rejected("sequences")?;
        let mut info = view.run_info();
        if let Some(o) = info.as_object_mut() {
            o.insert(
                "filter".into(),
                serde_json::json!({
                    "accepted": view.upstream("sequences")?.len(),
                    "rejected": rejected.len(),
                    "by_check": rejections_by_check(&rejected),
                }),
            );
        }
        let mut t = TaskSpec::new("dataset").args(info);
        if p.glb_per_sequence {
            t = t.file("body", &p.model_file);
        }
        let mut scenes = BTreeSet::new();
        let mut objects = BTreeSet::new();
        let mut placements = BTreeSet::new();
        for s in view.upstream("sequences")? {
            let k = SequenceKey::parse(&s.key)?;
            t = t.item("sequences", &s.key);
            placements.insert(k.placement);
            scenes.insert(k.scene);
            objects.insert(k.object);
        }
        for p in &placements {
            t = t.item("placements", p);
        }
        for s in &scenes {
            t = t.item("scenes", s);
        }
        for o in &objects {
            t = t.item("objects", o);
        }
        Ok(vec![t])
    }
    fn run(&self, p: &ExportParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let seq_schema = sequences_schema();
        let frame_schema = frames_schema();
        // In SPLITS order (train, val, test) for the card.
        let mut per_split: Vec<(
            &str,
            (TableBuilder, TableBuilder, BTreeSet<String>, BTreeSet<String>, usize, Vec<Vec<f64>>),
        )> = SPLITS
            .iter()
            .map(|s| {
                (
                    *s,
                    (
                        TableBuilder::new(&seq_schema),
                        TableBuilder::new(&frame_schema),
                        BTreeSet::new(),
                        BTreeSet::new(),
                        0,
                        Vec::new(),
                    ),
                )
            })
            .collect();
        let mut total_frames = 0usize;
        let mut out_glbs: Vec<(String, Vec<u8>)> = Vec::new();
        let sequences = task.items("sequences");
        for seq in &sequences {
            let parts: Vec<&str> = seq.key.split('/').collect();
            let placement_key = parts[..3].join("/");
            let pl = PlacementRow::from_parquet(task.item("placements", &placement_key)?.part("placement.parquet")?)?;
            let motion = Motion::from_parquet(seq.part("motion.parquet")?)?;
            let split = SPLITS
                .iter()
                .find(|s| **s == pl.split)
                .copied()
                .ok_or_else(|| anyhow::anyhow!("placement `{placement_key}` has split `{}`", pl.split))?;
            let e = &mut per_split.iter_mut().find(|(s, _)| *s == split).expect("three splits").1;
            let pen = metric_f64(&seq.metrics, "scene_penetration_pct");
            e.0.push(vec![
                Cell::Str(seq.key.clone()),
                Cell::Str(split.into()),
                Cell::Str(pl.scene.clone()),
                Cell::Str(pl.object.clone()),
                Cell::Str(parts[3..].join("/")),
                Cell::I64(motion.frames() as i64),
                metric_i64(&seq.metrics, "walk_frames"),
                metric_i64(&seq.metrics, "transition_frames"),
                metric_i64(&seq.metrics, "hold_frames"),
                match seq.metrics.get("hand") {
                    Some(MetricValue::Str(h)) => Cell::Str(h.clone()),
                    _ => Cell::Null,
                },
                Cell::F64(motion.fps),
                Cell::Str(pl.receptacle.clone()),
                Cell::F32Vec(pl.translation.to_vec()),
                Cell::F32(pl.yaw),
                Cell::F32Vec(pl.tilt.to_vec()),
                Cell::F64(metric_f64(&seq.metrics, "end_distance_m")),
                Cell::F64(metric_f64(&seq.metrics, "facing_deg")),
                opt(pen),
                opt(metric_f64(&seq.metrics, "object_penetration_pct")),
                opt(metric_f64(&seq.metrics, "floor_penetration_pct")),
                opt(metric_f64(&seq.metrics, "floor_contact_f1")),
                opt(metric_f64(&seq.metrics, "object_contact_f1")),
                opt(metric_f64(&seq.metrics, "floor_contact_precision")),
                opt(metric_f64(&seq.metrics, "floor_contact_recall")),
                opt(metric_f64(&seq.metrics, "object_contact_precision")),
                opt(metric_f64(&seq.metrics, "object_contact_recall")),
                opt(metric_f64(&seq.metrics, "foot_skate_cm")),
                opt(metric_f64(&seq.metrics, "walk_scene_penetration_max_pct")),
                opt(metric_f64(&seq.metrics, "transition_scene_penetration_max_pct")),
                opt(metric_f64(&seq.metrics, "held_scene_penetration_max_pct")),
                opt(metric_f64(&seq.metrics, "transition_object_penetration_hand_max_pct")),
                opt(metric_f64(&seq.metrics, "held_object_penetration_hand_max_pct")),
                opt(metric_f64(&seq.metrics, "object_penetration_depth_max_cm")),
                opt(metric_f64(&seq.metrics, "scene_penetration_depth_max_cm")),
                opt(metric_f64(&seq.metrics, "floor_penetration_max_cm")),
                opt(metric_f64(&seq.metrics, "foot_skate_max_cm")),
                opt(metric_f64(&seq.metrics, "root_step_max_m")),
            ])?;
            // The object's rotation as an axis-angle vector (exactly (0, 0, yaw) without a tilt).
            let object_orient = if pl.untilted() {
                [0.0, 0.0, pl.yaw]
            } else {
                let (axis, angle) = pl.rotation().to_axis_angle();
                (axis * angle).as_vec3().to_array()
            };
            for (f, (pose, t)) in motion.poses.iter().zip(&motion.transl).enumerate() {
                e.1.push(vec![
                    Cell::Str(seq.key.clone()),
                    Cell::I64(f as i64),
                    Cell::F32Vec(t.to_vec()),
                    Cell::F32Vec(pose[0..3].to_vec()),
                    Cell::F32Vec(pose[3..66].to_vec()),
                    Cell::F32Vec(pose[66..69].to_vec()),
                    Cell::F32Vec(pose[69..72].to_vec()),
                    Cell::F32Vec(pose[72..75].to_vec()),
                    Cell::F32Vec(pose[75..120].to_vec()),
                    Cell::F32Vec(pose[120..165].to_vec()),
                    Cell::F32Vec(motion.betas.to_vec()),
                    Cell::F32Vec(vec![0.0; 10]),
                    Cell::F32Vec(pl.translation.to_vec()),
                    Cell::F32Vec(object_orient.to_vec()),
                ])?;
            }
            if p.glb_per_sequence {
                let glb = sequence_glb(task, &p.model_file, &motion, &pl, &seq.key)?;
                out_glbs.push((format!("{split}/sequences/{}.glb", seq.key.replace('/', "__")), glb));
            }
            e.2.insert(pl.scene.clone());
            e.3.insert(pl.object.clone());
            e.4 += motion.frames();
            e.5.push(
                TABLE_43
                    .iter()
                    .map(|c| c.0)
                    .chain(WORST.iter().map(|c| c.0))
                    .map(|k| metric_f64(&seq.metrics, k))
                    .collect(),
            );
            total_frames += motion.frames();
        }
        let mut out = Outcome::ok().metric("sequences", sequences.len()).metric("frames", total_frames);
        for (name, bytes) in out_glbs {
            out = out.part(&name, bytes);
        }
        let mut card_rows = Vec::new();
        for (split, (seqs, frames, scenes, objects, nframes, pens)) in per_split {
            let n = seqs.rows();
            out = out.part(&format!("{split}/sequences.parquet"), seqs.to_parquet()?);
            out = out.part(&format!("{split}/frames.parquet"), frames.to_parquet()?);
            for s in &scenes {
                let item = task.item("scenes", s)?;
                out = out.part(&format!("{split}/scenes/{s}.glb"), y_up_glb(item.part("scene.glb")?, s)?);
            }
            for o in &objects {
                let item = task.item("objects", o)?;
                out = out.part(&format!("{split}/objects/{o}.glb"), y_up_glb(item.part("object.glb")?, o)?);
            }
            card_rows.push(CardRow {
                split,
                sequences: n,
                frames: nframes,
                scenes: scenes.len(),
                objects: objects.len(),
                values: pens,
            });
        }
        out = out.part("README.md", card(p, task, &card_rows).into_bytes());
        Ok(out)
    }
}

/// z up → y up: −90° about x.
const Z_TO_Y: glam::DQuat =
    glam::DQuat::from_xyzw(-std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, std::f64::consts::FRAC_1_SQRT_2);

/// One sequence as an animated GLB: the skinned body (linear blend skinning with the model's
/// four strongest weights per vertex; pose correctives are not expressible in glTF), the
/// object at its pose and the scene, converted from z up to glTF's y up. The conversion C is
/// applied as a change of basis: rest geometry and joints by C, every local joint rotation
/// as C·R·Cᵀ, so the skinned result is C applied to the SMPL-X result.
fn sequence_glb(
    task: &TaskCtx<'_>,
    model_file: &str,
    motion: &Motion,
    pl: &PlacementRow,
    key: &str,
) -> anyhow::Result<Vec<u8>> {
    use geom::gltf_io::{top4_skin, BodyAnimation, GlbWriter, NodeDesc, SkinnedBody};
    let model = body_model(task, model_file)?;
    let betas: Vec<f64> = motion.betas.iter().map(|&b| b as f64).collect();
    let shaped = model.shape(&betas, &[])?;
    let c = Z_TO_Y;
    let conv = |v: glam::DVec3| (c * v).as_vec3().to_array();
    let tris: Vec<[u32; 3]> = model.faces().outer_iter().map(|r| [r[0], r[1], r[2]]).collect();
    let rest =
        geom::Mesh::new(shaped.v_shaped.chunks(3).map(|p| conv(glam::DVec3::new(p[0], p[1], p[2]))).collect(), tris);
    let weights: Vec<f32> = model.weights().iter().map(|&w| w as f32).collect();
    let (sj, sw) = top4_skin(&weights, model.num_joints());
    let names: Vec<String> = body::SMPLX_JOINT_NAMES.iter().map(|s| s.to_string()).collect();
    let joints: Vec<[f32; 3]> = shaped.joints_rest.iter().map(|j| conv(*j)).collect();
    let times: Vec<f32> = (0..motion.frames()).map(|i| (i as f64 / motion.fps) as f32).collect();
    let rotations: Vec<[f32; 4]> = motion
        .poses
        .iter()
        .flat_map(|p| {
            p.chunks(3)
                .map(|aa| {
                    (c * glam::DQuat::from_scaled_axis(glam::DVec3::new(aa[0] as f64, aa[1] as f64, aa[2] as f64))
                        * c.conjugate())
                    .as_quat()
                    .to_array()
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let root: Vec<[f32; 3]> = motion
        .transl
        .iter()
        .map(|t| conv(shaped.pelvis() + glam::DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64)))
        .collect();
    let mut w = GlbWriter::new();
    w.add_skinned_body(&SkinnedBody {
        name: key,
        mesh: &rest,
        joint_names: &names,
        parents: model.parents(),
        joint_positions: &joints,
        skin_joints: &sj,
        skin_weights: &sw,
        animation: Some(BodyAnimation { name: key, times: &times, rotations: &rotations, root_translations: &root }),
    })?;
    let up = |w: &mut GlbWriter, name: &str, mesh: &geom::Mesh, t: [f32; 3], q: glam::DQuat| -> anyhow::Result<()> {
        let id = w.add_mesh(name, mesh)?;
        let mut node = NodeDesc::named(name);
        node.translation = conv(glam::DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64));
        node.rotation = (c * q * c.conjugate()).as_quat().to_array();
        node.mesh = Some(id);
        w.add_node(node)?;
        Ok(())
    };
    let obj = task.item("objects", &pl.object)?;
    let object = geom::gltf_io::read_gltf_bytes(obj.part("object.glb")?, &pl.object)?;
    // The object mesh is in its resting frame: convert its vertices, place it by node.
    let mut object_y = object.clone();
    for p in &mut object_y.positions {
        *p = conv(glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
    }
    object_y.normals = None;
    up(&mut w, &pl.object, &object_y, pl.translation, pl.rotation())?;
    let scene = task.item("scenes", &pl.scene)?;
    let mut scene_mesh = geom::gltf_io::read_gltf_bytes(scene.part("scene.glb")?, &pl.scene)?;
    for p in &mut scene_mesh.positions {
        *p = conv(glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
    }
    scene_mesh.normals = None;
    up(&mut w, &pl.scene, &scene_mesh, [0.0; 3], glam::DQuat::IDENTITY)?;
    Ok(w.to_bytes())
}

/// One split's row of the card: its counts and, per sequence, the values of [`TABLE_43`]'s
/// then [`WORST`]'s columns.
struct CardRow<'a> {
    split: &'a str,
    sequences: usize,
    frames: usize,
    scenes: usize,
    objects: usize,
    values: Vec<Vec<f64>>,
}

impl CardRow<'_> {
    /// Mean and largest value of column `k` over the sequences that have it.
    fn mean_max(&self, k: usize) -> Option<(f64, f64)> {
        let v: Vec<f64> = self.values.iter().map(|r| r[k]).filter(|x| x.is_finite()).collect();
        (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64, v.iter().copied().fold(f64::MIN, f64::max)))
    }
}

fn card(p: &ExportParams, task: &TaskCtx<'_>, rows: &[CardRow<'_>]) -> String {
    let info = task.args;
    let title = if p.title.is_empty() { "MOGRAS-style dataset" } else { p.title.as_str() };
    let mut s = String::new();
    let _ = writeln!(s, "# {title}\n");
    let _ = writeln!(
        s,
        "Generated by `mogras run {}` (seed {}).\n",
        info["config_file"].as_str().unwrap_or("?"),
        info["seed"]
    );
    let _ = writeln!(s, "Sequences are walks that end facing a placed object within arm's reach, a transition and the grasp held; scenes and objects are disjoint across splits.\n");
    let (ts, tf): (usize, usize) = (rows.iter().map(|r| r.sequences).sum(), rows.iter().map(|r| r.frames).sum());
    let (tsc, to): (usize, usize) = (rows.iter().map(|r| r.scenes).sum(), rows.iter().map(|r| r.objects).sum());
    let _ = writeln!(s, "## Size (the columns of thesis table 4.1)\n\n| samples | frames | scenes | objects |\n|---:|---:|---:|---:|\n| {ts} | {tf} | {tsc} | {to} |\n");
    let _ = writeln!(s, "## Splits (as thesis table 4.2)\n\n| split | motion samples | frames | scenes | objects |\n|---|---:|---:|---:|---:|");
    for r in rows {
        let _ = writeln!(s, "| {} | {} | {} | {} | {} |", r.split, r.sequences, r.frames, r.scenes, r.objects);
    }
    let pct = |a: usize, b: usize| if b == 0 { 0.0 } else { 100.0 * a as f64 / b as f64 };
    let shares: Vec<String> = rows
        .iter()
        .map(|r| {
            format!(
                "{} {:.1} % of the samples, {:.1} % of the scenes, {:.1} % of the objects",
                r.split,
                pct(r.sequences, ts),
                pct(r.scenes, tsc),
                pct(r.objects, to)
            )
        })
        .collect();
    let _ = writeln!(s, "\nShares: {}.\n", shares.join("; "));
    let cell = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.3}"));
    let _ = writeln!(s, "## Quality as in thesis table 4.3 (means over sequences)\n\nThe thesis's definitions (the `pen_filter` stage, over every frame, walk included): scene penetration = share of body vertices inside occupied voxels of the prepared scene (every voxel under an occupied one occupied), mean over frames; object penetration = share of all body vertices with a negative signed distance to the object, mean over frames; floor penetration = share of foot vertices more than 1 cm below the floor; object contact: body vertices within 5 mm of the object over the frames holding the grasp against the grasp candidate's intended contacts; floor contact: against the source clip's own contacts (lowest foot vertex within 3 cm of the floor and foot speed below 0.25 m/s; over the walk the sequence is that clip moved rigidly, so only the transition and the held frames can differ: no threshold); foot skate = horizontal foot travel per frame while in contact. These means dilute: a sequence can pass through furniture at a few frames and stay near zero here. `-`: no value in the split.\n");
    let heads: Vec<&str> = TABLE_43.iter().map(|c| c.1).collect();
    let _ = writeln!(s, "| split | {} |\n|---|{}", heads.join(" | "), "---:|".repeat(heads.len()));
    for r in rows {
        let cells: Vec<String> = (0..TABLE_43.len()).map(|k| cell(r.mean_max(k).map(|m| m.0))).collect();
        let _ = writeln!(s, "| {} | {} |", r.split, cells.join(" | "));
    }
    // Thresholds from the filter stage's params as this run used them.
    let filter_params = info["stages"]
        .as_array()
        .and_then(|st| st.iter().find(|x| x["kind"] == "pen_filter"))
        .map(|x| x["params"].clone())
        .unwrap_or(serde_json::Value::Null);
    // The column `c` is bounded by the param `max_c` (none when unset or not a number).
    let threshold = |col: &str| match filter_params[format!("max_{col}")].as_f64() {
        Some(t) => format!("≤ {t}"),
        None => "none".to_string(),
    };
    let _ = writeln!(s, "\n## Worst frames per segment, and the thresholds the filter applies\n\nEvery sequence has three segments: the walk (the aligned clip), the transition (the infilled frames) and the held grasp. The filter rejects a sequence when any of these exceeds its threshold at any frame; the table gives, over the accepted sequences of each split, the mean and the largest value.\n");
    let split_heads: Vec<String> = rows.iter().map(|r| format!("{0} mean | {0} max", r.split)).collect();
    let _ = writeln!(
        s,
        "| measure | threshold | {} |\n|---|---|{}",
        split_heads.join(" | "),
        "---:|".repeat(2 * rows.len())
    );
    for (k, (col, what, param)) in WORST.iter().enumerate() {
        let cells: Vec<String> = rows
            .iter()
            .map(|r| match r.mean_max(TABLE_43.len() + k) {
                Some((m, x)) => format!("{m:.3} | {x:.3}"),
                None => "- | -".to_string(),
            })
            .collect();
        let t = if *param { threshold(col) } else { "none".to_string() };
        let _ = writeln!(s, "| `{col}`: {what} | {t} | {} |", cells.join(" | "));
    }
    let f = &info["filter"];
    if let (Some(acc), Some(rej)) = (f["accepted"].as_u64(), f["rejected"].as_u64()) {
        let seen = acc + rej;
        let share = |n: u64| if seen == 0 { 0.0 } else { 100.0 * n as f64 / seen as f64 };
        let _ = writeln!(s, "\n## What the filter rejected\n\nOf {seen} sequences filtered, {acc} accepted and {rej} rejected ({:.1} %). Per check, the sequences that failed it (a sequence failing several counts under each):\n\n| check | threshold | rejected | % of filtered |\n|---|---|---:|---:|", share(rej));
        if let Some(by) = f["by_check"].as_object() {
            for (check, n) in by {
                let n = n.as_u64().unwrap_or(0);
                let t = threshold(check);
                let _ = writeln!(s, "| `{check}` | {t} | {n} | {:.1} |", share(n));
            }
        }
    }
    let _ = writeln!(s, "\n## Stages\n\n| stage | kind | code version |\n|---|---|---|");
    if let Some(stages) = info["stages"].as_array() {
        for st in stages {
            let _ = writeln!(
                s,
                "| {} | {} | {} |",
                st["name"].as_str().unwrap_or(""),
                st["kind"].as_str().unwrap_or(""),
                st["code_version"].as_str().unwrap_or("")
            );
        }
    }
    let _ = writeln!(
        s,
        "\n## Inputs\n\nContent digests (blake3) of the upstream results this export read, per stage slot:\n"
    );
    let mut by_slot: BTreeMap<String, blake3::Hasher> = BTreeMap::new();
    for (slot, key, digest) in task.item_digests() {
        let h = by_slot.entry(slot).or_default();
        h.update(key.as_bytes());
        h.update(digest.as_bytes());
    }
    for (slot, h) in by_slot {
        let _ = writeln!(s, "- `{slot}`: {}", h.finalize().to_hex());
    }
    let _ = writeln!(s, "\n## Config\n\n```toml\n{}```", info["config"].as_str().unwrap_or(""));
    if let Some(o) = info["overrides"].as_array().filter(|o| !o.is_empty()) {
        let list: Vec<String> = o.iter().filter_map(|v| v.as_str().map(|s| format!("`--set {s}`"))).collect();
        let _ = writeln!(s, "\nOverrides on the command line: {}", list.join(", "));
    }
    s
}
