//! Writes the report folder: `index.html`, the page's scripts (`assets/`), and the data
//! files under `data/` that the page loads when it needs them (the item table, one file per
//! sequence, per scene, per object, and the body model).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rayon::prelude::*;
use serde_json::{json, Value};

use super::enc::{f32_bytes, i16_bytes, packed, u16_bytes, u32_bytes, write_script};
use super::run::{sequence_stages, RunDir, StageData};
use super::table::Column;

/// Axis-angle values are stored as int16 multiples of this (±3.9 rad), frame to frame
/// differences (wrapping), so that smooth motion compresses well.
pub const POSE_STEP: f32 = 1.2e-4;

/// The built site, for the command's summary line.
pub struct Built {
    pub sequences: usize,
    pub scenes: usize,
    pub objects: usize,
    pub body: Option<PathBuf>,
    pub bytes: u64,
    pub warnings: Vec<String>,
}

/// Where the page's bundled scripts are: `MOGRAS_REPORT_ASSETS`, or `tools/report/dist` of
/// the source tree this binary was built from (`make build` bundles them there).
pub fn assets_dir() -> PathBuf {
    match std::env::var_os("MOGRAS_REPORT_ASSETS") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/report/dist"),
    }
}

const ASSETS: [&str; 2] = ["report.js", "report.css"];

fn copy_assets(out: &Path) -> Result<()> {
    let src = assets_dir();
    let dst = out.join("assets");
    std::fs::create_dir_all(&dst).with_context(|| format!("creating {}", dst.display()))?;
    for a in ASSETS {
        let from = src.join(a);
        if !from.is_file() {
            anyhow::bail!(
                "{}: the report's scripts are not built (run `make report-assets`, which runs `npm ci` and the bundler in tools/report, or set MOGRAS_REPORT_ASSETS)",
                from.display()
            );
        }
        std::fs::copy(&from, dst.join(a))
            .with_context(|| format!("copying {} into {}", from.display(), dst.display()))?;
    }
    Ok(())
}

fn index_html(title: &str) -> String {
    let esc = title.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
    format!(
        "<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{esc}</title>\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <link rel=\"icon\" href=\"data:,\">\n<link rel=\"stylesheet\" href=\"assets/report.css\">\n</head>\n<body>\n\
         <div id=\"app\"><p class=\"loading\">Loading the report…</p></div>\n\
         <script src=\"assets/report.js\"></script>\n<script src=\"data/run.js\"></script>\n</body>\n</html>\n"
    )
}

/// The stage upstream of `stage` bound to `slot`, else the first stage whose items are of type
/// `ty`.
fn upstream<'a>(run: &'a RunDir, stage: Option<&StageData>, slot: &str, ty: &str) -> Option<&'a StageData> {
    if let Some(name) = stage.and_then(|s| run.input(&s.status.name, slot)) {
        if let Some(s) = run.stage(name) {
            return Some(s);
        }
    }
    run.stages.iter().rev().find(|s| s.output_type() == Some(ty) && s.index.is_some())
}

/// One row of the item browser: a sequence followed through the sequence stages.
struct Seq {
    key: String,
    /// Per sequence stage, its row in that stage's audit table.
    rows: Vec<Option<usize>>,
    status: String,
    stage: String,
    reason: String,
    /// The stage whose `motion.parquet` the viewer plays.
    motion_from: Option<usize>,
}

fn follow(key: &str, chain: &[&StageData], rows_by_key: &[HashMap<String, usize>]) -> Seq {
    let rows: Vec<Option<usize>> = rows_by_key.iter().map(|m| m.get(key).copied()).collect();
    let mut s = Seq {
        key: key.to_string(),
        rows,
        status: String::new(),
        stage: String::new(),
        reason: String::new(),
        motion_from: None,
    };
    for (k, st) in chain.iter().enumerate() {
        let Some(r) = s.rows[k] else { break };
        let audit = st.audit.as_ref().expect("chain stages have audit tables");
        let outcome =
            audit.get("outcome").map(|c| c.json(r)).and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
        s.stage = st.status.name.clone();
        let has_motion = st.item(key).is_some_and(|i| i.parts.contains_key("motion.parquet"));
        if has_motion {
            s.motion_from = Some(k);
        }
        if outcome != "ok" {
            s.status = outcome;
            s.reason =
                audit.get("reason").map(|c| c.json(r)).and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
            return s;
        }
        s.status = if k + 1 == chain.len() { "accepted".into() } else { "pending".into() };
    }
    if s.status == "pending" {
        s.reason = format!(
            "not in stage `{}` of the last run",
            chain[s.rows.iter().take_while(|r| r.is_some()).count()].status.name
        );
    }
    s
}

