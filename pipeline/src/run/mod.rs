//! The executor: stage by stage in topological order, tasks of a stage in parallel.
//!
//! For every task the engine computes an action key from content alone (stage kind, code
//! version, canonical params, the result digests of its upstream items, the digests of its
//! dataset files, its key and the run seed). A task whose manifest exists is cached; any
//! other task in this process's shard runs. Nothing else is state: a moved or copied run
//! directory resumes with zero recomputation.

use std::collections::{BTreeMap, HashMap};
use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressDrawTarget};
use serde::{Deserialize, Serialize};

use crate::dag::Pipeline;
use crate::files::DatasetFiles;
use crate::hash::Digest;
use crate::stage::TaskSpec;
use crate::store::{Manifest, Store, StoreError};

mod blobs;
mod exec;
mod explain;
mod key;
mod publish;
mod report;

pub use report::{audit_schema, audit_schema_for};

use exec::{Assignment, Exec};

/// `--shard I/N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or("expected I/N, e.g. 0/4")?;
        let index: u32 = i.trim().parse().map_err(|_| format!("bad shard index `{i}`"))?;
        let count: u32 = n.trim().parse().map_err(|_| format!("bad shard count `{n}`"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {index}/{count}: need 0 <= I < N"));
        }
        Ok(Shard { index, count })
    }
}

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// Bars when stderr is a terminal, plain log lines otherwise.
    Auto,
    /// Plain log lines.
    Lines,
    /// Nothing.
    Quiet,
}

#[derive(Clone, Debug)]
pub struct RunOptions {
    pub jobs: usize,
    pub shard: Option<Shard>,
    pub fail_fast: bool,
    /// Retries of a task whose error is an I/O error.
    pub retries: u32,
    /// Hash every cached artifact (instead of checking presence and size only).
    pub verify: bool,
    /// Plan only: report what would run and why, run nothing.
    pub dry_run: bool,
    pub progress: Progress,
    /// Runs only the stages of this step ([`Pipeline::steps`]); the stages of earlier steps
    /// must be done (a step run executes none of them), later ones are left alone.
    pub step: Option<usize>,
    /// Where this run runs, for `mogras status` (e.g. a SLURM job and array index).
    pub job: Option<String>,
    /// Extra step boundaries ([`Pipeline::stage_steps`]): every process of one cluster run
    /// must be given the same cuts.
    pub cuts: Vec<String>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            jobs: std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
            shard: None,
            fail_fast: false,
            retries: 0,
            verify: false,
            dry_run: false,
            progress: Progress::Auto,
            step: None,
            job: None,
            cuts: Vec::new(),
        }
    }
}

/// Per-stage counts, as `mogras status --json` prints them.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct StageStatus {
    pub name: String,
    pub kind: String,
    pub total: usize,
    pub done: usize,
    pub executed_last_run: usize,
    pub cached_last_run: usize,
    pub rejected: usize,
    pub failed: usize,
    pub skipped: usize,
    pub pending: usize,
    pub wall_s: f64,
    /// The summed wall time of the tasks this run executed (their core time when each task
    /// runs on one thread): what a shard contributed.
    #[serde(default)]
    pub task_ms: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// A task that failed: stage, item and the error chain.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Failure {
    pub stage: String,
    pub item: String,
    pub error: Vec<String>,
}

/// A task a dry run would execute, and why.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlannedRun {
    pub stage: String,
    pub item: String,
    pub reason: String,
}

/// The summary of one run (written to `status.json`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RunReport {
    pub stages: Vec<StageStatus>,
    pub failures: Vec<Failure>,
    /// Corrupt or missing artifacts found, discarded and recomputed.
    pub repairs: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub would_run: Vec<PlannedRun>,
    pub jobs: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<usize>,
    /// The host the run ran on, and its job (`--job`, e.g. a SLURM job id and array index).
    #[serde(default)]
    pub host: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<String>,
    pub dry_run: bool,
    pub wall_s: f64,
}

impl RunReport {
    pub fn any_failed(&self) -> bool {
        self.stages
            .iter()
            .any(|s| s.failed > 0 || s.skipped > 0 || s.note.as_deref().is_some_and(|n| n.starts_with("failed")))
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Status {
    Ok,
    Rejected,
    Failed,
    Skipped,
    Pending,
}

impl Status {
    fn word(&self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Rejected => "rejected",
            Status::Failed => "failed",
            Status::Skipped => "skipped",
            Status::Pending => "pending",
        }
    }
}

struct ItemState {
    task: TaskSpec,
    status: Status,
    reason: Option<String>,
    action: Option<Digest>,
    inputs_digest: Option<Digest>,
    manifest: Option<Arc<Manifest>>,
    executed: bool,
    shard_root: String,
}

#[derive(Default)]
struct StageState {
    items: Vec<ItemState>,
    by_key: HashMap<String, usize>,
    planned: bool,
    /// No item is pending.
    complete: bool,
    /// No item failed or was skipped.
    clean: bool,
    note: Option<String>,
}

impl StageState {
    fn get(&self, key: &str) -> Option<&ItemState> {
        self.by_key.get(key).map(|&i| &self.items[i])
    }
}

/// One line of `index/<stage>.json`: what the last run recorded for an item.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct IndexItem {
    pub item: String,
    pub outcome: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<Digest>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inputs: Option<Digest>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<Digest>,
    #[serde(default)]
    pub parts: BTreeMap<String, Digest>,
    /// The item's lineage root within its step, when it is not the item itself: the item runs
    /// in the shard of its root.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root: Option<String>,
    /// Wall time of the execution that produced the result: what spreading a later cluster
    /// run's items over its shards weighs them by.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_ms: Option<f64>,
}

