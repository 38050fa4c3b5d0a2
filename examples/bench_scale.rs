//! `make bench-scale`: the engine at scale, on a synthetic DAG of the test stages.
//!
//! toy_source(N) → toy_fanout(2 children) → toy_map(2N) → toy_reduce: 5N + 1 tasks (N = 20,000
//! by default, `MOGRAS_BENCH_ITEMS`: 100,001 tasks).
//! Each phase runs in a child process of its own, so that its peak memory (maximum resident
//! set) is its own: planning the fresh directory (a dry run), the full run (`--jobs` = cores),
//! a no-op rerun (every task cached), the dry run of the finished directory, and a sharded
//! no-op rerun (shard 0 of 8: the cost-record reading and the root assignment). Engine overhead
//! per executed task = (full-run wall time − the stages' own time from the audit tables ×
//! 1 / jobs) / executed tasks. Medians of 3 rounds of each phase (`MOGRAS_BENCH_ROUNDS`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use pipeline::run::audit_schema_for;
use pipeline::table::Table;
use pipeline::{Config, Pipeline, Progress, Registry, RunOptions, Shard};

fn rounds() -> usize {
    std::env::var("MOGRAS_BENCH_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(3)
}

fn items() -> usize {
    std::env::var("MOGRAS_BENCH_ITEMS").ok().and_then(|v| v.parse().ok()).unwrap_or(20_000)
}

fn pipeline(n: usize) -> Pipeline {
    let text = format!(
        "seed = 1\n[stages.numbers]\nuses = \"toy_source\"\ncount = {n}\n\
         [stages.children]\nuses = \"toy_fanout\"\ninputs = [\"numbers\"]\nchildren = 2\n\
         [stages.scaled]\nuses = \"toy_map\"\ninputs = [\"children\"]\nfactor = 3\n\
         [stages.total]\nuses = \"toy_reduce\"\ninputs = [\"scaled\"]\n"
    );
    let cfg = Config::parse("bench-scale.toml", &text, Path::new("."), &[]).expect("config");
    let mut r = Registry::new();
    toy::register(&mut r);
    Pipeline::build(cfg, &r).expect("pipeline")
}

/// Peak resident set of this process, MiB (`VmHWM`).
fn peak_mib() -> f64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// One phase in this process: prints `wall_s tasks executed peak_mib`.
fn phase(name: &str, dir: &Path) {
    let p = pipeline(items());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mut opts = RunOptions { jobs: cores, progress: Progress::Quiet, ..Default::default() };
    match name {
        "plan" => opts.dry_run = true,
        "shard" => opts.shard = Some(Shard { index: 0, count: 8 }),
        _ => {}
    }
    let t = Instant::now();
    let r = pipeline::run(&p, dir, &opts).expect("run");
    let wall = t.elapsed().as_secs_f64();
    let tasks: usize = r.stages.iter().map(|s| s.total).sum();
    let executed: usize = r.stages.iter().map(|s| s.executed_last_run).sum();
    println!("{wall} {tasks} {executed} {}", peak_mib());
}

fn child(name: &str, dir: &Path) -> (f64, usize, usize, f64) {
    let o = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--phase", name])
        .arg(dir)
        .output()
        .expect("runs the phase");
    assert!(o.status.success(), "phase {name}: {}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    let v: Vec<&str> = out.split_whitespace().collect();
    (v[0].parse().unwrap(), v[1].parse().unwrap(), v[2].parse().unwrap(), v[3].parse().unwrap())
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() == 4 && args[1] == "--phase" {
        return phase(&args[2], Path::new(&args[3]));
    }
    let n = items();
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let p = pipeline(n);
    println!(
        "bench-scale: toy_source({n}) -> toy_fanout(2) -> toy_map -> toy_reduce; cores = {cores}, --jobs {cores}; \
         medians of {} rounds, each phase in its own process; tmp dir {}",
        rounds(),
        std::env::temp_dir().display()
    );
    let names = ["plan (fresh)", "full run", "no-op rerun", "plan (done)", "no-op shard 0/8"];
    let mut rows: Vec<Vec<(f64, usize, usize, f64)>> = vec![Vec::new(); names.len()];
    let mut overheads = Vec::new();
    for round in 0..rounds() {
        let dir: PathBuf = std::env::temp_dir().join(format!("mogras-bench-scale-{round}"));
        let _ = std::fs::remove_dir_all(&dir);
        for (i, ph) in ["plan", "full", "noop", "plan", "shard"].iter().enumerate() {
            rows[i].push(child(ph, &dir));
        }
        let (wall, _, executed, _) = rows[1][round];
        let own_s = stage_ms(&p, &dir) / 1e3 / cores as f64;
        overheads.push((wall - own_s) / executed as f64 * 1e3);
        let walls: Vec<String> = rows.iter().map(|r| format!("{:.3}", r[round].0)).collect();
        println!("  round {round}: wall s per phase {walls:?}, overhead {:.3} ms per task", overheads[round]);
        let _ = std::fs::remove_dir_all(&dir);
    }
    println!("{:<18} {:>9} {:>9} {:>10} {:>12}", "phase", "wall s", "tasks", "executed", "peak MiB");
    for (name, r) in names.iter().zip(&rows) {
        println!(
            "{:<18} {:>9.3} {:>9} {:>10} {:>12.1}",
            name,
            median(r.iter().map(|x| x.0).collect()),
            r[0].1,
            r[0].2,
            median(r.iter().map(|x| x.3).collect())
        );
    }
    let full = median(rows[1].iter().map(|x| x.0).collect());
    let noop = median(rows[2].iter().map(|x| x.0).collect());
    let peak = rows.iter().flatten().map(|x| x.3).fold(0.0, f64::max);
    println!(
        "no-op rerun: {noop:.2} s for {} cached tasks (target <= 5 s for 100k), {:.2} % of the full run",
        rows[2][0].1,
        noop / full * 100.0
    );
    println!("engine overhead per executed task: {:.3} ms (target <= 1 ms)", median(overheads));
    println!("peak memory of any phase: {peak:.0} MiB (target <= 1024 MiB)");
}