#[derive(Clone)]
struct Placement {
    split: String,
    translation: [f32; 3],
    yaw: f32,
    /// The resting pose's tilt (quaternion x, y, z, w) when there is one; runs that predate
    /// the column have none.
    tilt: Option<[f32; 4]>,
    receptacle: String,
}

fn read_placement(run: &RunDir, stage: &StageData, key: &str) -> Result<Placement> {
    let t = run.part_table(stage, key, "placement.parquet")?;
    let (tr, w) = t.f32_vecs("translation")?;
    anyhow::ensure!(
        t.rows >= 1 && w == 3,
        "{}/{key}/placement.parquet: expected one row with a 3-vector translation",
        stage.status.name
    );
    Ok(Placement {
        split: t.strings("split").ok().and_then(|v| v.into_iter().next()).unwrap_or_default(),
        translation: [tr[0], tr[1], tr[2]],
        yaw: t.f32s("yaw")?.first().copied().unwrap_or(0.0),
        tilt: match t.f32_vecs("tilt") {
            Ok((q, 4)) if q.len() >= 4 && q[..4] != [0.0, 0.0, 0.0, 1.0] => Some([q[0], q[1], q[2], q[3]]),
            _ => None,
        },
        receptacle: t.strings("receptacle").ok().and_then(|v| v.into_iter().next()).unwrap_or_default(),
    })
}

/// The per-sequence file: the SMPL-X parameters of every frame, the object's pose and what
/// the page says about the item.
fn sequence_payload(run: &RunDir, chain: &[&StageData], s: &Seq, placement: Option<&Placement>) -> Result<Value> {
    let parts: Vec<&str> = s.key.split('/').collect();
    let mut v = json!({
        "key": s.key, "status": s.status, "stage": s.stage, "reason": s.reason,
        "scene": parts.first(), "object": parts.get(1),
        "object_pose": placement.map(|p| {
            let mut pose = json!({ "translation": p.translation, "yaw": p.yaw });
            if let Some(tilt) = p.tilt {
                pose["tilt"] = json!(tilt);
            }
            pose
        }),
        "motion": Value::Null,
    });
    if let Some(k) = s.motion_from {
        let st = chain[k];
        let t = run.part_table(st, &s.key, "motion.parquet")?;
        let n = t.rows;
        let (transl, w) = t.f32_vecs("transl")?;
        anyhow::ensure!(w == 3, "{}/{}/motion.parquet: transl is not a 3-vector", st.status.name, s.key);
        let mut pose = vec![0f32; n * 165];
        for (name, off, w) in items::motion::POSE_PARAMS {
            let (vals, width) = t.f32_vecs(name)?;
            anyhow::ensure!(
                width == w,
                "{}/{}/motion.parquet: {name} has width {width}, expected {w}",
                st.status.name,
                s.key
            );
            for f in 0..n {
                pose[f * 165 + off..f * 165 + off + w].copy_from_slice(&vals[f * w..(f + 1) * w]);
            }
        }
        let times = t.f64s("time_s").unwrap_or_default();
        let fps = if n > 1 && times[1] > times[0] { 1.0 / (times[1] - times[0]) } else { 30.0 };
        let (betas, bw) = t.f32_vecs("betas")?;
        // Quantised, then differences from the previous frame.
        let q: Vec<i16> = pose.iter().map(|&x| (x / POSE_STEP).round().clamp(-32767.0, 32767.0) as i16).collect();
        let mut d = q.clone();
        for i in (165..d.len()).rev() {
            d[i] = q[i].wrapping_sub(q[i - 165]);
        }
        v["motion"] = json!({
            "from": st.status.name, "frames": n, "fps": (fps * 1000.0).round() / 1000.0,
            "betas": betas.get(..bw).unwrap_or(&[]),
            "transl": packed(&f32_bytes(transl.iter().copied()), "f32", n * 3),
            "pose": packed(&i16_bytes(d), "i16", n * 165), "pose_step": POSE_STEP,
        });
    }
    Ok(v)
}

