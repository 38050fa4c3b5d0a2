//! `make bench-decimate`: FA-QEM against plain QEM and meshoptimizer on the public test meshes
//! and two synthetic ScanNet-like rooms, at 10 % and 1 % of the input faces, in one process on
//! the same loaded data. Writes `docs/decimation.csv` and `docs/decimation.md`.
//!
//! Env: `MOGRAS_SHARED_MESHES` (default `../shared/data/meshes` beside the repository),
//! `BENCH_RUNS` (timed runs per method, median reported; default 5), `BENCH_SAMPLES` (surface
//! samples per direction for the metrics; default 200000), `BENCH_OUT` (folder for the two
//! files; default `docs/`), `BENCH_PROFILE=N` (FA-QEM alone, N runs, no metrics), `BENCH_SPEED=N`
//! (FA-QEM and meshopt `simplify` alternated N times on one thread, wall-time medians, no
//! metrics), `BENCH_ONLY`
//! (comma-separated mesh-name parts to keep), `BENCH_MESHLAB=0` (skip MeshLab), `BENCH_WEIGHTS`
//! (FA-QEM weights over the defaults, `area=..,boundary=..`), `BENCH_RATIOS` (default `0.1,0.01`),
//! `BENCH_ABLATION=0` (skip the ablation), `BENCH_MESHLAB_PYTHON` (the Python with pymeshlab;
//! default `python3`; `make bench-decimate` installs pymeshlab into `.venv-meshlab` and passes
//! that venv's Python).
//!
//! MeshLab's quadric edge collapse runs through tools/bench_meshlab.py (pymeshlab) on the same
//! files (the synthetic rooms exported as OBJ); its outputs are measured here like the rest.

use std::alloc::{GlobalAlloc, Layout, System};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use decimate::metrics::{feature_lengths, FeatureLengths};
use decimate::{decimate, decimate_parallel, mesh_metrics, MeshView, MetricsSettings, Settings, Target, Weights};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Counts live heap bytes and their peak, for the bytes-per-triangle figure.
struct Counting;
static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            let now = LIVE.fetch_add(l.size(), Ordering::Relaxed) + l.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) };
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            if new >= l.size() {
                let now = LIVE.fetch_add(new - l.size(), Ordering::Relaxed) + new - l.size();
                PEAK.fetch_max(now, Ordering::Relaxed);
            } else {
                LIVE.fetch_sub(l.size() - new, Ordering::Relaxed);
            }
        }
        q
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

struct Mesh {
    name: String,
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colors: Option<Vec<[f32; 4]>>,
    uvs: Option<Vec<[f32; 2]>>,
    labels: Option<Vec<u32>>,
}

impl Mesh {
    fn view(&self) -> MeshView<'_> {
        MeshView {
            colors: self.colors.as_deref(),
            uvs: self.uvs.as_deref(),
            labels: self.labels.as_deref(),
            ..MeshView::new(&self.positions, &self.triangles)
        }
    }
}

fn load_obj(path: &Path) -> Result<Mesh, String> {
    let opts = tobj::LoadOptions { single_index: true, triangulate: true, ..Default::default() };
    let (models, _) = tobj::load_obj(path, &opts).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut m = Mesh {
        name: path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
        positions: vec![],
        triangles: vec![],
        colors: None,
        uvs: None,
        labels: None,
    };
    let with_uv = models.iter().all(|x| !x.mesh.texcoords.is_empty());
    let with_color = models.iter().all(|x| !x.mesh.vertex_color.is_empty());
    let (mut uvs, mut colors) = (Vec::new(), Vec::new());
    for model in &models {
        let base = m.positions.len() as u32;
        let p = &model.mesh.positions;
        m.positions.extend(p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        m.triangles.extend(model.mesh.indices.chunks_exact(3).map(|c| [c[0] + base, c[1] + base, c[2] + base]));
        if with_uv {
            uvs.extend(model.mesh.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]));
        }
        if with_color {
            colors.extend(model.mesh.vertex_color.chunks_exact(3).map(|c| [c[0], c[1], c[2], 1.0]));
        }
    }
    if with_uv && uvs.len() == m.positions.len() {
        m.uvs = Some(uvs);
    }
    if with_color && colors.len() == m.positions.len() {
        m.colors = Some(colors);
    }
    Ok(m)
}

/// The OBJ files of the shared test-mesh folder: its top level, and the triangulated variants
/// in its subfolders (spot ships a quad and a control mesh beside the triangulated one).
fn shared_meshes(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return out };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            if let Ok(sub) = std::fs::read_dir(&p) {
                out.extend(sub.flatten().map(|e| e.path()).filter(|q| {
                    q.extension().is_some_and(|x| x == "obj")
                        && q.file_name().is_some_and(|n| n.to_string_lossy().contains("triangulated"))
                }));
            }
        } else if p.extension().is_some_and(|x| x == "obj") {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// A ScanNet-like room: floor and four walls, furniture boxes standing on the floor, all
/// tessellated at `spacing` with scanner-like positional noise, per-object colours with noise,
/// and NYU40 labels (wall 1, floor 2, cabinet 3, bed 4, chair 5, table 7).
fn synthetic_room(name: &str, seed: u64, spacing: f32) -> Mesh {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = Mesh {
        name: name.into(),
        positions: vec![],
        triangles: vec![],
        colors: Some(vec![]),
        uvs: None,
        labels: Some(vec![]),
    };
    let (w, d, h) = (6.0f32 + rng.random::<f32>(), 5.0f32 + rng.random::<f32>(), 2.6f32);
    // A box with some of its six faces; each face a grid, the faces welded along their edges.
    let add_box = |m: &mut Mesh,
                   rng: &mut ChaCha8Rng,
                   lo: [f32; 3],
                   size: [f32; 3],
                   faces: &[(usize, i32)],
                   label: u32,
                   color: [f32; 3]| {
        let n = size.map(|s| ((s / spacing).ceil() as i64).max(1));
        let mut index = std::collections::HashMap::new();
        for &(axis, sign) in faces {
            let (mut ua, mut va) = ((axis + 1) % 3, (axis + 2) % 3);
            if sign < 0 {
                std::mem::swap(&mut ua, &mut va);
            }
            let mut id = |m: &mut Mesh, rng: &mut ChaCha8Rng, i: i64, j: i64| -> u32 {
                let mut c = [0i64; 3];
                c[axis] = if sign > 0 { n[axis] } else { 0 };
                c[ua] = i;
                c[va] = j;
                *index.entry(c).or_insert_with(|| {
                    let p: [f32; 3] = std::array::from_fn(|k| {
                        lo[k] + size[k] * c[k] as f32 / n[k] as f32 + 0.003 * (rng.random::<f32>() - 0.5) * 2.0
                    });
                    let shade = 0.06 * (rng.random::<f32>() - 0.5) + 0.04 * (p[0] * 7.0).sin() * (p[1] * 5.0).cos();
                    m.positions.push(p);
                    if let Some(c) = m.colors.as_mut() {
                        c.push([
                            (color[0] + shade).clamp(0.0, 1.0),
                            (color[1] + shade).clamp(0.0, 1.0),
                            (color[2] + shade).clamp(0.0, 1.0),
                            1.0,
                        ]);
                    }
                    if let Some(l) = m.labels.as_mut() {
                        l.push(label);
                    }
                    m.positions.len() as u32 - 1
                })
            };
            for j in 0..n[va] {
                for i in 0..n[ua] {
                    let (a, b, c, dd) =
                        (id(m, rng, i, j), id(m, rng, i + 1, j), id(m, rng, i + 1, j + 1), id(m, rng, i, j + 1));
                    m.triangles.push([a, b, c]);
                    m.triangles.push([a, c, dd]);
                }
            }
        }
    };
    // Floor (top face of a thin slab) and walls (inner faces), as separate scanned surfaces.
    add_box(&mut m, &mut rng, [0.0, 0.0, -0.01], [w, d, 0.01], &[(2, 1)], 2, [0.55, 0.45, 0.35]);
    add_box(&mut m, &mut rng, [0.0, 0.0, 0.0], [0.01, d, h], &[(0, 1)], 1, [0.85, 0.85, 0.8]);
    add_box(&mut m, &mut rng, [w - 0.01, 0.0, 0.0], [0.01, d, h], &[(0, -1)], 1, [0.85, 0.85, 0.8]);
    add_box(&mut m, &mut rng, [0.0, 0.0, 0.0], [w, 0.01, h], &[(1, 1)], 1, [0.8, 0.82, 0.85]);
    add_box(&mut m, &mut rng, [0.0, d - 0.01, 0.0], [w, 0.01, h], &[(1, -1)], 1, [0.8, 0.82, 0.85]);
    let furniture: [([f32; 3], u32, [f32; 3]); 4] = [
        ([1.4, 0.8, 0.75], 7, [0.45, 0.3, 0.2]),
        ([0.5, 0.5, 0.9], 5, [0.2, 0.3, 0.6]),
        ([2.0, 1.6, 0.55], 4, [0.8, 0.8, 0.9]),
        ([1.0, 0.5, 1.8], 3, [0.6, 0.5, 0.4]),
    ];
    for k in 0..9 {
        let (size, label, color) = furniture[k % furniture.len()];
        let lo =
            [0.3 + rng.random::<f32>() * (w - size[0] - 0.6), 0.3 + rng.random::<f32>() * (d - size[1] - 0.6), 0.0];
        add_box(&mut m, &mut rng, lo, size, &[(0, 1), (0, -1), (1, 1), (1, -1), (2, 1)], label, color);
    }
    m
}

/// CPU time of the calling thread in ms (Linux schedstat), to tell the decimation's own cost
/// from waiting for a core on a shared machine; NaN where unavailable.
fn thread_cpu_ms() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse::<f64>().ok()))
        .map_or(f64::NAN, |ns| ns / 1e6)
}

