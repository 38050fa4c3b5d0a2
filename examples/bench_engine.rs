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

fn main() {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!("bench-engine: test-stage pipeline toy_source({ITEMS}) -> toy_map -> toy_reduce; cores = {cores}");
    println!("  every task writes its artifacts and manifest through tmp file + fsync + rename");

    // 1. Overhead per task, one job, stages doing almost nothing.
    let p0 = pipeline(0);
    let d0 = fresh("overhead");
    let (wall, tasks) = timed_run(&p0, &d0, 1);
    let own = stage_ms(&p0, &d0) / 1e3;
    let overhead_ms = (wall - own) / tasks as f64 * 1e3;
    println!("overhead: --jobs 1, work = 0: {tasks} tasks in {wall:.2} s, stages' own time {own:.2} s");
    println!("  engine overhead per task = {overhead_ms:.3} ms (target <= 1 ms)");
    // 2. No-op re-run.
    let (noop, _) = timed_run(&p0, &d0, cores);
    println!("no-op re-run (--jobs {cores}): {noop:.3} s = {:.2} % of the full run above", noop / wall * 100.0);

    // 3. CPU-bound stages: --jobs 1 vs --jobs 2.
    let work = 2_000_000;
    let p1 = pipeline(work);
    let d1 = fresh("jobs1");
    let d2 = fresh("jobs2");
    let (t1, _) = timed_run(&p1, &d1, 1);
    let (t2, _) = timed_run(&p1, &d2, 2);
    let (noop2, _) = timed_run(&p1, &d2, cores);
    println!("cpu-bound: toy_map work = {work} multiply-adds per item");
    println!("  --jobs 1: {t1:.2} s, --jobs 2: {t2:.2} s, speed-up {:.2}x (target >= 1.8x on 2 cores)", t1 / t2);
    println!("  no-op re-run of it: {noop2:.3} s = {:.2} % of the --jobs 2 full run (target <= 2 %)", noop2 / t2 * 100.0);
    for d in [d0, d1, d2] {
        let _ = std::fs::remove_dir_all(d);
    }
}