/// Parses a `.npy` file of uint8 (`|u1`): shape and data.
fn npy_u8(bytes: &[u8], what: &str) -> Result<(Vec<usize>, Vec<u8>)> {
    anyhow::ensure!(bytes.len() > 10 && bytes.starts_with(b"\x93NUMPY"), "{what}: not an .npy file");
    let (hlen, start) = if bytes[6] == 1 {
        (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10)
    } else {
        anyhow::ensure!(bytes.len() > 12, "{what}: truncated .npy header");
        (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
    };
    let header =
        std::str::from_utf8(bytes.get(start..start + hlen).context("truncated .npy header")?).context("npy header")?;
    anyhow::ensure!(
        header.contains("'|u1'") || header.contains("'u1'"),
        "{what}: expected uint8 data, header {header}"
    );
    anyhow::ensure!(!header.contains("'fortran_order': True"), "{what}: Fortran order is not supported");
    let shape_txt =
        header.split("'shape':").nth(1).and_then(|s| s.split(')').next()).context("npy header without a shape")?;
    let shape: Vec<usize> =
        shape_txt.trim_start_matches([' ', '(']).split(',').filter_map(|x| x.trim().parse().ok()).collect();
    let n: usize = shape.iter().product();
    let data = bytes
        .get(start + hlen..start + hlen + n)
        .with_context(|| format!("{what}: shorter than its shape {shape:?}"))?;
    Ok((shape, data.to_vec()))
}

/// The scene file: its mesh (GLB, z up) and its occupancy grid, bit-packed.
fn scene_payload(run: &RunDir, st: &StageData, scene: &str, decimated: bool) -> Result<Value> {
    // The decimated copy (`collision.glb`) of the first scene stage that made one, when asked.
    let copy = decimated
        .then(|| {
            run.stages.iter().filter(|s| s.output_type() == Some("scene")).find_map(|s| {
                s.item(scene).and_then(|i| i.parts.get("collision.glb")).map(|d| (s.status.name.clone(), d.clone()))
            })
        })
        .flatten();
    let (glb, mesh) = match copy {
        Some((stage, digest)) => {
            (run.blob(&digest, &format!("{stage}/{scene}/collision.glb"))?, format!("{stage}/collision.glb"))
        }
        None => (run.part(st, scene, "scene.glb")?, format!("{}/scene.glb", st.status.name)),
    };
    let meta: Value = serde_json::from_slice(&run.part(st, scene, "scene.json")?)
        .with_context(|| format!("{}/{scene}/scene.json: not JSON", st.status.name))?;
    let occ_bytes = run.part(st, scene, "occupancy.npy")?;
    let (shape, occ) = npy_u8(&occ_bytes, &format!("{}/{scene}/occupancy.npy", st.status.name))?;
    let mut bits = vec![0u8; occ.len().div_ceil(8)];
    for (i, &b) in occ.iter().enumerate() {
        if b != 0 {
            bits[i / 8] |= 1 << (i % 8);
        }
    }
    let g = &meta["occupancy"];
    Ok(json!({
        "scene": scene, "mesh": mesh,
        "glb": packed(&glb, "u8", glb.len()),
        "occupancy": { "min": g["min"], "spacing": g["spacing"], "dims": g["dims"], "shape": shape, "bits": packed(&bits, "u8", bits.len()) },
    }))
}

/// The object file: its mesh (GLB, object frame) and its signed distance on a grid.
fn object_payload(run: &RunDir, st: &StageData, object: &str) -> Result<Value> {
    let glb = run.part(st, object, "object.glb")?;
    let mesh = geom::gltf_io::read_gltf_bytes(&glb, &format!("{}/{object}/object.glb", st.status.name))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0f32, f32::max);
    let spacing = (extent / 40.0).max(0.002);
    let margin = 2.0 * spacing;
    let sdf = geom::spatial::SignedDistance::new(&mesh.positions, &mesh.triangles);
    let grid = geom::spatial::SdfGrid::new(&sdf, lo.map(|x| x - margin), hi.map(|x| x + margin), spacing);
    Ok(json!({
        "object": object,
        "glb": packed(&glb, "u8", glb.len()),
        "sdf": { "min": grid.min, "spacing": grid.spacing, "dims": grid.dims, "values": packed(&f32_bytes(grid.values.iter().copied()), "f32", grid.values.len()) },
    }))
}

