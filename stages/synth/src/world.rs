//! `generate`: writes the whole synthetic world under one folder, in the real layouts, and a
//! manifest of every file with its size and blake3 digest. Deterministic for a seed.
use crate::humanoid::{model_npz_bytes, synthetic_model_arrays};
use crate::motion::{generate as generate_motion, to_amass, MotionKind, MotionSpec, PathShape, FPS};
use crate::objects::{object_mesh, OBJECT_NAMES};
use crate::scene::{generate_scene, labels_tsv, Scene, SceneOptions};
use body::BodyModel;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("writing {what}: {source}")]
    Geom { what: String, source: geom::Error },
    #[error("body model: {0}")]
    Body(#[from] body::BodyError),
    #[error("writing {what}: {source}")]
    Json { what: String, source: serde_json::Error },
    #[error("{0}")]
    Options(String),
}

fn json_err(what: &str) -> impl FnOnce(serde_json::Error) -> SynthError + '_ {
    move |source| SynthError::Json { what: what.to_string(), source }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// Small enough that the whole pipeline runs on it in about a minute.
    Demo,
    /// The thesis's split proportions (METHOD.md) at reduced scale.
    Mogras,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SynthOptions {
    pub preset: Preset,
    pub scenes: usize,
    pub clips: usize,
    pub objects: usize,
    pub seed: u64,
}

impl SynthOptions {
    pub fn preset(preset: Preset, seed: u64) -> Self {
        match preset {
            Preset::Demo => SynthOptions { preset, scenes: 4, clips: 40, objects: 6, seed },
            Preset::Mogras => SynthOptions { preset, scenes: 19, clips: 120, objects: 16, seed },
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ManifestEntry {
    pub path: String,
    pub bytes: u64,
    pub blake3: String,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub generator: String,
    pub options: Value,
    pub counts: Value,
    pub files: Vec<ManifestEntry>,
}

struct Writer {
    root: PathBuf,
    files: Vec<ManifestEntry>,
}

impl Writer {
    fn put(&mut self, rel: &str, bytes: &[u8]) -> Result<(), SynthError> {
        let path = self.root.join(rel);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|source| SynthError::Io { path: parent.to_path_buf(), source })?;
        }
        std::fs::write(&path, bytes).map_err(|source| SynthError::Io { path: path.clone(), source })?;
        self.files.push(ManifestEntry {
            path: rel.to_string(),
            bytes: bytes.len() as u64,
            blake3: blake3::hash(bytes).to_hex().to_string(),
        });
        Ok(())
    }
    fn json(&mut self, rel: &str, v: &impl Serialize) -> Result<(), SynthError> {
        let s = serde_json::to_string_pretty(v).map_err(json_err(rel))?;
        self.put(rel, s.as_bytes())
    }
}

fn geom_err(what: &str) -> impl FnOnce(geom::Error) -> SynthError + '_ {
    move |source| SynthError::Geom { what: what.to_string(), source }
}

/// Subsets: the HUMANISE ones plus one it does not keep.
const SUBSETS: [&str; 8] = ["ACCAD", "BMLmovi", "BMLrub", "CMU", "EyesJapanDataset", "MPIHDM05", "KIT", "SFU"];

/// What a clip is, what its labels are, and what the walk filter must make of it.
#[derive(Clone, Debug, Serialize)]
pub struct ClipTruth {
    pub sid: String,
    pub split: String,
    pub feat_p: String,
    pub smplx_path: String,
    pub duration: f64,
    pub motion: MotionKind,
    /// Largest distance (m) by which an ankle target was beyond the leg's reach (the foot then
    /// slides by up to that much), for audit.
    pub max_reach_deficit_m: f64,
    /// Ground-truth foot contact: per foot, the [first, last] frame ranges (inclusive, 120 fps
    /// frame indices of the clip) during which that foot is planted.
    pub foot_contact: FootContact,
    /// Segments (start, end, act_cat) as labelled, and whether the walk filter should keep each.
    pub segments: Vec<SegmentTruth>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct FootContact {
    pub left: Vec<[usize; 2]>,
    pub right: Vec<[usize; 2]>,
}

/// Frame ranges where `flags` holds.
fn runs(flags: impl Iterator<Item = bool>) -> Vec<[usize; 2]> {
    let mut out = Vec::new();
    let mut start = None;
    let mut last = 0;
    for (i, f) in flags.enumerate() {
        match (f, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push([s, i - 1]);
                start = None;
            }
            _ => {}
        }
        last = i;
    }
    if let Some(s) = start {
        out.push([s, last]);
    }
    out
}