/// CPU time of all of this process's threads in ms (Linux schedstat), so that the parallel
/// mode's use of the cores shows apart from its wall time on a shared machine; NaN where
/// unavailable.
fn process_cpu_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return f64::NAN };
    let mut ns = 0.0;
    for t in tasks.flatten() {
        let Some(x) = std::fs::read_to_string(t.path().join("schedstat"))
            .ok()
            .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse::<f64>().ok()))
        else {
            return f64::NAN;
        };
        ns += x;
    }
    ns / 1e6
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median wall time of `runs` calls; `prepare` runs outside the timed section.
fn time_median<S, T>(runs: usize, mut prepare: impl FnMut() -> S, mut call: impl FnMut(S) -> T) -> (f64, T) {
    let mut times = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let s = prepare();
        let t0 = Instant::now();
        let out = call(s);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        last = Some(out);
    }
    (median(times), last.expect("runs >= 1"))
}

#[derive(Clone)]
struct Row {
    mesh: String,
    input_faces: usize,
    method: String,
    ratio: f64,
    target_faces: usize,
    output_faces: usize,
    time_ms: f64,
    threads: usize,
    hausdorff: f64,
    chamfer: f64,
    /// The f32 resolution of the input over its diagonal ([`decimate::MeshMetrics::resolution`]).
    resolution: f64,
    normal_consistency: f64,
    uv_error: Option<f64>,
    color_error: Option<f64>,
    boundary_kept: f64,
    sharp_kept: f64,
    sharp_edges: usize,
    peak_bytes_per_tri: Option<f64>,
    note: String,
}

struct Output {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colors: Option<Vec<[f32; 4]>>,
    uvs: Option<Vec<[f32; 2]>>,
    note: String,
}

/// FA-QEM's error over another method's, each taken as at least the input's f32 resolution;
/// `None` when both are at or below it: both outputs are exact as far as f32 positions can
/// tell, and their ratio would compare rounding (such a case counts for no error target).
fn error_ratio(fa: f64, other: f64, resolution: f64) -> Option<f64> {
    (fa > resolution || other > resolution).then(|| fa.max(resolution) / other.max(resolution))
}

/// The error targets, each a test of an [`error_ratio`]: below both baselines (strictly) in the
/// per-mesh table; against meshopt, Hausdorff at most 1× at 1 % and Chamfer at most 0.9×.
fn below_both(r: f64) -> bool {
    r < 1.0
}
fn hausdorff_met(r: f64) -> bool {
    r <= 1.0
}
fn chamfer_met(r: f64) -> bool {
    r <= 0.9
}

/// An error ratio in a table cell, with its verdict when a target applies.
fn error_cell(r: Option<f64>, target: Option<fn(f64) -> bool>) -> String {
    match (r, target) {
        (None, _) => "both exact (≤ f32 resolution)".into(),
        (Some(r), Some(met)) => format!("{r:.3} {}", if met(r) { "met" } else { "**missed**" }),
        (Some(r), None) => format!("{r:.3}"),
    }
}

fn ratio_of(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        a / b
    } else {
        f64::NAN
    }
}

fn measure(
    mesh: &Mesh,
    input_features: &FeatureLengths,
    method: &str,
    ratio: f64,
    time_ms: f64,
    threads: usize,
    out: &Output,
    samples: usize,
    peak: Option<f64>,
) -> Row {
    let view = MeshView {
        colors: out.colors.as_deref(),
        uvs: out.uvs.as_deref(),
        ..MeshView::new(&out.positions, &out.triangles)
    };
    let m = mesh_metrics(&mesh.view(), &view, &MetricsSettings { samples, seed: 7 }).expect("metrics");
    let f = feature_lengths(&view, 30.0);
    Row {
        mesh: mesh.name.clone(),
        input_faces: mesh.triangles.len(),
        method: method.into(),
        ratio,
        target_faces: (ratio * mesh.triangles.len() as f64).round() as usize,
        output_faces: out.triangles.len(),
        time_ms,
        threads,
        hausdorff: m.hausdorff,
        chamfer: m.chamfer,
        resolution: m.resolution,
        normal_consistency: m.normal_consistency,
        uv_error: m.uv_error,
        color_error: m.color_error,
        boundary_kept: ratio_of(f.boundary_length, input_features.boundary_length),
        sharp_kept: ratio_of(f.sharp_length, input_features.sharp_length),
        sharp_edges: f.sharp_edges,
        peak_bytes_per_tri: peak,
        note: out.note.clone(),
    }
}

/// The method name of FA-QEM without its refit phase.
const NO_REFIT: &str = "FA-QEM, no refit";

/// The ablation ladder's length (thesis table 5.2's steps, then the refit).
const ABLATION_STEPS: usize = 6;

fn fa_settings(ratio: f64, weights: Weights, refit: bool) -> Settings {
    Settings { weights, refit, ..Settings::new(Target::Ratio(ratio)) }
}

fn fa_weights() -> Weights {
    let spec = std::env::var("BENCH_WEIGHTS").unwrap_or_default();
    Weights::FA_QEM.parse_over(&spec).expect("BENCH_WEIGHTS")
}

fn run_fa(mesh: &Mesh, ratio: f64, weights: Weights, refit: bool) -> Output {
    let d = decimate(&mesh.view(), &fa_settings(ratio, weights, refit)).expect("decimate");
    let note = if d.report.stop == decimate::Stop::ConstraintLimit { "constraint limit".into() } else { String::new() };
    Output { positions: d.positions, triangles: d.triangles, colors: d.colors, uvs: d.uvs, note }
}

/// meshoptimizer's `simplify` down to `target` faces (target_error 1.0, so only the face count
/// stops it), on positions only.
fn meshopt_simplify(indices: &[u32], adapter: &meshopt::VertexDataAdapter, target: usize) -> Vec<u32> {
    meshopt::simplify(indices, adapter, target * 3, 1.0, meshopt::SimplifyOptions::None, None)
}