/// The body model file: where `--body` says, else the file of that name the run read (the
/// run's file memo holds the absolute paths of the dataset files it hashed).
fn find_body(run: &RunDir, chain: &[&StageData], given: Option<&Path>) -> Result<Option<PathBuf>> {
    if let Some(p) = given {
        anyhow::ensure!(p.is_file(), "{}: no such body model file", p.display());
        return Ok(Some(p.to_path_buf()));
    }
    let model_file = chain
        .iter()
        .rev()
        .find_map(|s| {
            s.index.as_ref().and_then(|i| i.params.get("model_file")).and_then(|v| v.as_str()).map(String::from)
        })
        .unwrap_or_else(|| "SMPLX_NEUTRAL.npz".into());
    let memo = run.root.join("memo").join("files.json");
    let Ok(bytes) = std::fs::read(&memo) else { return Ok(None) };
    let map: BTreeMap<String, Value> = serde_json::from_slice(&bytes).unwrap_or_default();
    let suffix = format!("/{model_file}");
    Ok(map.keys().filter(|k| k.ends_with(&suffix)).map(PathBuf::from).find(|p| p.is_file()))
}

/// The body model for the viewer: template, faces, shape blend shapes (their effect on the
/// rest joints too), kinematic tree and sparse skinning weights. Pose correctives are left
/// out (the viewer skins with linear blend skinning only).
fn body_payload(path: &Path) -> Result<Value> {
    let a = body::npz::read_model_arrays(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let nv = a.v_template.nrows();
    let nj = a.kintree_table.ncols();
    let total = a.shapedirs.shape()[2];
    let nshape = if total >= 400 { 300 } else { total / 2 };
    let nb = nshape.min(16);
    let template: Vec<f32> = a.v_template.iter().map(|&x| x as f32).collect();
    let mut dirs = vec![0f32; nv * 3 * nb];
    for v in 0..nv {
        for c in 0..3 {
            for b in 0..nb {
                dirs[(v * 3 + c) * nb + b] = a.shapedirs[[v, c, b]] as f32;
            }
        }
    }
    // Rest joints and their blend shapes: the regressor is linear in the vertices.
    let mut joints = vec![0f32; nj * 3];
    let mut jdirs = vec![0f32; nj * 3 * nb];
    for j in 0..nj {
        for v in 0..nv {
            let w = a.j_regressor[[j, v]];
            if w == 0.0 {
                continue;
            }
            for c in 0..3 {
                joints[j * 3 + c] += (w * a.v_template[[v, c]]) as f32;
                for b in 0..nb {
                    jdirs[(j * 3 + c) * nb + b] += (w * a.shapedirs[[v, c, b]]) as f32;
                }
            }
        }
    }
    let parents: Vec<i32> = (0..nj)
        .map(|j| {
            let p = a.kintree_table[[0, j]];
            if p >= 0 && (p as usize) < nj && p as usize != j {
                p as i32
            } else {
                -1
            }
        })
        .collect();
    let (mut offsets, mut sj, mut sw) = (vec![0u32], Vec::new(), Vec::new());
    for v in 0..nv {
        for j in 0..nj {
            let w = a.weights[[v, j]];
            if w.abs() > 1e-5 {
                sj.push(j as u16);
                sw.push(w as f32);
            }
        }
        offsets.push(sj.len() as u32);
    }
    let faces: Vec<u32> = a.f.iter().copied().collect();
    Ok(json!({
        "file": path.file_name().map(|f| f.to_string_lossy().to_string()),
        "vertices": nv, "joints": nj, "betas": nb, "parents": parents,
        "template": packed(&f32_bytes(template), "f32", nv * 3),
        "faces": packed(&u32_bytes(faces), "u32", a.f.len()),
        "shapedirs": packed(&f32_bytes(dirs), "f32", nv * 3 * nb),
        "joint_template": joints, "joint_shapedirs": packed(&f32_bytes(jdirs), "f32", nj * 3 * nb),
        "skin_offsets": packed(&u32_bytes(offsets), "u32", nv + 1),
        "skin_joints": packed(&u16_bytes(sj.iter().copied()), "u16", sj.len()),
        "skin_weights": packed(&f32_bytes(sw.iter().copied()), "f32", sw.len()),
    }))
}

fn dir_size(d: &Path) -> u64 {
    let mut total = 0;
    let mut stack = vec![d.to_path_buf()];
    while let Some(p) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&p) else { continue };
        for e in rd.flatten() {
            match e.metadata() {
                Ok(m) if m.is_dir() => stack.push(e.path()),
                Ok(m) => total += m.len(),
                Err(_) => {}
            }
        }
    }
    total
}