#[derive(Clone, Debug, Serialize)]
pub struct SegmentTruth {
    pub seg_id: String,
    pub start_t: f64,
    pub end_t: f64,
    pub act_cat: Vec<String>,
    pub from_sequence_label: bool,
    pub keep: bool,
    pub reason: String,
}

fn label(act_cat: &[&str], raw: &str, seg_id: &str, span: Option<(f64, f64)>) -> Value {
    let mut v = json!({"act_cat": act_cat, "proc_label": raw, "raw_label": raw, "seg_id": seg_id});
    if let Some((a, b)) = span {
        v["start_t"] = json!(a);
        v["end_t"] = json!(b);
    }
    v
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

/// Names as the real subsets spell them, some with spaces (which the SMPL-X paths replace by `_`).
fn clip_names(subset: &str, k: usize) -> (String, String) {
    match subset {
        "ACCAD" => (format!("Female{}Walking c3d", 1 + k % 3), format!("B{} - walk{}", 3 + k, 1 + k % 2)),
        "BMLmovi" => (format!("Subject_{}_F_MoSh", 10 + k), format!("Subject_{}_F_{}", 10 + k, 1 + k % 7)),
        "BMLrub" => (format!("rub{:03}", 20 + k), format!("0{:03}_walking{}", 10 + k, 1 + k % 3)),
        "CMU" => (format!("{}", 100 + k), format!("{}_{:02}", 100 + k, 1 + k % 9)),
        "EyesJapanDataset" => (format!("hamada{}", k), format!("walk-{:02}-normal-hamada", k)),
        "MPIHDM05" => (
            ["bk", "dg", "mm", "tr"][k % 4].to_string(),
            format!("HDM_{}_01-0{}_01_120", ["bk", "dg", "mm", "tr"][k % 4], k % 9),
        ),
        "KIT" => (format!("{}", 3 + k), format!("walking_medium{:02}", k)),
        _ => (format!("{:04}", k), format!("{:04}_Walking00{}", k, k % 4)),
    }
}

struct ClipPlan {
    truth: ClipTruth,
    babel: Value,
    spec: MotionSpec,
}

fn plan_clips(n: usize, seed: u64) -> Vec<ClipPlan> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xc11b);
    let mut out = Vec::new();
    for i in 0..n {
        // the categories cycle so that every world, however small, has each kind
        let category = i % 11;
        let subset = if category == 10 { "SFU" } else { SUBSETS[rng.random_range(0..7)] };
        let (subject, name) = clip_names(subset, i);
        let feat_p = format!("{subset}/{subset}/{subject}/{name}_poses.npz");
        let smplx_path = geom::babel::amass_smplx_path(&feat_p);
        let sid = format!("{}", 7000 + i);
        let walk = |rng: &mut ChaCha8Rng| -> MotionKind {
            let path = match rng.random_range(0..3) {
                0 => PathShape::Straight,
                1 => PathShape::Curved {
                    curvature: rng.random_range(0.2..0.6) * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
                },
                _ => PathShape::Turn {
                    after: rng.random_range(0.4..1.2),
                    angle: rng.random_range(1.0..2.5) * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
                    radius: rng.random_range(0.5..1.0),
                },
            };
            let speed_change = if rng.random_bool(0.4) { rng.random_range(-0.3..0.4) } else { 0.0 };
            MotionKind::Walk { path, speed: rng.random_range(0.6..1.1), speed_change }
        };
        let r = |rng: &mut ChaCha8Rng, a: f64, b: f64| round3(rng.random_range(a..b));
        let (kind, dur, frame_segments, seq_cat): (
            MotionKind,
            f64,
            Option<Vec<(f64, f64, Vec<&str>, &str)>>,
            Vec<&str>,
        ) = match category {
            0 | 5 => {
                let d = r(&mut rng, 1.5, 3.8);
                let cats = if category == 5 { vec!["walk", "turn"] } else { vec!["walk"] };
                (walk(&mut rng), d, Some(vec![(0.0, d, cats, "walk")]), vec!["walk"])
            }
            1 => {
                let d = r(&mut rng, 5.0, 6.0);
                let a = r(&mut rng, 1.5, 3.5);
                (
                    walk(&mut rng),
                    d,
                    Some(vec![
                        (0.0, a, vec!["walk"], "walk"),
                        (a, round3(a + 0.5), vec!["walk"], "walk"),
                        (round3(a + 0.5), d, vec!["turn"], "turn around"),
                    ]),
                    vec!["walk", "turn"],
                )
            }
            2 => {
                let d = r(&mut rng, 4.4, 5.5);
                (walk(&mut rng), d, Some(vec![(0.0, d, vec!["walk"], "walk forward")]), vec!["walk"])
            }
            3 => (walk(&mut rng), r(&mut rng, 1.2, 3.5), None, vec!["walk"]),
            4 => (walk(&mut rng), r(&mut rng, 4.5, 5.0), None, vec!["walk"]),
            6 => (MotionKind::Stand, r(&mut rng, 1.5, 3.0), Some(vec![]), vec!["stand"]),
            7 => (MotionKind::Wave, r(&mut rng, 1.5, 3.0), Some(vec![]), vec!["wave", "gesture"]),
            8 => (MotionKind::Squat, r(&mut rng, 1.5, 3.0), Some(vec![]), vec!["squat"]),
            9 => (MotionKind::Reach, r(&mut rng, 1.5, 3.0), Some(vec![]), vec!["reach"]),
            _ => {
                let d = r(&mut rng, 1.5, 3.5);
                (walk(&mut rng), d, Some(vec![(0.0, d, vec!["walk"], "walk")]), vec!["walk"])
            }
        };
        // non-walking clips carry one frame label over the whole clip
        let frame_segments =
            frame_segments.map(|s| if s.is_empty() { vec![(0.0, dur, seq_cat.clone(), seq_cat[0])] } else { s });
        let kept_subset = subset != "SFU";
        let verdict = |start: f64, end: f64, cats: &[&str]| -> (bool, String) {
            let len = end - start;
            if !cats.iter().any(|c| geom::babel::mentions_walk(c)) {
                (false, "not a walk".into())
            } else if !kept_subset {
                (false, format!("subset {subset} is not one HUMANISE keeps"))
            } else if len < 1.0 {
                (false, format!("too short ({len:.2} s)"))
            } else if len > 4.0 {
                (false, format!("too long ({len:.2} s)"))
            } else {
                (true, "walk of 1-4 s".into())
            }
        };
        let mut segments = Vec::new();
        let frame_ann = match &frame_segments {
            None => {
                let (keep, reason) = verdict(0.0, dur, &seq_cat);
                segments.push(SegmentTruth {
                    seg_id: format!("{sid}-seq"),
                    start_t: 0.0,
                    end_t: dur,
                    act_cat: seq_cat.iter().map(|s| s.to_string()).collect(),
                    from_sequence_label: true,
                    keep,
                    reason: format!("{reason} (no frame labels: the sequence label over the whole clip)"),
                });
                Value::Null
            }
            Some(segs) => {
                let labels: Vec<Value> = segs
                    .iter()
                    .enumerate()
                    .map(|(k, (a, b, cats, raw))| {
                        let seg_id = format!("{sid}-{k}");
                        let (keep, reason) = verdict(*a, *b, cats);
                        segments.push(SegmentTruth {
                            seg_id: seg_id.clone(),
                            start_t: *a,
                            end_t: *b,
                            act_cat: cats.iter().map(|s| s.to_string()).collect(),
                            from_sequence_label: false,
                            keep,
                            reason,
                        });
                        label(cats, raw, &seg_id, Some((*a, *b)))
                    })
                    .collect();
                json!({"anntr_id": "synth", "babel_lid": format!("{sid}-f"), "mul_act": segs.len() > 1, "labels": labels})
            }
        };
        let seq_ann = json!({"anntr_id": "synth", "babel_lid": format!("{sid}-s"), "mul_act": seq_cat.len() > 1, "labels": [label(&seq_cat, seq_cat[0], &format!("{sid}-seq"), None)]});
        let split = if i % 5 == 4 { "val" } else { "train" };
        let babel = json!({"babel_sid": 7000 + i, "dur": dur, "feat_p": feat_p, "url": format!("synthetic/{sid}.mp4"), "seq_ann": seq_ann, "frame_ann": frame_ann});
        let spec = MotionSpec {
            kind: kind.clone(),
            duration: dur,
            start: [round3(rng.random_range(-2.0..2.0)), round3(rng.random_range(-2.0..2.0))],
            heading: round3(rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)),
            betas: (0..10).map(|k| if k < 4 { round3(rng.random_range(-1.5..1.5)) } else { 0.0 }).collect(),
        };
        out.push(ClipPlan {
            truth: ClipTruth {
                sid,
                split: split.into(),
                feat_p,
                smplx_path,
                duration: dur,
                motion: kind,
                max_reach_deficit_m: 0.0,
                foot_contact: FootContact::default(),
                segments,
            },
            babel,
            spec,
        });
    }
    out
}

