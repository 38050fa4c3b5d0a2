//! Ablation of the interaction weighting of the `decimate` stage's collision copy, on the demo
//! world's scenes (`mogras synth`, demo preset, seed 0: the scenes `make demo` decimates),
//! each axis-aligned with its floor at z = 0 as `scene_prep` leaves it (the demo's piecewise
//! floor refinement, a few millimetres, is not applied here).
//!
//! For each scene and ratio: the weighted copy (the stage's defaults, [`InteractionSettings`])
//! and an unweighted copy decimated to exactly the weighted copy's face count. Errors are
//! one-sided, from area-uniform samples of the *input* faces of a region to the decimated
//! surface (exact point–triangle distances, geom's BVH), in millimetres:
//! - hand region: faces whose three vertices weigh > 1 from a support surface (on it, or
//!   within `reach_m` of it and not facing down);
//! - foot region: floor faces whose three vertices are in the foot region;
//! - outside: faces with all three vertices at importance 1.
//!
//! Each copy is also compared whole with the input by a second path, `decimate::mesh_metrics`
//! (its own sampling, symmetric Hausdorff and Chamfer), so that a gain inside that is paid for
//! outside shows in both.
//!
//! Env: `BENCH_SAMPLES` (samples per region; default 50000), `BENCH_RATIOS` (default
//! `0.25,0.1`; 0.25 is the demo's), `BENCH_SCENES` (default 4, the demo's), `BENCH_OUT`
//! (folder of decimation.md; default `docs/`): the table replaces the part of
//! docs/decimation.md between `<!-- interaction:begin -->` and `<!-- interaction:end -->`
//! (appended when they are absent).

use std::path::PathBuf;
use std::time::Instant;

use geom::spatial::TriangleBvh;
use geom::Mesh;
use items::grids::{derive, GridSettings};
use scene::collision::decimate_scene;
use scene::interaction::{interaction_importance, region_error, InteractionSettings, RegionError};
use synth::scene::{generate_scene, SceneOptions};

const BEGIN: &str = "<!-- interaction:begin -->";
const END: &str = "<!-- interaction:end -->";

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// The demo world's scene `k` as `scene_prep` prepares it (axis-aligned, floor at z = 0).
fn demo_scene(k: usize) -> Mesh {
    let s = generate_scene(&SceneOptions {
        name: format!("scene{k:04}_00"),
        seed: k as u64, // demo seed 0: 0 * 1_000_003 + k
        kind: k,
        with_alignment: k % 4 != 3,
    });
    let mut mesh = Mesh::new(s.positions, s.triangles);
    mesh.labels = Some(s.labels);
    mesh.instances = Some(s.instances);
    let alignment = s.axis_alignment.map(|m| m.map(|row| row.map(|x| x as f32)));
    let settings = GridSettings::default();
    scene::align::align_and_floor(&mut mesh, alignment, &settings.floor_labels).expect("align");
    mesh
}

#[derive(Clone, Copy, PartialEq)]
enum Region {
    Hand,
    Foot,
    Outside,
}

struct Row {
    scene: String,
    input_faces: usize,
    ratio: f64,
    faces: usize,
    method: &'static str,
    regions: [Option<RegionError>; 3],
    hausdorff: f64,
    chamfer: f64,
    ms: f64,
}