/// A CSV field as RFC 4180 has it: quoted (quotes doubled) where it holds a comma, a quote or
/// a line break ("FA-QEM, no refit" had split into two columns).
fn csv_field(s: &str) -> std::borrow::Cow<'_, str> {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\"")).into()
    } else {
        s.into()
    }
}

/// A short fingerprint of an output's positions and triangles, so that a change meant to keep
/// the results can be seen to keep them bit for bit.
fn fingerprint(out: &Output) -> String {
    let mut h = blake3::Hasher::new();
    out.positions.iter().flatten().for_each(|x| _ = h.update(&x.to_le_bytes()));
    out.triangles.iter().flatten().for_each(|x| _ = h.update(&x.to_le_bytes()));
    h.finalize().to_hex()[..12].to_string()
}

fn flat(t: &[[u32; 3]]) -> Vec<u32> {
    t.iter().flatten().copied().collect()
}

fn unflat(i: &[u32]) -> Vec<[u32; 3]> {
    i.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn main() {
    // Small meshes take milliseconds, where one preemption on this shared machine moves a
    // median of five; they get fifteen runs.
    let runs_env: Option<usize> =
        std::env::var("BENCH_RUNS").ok().and_then(|s| s.parse().ok()).map(|r: usize| r.max(1));
    let runs = runs_env.unwrap_or(5);
    let runs_for = |faces: usize| runs_env.unwrap_or(if faces < SMALL_MESH { 15 } else { 5 });
    let samples: usize = std::env::var("BENCH_SAMPLES").ok().and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let shared =
        std::env::var("MOGRAS_SHARED_MESHES").map(PathBuf::from).unwrap_or_else(|_| root.join("../shared/data/meshes"));
    let out_dir = std::env::var("BENCH_OUT").map(PathBuf::from).unwrap_or_else(|_| root.join("docs"));
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!("bench_decimate: {cpu}, {cores} cores; runs {} (median), metrics samples {samples} per direction + vertices, seed 7", runs_text(runs_env));

    let mut meshes = Vec::new();
    let paths = shared_meshes(&shared);
    if paths.is_empty() {
        println!("skipping the public meshes: no OBJ files in {} (set MOGRAS_SHARED_MESHES)", shared.display());
    }
    for p in paths {
        match load_obj(&p) {
            Ok(m) => meshes.push(m),
            Err(e) => println!("skipping {e}"),
        }
    }
    let only = std::env::var("BENCH_ONLY").ok();
    let wanted = |name: &str| only.as_ref().is_none_or(|o| o.split(',').any(|x| name.contains(x)));
    for (name, seed, spacing) in [("synthetic-room-a", 1, 0.022), ("synthetic-room-b", 2, 0.02)] {
        // Generated only when measured (each is a 0.6M-triangle scene).
        if wanted(name) {
            meshes.push(synthetic_room(name, seed, spacing));
        }
    }
    meshes.retain(|m| wanted(&m.name));

    if let Ok(n) = std::env::var("BENCH_PROFILE") {
        // Decimation only, repeated, for profilers: no baselines, no metrics.
        let n: usize = n.parse().unwrap_or(20);
        for mesh in &meshes {
            for ratio in [0.1, 0.01] {
                let mut cpu = Vec::new();
                let (t, out) = time_median(n, thread_cpu_ms, |c0| {
                    let o = run_fa(mesh, ratio, fa_weights(), true);
                    cpu.push(thread_cpu_ms() - c0);
                    o
                });
                let c = median(cpu);
                println!("profile {} {:.0}%: {} -> {} faces, median {:.2} ms wall, {:.2} ms cpu of {n}, {:.2} Mtri/s (cpu), output {}", mesh.name, ratio * 100.0, mesh.triangles.len(), out.triangles.len(), t, c, mesh.triangles.len() as f64 / c / 1e3, fingerprint(&out));
            }
        }
        return;
    }
    if let Ok(n) = std::env::var("BENCH_SPEED") {
        // Time alone, FA-QEM and meshopt `simplify` taking turns on one thread (wall time,
        // medians): the quick loop for speed work, with a fingerprint of each output.
        let n: usize = n.parse().unwrap_or(9);
        println!("speed: FA-QEM vs meshopt simplify, wall ms on one thread, median of {n} alternated runs");
        let mut ratios = Vec::new();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        one.install(|| {
            for mesh in &meshes {
                let indices = flat(&mesh.triangles);
                let adapter =
                    meshopt::VertexDataAdapter::new(meshopt::typed_to_bytes(&mesh.positions), 12, 0).expect("adapter");
                for ratio in [0.1, 0.01] {
                    let target = (ratio * mesh.triangles.len() as f64).round() as usize;
                    let (mut tf, mut tm) = (Vec::new(), Vec::new());
                    let mut phases: Vec<[f64; decimate::simplify::PHASES]> = Vec::new();
                    let mut out = None;
                    for _ in 0..n {
                        decimate::simplify::take_phase_times();
                        let c0 = Instant::now();
                        out = Some(run_fa(mesh, ratio, fa_weights(), true));
                        let c1 = Instant::now();
                        phases.push(decimate::simplify::take_phase_times());
                        let mo = meshopt_simplify(&indices, &adapter, target);
                        let c2 = Instant::now();
                        std::hint::black_box(mo);
                        tf.push((c1 - c0).as_secs_f64() * 1e3);
                        tm.push((c2 - c1).as_secs_f64() * 1e3);
                    }
                    let out = out.expect("runs >= 1");
                    let (f, m) = (median(tf), median(tm));
                    if !mesh.name.starts_with("synthetic") {
                        ratios.push(f / m);
                    }
                    let phase: Vec<String> = decimate::simplify::Phase::ALL
                        .iter()
                        .enumerate()
                        .map(|(k, p)| format!("{} {:.3}", p.name(), median(phases.iter().map(|x| x[k] * 1e3).collect())))
                        .collect();
                    println!(
                        "speed {} {:.0}%: {} faces, FA {:.2} ms, meshopt {:.2} ms, ratio {:.2}, output {}; FA phases ms: {}",
                        mesh.name,
                        ratio * 100.0,
                        out.triangles.len(),
                        f,
                        m,
                        f / m,
                        fingerprint(&out),
                        phase.join(", ")
                    );
                }
            }
        });
        if !ratios.is_empty() {
            let worst = ratios.iter().copied().fold(0.0, f64::max);
            println!(
                "speed summary (shared meshes): median ratio {:.2}, worst {:.2}, {} cases",
                median(ratios.clone()),
                worst,
                ratios.len()
            );
        }
        return;
    }
    let meshlab = if std::env::var("BENCH_MESHLAB").is_ok_and(|v| v == "0") {
        Default::default()
    } else {
        run_meshlab(&root, &shared, &meshes, runs)
    };
    let serial = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let both = rayon::ThreadPoolBuilder::new().num_threads(cores.max(2)).build().expect("pool");
    let mut rows: Vec<Row> = Vec::new();
    let mut ablation: Vec<(String, usize, Row)> = Vec::new();
    let mut parallel_lines = Vec::new();
    // Per mesh and ratio: FA-QEM's median ms per phase, its total and meshopt's.
    let mut phase_rows: Vec<PhaseRow> = Vec::new();
    let ratios: Vec<f64> = std::env::var("BENCH_RATIOS")
        .unwrap_or_else(|_| "0.1,0.01".into())
        .split(',')
        .filter_map(|x| x.trim().parse().ok())
        .collect();
    let ablate = !std::env::var("BENCH_ABLATION").is_ok_and(|v| v == "0");
    let ablation_steps: [(&str, Weights, bool); ABLATION_STEPS] = {
        let f = fa_weights();
        let z = Weights::PLAIN_QEM;
        [
            ("(1) FA-QEM, all w = 0 (plain QEM)", z, false),
            ("(2) + w_area", Weights { area: f.area, ..z }, false),
            ("(3) + w_plane_area", Weights { area: f.area, plane_area: f.plane_area, ..z }, false),
            ("(4) + w_boundary (and curvature weighting)", Weights { normal: 0.0, ..f }, false),
            ("(5) + w_normal", f, false),
            ("(6) full FA-QEM (+ refit)", f, true),
        ]
    };
    for mesh in &meshes {
        let nf = mesh.triangles.len();
        let inf = feature_lengths(&mesh.view(), 30.0);
        println!(
            "\n{}: {} vertices, {} triangles{}{}{}",
            mesh.name,
            mesh.positions.len(),
            nf,
            if mesh.uvs.is_some() { ", uvs" } else { "" },
            if mesh.colors.is_some() { ", colours" } else { "" },
            if mesh.labels.is_some() { ", labels" } else { "" }
        );
        let indices = flat(&mesh.triangles);
        for &ratio in &ratios {
            let target = (ratio * nf as f64).round() as usize;
            let mut peak_fa = None;
            let adapter =
                meshopt::VertexDataAdapter::new(meshopt::typed_to_bytes(&mesh.positions), 12, 0).expect("adapter");
            // The methods take turns within each round, so that a change in the machine's load
            // (it is shared) hits all of them alike and their ratios stay comparable.
            let mut times: [Vec<f64>; 6] = Default::default();
            let (mut fa, mut qem, mut mo, mut mu, mut par, mut no_refit) = (None, None, None, None, None, None);
            let mut par_busy = Vec::new();
            let mut fa_phases: Vec<[f64; decimate::simplify::PHASES]> = Vec::new();
            let timed = |times: &mut Vec<f64>, f: &mut dyn FnMut()| {
                let t0 = Instant::now();
                f();
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            };
            let runs = runs_for(nf);
            for _ in 0..runs {
                serial.install(|| {
                    PEAK.store(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
                    let base = LIVE.load(Ordering::Relaxed);
                    decimate::simplify::take_phase_times();
                    timed(&mut times[0], &mut || fa = Some(run_fa(mesh, ratio, fa_weights(), true)));
                    fa_phases.push(decimate::simplify::take_phase_times());
                    peak_fa = Some((PEAK.load(Ordering::Relaxed) - base) as f64 / nf as f64);
                    timed(&mut times[1], &mut || qem = Some(run_fa(mesh, ratio, Weights::PLAIN_QEM, false)));
                    timed(&mut times[5], &mut || no_refit = Some(run_fa(mesh, ratio, fa_weights(), false)));
                    // On the same thread as FA-QEM: a rayon worker allocates from its own
                    // malloc arena, which returns freed memory to the system more eagerly than
                    // the main thread's, so each run there pays its page faults again.
                    timed(&mut times[2], &mut || mo = Some(meshopt_simplify(&indices, &adapter, target)));
                    let (mut idx, mut pos) = (indices.clone(), mesh.positions.clone());
                    timed(&mut times[3], &mut || {
                        let n = meshopt::simplify_with_update(
                            &mut idx,
                            &mut pos,
                            &mut [],
                            &[],
                            0,
                            None,
                            target * 3,
                            1.0,
                            meshopt::SimplifyOptions::None,
                            None,
                        );
                        idx.truncate(n);
                    });
                    mu = Some((std::mem::take(&mut idx), std::mem::take(&mut pos)));
                });
                if nf >= 300_000 {
                    both.install(|| {
                        let c0 = process_cpu_ms();
                        timed(&mut times[4], &mut || {
                            let d =
                                decimate_parallel(&mesh.view(), &fa_settings(ratio, fa_weights(), true), cores.max(2))
                                    .expect("parallel");
                            par = Some(Output {
                                positions: d.positions,
                                triangles: d.triangles,
                                colors: d.colors,
                                uvs: d.uvs,
                                note: String::new(),
                            });
                        });
                        par_busy.push((process_cpu_ms() - c0) / times[4].last().copied().unwrap_or(f64::NAN));
                    });
                }
            }
            let [t_fa, t_qem, t_mo, t_mu, t_par, t_nr] = times.map(|t| if t.is_empty() { f64::NAN } else { median(t) });
            phase_rows.push((
                mesh.name.clone(),
                ratio,
                std::array::from_fn(|k| median(fa_phases.iter().map(|p| p[k] * 1e3).collect())),
                t_fa,
                t_mo,
            ));
            let (fa, qem, mo, (mu_idx, mu_pos), nr) = (
                fa.expect("runs >= 1"),
                qem.expect("runs >= 1"),
                mo.expect("runs >= 1"),
                mu.expect("runs >= 1"),
                no_refit.expect("runs >= 1"),
            );
            let outs = [
                ("FA-QEM", t_fa, 1usize, fa, peak_fa),
                (NO_REFIT, t_nr, 1, nr, None),
                ("plain QEM", t_qem, 1, qem, None),
                (
                    "meshopt simplify",
                    t_mo,
                    1,
                    Output {
                        positions: mesh.positions.clone(),
                        triangles: unflat(&mo),
                        colors: mesh.colors.clone(),
                        uvs: mesh.uvs.clone(),
                        note: String::new(),
                    },
                    None,
                ),
                (
                    "meshopt simplify_with_update",
                    t_mu,
                    1,
                    Output {
                        positions: mu_pos,
                        triangles: unflat(&mu_idx),
                        colors: None,
                        uvs: None,
                        note: "positions only".into(),
                    },
                    None,
                ),
            ];
            for (method, t, threads, out, peak) in outs {
                let row = measure(mesh, &inf, method, ratio, t, threads, &out, samples, peak);
                println!(
                    "  {:>4.0}% {:<30} {:>8} faces {:>9.2} ms {:>6.2} Mtri/s  H {:.5}  C {:.6}  NC {:.4}{}",
                    ratio * 100.0,
                    method,
                    row.output_faces,
                    t,
                    nf as f64 / t / 1e3,
                    row.hausdorff,
                    row.chamfer,
                    row.normal_consistency,
                    if row.note.is_empty() { String::new() } else { format!("  ({})", row.note) }
                );
                rows.push(row);
            }
            if let Some((t, path)) = meshlab.get(&(mesh.name.clone(), (ratio * 1000.0).round() as u32)) {
                match geom::ply::read_ply(path) {
                    Ok(m) => {
                        let out = Output {
                            positions: m.positions,
                            triangles: m.triangles,
                            colors: None,
                            uvs: None,
                            note: "tools/bench_meshlab.py".into(),
                        };
                        let row =
                            measure(mesh, &inf, "MeshLab quadric edge collapse", ratio, *t, 1, &out, samples, None);
                        println!(
                            "  {:>4.0}% {:<30} {:>8} faces {:>9.2} ms {:>6.2} Mtri/s  H {:.5}  C {:.6}  NC {:.4}",
                            ratio * 100.0,
                            row.method,
                            row.output_faces,
                            t,
                            nf as f64 / t / 1e3,
                            row.hausdorff,
                            row.chamfer,
                            row.normal_consistency
                        );
                        rows.push(row);
                    }
                    Err(e) => println!("  MeshLab output {}: {e}", path.display()),
                }
            }
            if let Some(par) = par {
                let row = measure(mesh, &inf, "FA-QEM parallel", ratio, t_par, cores.max(2), &par, samples, None);
                let line = format!("{} at {:.0} %: serial {:.1} ms, parallel ({} threads) {:.1} ms, speed-up {:.2}x (medians of {runs} alternated runs), cores busy during the parallel call {:.2} (process CPU time / wall); Chamfer {:.6} vs {:.6} serial, Hausdorff {:.5} vs {:.5}", mesh.name, ratio * 100.0, t_fa, cores.max(2), t_par, t_fa / t_par, median(par_busy.clone()), row.chamfer, rows.iter().find(|r| r.mesh == mesh.name && r.ratio == ratio && r.method == "FA-QEM").map_or(f64::NAN, |r| r.chamfer), row.hausdorff, rows.iter().find(|r| r.mesh == mesh.name && r.ratio == ratio && r.method == "FA-QEM").map_or(f64::NAN, |r| r.hausdorff));
                println!("  {line}");
                parallel_lines.push(line);
                rows.push(row);
            }
            let _ = target;
        }
        for (i, (label, w, refit)) in ablation_steps.iter().enumerate().filter(|_| ablate) {
            let out = serial.install(|| run_fa(mesh, 0.1, *w, *refit));
            let row = measure(mesh, &inf, label, 0.1, f64::NAN, 1, &out, samples, None);
            ablation.push((label.to_string(), i, row));
        }
    }
    write_outputs(&out_dir, &cpu, cores, &runs_text(runs_env), samples, &rows, &ablation, &parallel_lines, &phase_rows);
}

/// Writes the synthetic scenes as OBJ, runs tools/bench_meshlab.py over every mesh and reads
/// back its (mesh, ratio ‰) → (median ms, output path) table; empty when python3 or pymeshlab
/// is missing (the script says which).
/// Meshes below this many triangles get more timed runs ([`runs_text`]).
const SMALL_MESH: usize = 100_000;

/// The timed-run counts, as the outputs state them.
fn runs_text(env: Option<usize>) -> String {
    match env {
        Some(r) => format!("{r} runs"),
        None => format!("15 runs for meshes under {SMALL_MESH} triangles, 5 above (MeshLab: 5)"),
    }
}

fn run_meshlab(
    root: &Path,
    shared: &Path,
    meshes: &[Mesh],
    runs: usize,
) -> std::collections::HashMap<(String, u32), (f64, PathBuf)> {
    let mut table = std::collections::HashMap::new();
    let dir = std::env::temp_dir().join("mogras-bench-decimate");
    if std::fs::create_dir_all(&dir).is_err() {
        return table;
    }
    let mut paths: Vec<PathBuf> = shared_meshes(shared)
        .into_iter()
        .filter(|p| meshes.iter().any(|m| p.file_stem().is_some_and(|s| s.to_string_lossy() == m.name)))
        .collect();
    for m in meshes.iter().filter(|m| m.name.starts_with("synthetic")) {
        let path = dir.join(format!("{}.obj", m.name));
        let mut text = String::with_capacity(m.positions.len() * 64 + m.triangles.len() * 32);
        for (i, p) in m.positions.iter().enumerate() {
            let c = m.colors.as_ref().map_or([0.5; 4], |c| c[i]);
            let _ = writeln!(text, "v {} {} {} {:.4} {:.4} {:.4}", p[0], p[1], p[2], c[0], c[1], c[2]);
        }
        for t in &m.triangles {
            let _ = writeln!(text, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        if std::fs::write(&path, text).is_ok() {
            paths.push(path);
        }
    }
    let script = root.join("tools/bench_meshlab.py");
    let python = std::env::var("BENCH_MESHLAB_PYTHON").unwrap_or_else(|_| "python3".into());
    let status = std::process::Command::new(&python)
        .arg(&script)
        .arg("--out")
        .arg(&dir)
        .arg("--runs")
        .arg(runs.to_string())
        .args(&paths)
        .status();
    match status {
        Ok(s) if s.success() => {}
        Ok(_) => {
            println!("MeshLab rows skipped ({} did not succeed)", script.display());
            return table;
        }
        Err(e) => {
            println!("MeshLab rows skipped: {python}: {e}");
            return table;
        }
    }
    let Ok(text) = std::fs::read_to_string(dir.join("meshlab.csv")) else { return table };
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        if c.len() >= 6 {
            if let (Ok(ratio), Ok(t)) = (c[1].parse::<f64>(), c[4].parse::<f64>()) {
                table.insert((c[0].to_string(), (ratio * 1000.0).round() as u32), (t, PathBuf::from(c[5])));
            }
        }
    }
    table
}

/// The fixed part of docs/decimation.md: what is measured and how the formulation was read.
const DOC_HEAD: &str = r#"# FA-QEM decimation: formulation as implemented, and the benchmark

Generated by `make bench-decimate` (`cargo run --profile fast -p mogras-decimate --example
bench_decimate`); the tables below are from the last run, with their machine and settings.
The library is `stages/decimate` (crate `mogras-decimate`, lib `decimate`); the CLI is
`mogras decimate` and `mogras mesh-metrics`.

## What runs (thesis Algorithm 2, DECIMATION.md)

`decimate::simplify` reads as the algorithm's phases over flat arrays: validate; weld vertices
sharing a position (and label) into geometric vertices with one attribute wedge per input
vertex (UV/colour seams, duplicates); vertex → face lists (faces made degenerate by the weld
are dropped); classify vertices (open border, UV seam, label boundary, locked: vertices of
non-manifold or inconsistently oriented edges and user locks); fill the per-vertex quadrics;
rank every edge into the queue; pop, re-check, collapse, re-rank the survivor's edges; refit
the surviving vertices to the input; compact.

Per-vertex quadric `Q = c_v · imp_v · (Σ base + w_area Q^A + w_normal Q^N + Σ boundary)`
(eqs. 5.5–5.6; every term is area × squared distance, so the weights are dimensionless):

| term | function (`decimate::terms`) | how it reads the thesis |
|---|---|---|
| base | `base_quadric` | each face's plane weighted by its area (Garland–Heckbert) |
| area preservation `Q^A`, `w_area` | `area_preservation_quadric` | rank-1 quadric of the first-order change of surface area, `(∇A·(p−x))²`, ∇A = Σ ½ n × opposite edge (the area-weighted mean-curvature normal): zero on planes, resists shrinking curved parts |
| planar area, `w_plane_area` | `boundary_curvature_quadric` | Lindstrom–Turk boundary area: the plane through each open-border and label-boundary edge perpendicular to its face, weight |e|² (the squared area swept in the face plane) |
| boundary curvature, `w_boundary` | `boundary_curvature_quadric` | on open borders, the same plane stiffened by the border's turning κ (1 − cos of the turn) and, at each end, a plane across the line weighted by κ there, so corners and hole rims hold while straight borders may slide along themselves |
| normal alignment, `w_normal` | `normal_alignment_quadric` | the tangent plane of the smoothed vertex normal, weighted by the vertex area |
| curvature weighting, `w_curvature` | `curvature_weight` | `c_v = 1 + w_curvature · max(1 − cos θ)` over the vertex's dihedral angles multiplies all its quadrics |
| interaction importance | `interaction_importance` | per-vertex multiplier from `MeshView::importance` (1 neutral) |

The thesis gives the terms' names and intent, not their formulas; the readings above are this
implementation's. Defaults (`Weights::FA_QEM`): area 1, plane_area 1, boundary 3, normal 0.01,
curvature 1, chosen on the public meshes below. All zero is plain QEM (same constraints).

Placement: the quadric's minimiser when the 3×3 system is well conditioned and the point lies
within two edge lengths of the edge's midpoint, else the midpoint; the endpoints win ties (so
exact input positions, such as a cube's corners, survive). Constraints, re-checked at pop time
on the current topology: link condition (common neighbours of the two ends are exactly the
faces' third vertices; no twin faces; no component deleted), a vertex is only removed into one
that has all its features (interior → border, border along a border edge, seam along a seam
edge, label-boundary along its line; never across labels; locked never removed), the wedge
mapping (each removed wedge continues as exactly one kept wedge, so UV charts never tear), and
no face flips or turns more than 75° from its input normal. Attributes: the kept wedge's colour
and UV are interpolated along the edge at the projection of the new position (so they stay in
the input range); labels are never interpolated.

Refit (`Settings::refit`, on by default; `mogras decimate --no-refit`): after the last
collapse, one step moves the surviving vertices towards the input surface. Each input vertex
is a sample (weight: a third of its faces' area times its interaction importance) of the
survivor it was collapsed into; survivors that stand for at least 8 input vertices are
refitted, from at most 8 of them, evenly spaced. A sample is projected onto the nearest face
of its survivor's star that holds its projection and whose normal is within 72° of the
input normal there (else onto the nearest point of those faces, if the residual from there
points at least 45° out of the face's plane); its residual is its height over that face.
Each vertex moves by the mean of the residuals on its faces, weighted by sample weight × the
vertex's barycentric coordinate; open-border and locked vertices stay, and a move that would
flip a face or turn it past the 75° limit is halved once, else not made. The placements
minimise each vertex's own quadric when it is made; the faces between vertices that later
collapses leave are what the refit fits. Tiles are refitted only in the finishing pass,
against the stitched tiles. The 8, the 72° and the 45° were chosen on the shared meshes and
the synthetic rooms below.

Queue: a monotone min-queue over the costs' f32 bits with lazy invalidation by 16-bit version
stamps: 4096 buckets by the keys' top 12 bits (1/16 octave of cost each), each a list of
16-entry chunks in one store; the lowest is gathered (dropping stale entries), sorted
once when it comes up and popped from its end, with a small binary heap beside it for entries
pushed into it later (the order is exactly a heap's); entries whose endpoints changed are
skipped and periodically compacted.
A short-edge tie-break (10⁻⁶ · |e|² · area) spreads collapses over exactly flat regions.

Records: one 128-byte record per vertex (position, face-list range, label, flags, quadric: two
cache lines) and one 32-byte record per face (vertices, wedges, input normal quantised to
1/32767), so that a collapse reads each neighbour in one or two accesses; gathering a star
prefetches the records of its vertices, which the checks and the re-planning read next. On
x86-64 CPUs with AVX2 the whole greedy pass runs compiled for AVX2 (chosen at run time; the
same results bit for bit, tested).

Tiles (meshes of 131 072 faces or more, when the target is at most half of the input): the
greedy loop visits collapses in cost order, which jumps across the mesh, so once its working
state outgrows the L2 cache nearly every access misses. Such meshes are cut into tiles of about
16 384 faces by a k-d split of the face centroids (each cut across the longest side of the
node's box, at the count that gives each side its share of tiles); vertices used by two tiles
are locked; each tile is decimated to 1.25 × its proportional share of the target plus its faces
along the locked border (the finishing pass can only remove faces, so the slack leaves it the
choice of where the last collapses go); inside a tile the link condition allows for the faces
next door that it cannot see (a collapse may not give a locked vertex a new edge to another
locked vertex, nor make a face of three locked vertices). One greedy pass over the stitched mesh (quadrics rebuilt from it) then reaches the
exact target. `decimate` runs the tiles one after the other on the calling thread;
`decimate_parallel` (parallel mode) runs them on rayon's pool, at least one per thread (meshes
of 40k–131k faces get one block per thread), with the finishing pass serial.

Memory: peak heap bytes allocated during one `decimate` call (a counting global allocator in
the benchmark), divided by the input triangles; the input arrays themselves are not counted.

"#;

fn opt(x: Option<f64>, digits: usize) -> String {
    x.map_or(String::new(), |v| format!("{v:.digits$}"))
}

/// A normalised distance with `decimals` places, or in scientific notation when that would
/// show only zeros (near-exact results, whose ratios the target table still compares).
fn dist(x: f64, decimals: usize) -> String {
    if x != 0.0 && x.abs() < 10f64.powi(-(decimals as i32)) {
        format!("{x:.2e}")
    } else {
        format!("{x:.decimals$}")
    }
}

/// Mesh, ratio, FA-QEM's median ms per [`decimate::simplify::Phase`], its whole call's and
/// meshopt `simplify`'s median ms.
type PhaseRow = (String, f64, [f64; decimate::simplify::PHASES], f64, f64);

fn write_outputs(
    dir: &Path,
    cpu: &str,
    cores: usize,
    runs: &str,
    samples: usize,
    rows: &[Row],
    ablation: &[(String, usize, Row)],
    parallel: &[String],
    phase_rows: &[PhaseRow],
) {
    let mut csv = String::from("mesh,input_faces,method,ratio,target_faces,output_faces,time_ms,threads,input_mtris_per_s,hausdorff,chamfer,f32_resolution,normal_consistency,uv_error,color_error,boundary_length_kept,sharp_length_kept,sharp_edges,peak_bytes_per_input_tri,note\n");
    for r in rows {
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{:.3},{},{:.3},{:.4e},{:.4e},{:.2e},{:.5},{},{},{:.4},{:.4},{},{},{}",
            csv_field(&r.mesh),
            r.input_faces,
            csv_field(&r.method),
            r.ratio,
            r.target_faces,
            r.output_faces,
            r.time_ms,
            r.threads,
            r.input_faces as f64 / r.time_ms / 1e3,
            r.hausdorff,
            r.chamfer,
            r.resolution,
            r.normal_consistency,
            opt(r.uv_error, 6),
            opt(r.color_error, 6),
            r.boundary_kept,
            r.sharp_kept,
            r.sharp_edges,
            opt(r.peak_bytes_per_tri, 1),
            csv_field(&r.note)
        );
    }
    let mut md = String::new();
    md.push_str(DOC_HEAD);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load = load.split_whitespace().take(3).collect::<Vec<_>>().join(" ");
    let _ = writeln!(md, "## Measurements\n\nMachine: {cpu}, {cores} cores, shared with other work (load average at the end of the run: {load}; wall times include waiting for a core). Times: the decimation call alone, median of {runs}, the methods taking turns within each round, one thread (rayon pool of 1) unless stated; meshoptimizer through the `meshopt` crate in the same process on the same loaded arrays (target_error 1.0, so only the face count stops it; `simplify_with_update` on positions only). Metrics: symmetric Hausdorff and Chamfer (mean of the two one-sided mean distances, not squared), normalised by the input's bounding-box diagonal, from {samples} area-uniform samples per direction plus the vertices, exact point–triangle distances in f64 (geom's BVH), sampling seed 7; where FA-QEM's and the other method's error are both at or below the input's f32 resolution (f32 epsilon × largest |coordinate| / diagonal, the column `f32_resolution` of the CSV) the two outputs agree with the input as far as f32 positions can tell, and the target tables list the case as both exact, with no ratio; NC = mean |cos| normal consistency. Boundary / sharp kept = total length of open-border edges / of edges with dihedral > 30° in the output over the input's.\n");
    for ratio in [0.1, 0.01] {
        let _ = writeln!(md, "## {:.0} % of the input faces\n", ratio * 100.0);
        let _ = writeln!(md, "| mesh | input tris | method | output faces | time ms | Mtri/s | Hausdorff | Chamfer | NC | boundary kept | sharp kept | UV err | colour err |");
        let _ = writeln!(md, "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
        for r in rows.iter().filter(|r| r.ratio == ratio) {
            let _ = writeln!(
                md,
                "| {} | {} | {}{} | {} | {:.2} | {:.2} | {} | {} | {:.4} | {:.3} | {:.3} | {} | {} |",
                r.mesh,
                r.input_faces,
                r.method,
                if r.threads > 1 { format!(" ({} threads)", r.threads) } else { String::new() },
                r.output_faces,
                r.time_ms,
                r.input_faces as f64 / r.time_ms / 1e3,
                dist(r.hausdorff, 5),
                dist(r.chamfer, 6),
                r.normal_consistency,
                r.boundary_kept,
                r.sharp_kept,
                opt(r.uv_error, 5),
                opt(r.color_error, 5)
            );
        }
        let _ = writeln!(md);
    }
    let _ = writeln!(md, "## Targets, per mesh (FA-QEM serial vs the best of meshopt `simplify` and plain QEM)\n");
    let _ = writeln!(md, "| mesh | ratio | Chamfer FA / best other | Hausdorff FA / best other | time FA / meshopt simplify | FA Mtri/s | FA peak bytes per input tri |");
    let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|---:|");
    let meshes: Vec<&str> = {
        let mut v: Vec<&str> = rows.iter().map(|r| r.mesh.as_str()).collect();
        v.dedup();
        v
    };
    {
        let (mut n, mut c, mut h, mut t, mut mem, mut exact) = (0, 0, 0, 0, 0, 0);
        for m in &meshes {
            for ratio in [0.1, 0.01] {
                let find = |method: &str| rows.iter().find(|r| r.mesh == *m && r.ratio == ratio && r.method == method);
                let (Some(fa), Some(qem), Some(mo)) = (find("FA-QEM"), find("plain QEM"), find("meshopt simplify"))
                else {
                    continue;
                };
                let best_c = error_ratio(fa.chamfer, qem.chamfer.min(mo.chamfer), fa.resolution);
                let best_h = error_ratio(fa.hausdorff, qem.hausdorff.min(mo.hausdorff), fa.resolution);
                let fast = fa.time_ms <= 2.0 * mo.time_ms;
                n += 1;
                exact += (best_c.is_none() || best_h.is_none()) as usize;
                c += best_c.is_some_and(below_both) as usize;
                h += best_h.is_some_and(below_both) as usize;
                t += fast as usize;
                mem += fa.peak_bytes_per_tri.is_some_and(|b| b <= 300.0) as usize;
                let _ = writeln!(
                    md,
                    "| {} | {:.0} % | {} | {} | {:.2} {} | {:.2} | {} |",
                    m,
                    ratio * 100.0,
                    error_cell(best_c, Some(below_both)),
                    error_cell(best_h, Some(below_both)),
                    fa.time_ms / mo.time_ms,
                    if fast { "met" } else { "**missed**" },
                    fa.input_faces as f64 / fa.time_ms / 1e3,
                    opt(fa.peak_bytes_per_tri, 0)
                );
            }
        }
        let _ = writeln!(md, "\nOf {n} mesh × ratio cases: Chamfer below both baselines in {c}, Hausdorff below both in {h}, time at most 2× meshopt `simplify` in {t}, peak at most 300 bytes per input triangle in {mem}; in {exact} an error of FA-QEM and of the best baseline are both within the input's f32 resolution (no ratio, counted as neither).");
    }
    // The targets against meshoptimizer alone, over the shared (public) meshes: median time
    // ratio <= 1.5 and none above 2 (10 % and 1 %), Hausdorff <= meshopt's at 1 %, Chamfer
    // <= 0.9 x meshopt's at both ratios.
    {
        let _ = writeln!(md, "## Targets against meshoptimizer `simplify` on the shared meshes (FA-QEM serial)\n");
        let _ = writeln!(md, "Targets: time median ≤ 1.5× over the shared meshes at 10 % and 1 %, none above 2×; Hausdorff ≤ 1× at 1 %; Chamfer ≤ 0.9× at both ratios. The synthetic rooms (tiled path) are listed apart.\n");
        let _ = writeln!(md, "| mesh | ratio | time FA / meshopt | Hausdorff FA / meshopt | Chamfer FA / meshopt |");
        let _ = writeln!(md, "|---|---:|---:|---:|---:|");
        let mark = |ok: bool| if ok { "met" } else { "**missed**" };
        let (mut times, mut h1, mut c_all) = (Vec::new(), Vec::new(), Vec::new());
        for m in &meshes {
            for ratio in [0.1, 0.01] {
                let find = |method: &str| rows.iter().find(|r| r.mesh == *m && r.ratio == ratio && r.method == method);
                let (Some(fa), Some(mo)) = (find("FA-QEM"), find("meshopt simplify")) else { continue };
                let t = fa.time_ms / mo.time_ms;
                let h = error_ratio(fa.hausdorff, mo.hausdorff, fa.resolution);
                let c = error_ratio(fa.chamfer, mo.chamfer, fa.resolution);
                let shared = !m.starts_with("synthetic-");
                if shared {
                    times.push(t);
                    c_all.push(c);
                    if ratio == 0.01 {
                        h1.push(h);
                    }
                }
                let _ = writeln!(
                    md,
                    "| {m}{} | {:.0} % | {t:.2} {} | {} | {} |",
                    if shared { "" } else { " (not shared)" },
                    ratio * 100.0,
                    mark(t <= 2.0),
                    error_cell(h, (ratio == 0.01).then_some(hausdorff_met as fn(f64) -> bool)),
                    error_cell(c, Some(chamfer_met))
                );
            }
        }
        let med = |v: &[f64]| {
            let mut v = v.to_vec();
            v.sort_by(f64::total_cmp);
            if v.is_empty() {
                f64::NAN
            } else {
                v[v.len() / 2]
            }
        };
        let max = |v: &[f64]| v.iter().copied().fold(f64::NAN, f64::max);
        // Cases where both errors are within the f32 resolution have no ratio: counted apart.
        let exact = |v: &[Option<f64>]| match v.iter().filter(|r| r.is_none()).count() {
            0 => String::new(),
            k => format!(", {k} more with both exact to f32 resolution"),
        };
        // The two error targets' counts, over Hausdorff ratios at 1 % and Chamfer ratios.
        let error_targets = |h: &[Option<f64>], c: &[Option<f64>]| {
            let (h_exact, c_exact) = (exact(h), exact(c));
            let h: Vec<f64> = h.iter().flatten().copied().collect();
            let c: Vec<f64> = c.iter().flatten().copied().collect();
            format!(
                "Hausdorff at 1 % ≤ meshopt on {} of {}{h_exact} (worst {:.3}); Chamfer ≤ 0.9× on {} of {}{c_exact} (worst {:.3})",
                h.iter().filter(|&&x| hausdorff_met(x)).count(),
                h.len(),
                max(&h),
                c.iter().filter(|&&x| chamfer_met(x)).count(),
                c.len(),
                max(&c)
            )
        };
        let summary = format!(
            "Shared meshes, {} cases: time FA / meshopt median {:.2} (target ≤ 1.5: {}), worst {:.2} (≤ 2: {}, {} of {} within); {}.",
            times.len(),
            med(&times),
            mark(med(&times) <= 1.5),
            max(&times),
            mark(max(&times) <= 2.0),
            times.iter().filter(|&&t| t <= 2.0).count(),
            times.len(),
            error_targets(&h1, &c_all)
        );
        println!("{summary}");
        let _ = writeln!(md, "\n{summary}");
        // The refit phase, measured: the same call with `refit = false`, in the same rounds.
        let _ = writeln!(md, "\n### What the refit phase does (FA-QEM / FA-QEM with `refit = false`, same rounds)\n");
        let _ = writeln!(md, "| mesh | ratio | time | Hausdorff | Chamfer | no refit: Hausdorff / meshopt | no refit: Chamfer / meshopt |");
        let _ = writeln!(md, "|---|---:|---:|---:|---:|---:|---:|");
        let (mut t_r, mut h_nr, mut c_nr) = (Vec::new(), Vec::new(), Vec::new());
        for m in meshes.iter().filter(|m| !m.starts_with("synthetic-")) {
            for ratio in [0.1, 0.01] {
                let find = |method: &str| rows.iter().find(|r| r.mesh == *m && r.ratio == ratio && r.method == method);
                let (Some(fa), Some(nr), Some(mo)) = (find("FA-QEM"), find(NO_REFIT), find("meshopt simplify")) else {
                    continue;
                };
                let t = fa.time_ms / nr.time_ms;
                t_r.push(t);
                let h = error_ratio(nr.hausdorff, mo.hausdorff, nr.resolution);
                let c = error_ratio(nr.chamfer, mo.chamfer, nr.resolution);
                if ratio == 0.01 {
                    h_nr.push(h);
                }
                c_nr.push(c);
                let _ = writeln!(
                    md,
                    "| {m} | {:.0} % | {t:.3} | {} | {} | {} | {} |",
                    ratio * 100.0,
                    opt(error_ratio(fa.hausdorff, nr.hausdorff, fa.resolution), 3),
                    opt(error_ratio(fa.chamfer, nr.chamfer, fa.resolution), 3),
                    error_cell(h, (ratio == 0.01).then_some(hausdorff_met as fn(f64) -> bool)),
                    error_cell(c, Some(chamfer_met))
                );
            }
        }
        let refit_summary = format!(
            "The refit costs {:.1} % of the call at the median ({:.1} % at most; time FA-QEM / FA-QEM without it). Without it: {}.",
            100.0 * (med(&t_r) - 1.0),
            100.0 * (max(&t_r) - 1.0),
            error_targets(&h_nr, &c_nr)
        );
        println!("{refit_summary}");
        let _ = writeln!(md, "\n{refit_summary}");
    }
    {
        use decimate::simplify::Phase;
        let _ = writeln!(md, "\n## Where FA-QEM's time goes (serial, per phase)\n");
        let _ = writeln!(md, "Median ms per phase over the timed runs above (`decimate::simplify::take_phase_times`, wall clock around each phase of every tile and pass; validation and the output arrays' conversion are outside the phases), beside the whole call and meshopt `simplify`'s. The collapse loop holds the pops, the re-checks and collapses and the re-ranking of each survivor's edges.\n");
        let names: Vec<&str> = Phase::ALL.iter().map(|p| p.name()).collect();
        let _ = writeln!(
            md,
            "| mesh | ratio | {} | FA-QEM call | meshopt | phases before the loop / meshopt |",
            names.join(" | ")
        );
        let _ = writeln!(md, "|---|---:|{}---:|---:|---:|", "---:|".repeat(names.len()));
        for (mesh, ratio, ph, fa, mo) in phase_rows {
            let setup: f64 = ph[..5].iter().sum();
            let cells: Vec<String> = ph.iter().map(|x| format!("{x:.2}")).collect();
            let _ = writeln!(
                md,
                "| {mesh} | {:.0} % | {} | {fa:.2} | {mo:.2} | {:.2} |",
                ratio * 100.0,
                cells.join(" | "),
                setup / mo
            );
        }
    }
    let _ = writeln!(md, "\n## Feature preservation on fandisk and teapot\n");
    let _ = writeln!(md, "Output over input total length of open-border edges and of sharp edges (dihedral > 30°), and the sharp-edge count; 1.000 = kept. \"Best\" marks the method closest to 1.\n");
    let _ = writeln!(md, "| mesh | ratio | method | boundary kept | sharp kept | sharp edges |");
    let _ = writeln!(md, "|---|---:|---|---:|---:|---:|");
    for m in meshes.iter().filter(|m| m.contains("fandisk") || m.contains("teapot")) {
        for ratio in [0.1, 0.01] {
            let cands: Vec<&Row> = rows
                .iter()
                .filter(|r| {
                    r.mesh == *m
                        && r.ratio == ratio
                        && ["FA-QEM", "plain QEM", "meshopt simplify"].contains(&r.method.as_str())
                })
                .collect();
            let dev = |x: f64| if x.is_nan() { 0.0 } else { (1.0 - x).abs() };
            let best_b = cands.iter().map(|r| dev(r.boundary_kept)).fold(f64::INFINITY, f64::min);
            let best_s = cands.iter().map(|r| dev(r.sharp_kept)).fold(f64::INFINITY, f64::min);
            for r in &cands {
                let _ = writeln!(
                    md,
                    "| {} | {:.0} % | {} | {:.3}{} | {:.3}{} | {} |",
                    r.mesh,
                    ratio * 100.0,
                    r.method,
                    r.boundary_kept,
                    if dev(r.boundary_kept) == best_b && !r.boundary_kept.is_nan() { " (best)" } else { "" },
                    r.sharp_kept,
                    if dev(r.sharp_kept) == best_s { " (best)" } else { "" },
                    r.sharp_edges
                );
            }
        }
    }
    let _ = writeln!(md, "\n## Parallel mode (the tiles on rayon's pool, then the serial finishing pass)\n");
    if parallel.is_empty() {
        let _ = writeln!(md, "No mesh of 300k triangles or more was measured.");
    }
    for l in parallel {
        let _ = writeln!(md, "- {l}");
    }
    let _ = writeln!(md, "\n## Ablation at 10 % (thesis table 5.2), mean over the meshes\n");
    let _ = writeln!(md, "Texture Chamfer: mean UV distance between each sample and its closest point on the other mesh (UV-mapped meshes only).\n");
    let _ = writeln!(md, "| configuration | Hausdorff (×10⁻¹) | Chamfer (×10⁻¹) | texture Chamfer (×10⁻¹) | NC |");
    let _ = writeln!(md, "|---|---:|---:|---:|---:|");
    for step in 0..ABLATION_STEPS {
        let rs: Vec<&Row> = ablation.iter().filter(|a| a.1 == step).map(|a| &a.2).collect();
        if rs.is_empty() {
            continue;
        }
        let n = rs.len() as f64;
        let uv: Vec<f64> = rs.iter().filter_map(|r| r.uv_error).collect();
        let _ = writeln!(
            md,
            "| {} | {:.4} | {:.4} | {} | {:.4} |",
            ablation.iter().find(|a| a.1 == step).map_or("", |a| a.0.as_str()),
            10.0 * rs.iter().map(|r| r.hausdorff).sum::<f64>() / n,
            10.0 * rs.iter().map(|r| r.chamfer).sum::<f64>() / n,
            if uv.is_empty() {
                String::new()
            } else {
                format!("{:.4}", 10.0 * uv.iter().sum::<f64>() / uv.len() as f64)
            },
            rs.iter().map(|r| r.normal_consistency).sum::<f64>() / n
        );
    }
    let _ = writeln!(md, "\nPer mesh:\n");
    let _ = writeln!(md, "| mesh | configuration | Hausdorff | Chamfer | UV err | NC |");
    let _ = writeln!(md, "|---|---|---:|---:|---:|---:|");
    for (label, _, r) in ablation {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.4} |",
            r.mesh,
            label,
            dist(r.hausdorff, 5),
            dist(r.chamfer, 6),
            opt(r.uv_error, 5),
            r.normal_consistency
        );
    }
    // Ratios of absent features (no open border, no sharp edge) read as a dash, not NaN.
    let md = md.replace("| NaN |", "| – |").replace("| NaN |", "| – |").replace("| NaN (best) |", "| – |");
    // Sections other benchmarks and measurements keep in this file (between
    // `<!-- name:begin -->` and `<!-- name:end -->`) are carried over.
    let md = md + &kept_sections(&std::fs::read_to_string(dir.join("decimation.md")).unwrap_or_default());
    for (name, text) in [("decimation.csv", &csv), ("decimation.md", &md)] {
        let path = dir.join(name);
        match std::fs::write(&path, text) {
            Ok(()) => println!("wrote {}", path.display()),
            Err(e) => println!("could not write {}: {e}", path.display()),
        }
    }
}

/// The `<!-- name:begin -->` … `<!-- name:end -->` sections of `doc`, in order.
fn kept_sections(doc: &str) -> String {
    let mut out = String::new();
    let mut rest = doc;
    while let Some(a) = rest.find("<!-- ") {
        let tail = &rest[a + 5..];
        let name = tail.find(":begin -->").map(|e| &tail[..e]);
        let Some(name) = name.filter(|n| !n.is_empty() && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'))
        else {
            rest = &rest[a + 5..];
            continue;
        };
        let end = format!("<!-- {name}:end -->");
        match rest[a..].find(&end) {
            Some(b) => {
                out.push('\n');
                out.push_str(&rest[a..a + b + end.len()]);
                out.push('\n');
                rest = &rest[a + b + end.len()..];
            }
            None => break,
        }
    }
    out
}