fn write_scene(w: &mut Writer, s: &Scene) -> Result<usize, SynthError> {
    let dir = format!("scannet/scans/{}", s.name);
    let mut mesh = geom::Mesh::new(s.positions.clone(), s.triangles.clone());
    mesh.colors = Some(s.colors.clone());
    let ply = geom::ply::write_ply_bytes_with(&mesh, geom::ply::PlyLayout::ScanNetMesh).map_err(geom_err(&s.name))?;
    w.put(&format!("{dir}/{}_vh_clean_2.ply", s.name), &ply)?;
    mesh.labels = Some(s.labels.clone());
    let ply = geom::ply::write_ply_bytes_with(&mesh, geom::ply::PlyLayout::ScanNetLabels).map_err(geom_err(&s.name))?;
    w.put(&format!("{dir}/{}_vh_clean_2.labels.ply", s.name), &ply)?;
    let segs = json!({"params": {"kThresh": "0.0001", "segMinVerts": "20", "minPoints": "750", "maxPoints": "30000", "thinThresh": "0.05", "flatThresh": "0.001", "minLength": "0.02", "maxLength": "1"}, "sceneId": s.name, "segIndices": s.segments});
    w.put(
        &format!("{dir}/{}_vh_clean_2.0.010000.segs.json", s.name),
        serde_json::to_string(&segs).map_err(json_err("segs.json"))?.as_bytes(),
    )?;
    let groups: Vec<Value> = s
        .groups
        .iter()
        .map(|(id, raw, segs)| json!({"id": id - 1, "objectId": id - 1, "segments": segs, "label": raw}))
        .collect();
    let agg = json!({"sceneId": format!("scannet.{}", s.name), "appId": "synth", "segGroups": groups, "segmentsFile": format!("scannet.{}_vh_clean_2.0.010000.segs.json", s.name)});
    w.put(
        &format!("{dir}/{}.aggregation.json", s.name),
        serde_json::to_string(&agg).map_err(json_err("aggregation.json"))?.as_bytes(),
    )?;
    let mut txt = format!("sceneType = {}\nnumColorFrames = 0\nnumDepthFrames = 0\n", s.room_kind);
    if let Some(m) = s.axis_alignment {
        txt = format!(
            "axisAlignment = {}\n{txt}",
            m.iter().flatten().map(|x| format!("{x:.9}")).collect::<Vec<_>>().join(" ")
        );
    }
    w.put(&format!("{dir}/{}.txt", s.name), txt.as_bytes())?;
    // ground truth beside the scene
    let (x0, y0) = s.floor_polygon.iter().fold((f64::INFINITY, f64::INFINITY), |a, p| (a.0.min(p[0]), a.1.min(p[1])));
    let (x1, y1) =
        s.floor_polygon.iter().fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| (a.0.max(p[0]), a.1.max(p[1])));
    let spacing = 0.1;
    let nx = ((x1 - x0) / spacing).floor() as usize + 1;
    let ny = ((y1 - y0) / spacing).floor() as usize + 1;
    let heights: Vec<Vec<f64>> = (0..ny)
        .map(|iy| (0..nx).map(|ix| round6(s.warp.height(x0 + ix as f64 * spacing, y0 + iy as f64 * spacing))).collect())
        .collect();
    let floor = json!({
        "format": "mogras synthetic floor truth v1",
        "frame": "aligned: the stored mesh after its axisAlignment (identity when the .txt has none); z up, metres",
        "model": "floor_z(x, y) = z0 + tilt[0] * x + tilt[1] * y + sum_k bumps[k].amplitude * exp(-((x - cx_k)^2 + (y - cy_k)^2) / (2 * bumps[k].sigma^2))",
        "applied_to": "every vertex of the scene: a point at height h above the flat floor lies at floor_z(x, y) + h, so furniture moves with the floor under it",
        "z0": s.warp.z0,
        "tilt": s.warp.tilt,
        "bumps": s.warp.bumps,
        "noise_sigma_m": 0.003,
        "floor_polygon": s.floor_polygon,
        "grid": {"origin": [x0, y0], "spacing": spacing, "nx": nx, "ny": ny, "layout": "heights[iy][ix] = floor_z(origin[0] + ix * spacing, origin[1] + iy * spacing)", "heights": heights},
    });
    w.json(&format!("{dir}/floor_truth.json"), &floor)?;
    w.json(&format!("{dir}/scene_truth.json"), &json!({"scene": s.name, "room": s.room_kind, "frame": "aligned, unwarped floor at z = 0 (heights above the floor)", "instances": s.truth}))?;
    Ok(s.triangles.len())
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// Split sizes by the thesis's proportions (427/27/53 scenes, 37/4/6 objects), at least one each.
fn split_counts(n: usize, props: [f64; 3]) -> [usize; 3] {
    if n < 3 {
        return [n, 0, 0];
    }
    let total: f64 = props.iter().sum();
    let val = ((n as f64 * props[1] / total).round() as usize).max(1);
    let test = ((n as f64 * props[2] / total).round() as usize).max(1);
    [n - val - test, val, test]
}