fn main() {
    let samples: usize = env_or("BENCH_SAMPLES", 50_000);
    let scenes: usize = env_or("BENCH_SCENES", 4);
    let ratios: Vec<f64> = std::env::var("BENCH_RATIOS")
        .unwrap_or_else(|_| "0.25,0.1".into())
        .split(',')
        .filter_map(|x| x.trim().parse().ok())
        .collect();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out_dir = std::env::var("BENCH_OUT").map(PathBuf::from).unwrap_or_else(|_| root.join("docs"));
    let settings = InteractionSettings::default();
    println!(
        "bench_interaction: demo world (seed 0), {scenes} scenes, ratios {ratios:?}, {samples} samples per region (seed 7), \
         mesh_metrics 100000 samples per direction; interaction settings {settings:?}"
    );
    let mut rows = Vec::new();
    let mut shares = Vec::new();
    for k in 0..scenes {
        let mesh = demo_scene(k);
        let name = format!("scene{k:04}_00");
        let derived = derive(&mesh, &GridSettings::default()).expect("grids");
        let receptacles: Vec<u32> = derived.receptacles.iter().map(|r| r.instance).collect();
        let w = interaction_importance(&mesh, &receptacles, &settings).expect("importance");
        let labels = mesh.labels.as_ref().expect("labels");
        // Per vertex: which region (hand wins over foot where both hold).
        let hand = |v: usize| w.importance[v] > 1.0 && !settings.floor_labels.contains(&labels[v]);
        let foot = |v: usize| w.importance[v] > 1.0 && settings.floor_labels.contains(&labels[v]);
        let region_of = |t: &[u32; 3]| {
            let vs = t.map(|i| i as usize);
            if vs.iter().all(|&v| hand(v)) {
                Some(Region::Hand)
            } else if vs.iter().all(|&v| foot(v)) {
                Some(Region::Foot)
            } else if vs.iter().all(|&v| w.importance[v] == 1.0) {
                Some(Region::Outside)
            } else {
                None
            }
        };
        let face_region: Vec<Option<Region>> = mesh.triangles.iter().map(region_of).collect();
        let count = |r: Region| face_region.iter().filter(|&&x| x == Some(r)).count();
        shares.push(format!(
            "{name}: {} faces, {} receptacles, {} support faces; hand region {} faces, foot region {} faces, outside {} faces",
            mesh.triangles.len(),
            receptacles.len(),
            w.support_faces,
            count(Region::Hand),
            count(Region::Foot),
            count(Region::Outside)
        ));
        println!("{}", shares.last().unwrap());
        let ones = vec![1.0f32; mesh.positions.len()];
        for &ratio in &ratios {
            let t0 = Instant::now();
            let weighted =
                decimate_scene(&mesh, &w.importance, decimate::Target::Ratio(ratio), decimate::Weights::FA_QEM)
                    .expect("decimate");
            let tw = t0.elapsed().as_secs_f64() * 1e3;
            let faces = weighted.triangles.len();
            let t0 = Instant::now();
            let plain = decimate_scene(&mesh, &ones, decimate::Target::Faces(faces), decimate::Weights::FA_QEM)
                .expect("decimate");
            let tp = t0.elapsed().as_secs_f64() * 1e3;
            for (method, d, ms) in [("weighted", &weighted, tw), ("unweighted", &plain, tp)] {
                let bvh = TriangleBvh::new(&d.positions, &d.triangles);
                let regions = [Region::Hand, Region::Foot, Region::Outside].map(|r| {
                    let faces: Vec<bool> = face_region.iter().map(|&x| x == Some(r)).collect();
                    region_error(&mesh.positions, &mesh.triangles, &faces, &bvh, samples, 7)
                });
                let whole = decimate::mesh_metrics(
                    &decimate::MeshView::new(&mesh.positions, &mesh.triangles),
                    &decimate::MeshView::new(&d.positions, &d.triangles),
                    &decimate::MetricsSettings { samples: 100_000, seed: 7 },
                )
                .expect("metrics");
                rows.push(Row {
                    scene: name.clone(),
                    input_faces: mesh.triangles.len(),
                    ratio,
                    faces: d.triangles.len(),
                    method,
                    regions,
                    hausdorff: whole.hausdorff,
                    chamfer: whole.chamfer,
                    ms,
                });
            }
        }
    }

    let mm = |e: &Option<RegionError>, f: fn(&RegionError) -> f64| {
        e.as_ref().map_or("–".into(), |e| format!("{:.2}", f(e) * 1e3))
    };
    let mut md = String::new();
    md.push_str(&format!("{BEGIN}\n## Interaction weighting of the collision copy (ablation on the demo)\n\n"));
    md.push_str(
        "Generated by `make bench-interaction` (`cargo run --profile fast -p mogras-scene --example \
         bench_interaction`). The `decimate` stage weights each scene's vertices by where the pipeline's \
         bodies and hands will touch it (`stages/scene/src/interaction.rs`, a proxy computed before any \
         placement exists, since `placement` reads the copy): the receptacles' support surfaces and the \
         space within `reach_m` of them (hand region, up to `support_importance`), and the floor within \
         `approach_m` of a support surface's footprint (foot region, `foot_importance`). The unweighted \
         copy is decimated to exactly the weighted copy's face count. Errors are one-sided, from \
         area-uniform samples of the input faces of each region to the copy, in mm (mean / 95th \
         percentile / max); whole-mesh Hausdorff and Chamfer (relative to the bounding-box diagonal) \
         come from `decimate::mesh_metrics`, a second path with its own sampling.\n\n",
    );
    md.push_str(&format!(
        "Settings: demo world (`mogras synth`, seed 0), scenes axis-aligned with the floor at z = 0 \
         (the demo's floor refinement not applied), {samples} samples per region, seed 7; interaction \
         settings: support_importance {}, reach_m {}, foot_importance {}, approach_m {}.\n\n",
        settings.support_importance, settings.reach_m, settings.foot_importance, settings.approach_m
    ));
    for s in &shares {
        md.push_str(&format!("- {s}\n"));
    }
    md.push_str("\n| scene | ratio | faces | copy | hand mean | hand p95 | hand max | foot mean | foot p95 | outside mean | outside p95 | outside max | Hausdorff | Chamfer | ms |\n");
    md.push_str("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &rows {
        let [h, f, o] = &r.regions;
        md.push_str(&format!(
            "| {} | {} | {} of {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.5} | {:.6} | {:.0} |\n",
            r.scene,
            r.ratio,
            r.faces,
            r.input_faces,
            r.method,
            mm(h, |e| e.mean),
            mm(h, |e| e.p95),
            mm(h, |e| e.max),
            mm(f, |e| e.mean),
            mm(f, |e| e.p95),
            mm(o, |e| e.mean),
            mm(o, |e| e.p95),
            mm(o, |e| e.max),
            r.hausdorff,
            r.chamfer,
            r.ms
        ));
    }
    // Summary: per ratio, the weighted / unweighted ratio of the region means, over the scenes.
    md.push_str("\nWeighted / unweighted, per ratio, over the scenes (median, worst):\n\n");
    md.push_str("| ratio | hand mean | hand max | foot mean | outside mean | whole Chamfer |\n|---:|---:|---:|---:|---:|---:|\n");
    let mut summary = Vec::new();
    for &ratio in &ratios {
        let pairs: Vec<(&Row, &Row)> = rows.chunks(2).filter(|c| c[0].ratio == ratio).map(|c| (&c[0], &c[1])).collect();
        let stat = |f: &dyn Fn(&Row) -> Option<f64>| {
            let mut v: Vec<f64> =
                pairs.iter().filter_map(|(w, u)| Some(f(w)? / f(u)?)).filter(|x| x.is_finite()).collect();
            v.sort_by(f64::total_cmp);
            if v.is_empty() {
                "–".to_string()
            } else {
                format!("{:.2} ({:.2})", v[v.len() / 2], v[v.len() - 1])
            }
        };
        let line = format!(
            "| {ratio} | {} | {} | {} | {} | {} |",
            stat(&|r| r.regions[0].map(|e| e.mean)),
            stat(&|r| r.regions[0].map(|e| e.max)),
            stat(&|r| r.regions[1].map(|e| e.mean)),
            stat(&|r| r.regions[2].map(|e| e.mean)),
            stat(&|r| Some(r.chamfer)),
        );
        md.push_str(&line);
        md.push('\n');
        summary.push(line);
    }
    md.push_str(&format!("\n{END}\n"));
    print!("{md}");

    let path = out_dir.join("decimation.md");
    let doc = std::fs::read_to_string(&path).unwrap_or_default();
    let doc = match (doc.find(BEGIN), doc.find(END)) {
        (Some(a), Some(b)) if b > a => format!("{}{}{}", &doc[..a], md.trim_end(), &doc[b + END.len()..]),
        _ => format!("{}\n{}", doc.trim_end(), md),
    };
    std::fs::write(&path, doc).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    println!("wrote {}", path.display());
}
