//! `make bench-engine`: the engine's own cost on the test-stage pipeline.
//!
//! Prints, with the settings: engine overhead per task (wall time minus the stages' own
//! time, divided by tasks, `--jobs 1`), a no-op re-run's time as a share of the full run's,
//! and the `--jobs 2` speed-up over `--jobs 1` on CPU-bound test stages.

use std::path::Path;
use std::time::Instant;

use pipeline::run::audit_schema_for;
use pipeline::table::Table;
use pipeline::{Config, Pipeline, Progress, Registry, RunOptions};

const ITEMS: usize = 10_000;

fn pipeline(work: u64) -> Pipeline {
    let text = format!(
        "seed = 1\n[stages.numbers]\nuses = \"toy_source\"\ncount = {ITEMS}\n\
         [stages.scaled]\nuses = \"toy_map\"\ninputs = [\"numbers\"]\nwork = {work}\n\
         [stages.total]\nuses = \"toy_reduce\"\ninputs = [\"scaled\"]\n"
    );
    let cfg = Config::parse("bench.toml", &text, Path::new("."), &[]).expect("config");
    let mut r = Registry::new();
    toy::register(&mut r);
    Pipeline::build(cfg, &r).expect("pipeline")
}

fn timed_run(p: &Pipeline, dir: &Path, jobs: usize) -> (f64, usize) {
    let opts = RunOptions { jobs, progress: Progress::Quiet, ..Default::default() };
    let t = Instant::now();
    let r = pipeline::run(p, dir, &opts).expect("run");
    let tasks = r.stages.iter().map(|s| s.total).sum();
    (t.elapsed().as_secs_f64(), tasks)
}

/// Sum of the stages' own time (ms) from the audit tables.
fn stage_ms(p: &Pipeline, dir: &Path) -> f64 {
    p.nodes
        .iter()
        .map(|n| {
            let bytes = std::fs::read(dir.join("audit").join(format!("{}.parquet", n.name))).expect("audit");
            let t = Table::from_parquet(&bytes, &audit_schema_for(&n.name, &n.info)).expect("audit table");
            t.f64s("wall_ms").expect("wall_ms").iter().sum::<f64>()
        })
        .sum()
}

fn fresh(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mogras-bench-engine-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

const ROUNDS: usize = 3;

fn main() {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!("bench-engine: test-stage pipeline toy_source({ITEMS}) -> toy_map -> toy_reduce; cores = {cores}; medians of {ROUNDS} rounds, runs alternated within a round");
    println!("  every task writes its artifacts and manifest through tmp file + fsync + rename");

    // 1. Overhead per task, one job, stages doing almost nothing; 2. the no-op re-run.
    let p0 = pipeline(0);
    let (mut overhead, mut walls, mut noops) = (Vec::new(), Vec::new(), Vec::new());
    let mut tasks = 0;
    for _ in 0..ROUNDS {
        let d0 = fresh("overhead");
        let (wall, n) = timed_run(&p0, &d0, 1);
        tasks = n;
        let own = stage_ms(&p0, &d0) / 1e3;
        overhead.push((wall - own) / n as f64 * 1e3);
        walls.push(wall);
        noops.push(timed_run(&p0, &d0, cores).0);
        let _ = std::fs::remove_dir_all(d0);
    }
    let (wall, noop) = (median(walls), median(noops));
    println!("overhead: --jobs 1, work = 0: {tasks} tasks, full run {wall:.2} s");
    println!("  engine overhead per task = {:.3} ms (target <= 1 ms)", median(overhead));
    println!("no-op re-run (--jobs {cores}): {noop:.3} s = {:.2} % of that full run", noop / wall * 100.0);

    // 3. CPU-bound stages: --jobs 1 vs --jobs 2, alternated.
    let work = 1_000_000;
    let p1 = pipeline(work);
    let (mut t1s, mut t2s, mut noop2s, mut ratios) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let (d1, d2) = (fresh("jobs1"), fresh("jobs2"));
        let (t1, _) = timed_run(&p1, &d1, 1);
        let (t2, _) = timed_run(&p1, &d2, 2);
        noop2s.push(timed_run(&p1, &d2, cores).0 / t2);
        ratios.push(t1 / t2);
        t1s.push(t1);
        t2s.push(t2);
        let _ = std::fs::remove_dir_all(d1);
        let _ = std::fs::remove_dir_all(d2);
    }
    println!("cpu-bound: toy_map work = {work} multiply-adds per item");
    println!("  --jobs 1: {:.2} s, --jobs 2: {:.2} s, speed-up {:.2}x (median of per-round ratios; target >= 1.8x on 2 cores)", median(t1s), median(t2s), median(ratios));
    println!("  no-op re-run of it: {:.2} % of the --jobs 2 full run (target <= 2 %)", median(noop2s) * 100.0);
}
