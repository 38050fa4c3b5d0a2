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
    /// Writes (or submits) a SLURM chain: the pipeline cut at its global stages into steps,
    /// each an array of shard tasks (or one task), each step after the previous one, then one
    /// assembling run.
    Slurm(SlurmArgs),
}

#[derive(Args)]
pub struct SlurmArgs {
    #[command(flatten)]
    pub cfg: ConfigArgs,
    /// The run directory (shared by every task; on a shared file system).
    #[arg(long)]
    pub out: PathBuf,
    /// Shard tasks in each array step.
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
    #[arg(long)]
    pub account: Option<String>,
    /// Lets SLURM requeue a task that was pre-empted or whose node failed (`--requeue`).
    #[arg(long)]
    pub requeue: bool,
    /// Another sbatch option for every job, e.g. `--sbatch-arg=--mem=8G` (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_arg: Vec<String>,
    /// Also starts a new step at this per-item stage (repeatable): its items are then spread
    /// over the shards one by one, once everything upstream is done.
    #[arg(long, value_name = "STAGE")]
    pub cut: Vec<String>,
    /// Prints the step table as JSON (for other schedulers) instead of the script.
    #[arg(long)]
    pub json: bool,
    /// Submits the script with bash (it calls sbatch) instead of printing it.
    #[arg(long)]
    pub submit: bool,
}

