//! `mogras run | plan | status | validate | stages | schemas`: the engine's commands.
//!
//! Exit codes: 0 success (rejections are outcomes, not failures); 1 some task failed or was
//! skipped; 2 the config or the command line is invalid (nothing was written); 3 the run
//! directory could not be read or written.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand, ValueEnum};
use pipeline::run::{audit_schema_for, RunReport};
use pipeline::{Config, Pipeline, Progress, RunOptions, Shard};

use crate::registry::registry;

pub const EXIT_FAILED: i32 = 1;
pub const EXIT_CONFIG: i32 = 2;
pub const EXIT_IO: i32 = 3;

#[derive(Subcommand)]
pub enum EngineCommand {
    /// Runs a pipeline into a run directory, resuming whatever is already done there.
    Run(RunArgs),
    /// Dry run: prints what would run and why (new, params/code version/input changed).
    Plan(PlanArgs),
    /// Per-stage counts of the last run in a run directory.
    Status(StatusArgs),
    /// Validates a config (kinds, params, inputs, cycles) without running anything.
    Validate(ConfigArgs),
    /// Lists the known stage kinds with their inputs, outputs and metrics.
    Stages,
    /// Writes the JSON schema of every table the engine and the stages write.
    Schemas(SchemasArgs),
    /// Writes (or submits) a SLURM batch script: one array of shard tasks sharing the run
    /// directory, then one assembling run that finishes the global stages.
    Slurm(SlurmArgs),
}