/// `index/<stage>.json`: the stage's last recorded plan, used to explain why a task reruns.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageIndex {
    pub stage: String,
    pub kind: String,
    pub code_version: String,
    pub params: serde_json::Value,
    pub params_digest: Digest,
    pub seed: u64,
    pub items: Vec<IndexItem>,
}

/// The status file a run writes: `status.json` for a whole run, else named by step and shard.
pub fn status_file_name(step: Option<usize>, shard: Option<Shard>) -> String {
    let step = step.map(|k| format!(".step-{k}")).unwrap_or_default();
    let shard = shard.map(|s| format!(".shard-{}-of-{}", s.index, s.count)).unwrap_or_default();
    format!("status{step}{shard}.json")
}

/// Per step, the cost of each lineage root recorded by the last whole run (`index/`): the sum
/// of the wall times of the items of the step's stages that descend from it.
fn root_costs(pipeline: &Pipeline, store: &Store, step_of: &[usize]) -> Vec<HashMap<String, f64>> {
    let mut costs = vec![HashMap::new(); step_of.iter().copied().max().map_or(0, |m| m + 1)];
    for (i, node) in pipeline.nodes.iter().enumerate() {
        let Some(index) = explain::read_index(store, &node.name) else { continue };
        for it in index.items {
            if let Some(ms) = it.wall_ms {
                *costs[step_of[i]].entry(it.root.unwrap_or(it.item)).or_insert(0.0) += ms;
            }
        }
    }
    costs
}

/// Runs (or, with `dry_run`, plans) the pipeline into the run directory `out`.
pub fn run(pipeline: &Pipeline, out: &std::path::Path, opts: &RunOptions) -> Result<RunReport, StoreError> {
    let t0 = Instant::now();
    let store = Store::open(out)?;
    let step_of = pipeline.stage_steps(&opts.cuts);
    let costs = if opts.shard.is_some() { root_costs(pipeline, &store, &step_of) } else { Vec::new() };
    store.clean_tmp(Duration::from_secs(3600));
    let files = DatasetFiles::new(pipeline.datasets.clone(), out.join("memo").join("files.json"));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.max(1))
        .thread_name(|i| format!("mogras-worker-{i}"))
        .build()
        .expect("thread pool");
    let progress = match opts.progress {
        Progress::Auto if std::io::stderr().is_terminal() => {
            Some(MultiProgress::with_draw_target(ProgressDrawTarget::stderr()))
        }
        _ => None,
    };
    let exec = Exec {
        p: pipeline,
        store,
        files,
        opts,
        stop: AtomicBool::new(false),
        repairs: Mutex::new(Vec::new()),
        failures: Mutex::new(Vec::new()),
        progress,
        step_of,
        costs,
        assignment: Mutex::new(Assignment::default()),
        blobs: blobs::BlobCache::new(blobs::BUDGET_BYTES, blobs::MIN_KEPT_BYTES),
    };
    let mut states: Vec<StageState> = Vec::new();
    let mut report = RunReport {
        jobs: opts.jobs,
        shard: opts.shard,
        step: opts.step,
        host: crate::store::host_name(),
        job: opts.job.clone(),
        dry_run: opts.dry_run,
        ..Default::default()
    };
    for (i, node) in pipeline.nodes.iter().enumerate() {
        match opts.step {
            // A later step's stage: not planned, not reported.
            Some(k) if exec.step_of[i] > k => {
                states.push(StageState::default());
                continue;
            }
            // An earlier step's stage: resolved from the store (it must be done), not reported.
            Some(k) if exec.step_of[i] < k => {
                let state = pool.install(|| exec.stage(i, node, &states, &mut report.would_run));
                states.push(state);
                continue;
            }
            _ => {}
        }
        let ts = Instant::now();
        let state = pool.install(|| exec.stage(i, node, &states, &mut report.would_run));
        let status = exec.stage_status(node, &state, ts.elapsed().as_secs_f64());
        exec.log_stage_end(&status);
        if !opts.dry_run {
            let tw = Instant::now();
            exec.write_stage_files(node, &state)?;
            tracing::debug!(stage = %node.name, ms = tw.elapsed().as_secs_f64() * 1e3, "wrote the audit table, index and published files");
        }
        report.stages.push(status);
        states.push(state);
    }
    report.failures = exec.failures.into_inner().expect("failures");
    report.failures.sort_by(|a, b| (&a.stage, &a.item).cmp(&(&b.stage, &b.item)));
    report.repairs = exec.repairs.into_inner().expect("repairs");
    report.wall_s = t0.elapsed().as_secs_f64();
    if !opts.dry_run {
        exec.files.save_memo(|p, b| exec.store.write_atomic(p, b));
        let name = status_file_name(opts.step, opts.shard);
        let bytes = serde_json::to_vec_pretty(&report).expect("report serialises");
        exec.store.write_atomic(&out.join(name), &bytes)?;
    }
    Ok(report)
}