/// Removes the files a previous run listed in `out_dir/manifest.json`, so that a smaller world
/// written over a larger one leaves no stale scenes or clips for the readers to find. Only
/// relative paths inside `out_dir` are touched; anything else there is left alone.
fn remove_previous_world(out_dir: &Path) -> Result<(), SynthError> {
    let path = out_dir.join("manifest.json");
    let Ok(bytes) = std::fs::read(&path) else { return Ok(()) };
    let old: Manifest = serde_json::from_slice(&bytes).map_err(json_err("the previous manifest.json"))?;
    for f in &old.files {
        let rel = Path::new(&f.path);
        if rel.is_absolute() || rel.components().any(|c| !matches!(c, std::path::Component::Normal(_))) {
            continue;
        }
        let file = out_dir.join(rel);
        match std::fs::remove_file(&file) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(source) => return Err(SynthError::Io { path: file, source }),
        }
    }
    Ok(())
}

/// Writes the world under `out_dir` and returns its manifest (also written as `manifest.json`).
/// Files of an earlier world listed in an existing `manifest.json` there are removed first.
pub fn generate(opts: &SynthOptions, out_dir: &Path) -> Result<Manifest, SynthError> {
    if opts.objects > OBJECT_NAMES.len() {
        return Err(SynthError::Options(format!(
            "--objects {} is more than the {} object kinds",
            opts.objects,
            OBJECT_NAMES.len()
        )));
    }
    remove_previous_world(out_dir)?;
    let mut w = Writer { root: out_dir.to_path_buf(), files: Vec::new() };
    let arrays = synthetic_model_arrays();
    w.put("body/SMPLX_NEUTRAL.npz", &model_npz_bytes(&arrays).map_err(geom_err("body model"))?)?;
    let model = BodyModel::from_arrays(arrays)?;
    // motions and their labels
    let plans = plan_clips(opts.clips, opts.seed);
    let mut train = serde_json::Map::new();
    let mut val = serde_json::Map::new();
    let mut total_frames = 0;
    let mut plans = plans;
    for p in plans.iter_mut() {
        let motion = generate_motion(&model, &p.spec)?;
        p.truth.max_reach_deficit_m = (motion.max_reach_deficit * 1e6).round() / 1e6;
        p.truth.foot_contact = FootContact {
            left: runs(motion.stance.iter().map(|s| s[0])),
            right: runs(motion.stance.iter().map(|s| s[1])),
        };
        total_frames += motion.poses.len();
        let bytes =
            geom::npz::write_amass_bytes(&to_amass(&motion, &p.spec.betas)).map_err(geom_err(&p.truth.smplx_path))?;
        w.put(&format!("amass/{}", p.truth.smplx_path), &bytes)?;
        let map = if p.truth.split == "val" { &mut val } else { &mut train };
        map.insert(p.truth.sid.clone(), p.babel.clone());
    }
    w.json("babel/train.json", &train)?;
    w.json("babel/val.json", &val)?;
    let truths: Vec<&ClipTruth> = plans.iter().map(|p| &p.truth).collect();
    w.json("babel/walk_truth.json", &json!({"rules": "HUMANISE: \\bwalk\\b in a frame label's act_cat (else the sequence label over the whole clip), 1-4 s, subsets ACCAD BMLmovi BMLrub CMU EyesJapanDataset MPIHDM05 KIT", "fps": FPS, "clips": truths}))?;
    // scenes
    w.put("scannet/scannetv2-labels.combined.tsv", labels_tsv().as_bytes())?;
    let mut scene_names = Vec::new();
    let mut triangles = Vec::new();
    for k in 0..opts.scenes {
        let name = format!("scene{k:04}_00");
        let scene = generate_scene(&SceneOptions {
            name: name.clone(),
            seed: opts.seed.wrapping_mul(1_000_003).wrapping_add(k as u64),
            kind: k,
            with_alignment: k % 4 != 3,
        });
        triangles.push(write_scene(&mut w, &scene)?);
        scene_names.push(name);
    }
    // objects
    let mut object_names = Vec::new();
    for name in OBJECT_NAMES.iter().take(opts.objects) {
        let mesh = object_mesh(name).ok_or_else(|| SynthError::Options(format!("unknown object {name}")))?;
        w.put(&format!("objects/{name}.ply"), &geom::ply::write_ply_bytes(&mesh))?;
        object_names.push(name.to_string());
    }
    // splits with the thesis's proportions, disjoint in scenes and objects
    let sc = split_counts(scene_names.len(), [427.0, 27.0, 53.0]);
    let oc = split_counts(object_names.len(), [37.0, 4.0, 6.0]);
    let cut = |names: &[String], c: [usize; 3]| json!({"train": names[..c[0]], "val": names[c[0]..c[0] + c[1]], "test": names[c[0] + c[1]..]});
    w.json("splits.json", &json!({"proportions": "thesis tables 4.1/4.2: scenes 427/27/53, objects 37/4/6, sequences 11479/932/1827", "scenes": cut(&scene_names, sc), "objects": cut(&object_names, oc)}))?;
    let mut files = std::mem::take(&mut w.files);
    files.sort_by(|a, b| a.path.cmp(&b.path));
    let manifest = Manifest {
        generator: format!("mogras-synth {}", env!("CARGO_PKG_VERSION")),
        options: serde_json::to_value(opts).map_err(json_err("manifest.json"))?,
        counts: json!({"scenes": opts.scenes, "clips": opts.clips, "frames": total_frames, "objects": opts.objects, "scene_triangles": triangles}),
        files,
    };
    let bytes = serde_json::to_string_pretty(&manifest).map_err(json_err("manifest.json"))?;
    let path = out_dir.join("manifest.json");
    std::fs::write(&path, bytes).map_err(|source| SynthError::Io { path, source })?;
    Ok(manifest)
}

#[cfg(test)]
mod tests {
    use super::runs;

    #[test]
    fn contact_runs() {
        assert_eq!(runs([true, true, false, true].into_iter()), vec![[0, 1], [3, 3]]);
        assert_eq!(runs([false, false].into_iter()), Vec::<[usize; 2]>::new());
        assert_eq!(runs([false, true, true].into_iter()), vec![[1, 2]]);
    }
}