#[derive(Args)]
pub struct SlurmArgs {
    #[command(flatten)]
    pub cfg: ConfigArgs,
    /// The run directory (shared by every task; on a shared file system).
    #[arg(long)]
    pub out: PathBuf,
    /// Shard tasks in the array.
    #[arg(long, default_value_t = 16)]
    pub shards: u32,
    /// Array tasks running at once (`--array=0-N%K`); 0 = no limit.
    #[arg(long, default_value_t = 0)]
    pub max_running: u32,
    /// CPUs per task (also the `--jobs` of each run).
    #[arg(long, default_value_t = 4)]
    pub cpus: u32,
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit per task, SLURM syntax (e.g. 02:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// Submits the script with bash (it calls sbatch) instead of printing it.
    #[arg(long)]
    pub submit: bool,
}

/// Quotes a string for a POSIX shell.
fn sh(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// The batch script: no polling; SLURM's dependency chain sequences the two steps.
pub fn slurm_script(a: &SlurmArgs, exe: &Path) -> String {
    let abs = |p: &Path| {
        std::fs::canonicalize(p)
            .unwrap_or_else(|_| std::env::current_dir().map(|d| d.join(p)).unwrap_or(p.to_path_buf()))
    };
    let config = abs(&a.cfg.config);
    let out = abs(&a.out);
    let sets: String = a.cfg.set.iter().map(|s| format!(" --set {}", sh(s))).collect();
    let mut common = format!("--cpus-per-task={}", a.cpus);
    if let Some(p) = &a.partition {
        common.push_str(&format!(" --partition={}", sh(p)));
    }
    if let Some(t) = &a.time {
        common.push_str(&format!(" --time={}", sh(t)));
    }
    let limit = if a.max_running > 0 { format!("%{}", a.max_running) } else { String::new() };
    let run = format!(
        "{} run {}{sets} --out {} --jobs {} --no-progress",
        sh(&exe.display().to_string()),
        sh(&config.display().to_string()),
        sh(&out.display().to_string()),
        a.cpus
    );
    let n = a.shards.max(1);
    format!(
        "#!/usr/bin/env bash\n\
         # mogras on SLURM: {n} shard tasks share {out}, then one run assembles the global stages.\n\
         # The assembling run starts after every shard ended (afterany): it computes what a failed\n\
         # or pre-empted shard left, and its exit code and status.json report any failure.\n\
         set -euo pipefail\n\
         mkdir -p {logs}\n\
         array=$(sbatch --parsable --job-name=mogras-shards --array=0-{last}{limit} {common} --output={logs}/shard-%a.log --wrap={shard_cmd})\n\
         sbatch --parsable --job-name=mogras-assemble --dependency=afterany:\"$array\" {common} --output={logs}/assemble.log --wrap={assemble_cmd}\n\
         echo \"submitted array $array and its assembling run\"\n",
        out = out.display(),
        logs = sh(&out.join("slurm").display().to_string()),
        last = n - 1,
        shard_cmd = sh(&format!("{run} --shard \"$SLURM_ARRAY_TASK_ID/{n}\"")),
        assemble_cmd = sh(&run),
    )
}

fn cmd_slurm(a: SlurmArgs) -> i32 {
    if let Err(c) = load(&a.cfg) {
        return c;
    }
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("mogras"));
    let script = slurm_script(&a, &exe);
    if !a.submit {
        print!("{script}");
        return 0;
    }
    match std::process::Command::new("bash").arg("-c").arg(&script).status() {
        Ok(s) if s.success() => 0,
        Ok(s) => {
            eprintln!("error: submitting the SLURM jobs failed ({s})");
            EXIT_FAILED
        }
        Err(e) => {
            eprintln!("error: cannot run bash to submit the SLURM jobs: {e}");
            EXIT_IO
        }
    }
}

#[derive(Args)]
pub struct ConfigArgs {
    /// The pipeline config (TOML).
    pub config: PathBuf,
    /// Overrides a config key: `stages.NAME.PARAM=VALUE`, `seed=N`, `inputs.NAME=PATH`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub cfg: ConfigArgs,
    /// The run directory (created if absent).
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Runs only the items whose lineage key hashes into shard I of N (cluster array tasks).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Stops at the first failed task.
    #[arg(long)]
    pub fail_fast: bool,
    /// Retries a task whose error is an I/O error up to N times.
    #[arg(long, default_value_t = 0)]
    pub retries: u32,
    /// Hashes every cached artifact instead of checking presence and size.
    #[arg(long)]
    pub verify: bool,
    /// Plain log lines instead of progress bars.
    #[arg(long)]
    pub no_progress: bool,
    /// No progress output at all.
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum DagFormat {
    Dot,
    Mermaid,
}

#[derive(Args)]
pub struct PlanArgs {
    #[command(flatten)]
    pub cfg: ConfigArgs,
    #[arg(long)]
    pub out: PathBuf,
    /// Prints the stage graph instead of the plan.
    #[arg(long)]
    pub dag: Option<DagFormat>,
    /// Prints every task that would run (default: the first 20 per stage).
    #[arg(long)]
    pub all: bool,
}

#[derive(Args)]
pub struct StatusArgs {
    /// The run directory.
    pub dir: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct SchemasArgs {
    /// Output folder.
    #[arg(long, default_value = "schemas")]
    pub out: PathBuf,
    /// Checks that the folder matches instead of writing (exit 1 on a difference).
    #[arg(long)]
    pub check: bool,
}

fn load(cfg: &ConfigArgs) -> Result<Pipeline, i32> {
    let config = Config::load(&cfg.config, &cfg.set).map_err(|e| {
        eprintln!("error: invalid config\n{e}");
        EXIT_CONFIG
    })?;
    Pipeline::build(config, &registry()).map_err(|e| {
        eprintln!("error: invalid pipeline\n{e}");
        EXIT_CONFIG
    })
}

pub fn run(cmd: EngineCommand) -> i32 {
    match cmd {
        EngineCommand::Run(a) => cmd_run(a),
        EngineCommand::Plan(a) => cmd_plan(a),
        EngineCommand::Status(a) => cmd_status(a),
        EngineCommand::Validate(a) => match load(&a) {
            Ok(p) => {
                println!(
                    "{}: valid, {} stages: {}",
                    a.config.display(),
                    p.nodes.len(),
                    p.nodes.iter().map(|n| n.name.as_str()).collect::<Vec<_>>().join(" -> ")
                );
                0
            }
            Err(c) => c,
        },
        EngineCommand::Stages => {
            for s in registry().iter() {
                let i = s.info();
                println!("{} (v{}, {:?}): {}", i.kind, i.code_version, i.shape, i.description);
                for slot in &i.inputs {
                    println!("    input  {}: {} ({})", slot.name, slot.accepts, slot.description);
                }
                println!("    output {}", i.output);
                for m in &i.metrics {
                    println!("    metric {} [{}]: {}", m.name, m.unit, m.description);
                }
            }
            0
        }
        EngineCommand::Schemas(a) => cmd_schemas(a),
        EngineCommand::Slurm(a) => cmd_slurm(a),
    }
}

fn cmd_run(a: RunArgs) -> i32 {
    let p = match load(&a.cfg) {
        Ok(p) => p,
        Err(c) => return c,
    };
    let mut opts = RunOptions {
        shard: a.shard,
        fail_fast: a.fail_fast,
        retries: a.retries,
        verify: a.verify,
        ..Default::default()
    };
    if let Some(j) = a.jobs {
        opts.jobs = j.max(1);
    }
    opts.progress = if a.quiet {
        Progress::Quiet
    } else if a.no_progress {
        Progress::Lines
    } else {
        Progress::Auto
    };
    match pipeline::run(&p, &a.out, &opts) {
        Ok(report) => {
            if !a.quiet {
                print_summary(&report);
            }
            if report.any_failed() {
                EXIT_FAILED
            } else {
                0
            }
        }
        Err(e) => {
            eprintln!("error: run directory {}: {e}", a.out.display());
            EXIT_IO
        }
    }
}

fn print_summary(r: &RunReport) {
    print_table(r);
    for rep in &r.repairs {
        eprintln!("repaired: {rep}");
    }
    if !r.failures.is_empty() {
        eprintln!("{} task(s) failed:", r.failures.len());
        for f in r.failures.iter().take(20) {
            eprintln!("  {} / {}: {}", f.stage, f.item, f.error.join(": "));
        }
        if r.failures.len() > 20 {
            eprintln!("  ... and {} more (see status.json and the audit tables)", r.failures.len() - 20);
        }
    }
    eprintln!("run finished in {:.2} s", r.wall_s);
}

fn print_table(r: &RunReport) {
    println!(
        "{:<18} {:<14} {:>7} {:>7} {:>9} {:>7} {:>8} {:>6} {:>7} {:>7}",
        "stage", "kind", "total", "done", "executed", "cached", "rejected", "failed", "skipped", "pending"
    );
    for s in &r.stages {
        println!(
            "{:<18} {:<14} {:>7} {:>7} {:>9} {:>7} {:>8} {:>6} {:>7} {:>7}{}",
            s.name,
            s.kind,
            s.total,
            s.done,
            s.executed_last_run,
            s.cached_last_run,
            s.rejected,
            s.failed,
            s.skipped,
            s.pending,
            s.note.as_ref().map(|n| format!("  ({n})")).unwrap_or_default()
        );
    }
}

fn cmd_plan(a: PlanArgs) -> i32 {
    let p = match load(&a.cfg) {
        Ok(p) => p,
        Err(c) => return c,
    };
    match a.dag {
        Some(DagFormat::Dot) => {
            print!("{}", p.to_dot());
            return 0;
        }
        Some(DagFormat::Mermaid) => {
            print!("{}", p.to_mermaid());
            return 0;
        }
        None => {}
    }
    let opts = RunOptions { dry_run: true, progress: Progress::Quiet, ..Default::default() };
    match pipeline::run(&p, &a.out, &opts) {
        Ok(r) => {
            for s in &r.stages {
                let runs: Vec<_> = r.would_run.iter().filter(|w| w.stage == s.name).collect();
                let note = s.note.as_ref().map(|n| format!(" ({n})")).unwrap_or_default();
                println!(
                    "stage {} ({}): {} planned, {} cached, {} would run{note}",
                    s.name,
                    s.kind,
                    s.total,
                    s.done,
                    runs.len()
                );
                let limit = if a.all { usize::MAX } else { 20 };
                for w in runs.iter().take(limit) {
                    println!("  run {}: {}", w.item, w.reason);
                }
                if runs.len() > limit {
                    println!("  ... and {} more (--all lists them)", runs.len() - limit);
                }
            }
            0
        }
        Err(e) => {
            eprintln!("error: run directory {}: {e}", a.out.display());
            EXIT_IO
        }
    }
}

fn cmd_status(a: StatusArgs) -> i32 {
    let path = a.dir.join("status.json");
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("error: {}: {e} (has `mogras run` run into this directory?)", path.display());
            return EXIT_IO;
        }
    };
    let report: RunReport = match serde_json::from_slice(&bytes) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {}: not a status file: {e}", path.display());
            return EXIT_IO;
        }
    };
    if a.json {
        let v = serde_json::json!({ "stages": report.stages, "failures": report.failures, "repairs": report.repairs });
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
    } else {
        print_table(&report);
        if !report.failures.is_empty() {
            println!("{} failed task(s); `--json` lists them", report.failures.len());
        }
    }
    0
}