/// Quotes a string for a POSIX shell.
fn sh(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:%,+@".contains(c)) {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// One job of a cluster run, as `mogras slurm --json` prints it: the command of each task
/// (`{index}` and `{count}` stand for the shard of an array task), the steps it must follow.
#[derive(serde::Serialize)]
pub struct PlanJob {
    /// `step-K` or `assemble`.
    pub name: String,
    pub step: Option<usize>,
    pub stages: Vec<String>,
    /// Tasks in the job: the shard count for an array step, else 1.
    pub tasks: u32,
    /// Planned items of the job's stages, and of those already done (`None`: not plannable
    /// until an earlier step has run).
    pub items: Option<usize>,
    pub done: Option<usize>,
    /// `afterok`: starts when the jobs before it succeeded; `afterany`: once they ended, however.
    pub dependency: &'static str,
    pub after: Vec<String>,
    pub command: Vec<String>,
    /// Nothing left to do in this step (a resubmission skips it).
    pub skip: bool,
}

/// The jobs of a cluster run of `p` into `a.out`, from a dry run of the run directory.
pub fn slurm_plan(p: &Pipeline, a: &SlurmArgs, exe: &Path) -> Result<Vec<PlanJob>, String> {
    let abs = |p: &Path| {
        std::fs::canonicalize(p)
            .unwrap_or_else(|_| std::env::current_dir().map(|d| d.join(p)).unwrap_or(p.to_path_buf()))
    };
    let opts = RunOptions { dry_run: true, progress: Progress::Quiet, ..Default::default() };
    let dry = pipeline::run(p, &a.out, &opts).map_err(|e| format!("run directory {}: {e}", a.out.display()))?;
    let mut base = vec![exe.display().to_string(), "run".into(), abs(&a.cfg.config).display().to_string()];
    for s in &a.cfg.set {
        base.extend(["--set".into(), s.clone()]);
    }
    base.extend(["--out".into(), abs(&a.out).display().to_string(), "--jobs".into(), a.cpus.to_string()]);
    base.push("--no-progress".into());
    for c in &a.cut {
        base.extend(["--cut".into(), c.clone()]);
    }
    let steps = p.steps(&a.cut);
    let n = a.shards.max(1);
    let mut jobs: Vec<PlanJob> = Vec::new();
    let mut started = false;
    // The last step, when it is one task, is the assembling run itself.
    let last_single = steps.last().is_some_and(|s| !s.array);
    for st in &steps[..steps.len() - usize::from(last_single)] {
        let stat: Vec<_> = st.stages.iter().filter_map(|name| dry.stages.iter().find(|s| &s.name == name)).collect();
        let plannable = stat.len() == st.stages.len() && stat.iter().all(|s| s.note.is_none());
        let done = plannable && stat.iter().all(|s| s.pending == 0 && s.failed == 0 && s.skipped == 0);
        started |= !done;
        let mut command = base.clone();
        command.extend(["--step".into(), st.index.to_string()]);
        if st.array {
            command.extend(["--shard".into(), format!("{{index}}/{n}")]);
        }
        jobs.push(PlanJob {
            name: format!("step-{}", st.index),
            step: Some(st.index),
            stages: st.stages.clone(),
            tasks: if st.array { n } else { 1 },
            items: plannable.then(|| stat.iter().map(|s| s.total).sum()),
            done: plannable.then(|| stat.iter().map(|s| s.done).sum()),
            dependency: "afterok",
            after: jobs.iter().rev().find(|j| !j.skip).map(|j| vec![j.name.clone()]).unwrap_or_default(),
            command,
            skip: !started,
        });
    }
    let rest: Vec<String> = if last_single { steps.last().expect("a step").stages.clone() } else { Vec::new() };
    let complete = dry.stages.iter().all(|s| s.note.is_none() && s.pending == 0 && s.failed == 0 && s.skipped == 0);
    let status_ok = std::fs::read(a.out.join("status.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<RunReport>(&b).ok())
        .is_some_and(|r| !r.any_failed() && r.stages.iter().all(|s| s.pending == 0));
    jobs.push(PlanJob {
        name: "assemble".into(),
        step: last_single.then(|| steps.len() - 1),
        stages: rest,
        tasks: 1,
        items: None,
        done: None,
        dependency: "afterany",
        after: jobs.iter().filter(|j| !j.skip).map(|j| j.name.clone()).collect(),
        command: base,
        skip: complete && status_ok,
    });
    Ok(jobs)
}

/// The batch script: one sbatch per job, chained by SLURM's dependencies (nothing polls).
pub fn slurm_script(a: &SlurmArgs, jobs: &[PlanJob]) -> String {
    let out = std::fs::canonicalize(&a.out).unwrap_or(a.out.clone());
    let logs = out.join("slurm");
    let mut common = format!("--cpus-per-task={}", a.cpus);
    for (flag, v) in [("partition", &a.partition), ("time", &a.time), ("account", &a.account)] {
        if let Some(v) = v {
            common.push_str(&format!(" --{flag}={}", sh(v)));
        }
    }
    if a.requeue {
        common.push_str(" --requeue");
    }
    for extra in &a.sbatch_arg {
        common.push_str(&format!(" {}", sh(extra)));
    }
    let limit = if a.max_running > 0 { format!("%{}", a.max_running) } else { String::new() };
    let var = |name: &str| name.replace('-', "_");
    let mut script = format!(
        "#!/usr/bin/env bash\n\
         # mogras on SLURM: the pipeline in steps cut at its global stages; every step's tasks share\n\
         # {out}. A step starts when the one before it succeeded (afterok); the assembling run starts\n\
         # once every job ended (afterany): it computes whatever a failed or cancelled task left,\n\
         # publishes, and its exit code and status.json report any failure. Nothing polls.\n\
         set -euo pipefail\n\
         mkdir -p {logs}\n",
        out = out.display(),
        logs = sh(&logs.display().to_string()),
    );
    let mut submitted = Vec::new();
    for j in jobs.iter().filter(|j| !j.skip) {
        let words: Vec<String> = j
            .command
            .iter()
            .map(|w| match w.strip_prefix("{index}/") {
                Some(count) => format!("\"$SLURM_ARRAY_TASK_ID/{count}\""),
                None => sh(w),
            })
            .collect();
        let wrap = sh(&words.join(" "));
        let dep = if j.after.is_empty() {
            String::new()
        } else {
            let ids: Vec<String> = j.after.iter().map(|n| format!("${}", var(n))).collect();
            let kill = if j.dependency == "afterok" { " --kill-on-invalid-dep=yes" } else { "" };
            format!(" --dependency={}:{}{kill}", j.dependency, ids.join(":"))
        };
        let (array, log) = if j.tasks > 1 {
            (format!(" --array=0-{}{limit}", j.tasks - 1), logs.join(format!("{}-%a.log", j.name)))
        } else {
            (String::new(), logs.join(format!("{}.log", j.name)))
        };
        script.push_str(&format!(
            "{v}=$(sbatch --parsable --job-name=mogras-{name}{array}{dep} {common} --output={log} --wrap={wrap})\n{v}=${{{v}%%;*}}\n",
            v = var(&j.name),
            name = j.name,
            log = sh(&log.display().to_string()),
        ));
        submitted.push(format!("{} ${}", j.name, var(&j.name)));
    }
    if submitted.is_empty() {
        script.push_str("echo \"nothing to submit: every step is done\"\n");
    } else {
        script.push_str(&format!("echo \"submitted: {}\"\n", submitted.join(", ")));
    }
    script
}

/// The step table: one line per job.
fn print_plan(jobs: &[PlanJob]) {
    println!("{:<10} {:>5} {:>7} {:>7} {:<30} stages", "job", "tasks", "items", "done", "after");
    for j in jobs {
        let count = |v: Option<usize>| v.map(|n| n.to_string()).unwrap_or_else(|| "?".into());
        let after =
            if j.after.is_empty() { "-".to_string() } else { format!("{}:{}", j.dependency, j.after.join(",")) };
        let stages = if j.stages.is_empty() { "(whatever is left)".to_string() } else { j.stages.join(" ") };
        let skip = if j.skip { "  [done: not submitted]" } else { "" };
        println!(
            "{:<10} {:>5} {:>7} {:>7} {:<30} {stages}{skip}",
            j.name,
            j.tasks,
            count(j.items),
            count(j.done),
            after
        );
    }
}

fn cmd_slurm(a: SlurmArgs) -> i32 {
    let p = match load(&a.cfg) {
        Ok(p) => p,
        Err(c) => return c,
    };
    if let Err(e) = p.check_cuts(&a.cut) {
        eprintln!("error: {e}");
        return EXIT_CONFIG;
    }
    let exe = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("mogras"));
    let jobs = match slurm_plan(&p, &a, &exe) {
        Ok(j) => j,
        Err(e) => {
            eprintln!("error: {e}");
            return EXIT_IO;
        }
    };
    let json = serde_json::to_string_pretty(&serde_json::json!({ "jobs": jobs })).expect("json");
    if a.json {
        println!("{json}");
        return 0;
    }
    let script = slurm_script(&a, &jobs);
    if !a.submit {
        print!("{script}");
        println!("# steps:");
        print_plan(&jobs);
        return 0;
    }
    print_plan(&jobs);
    let dir = a.out.join("slurm");
    if let Err(e) = std::fs::create_dir_all(&dir)
        .and_then(|_| std::fs::write(dir.join("plan.json"), &json))
        .and_then(|_| std::fs::write(dir.join("submit.sh"), &script))
    {
        eprintln!("error: {}: {e}", dir.display());
        return EXIT_IO;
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
    /// Runs only the items whose lineage root is assigned to shard I of N (cluster array tasks).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Runs only the stages of step K (`mogras slurm` prints the steps); earlier steps must be done.
    #[arg(long, value_name = "K")]
    pub step: Option<usize>,
    /// Names this run's job in `mogras status` (default: the SLURM job and array index, if any).
    #[arg(long, value_name = "LABEL")]
    pub job: Option<String>,
    /// Starts a new step at this per-item stage (repeatable; as given to `mogras slurm`).
    #[arg(long, value_name = "STAGE")]
    pub cut: Vec<String>,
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
    if let Err(e) = p.check_cuts(&a.cut) {
        eprintln!("error: {e}");
        return EXIT_CONFIG;
    }
    let steps = p.steps(&a.cut).len();
    if let Some(k) = a.step.filter(|&k| k >= steps) {
        eprintln!("error: --step {k}: the pipeline has {steps} steps (0 to {})", steps - 1);
        return EXIT_CONFIG;
    }
    let env = |v: &str| std::env::var(v).ok().filter(|s| !s.is_empty());
    let job = a.job.clone().or_else(|| match (env("SLURM_ARRAY_JOB_ID"), env("SLURM_ARRAY_TASK_ID")) {
        (Some(j), Some(t)) => Some(format!("{j}_{t}")),
        _ => env("SLURM_JOB_ID"),
    });
    let mut opts = RunOptions {
        shard: a.shard,
        step: a.step,
        job,
        cuts: a.cut.clone(),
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

/// One run's line in `mogras status`: which step and shard ran where, and what it did.
#[derive(serde::Serialize)]
struct RunLine {
    file: String,
    step: Option<usize>,
    shard: Option<String>,
    host: String,
    job: Option<String>,
    executed: usize,
    /// Summed wall time of the tasks it executed (their core time), seconds.
    task_s: f64,
    failed: usize,
    pending: usize,
    wall_s: f64,
}

fn read_report(path: &Path) -> Result<RunReport, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_slice(&bytes).map_err(|e| format!("{}: not a status file: {e}", path.display()))
}

/// Every step and shard run recorded in a run directory (`status.step-K[.shard-I-of-N].json`,
/// `status.shard-I-of-N.json`) and the last whole run (`status.json`).
fn run_lines(dir: &Path) -> Vec<RunLine> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| rd.flatten().map(|e| e.file_name().to_string_lossy().to_string()).collect())
        .unwrap_or_default();
    names.retain(|n| n.starts_with("status") && n.ends_with(".json"));
    names.sort_by_key(|n| (n == "status.json", n.clone()));
    names
        .into_iter()
        .filter_map(|n| {
            let r = read_report(&dir.join(&n)).ok()?;
            Some(RunLine {
                step: r.step,
                shard: r.shard.map(|s| format!("{}/{}", s.index, s.count)),
                host: r.host.clone(),
                job: r.job.clone(),
                executed: r.stages.iter().map(|s| s.executed_last_run).sum(),
                task_s: r.stages.iter().map(|s| s.task_ms).sum::<f64>() / 1e3,
                failed: r.stages.iter().map(|s| s.failed).sum(),
                pending: r.stages.iter().map(|s| s.pending).sum(),
                wall_s: r.wall_s,
                file: n,
            })
        })
        .collect()
}

fn cmd_status(a: StatusArgs) -> i32 {
    let path = a.dir.join("status.json");
    let runs = run_lines(&a.dir);
    let report = match read_report(&path) {
        Ok(r) => Some(r),
        Err(_) if !runs.is_empty() => None,
        Err(e) => {
            eprintln!("error: {e} (has `mogras run` run into this directory?)");
            return EXIT_IO;
        }
    };
    let report = report.unwrap_or_default();
    if a.json {
        let v = serde_json::json!({
            "stages": report.stages, "failures": report.failures, "repairs": report.repairs, "runs": runs,
        });
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
        return 0;
    }
    if report.stages.is_empty() {
        println!("no whole run has finished here yet (status.json); the step and shard runs:");
    } else {
        print_table(&report);
        if !report.failures.is_empty() {
            println!("{} failed task(s); `--json` lists them", report.failures.len());
        }
    }
    if runs.len() > 1 || runs.iter().any(|r| r.step.is_some() || r.shard.is_some()) {
        println!();
        println!(
            "{:<5} {:<7} {:<16} {:<14} {:>8} {:>9} {:>6} {:>7} {:>8}",
            "step", "shard", "host", "job", "executed", "task s", "failed", "pending", "wall s"
        );
        for r in &runs {
            let step = r.step.map(|k| k.to_string()).unwrap_or_else(|| {
                if r.file == "status.json" {
                    "all".into()
                } else {
                    "-".into()
                }
            });
            println!(
                "{:<5} {:<7} {:<16} {:<14} {:>8} {:>9.2} {:>6} {:>7} {:>8.2}",
                step,
                r.shard.as_deref().unwrap_or("-"),
                r.host,
                r.job.as_deref().unwrap_or("-"),
                r.executed,
                r.task_s,
                r.failed,
                r.pending,
                r.wall_s
            );
        }
        println!("(a shard's `pending` counts the items of the other shards of its step)");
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