/// Writes the whole report of `run` into `out`.
/// What `build` writes besides the run's own data.
pub struct Options<'a> {
    /// The body model file (default: the one the run's memo names).
    pub body: Option<&'a Path>,
    /// The comparison with another run (`diff::diff`).
    pub compare: Option<Value>,
    /// Scenes drawn from their decimated copy (`collision.glb`) where the run made one.
    pub decimated_scenes: bool,
}

pub fn build(run: &RunDir, out: &Path, opts: Options<'_>) -> Result<Built> {
    let Options { body: body_path, compare, decimated_scenes } = opts;
    let data = out.join("data");
    if data.exists() {
        // Only a previous report's data folder is replaced.
        anyhow::ensure!(
            data.join("run.js").is_file(),
            "{} exists and is not the data folder of a report; choose another --out",
            data.display()
        );
        std::fs::remove_dir_all(&data).with_context(|| format!("removing the old {}", data.display()))?;
    }
    std::fs::create_dir_all(data.join("seq")).with_context(|| format!("creating {}", data.display()))?;
    copy_assets(out)?;
    let mut warnings = Vec::new();

    // The summary, with the comparison when asked.
    let mut summary = super::summary::summary(run);
    summary["compare"] = compare.unwrap_or(Value::Null);
    let chain = sequence_stages(run);
    let chain: Vec<&StageData> = chain.into_iter().filter(|s| s.audit.is_some()).collect();
    summary["sequence_stages"] = chain.iter().map(|s| s.status.name.clone()).collect();
    write_script(&data.join("timeline.js"), "timeline", &super::summary::timeline(run))?;

    // The item browser: every sequence key seen by a sequence stage.
    let rows_by_key: Vec<HashMap<String, usize>> = chain
        .iter()
        .map(|s| {
            let items = s.audit.as_ref().and_then(|a| a.strings("item").ok()).unwrap_or_default();
            items.into_iter().enumerate().map(|(i, k)| (k, i)).collect()
        })
        .collect();
    let keys: BTreeSet<&String> = rows_by_key.iter().flat_map(|m| m.keys()).collect();
    let seqs: Vec<Seq> = keys.iter().map(|k| follow(k, &chain, &rows_by_key)).collect();
    let last = chain.last().copied();
    let placements_stage = upstream(run, last, "placements", "placement");
    let scenes_stage = upstream(run, last, "scenes", "scene");
    let objects_stage = upstream(run, last, "objects", "object");
    let placement_keys: BTreeSet<String> =
        seqs.iter().map(|s| s.key.split('/').take(3).collect::<Vec<_>>().join("/")).collect();
    let placements: HashMap<String, Placement> = match placements_stage {
        Some(st) => {
            placement_keys.par_iter().filter_map(|k| read_placement(run, st, k).ok().map(|p| (k.clone(), p))).collect()
        }
        None => HashMap::new(),
    };
    if placements.len() < placement_keys.len() {
        warnings.push(format!(
            "{} of {} placements could not be read",
            placement_keys.len() - placements.len(),
            placement_keys.len()
        ));
    }
    let mut columns: Vec<Value> = Vec::new();
    let pkey = |s: &Seq| s.key.split('/').take(3).collect::<Vec<_>>().join("/");
    let text = |name: &str, vals: Vec<String>| json!({ "name": name, "type": "str", "values": vals });
    columns.push(text("sequence", seqs.iter().map(|s| s.key.clone()).collect()));
    columns.push(text(
        "split",
        seqs.iter().map(|s| placements.get(&pkey(s)).map(|p| p.split.clone()).unwrap_or_default()).collect(),
    ));
    columns.push(text("scene", seqs.iter().map(|s| s.key.split('/').next().unwrap_or("").to_string()).collect()));
    columns.push(text("object", seqs.iter().map(|s| s.key.split('/').nth(1).unwrap_or("").to_string()).collect()));
    columns.push(text(
        "receptacle",
        seqs.iter().map(|s| placements.get(&pkey(s)).map(|p| p.receptacle.clone()).unwrap_or_default()).collect(),
    ));
    columns.push(text("status", seqs.iter().map(|s| s.status.clone()).collect()));
    columns.push(text("stage", seqs.iter().map(|s| s.stage.clone()).collect()));
    columns.push(text("reason", seqs.iter().map(|s| s.reason.clone()).collect()));
    for (k, st) in chain.iter().enumerate() {
        let audit = st.audit.as_ref().expect("filtered");
        for (name, col) in audit.names.iter().zip(&audit.columns) {
            if matches!(name.as_str(), "item" | "outcome" | "reason") {
                continue;
            }
            let ty = match col {
                Column::Str(_) => "str",
                Column::Bool(_) => "bool",
                Column::F64(_) | Column::I64(_) => "num",
                _ => continue,
            };
            let values: Vec<Value> =
                seqs.iter().map(|s| s.rows[k].map(|r| col.json(r)).unwrap_or(Value::Null)).collect();
            columns.push(json!({ "name": format!("{}.{name}", st.status.name), "type": ty, "values": values }));
        }
    }
    write_script(&data.join("items.js"), "items", &json!({ "rows": seqs.len(), "columns": columns }))?;

    // One file per sequence.
    let errors: Vec<String> = seqs
        .par_iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let r = sequence_payload(run, &chain, s, placements.get(&pkey(s)))
                .and_then(|p| write_script(&data.join("seq").join(format!("{i}.js")), &format!("seq/{i}"), &p));
            r.err().map(|e| format!("sequence {}: {e:#}", s.key))
        })
        .collect();
    if !errors.is_empty() {
        warnings.push(format!("{} sequence file(s) could not be written; first: {}", errors.len(), errors[0]));
    }

    // Scenes and objects the sequences use.
    let scenes: BTreeSet<String> = seqs.iter().filter_map(|s| s.key.split('/').next().map(String::from)).collect();
    let objects: BTreeSet<String> = seqs.iter().filter_map(|s| s.key.split('/').nth(1).map(String::from)).collect();
    let mut scene_files = BTreeMap::new();
    if let Some(st) = scenes_stage {
        let scenes: Vec<&String> = scenes.iter().collect();
        let done: Vec<(String, Result<()>)> = scenes
            .par_iter()
            .enumerate()
            .map(|(i, sc)| {
                let r = scene_payload(run, st, sc, decimated_scenes)
                    .and_then(|p| write_script(&data.join("scene").join(format!("{i}.js")), &format!("scene/{i}"), &p));
                (sc.to_string(), r)
            })
            .collect();
        for (i, (sc, r)) in done.into_iter().enumerate() {
            match r {
                Ok(()) => {
                    scene_files.insert(sc, i);
                }
                Err(e) => warnings.push(format!("scene {sc}: {e:#}")),
            }
        }
    }
    let mut object_files = BTreeMap::new();
    if let Some(st) = objects_stage {
        for (i, ob) in objects.iter().enumerate() {
            match object_payload(run, st, ob)
                .and_then(|p| write_script(&data.join("object").join(format!("{i}.js")), &format!("object/{i}"), &p))
            {
                Ok(()) => {
                    object_files.insert(ob.clone(), i);
                }
                Err(e) => warnings.push(format!("object {ob}: {e:#}")),
            }
        }
    }
    summary["scene_files"] = json!(scene_files);
    summary["object_files"] = json!(object_files);

    // The body model.
    let body = find_body(run, &chain, body_path)?;
    match &body {
        Some(p) => {
            write_script(&data.join("body.js"), "body", &body_payload(p)?)?;
            summary["body"] = json!({ "file": p.display().to_string() });
        }
        None if seqs.is_empty() => {}
        None => warnings.push(
            "no body model found (the run's memo/files.json names none that exists; pass --body MODEL.npz): the viewer shows scenes and objects only"
                .into(),
        ),
    }
    summary["warnings"] = json!(warnings);
    write_script(&data.join("run.js"), "run", &summary)?;
    let title = match &run.config {
        Some(c) if !c.file.is_empty() => format!("mogras report: {}", c.file),
        _ => "mogras report".to_string(),
    };
    std::fs::write(out.join("index.html"), index_html(&title))
        .with_context(|| format!("writing {}", out.join("index.html").display()))?;
    Ok(Built {
        sequences: seqs.len(),
        scenes: scene_files.len(),
        objects: object_files.len(),
        body,
        bytes: dir_size(out),
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_parse() {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        let header = "{'descr': '|u1', 'fortran_order': False, 'shape': (2, 3), }";
        let mut h = header.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&[1, 0, 1, 0, 0, 1]);
        let (shape, data) = npy_u8(&b, "t").unwrap();
        assert_eq!(shape, vec![2, 3]);
        assert_eq!(data, vec![1, 0, 1, 0, 0, 1]);
        assert!(npy_u8(&b[..20], "t").is_err());
    }
}