/// Every table schema the project writes, by file name.
pub fn all_schemas() -> Vec<(String, String)> {
    let mut out = Vec::new();
    for s in registry().iter() {
        let info = s.info();
        let schema = audit_schema_for(&format!("audit_{}", info.kind), &info);
        out.push((format!("audit_{}.json", info.kind), schema.to_json()));
    }
    out.push(("toy_values.json".into(), toy::values_schema().to_json()));
    for schema in items::schemas().into_iter().chain(export::schemas()) {
        out.push((format!("{}.json", schema.name), schema.to_json()));
    }
    out.sort();
    out
}

fn cmd_schemas(a: SchemasArgs) -> i32 {
    let mut differ = 0;
    for (name, json) in all_schemas() {
        let path: &Path = &a.out.join(&name);
        if a.check {
            if std::fs::read_to_string(path).ok().as_deref() != Some(json.as_str()) {
                eprintln!("{}: differs from the schema in code (run `mogras schemas`)", path.display());
                differ += 1;
            }
        } else if let Err(e) = std::fs::create_dir_all(&a.out).and_then(|_| std::fs::write(path, json)) {
            eprintln!("error: {}: {e}", path.display());
            return EXIT_IO;
        }
    }
    if differ > 0 {
        EXIT_FAILED
    } else {
        0
    }
}
