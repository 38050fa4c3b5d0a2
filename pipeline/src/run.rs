//! The executor: stage by stage in topological order, tasks of a stage in parallel.
//!
//! For every task the engine computes an action key from content alone (stage kind, code
//! version, canonical params, the result digests of its upstream items, the digests of its
//! dataset files, its key and the run seed). A task whose manifest exists is cached; any
//! other task in this process's shard runs. Nothing else is state: a moved or copied run
//! directory resumes with zero recomputation.

use std::collections::{BTreeMap, HashMap};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::is_safe_relative;
use crate::dag::{Node, Pipeline};
use crate::files::DatasetFiles;
use crate::hash::{digest_bytes, stable_hash64, task_rng, Digest, KeyHasher};
use crate::stage::{Dep, ItemData, MetricType, MetricValue, PlanView, Shape, TaskCtx, TaskSpec, UpstreamItem};
use crate::store::{result_digest, Manifest, Store, StoreError, MANIFEST_FORMAT};
use crate::table::{Cell, ColumnType, Field, TableBuilder, TableSchema};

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
    pub dry_run: bool,
    pub wall_s: f64,
}

impl RunReport {
    pub fn any_failed(&self) -> bool {
        self.stages.iter().any(|s| s.failed > 0 || s.skipped > 0 || s.note.as_deref().is_some_and(|n| n.starts_with("failed")))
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

/// Runs (or, with `dry_run`, plans) the pipeline into the run directory `out`.
pub fn run(pipeline: &Pipeline, out: &std::path::Path, opts: &RunOptions) -> Result<RunReport, StoreError> {
    let t0 = Instant::now();
    let store = Store::open(out)?;
    store.clean_tmp(Duration::from_secs(3600));
    let files = DatasetFiles::new(pipeline.datasets.clone(), out.join("memo").join("files.json"));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.max(1))
        .thread_name(|i| format!("mogras-worker-{i}"))
        .build()
        .expect("thread pool");
    let progress = match opts.progress {
        Progress::Auto if std::io::stderr().is_terminal() => Some(MultiProgress::with_draw_target(ProgressDrawTarget::stderr())),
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
    };
    let mut states: Vec<StageState> = Vec::new();
    let mut report = RunReport { jobs: opts.jobs, shard: opts.shard, dry_run: opts.dry_run, ..Default::default() };
    for (i, node) in pipeline.nodes.iter().enumerate() {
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
        let name = match opts.shard {
            None => "status.json".to_string(),
            Some(s) => format!("status.shard-{}-of-{}.json", s.index, s.count),
        };
        let bytes = serde_json::to_vec_pretty(&report).expect("report serialises");
        exec.store.write_atomic(&out.join(name), &bytes)?;
    }
    Ok(report)
}

struct Exec<'a> {
    p: &'a Pipeline,
    store: Store,
    files: DatasetFiles,
    opts: &'a RunOptions,
    stop: AtomicBool,
    repairs: Mutex<Vec<String>>,
    failures: Mutex<Vec<Failure>>,
    progress: Option<MultiProgress>,
}

/// Why a task could not get an action key.
enum Blocked {
    Skipped(String),
    Pending,
}

fn error_chain(e: &anyhow::Error) -> Vec<String> {
    e.chain().map(|c| c.to_string()).collect()
}

fn is_io_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.downcast_ref::<std::io::Error>().is_some() || matches!(c.downcast_ref::<StoreError>(), Some(StoreError::Io { .. })))
}

impl<'a> Exec<'a> {
    fn log(&self, msg: &str) {
        tracing::info!("{msg}");
        if self.opts.progress == Progress::Quiet {
            return;
        }
        match &self.progress {
            Some(mp) => {
                let _ = mp.println(msg);
            }
            None => eprintln!("[mogras] {msg}"),
        }
    }

    fn shard_mine(&self, shape: Shape, shard_root: &str) -> bool {
        match (self.opts.shard, shape) {
            (None, _) | (_, Shape::Global) => true,
            (Some(s), _) => stable_hash64(shard_root) % s.count as u64 == s.index as u64,
        }
    }

    /// Plans, resolves and executes the tasks of one stage.
    fn stage(&self, idx: usize, node: &Node, prev: &[StageState], would_run: &mut Vec<PlannedRun>) -> StageState {
        let mut state = StageState::default();
        let ups: Vec<(&String, usize)> = node
            .inputs
            .iter()
            .map(|(slot, up)| (slot, self.p.nodes.iter().position(|n| &n.name == up).expect("validated")))
            .collect();
        for (_, u) in &ups {
            let us = &prev[*u];
            if !us.planned {
                state.note = Some(format!("waiting: upstream `{}` could not be planned", self.p.nodes[*u].name));
                return state;
            }
            if node.info.shape.needs_complete_inputs() {
                if !us.complete {
                    state.note = Some(format!(
                        "waiting: upstream `{}` has pending items (other shards, or a dry run); run again once they are done",
                        self.p.nodes[*u].name
                    ));
                    return state;
                }
                if !us.clean {
                    state.note = Some(format!(
                        "skipped: upstream `{}` has failed or skipped items; a {:?} stage needs all of them",
                        self.p.nodes[*u].name, node.info.shape
                    ));
                    return state;
                }
            }
        }
        // Plan.
        let lists = ups
            .iter()
            .map(|(slot, u)| {
                let items = prev[*u]
                    .items
                    .iter()
                    .filter(|i| i.status == Status::Ok)
                    .map(|i| UpstreamItem {
                        key: i.task.key.clone(),
                        metrics: i.manifest.as_ref().map(|m| m.metrics.clone()).unwrap_or_default(),
                    })
                    .collect();
                (slot.to_string(), items)
            })
            .collect();
        let view = View { exec: self, node, prev, ups: &ups, lists };
        let mut tasks = match node.stage.plan(node.params.as_ref(), &view) {
            Ok(t) => t,
            Err(e) => {
                let chain = error_chain(&e);
                self.log(&format!("stage `{}`: planning failed: {}", node.name, chain.join(": ")));
                self.failures.lock().expect("lock").push(Failure { stage: node.name.clone(), item: "(plan)".into(), error: chain.clone() });
                state.note = Some(format!("failed to plan: {}", chain.join(": ")));
                return state;
            }
        };
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        if let Some(w) = tasks.windows(2).find(|w| w[0].key == w[1].key) {
            let msg = format!("planned the item key `{}` twice", w[0].key);
            self.failures.lock().expect("lock").push(Failure { stage: node.name.clone(), item: "(plan)".into(), error: vec![msg.clone()] });
            state.note = Some(format!("failed to plan: {msg}"));
            return state;
        }
        state.planned = true;

        // Resolve every task: action key and cached/run/pending/skipped.
        let resolved: Vec<ItemState> = tasks.into_par_iter().map(|task| self.resolve(node, task, prev, &ups)).collect();
        state.items = resolved;
        state.by_key = state.items.iter().enumerate().map(|(i, it)| (it.task.key.clone(), i)).collect();

        let to_run: Vec<usize> = state
            .items
            .iter()
            .enumerate()
            .filter(|(_, it)| it.status == Status::Pending && it.action.is_some() && self.shard_mine(node.info.shape, &it.shard_root))
            .map(|(i, _)| i)
            .collect();
        let cached = state.items.iter().filter(|it| it.manifest.is_some()).count();
        if self.opts.dry_run {
            let old = read_index(&self.store, &node.name);
            for &i in &to_run {
                let it = &state.items[i];
                would_run.push(PlannedRun { stage: node.name.clone(), item: it.task.key.clone(), reason: explain(node, self.p.seed, it, old.as_ref()) });
            }
            self.log(&format!("stage `{}` ({}): {} tasks: {} would run, {} cached", node.name, node.info.kind, state.items.len(), to_run.len(), cached));
            // Downstream can be planned only from what is already done.
            state.complete = state.items.iter().all(|it| it.status != Status::Pending);
            state.clean = state.items.iter().all(|it| !matches!(it.status, Status::Failed | Status::Skipped));
            return state;
        }
        self.log(&format!(
            "stage `{}` ({}): {} tasks: {} to run, {} cached",
            node.name,
            node.info.kind,
            state.items.len(),
            to_run.len(),
            cached
        ));
        let bar = self.bar(&node.name, to_run.len());
        let last_log = Mutex::new(Instant::now());
        let done_count = std::sync::atomic::AtomicUsize::new(0);
        let results: Vec<(usize, Result<Manifest, anyhow::Error>)> = to_run
            .par_iter()
            .map(|&i| {
                let it = &state.items[i];
                if self.stop.load(Ordering::Relaxed) {
                    return (i, Err(anyhow::anyhow!("not run: stopped by --fail-fast")));
                }
                let mut attempt = 0;
                let r = loop {
                    let r = self.execute(idx, node, it, prev, &ups);
                    match &r {
                        Err(e) if attempt < self.opts.retries && is_io_error(e) => {
                            attempt += 1;
                            self.log(&format!("stage `{}` item `{}`: I/O error, retry {attempt}: {e:#}", node.name, it.task.key));
                        }
                        _ => break r,
                    }
                };
                if r.is_err() && self.opts.fail_fast {
                    self.stop.store(true, Ordering::Relaxed);
                }
                let n = done_count.fetch_add(1, Ordering::Relaxed) + 1;
                match &bar {
                    Some(b) => b.inc(1),
                    None => {
                        let mut l = last_log.lock().expect("lock");
                        if l.elapsed() > Duration::from_secs(10) {
                            *l = Instant::now();
                            drop(l);
                            self.log(&format!("stage `{}`: {n}/{} run", node.name, to_run.len()));
                        }
                    }
                }
                (i, r)
            })
            .collect();
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        for (i, r) in results {
            let it = &mut state.items[i];
            match r {
                Ok(m) => {
                    it.status = if m.outcome == "ok" { Status::Ok } else { Status::Rejected };
                    it.reason = m.reason.clone();
                    it.manifest = Some(Arc::new(m));
                    it.executed = true;
                }
                Err(e) if self.stop.load(Ordering::Relaxed) && e.to_string().starts_with("not run:") => {
                    it.reason = Some(e.to_string());
                }
                Err(e) => {
                    let chain = error_chain(&e);
                    it.status = Status::Failed;
                    it.reason = Some(chain.join(": "));
                    self.failures.lock().expect("lock").push(Failure { stage: node.name.clone(), item: it.task.key.clone(), error: chain });
                }
            }
        }
        state.complete = state.items.iter().all(|it| it.status != Status::Pending);
        state.clean = state.items.iter().all(|it| !matches!(it.status, Status::Failed | Status::Skipped));
        if self.stop.load(Ordering::Relaxed) {
            state.note = Some("stopped by --fail-fast".into());
        }
        state
    }

    fn bar(&self, name: &str, len: usize) -> Option<ProgressBar> {
        let mp = self.progress.as_ref()?;
        let b = mp.add(ProgressBar::new(len as u64));
        b.set_style(
            ProgressStyle::with_template("{prefix:>16} [{bar:30}] {pos}/{len} {per_sec} ETA {eta}")
                .expect("template")
                .progress_chars("=> "),
        );
        b.set_prefix(name.to_string());
        Some(b)
    }

    /// Computes a task's action key and whether it is already done.
    fn resolve(&self, node: &Node, task: TaskSpec, prev: &[StageState], ups: &[(&String, usize)]) -> ItemState {
        let mut st = ItemState {
            shard_root: task.key.clone(),
            task,
            status: Status::Pending,
            reason: None,
            action: None,
            inputs_digest: None,
            manifest: None,
            executed: false,
        };
        match self.action_key(node, &st.task, prev, ups) {
            Ok((action, inputs, root)) => {
                if matches!(node.info.shape, Shape::Map | Shape::FanOut) {
                    if let Some(r) = root {
                        st.shard_root = r;
                    }
                }
                match self.cached(node, &action, &st.task.key) {
                    Some(m) => {
                        tracing::trace!(stage = %node.name, item = %st.task.key, "cached");
                        st.status = if m.outcome == "ok" { Status::Ok } else { Status::Rejected };
                        st.reason = m.reason.clone();
                        st.manifest = Some(Arc::new(m));
                    }
                    None => st.status = Status::Pending,
                }
                st.action = Some(action);
                st.inputs_digest = Some(inputs);
            }
            Err((Blocked::Skipped(why), _)) => {
                st.status = Status::Skipped;
                st.reason = Some(why);
            }
            Err((Blocked::Pending, root)) => {
                if let Some(r) = root {
                    st.shard_root = r;
                }
                st.reason = Some("waiting for upstream items".into());
            }
        }
        st
    }

    /// A done task's manifest, after checking its parts (presence, or digests with --verify).
    fn cached(&self, node: &Node, action: &str, key: &str) -> Option<Manifest> {
        let m = match self.store.get_manifest(action) {
            Ok(Some(m)) => m,
            Ok(None) => return None,
            Err(e) => {
                self.log(&format!("stage `{}` item `{key}`: {e}", node.name));
                return None;
            }
        };
        for (name, part) in &m.parts {
            let problem = if self.opts.verify {
                self.store.verify_blob(part).err().map(|e| e.to_string())
            } else if !self.store.blob_present(part) {
                Some(format!("artifact {} is missing or truncated", part.digest))
            } else {
                None
            };
            if let Some(p) = problem {
                let msg = format!("stage `{}` item `{key}` part `{name}`: {p}; discarded, recomputing", node.name);
                self.log(&msg);
                self.repairs.lock().expect("lock").push(msg);
                if !self.opts.dry_run {
                    self.store.remove_manifest(action);
                }
                return None;
            }
        }
        Some(m)
    }

    /// (action key, inputs digest, shard root of the first upstream item).
    #[allow(clippy::type_complexity)]
    fn action_key(
        &self,
        node: &Node,
        task: &TaskSpec,
        prev: &[StageState],
        ups: &[(&String, usize)],
    ) -> Result<(Digest, Digest, Option<String>), (Blocked, Option<String>)> {
        let mut inputs = KeyHasher::new("mogras-inputs-v1");
        let args = serde_json::to_string(&crate::hash::canonical_json(&task.args).expect("json")).expect("json");
        inputs.str(&args);
        let mut root = None;
        let mut pending = false;
        for dep in &task.deps {
            match dep {
                Dep::Item { slot, key } => {
                    let Some((_, u)) = ups.iter().find(|(s, _)| *s == slot) else {
                        return Err((Blocked::Skipped(format!("the task names slot `{slot}`, which stage `{}` does not bind", node.name)), root));
                    };
                    let up = &self.p.nodes[*u];
                    let Some(item) = prev[*u].get(key) else {
                        return Err((Blocked::Skipped(format!("upstream `{}` has no item `{key}`", up.name)), root));
                    };
                    if root.is_none() {
                        root = Some(item.shard_root.clone());
                    }
                    match item.status {
                        Status::Ok => {
                            let m = item.manifest.as_ref().expect("ok items have manifests");
                            inputs.str("item").str(slot).str(key).str(&m.result);
                        }
                        Status::Rejected => {
                            return Err((Blocked::Skipped(format!("upstream `{}` item `{key}` was rejected", up.name)), root))
                        }
                        Status::Failed | Status::Skipped => {
                            return Err((Blocked::Skipped(format!("upstream `{}` item `{key}` {}", up.name, item.status.word())), root))
                        }
                        Status::Pending => pending = true,
                    }
                }
                Dep::File { input, path } => match self.files.digest(input, path) {
                    Ok(d) => {
                        inputs.str("file").str(input).str(path).str(&d);
                    }
                    Err(e) => return Err((Blocked::Skipped(format!("dataset file `{input}:{path}`: {e}")), root)),
                },
            }
        }
        if pending {
            return Err((Blocked::Pending, root));
        }
        let inputs = inputs.finish();
        let action = KeyHasher::new("mogras-action-v1")
            .str(node.info.kind)
            .str(node.info.code_version)
            .str(&node.params_digest)
            .str(&node.name)
            .str(&task.key)
            .str(&self.p.seed.to_string())
            .str(&inputs)
            .finish();
        Ok((action, inputs, root))
    }

    /// Loads an upstream item's verified output; a corrupt or missing artifact is discarded
    /// and its producer recomputed (stages are deterministic, so the bytes come back equal).
    fn load_item(&self, stage_idx: usize, key: &str, prev: &[StageState]) -> anyhow::Result<ItemData> {
        let node = &self.p.nodes[stage_idx];
        let item = prev[stage_idx].get(key).ok_or_else(|| anyhow::anyhow!("upstream `{}` has no item `{key}`", node.name))?;
        let m = item.manifest.as_ref().ok_or_else(|| anyhow::anyhow!("upstream `{}` item `{key}` is not done", node.name))?;
        let mut parts = BTreeMap::new();
        for (name, part) in &m.parts {
            let bytes = match self.store.read_blob(part) {
                Ok(b) => b,
                Err(e @ (StoreError::Corrupt { .. } | StoreError::Missing { .. })) => {
                    let msg = format!("stage `{}` item `{key}` part `{name}`: {e}; discarded, recomputing", node.name);
                    self.log(&msg);
                    self.repairs.lock().expect("lock").push(msg);
                    self.store.remove_blob(&part.digest);
                    self.recompute(stage_idx, item, prev)?;
                    self.store.read_blob(part).map_err(|e| anyhow::anyhow!("after recomputing: {e}"))?
                }
                Err(e) => return Err(e.into()),
            };
            parts.insert(name.clone(), Arc::new(bytes));
        }
        Ok(ItemData { key: key.to_string(), digest: m.result.clone(), parts, metrics: m.metrics.clone() })
    }

    fn recompute(&self, stage_idx: usize, item: &ItemState, prev: &[StageState]) -> anyhow::Result<()> {
        let node = &self.p.nodes[stage_idx];
        let ups: Vec<(&String, usize)> = node
            .inputs
            .iter()
            .map(|(slot, up)| (slot, self.p.nodes.iter().position(|n| &n.name == up).expect("validated")))
            .collect();
        let m = self.execute(stage_idx, node, item, &prev[..stage_idx], &ups)?;
        let old = item.manifest.as_ref().map(|m| m.result.clone());
        if old.as_deref() != Some(m.result.as_str()) {
            anyhow::bail!(
                "stage `{}` (kind `{}`) is not deterministic: recomputing item `{}` gave a different result",
                node.name,
                node.info.kind,
                item.task.key
            );
        }
        Ok(())
    }

    /// Runs one task and records its outcome in the store.
    fn execute(&self, idx: usize, node: &Node, it: &ItemState, prev: &[StageState], ups: &[(&String, usize)]) -> anyhow::Result<Manifest> {
        let _ = idx;
        let action = it.action.as_ref().expect("resolved task");
        let mut items = BTreeMap::new();
        let mut files = BTreeMap::new();
        for dep in &it.task.deps {
            match dep {
                Dep::Item { slot, key } => {
                    let (_, u) = ups.iter().find(|(s, _)| *s == slot).expect("resolved");
                    let data = self.load_item(*u, key, prev)?;
                    items.insert((slot.clone(), key.clone()), data);
                }
                Dep::File { input, path } => {
                    let bytes = self.files.read(input, path)?;
                    let digest = self.files.digest(input, path)?;
                    files.insert((input.clone(), path.clone()), (bytes, digest));
                }
            }
        }
        let mut ctx = TaskCtx {
            key: &it.task.key,
            args: &it.task.args,
            items,
            files,
            deps: &it.task.deps,
            rng: task_rng(self.p.seed, &node.name, &it.task.key),
        };
        let t = Instant::now();
        let outcome = node.stage.run(node.params.as_ref(), &mut ctx)?;
        let wall_ms = t.elapsed().as_secs_f64() * 1e3;
        drop(ctx);
        // Check what the stage returned against what it declared.
        let mut metrics = BTreeMap::new();
        for (name, v) in outcome.metrics {
            let Some(decl) = node.info.metrics.iter().find(|m| m.name == name) else {
                anyhow::bail!("stage kind `{}` returned the undeclared metric `{name}`", node.info.kind);
            };
            let v = match (decl.ty, v) {
                (MetricType::F64, MetricValue::F64(x)) if !x.is_finite() => continue, // recorded as null
                (MetricType::F64, MetricValue::F64(x)) => MetricValue::F64(x),
                (MetricType::F64, MetricValue::I64(x)) => MetricValue::F64(x as f64),
                (MetricType::I64, MetricValue::I64(x)) => MetricValue::I64(x),
                (MetricType::Str, MetricValue::Str(x)) => MetricValue::Str(x),
                (MetricType::Bool, MetricValue::Bool(x)) => MetricValue::Bool(x),
                (t, v) => anyhow::bail!("stage kind `{}`: metric `{name}` is declared {t:?} but got {v:?}", node.info.kind),
            };
            metrics.insert(name, v);
        }
        let mut parts = BTreeMap::new();
        for (name, bytes) in &outcome.parts {
            if !is_safe_relative(name) {
                anyhow::bail!("stage kind `{}` returned a part with an unsafe name `{name}`", node.info.kind);
            }
            parts.insert(name.clone(), self.store.put_blob(bytes)?);
        }
        let (word, reason) = match &outcome.rejected {
            None => ("ok", None),
            Some(r) => ("rejected", Some(r.clone())),
        };
        let result = result_digest(word, reason.as_deref(), &parts, &metrics);
        let m = Manifest {
            format: MANIFEST_FORMAT,
            stage: node.name.clone(),
            kind: node.info.kind.to_string(),
            item: it.task.key.clone(),
            outcome: word.to_string(),
            reason,
            parts,
            metrics,
            result,
            wall_ms,
        };
        self.store.put_manifest(action, &m)?;
        tracing::debug!(stage = %node.name, item = %it.task.key, outcome = %m.outcome, wall_ms, "task executed");
        Ok(m)
    }

    fn stage_status(&self, node: &Node, s: &StageState, wall_s: f64) -> StageStatus {
        let count = |st: Status| s.items.iter().filter(|i| i.status == st).count();
        let executed = s.items.iter().filter(|i| i.executed).count();
        let done = count(Status::Ok) + count(Status::Rejected);
        StageStatus {
            name: node.name.clone(),
            kind: node.info.kind.to_string(),
            total: s.items.len(),
            done,
            executed_last_run: executed,
            cached_last_run: done - executed,
            rejected: count(Status::Rejected),
            failed: count(Status::Failed),
            skipped: count(Status::Skipped),
            pending: count(Status::Pending),
            wall_s,
            note: s.note.clone(),
        }
    }

    fn log_stage_end(&self, s: &StageStatus) {
        let note = s.note.as_ref().map(|n| format!(" ({n})")).unwrap_or_default();
        self.log(&format!(
            "stage `{}`: {} done ({} executed, {} cached), {} rejected, {} failed, {} skipped, {} pending in {:.2} s{note}",
            s.name, s.done, s.executed_last_run, s.cached_last_run, s.rejected, s.failed, s.skipped, s.pending, s.wall_s
        ));
    }

    /// Audit table, index and published outputs of a stage.
    fn write_stage_files(&self, node: &Node, s: &StageState) -> Result<(), StoreError> {
        let suffix = match self.opts.shard {
            None => String::new(),
            Some(sh) => format!(".shard-{}-of-{}", sh.index, sh.count),
        };
        let root = self.store.root();
        let schema = audit_schema(node);
        let mut b = TableBuilder::new(&schema);
        for it in &s.items {
            let m = it.manifest.as_deref();
            let mut row: Vec<Cell> = vec![
                it.task.key.clone().into(),
                it.status.word().into(),
                it.reason.clone().map(Cell::Str).unwrap_or(Cell::Null),
                m.map(|m| Cell::F64(m.wall_ms)).unwrap_or(Cell::Null),
                it.executed.into(),
            ];
            for metric in &node.info.metrics {
                let v = m.and_then(|m| m.metrics.get(metric.name));
                row.push(match v {
                    None => Cell::Null,
                    Some(MetricValue::F64(x)) => Cell::F64(*x),
                    Some(MetricValue::I64(x)) => Cell::I64(*x),
                    Some(MetricValue::Str(x)) => Cell::Str(x.clone()),
                    Some(MetricValue::Bool(x)) => Cell::Bool(*x),
                });
            }
            if let Err(e) = b.push(row) {
                self.log(&format!("audit table of `{}`: {e}", node.name));
            }
        }
        match b.to_parquet() {
            Ok(bytes) => self.store.write_if_changed(&root.join("audit").join(format!("{}{suffix}.parquet", node.name)), &bytes)?,
            Err(e) => self.log(&format!("audit table of `{}`: {e}", node.name)),
        }
        if !s.planned {
            return Ok(());
        }
        let index = StageIndex {
            stage: node.name.clone(),
            kind: node.info.kind.to_string(),
            code_version: node.info.code_version.to_string(),
            params: node.params_json.clone(),
            params_digest: node.params_digest.clone(),
            seed: self.p.seed,
            items: s
                .items
                .iter()
                .map(|it| IndexItem {
                    item: it.task.key.clone(),
                    outcome: it.status.word().to_string(),
                    reason: it.reason.clone(),
                    action: it.action.clone(),
                    inputs: it.inputs_digest.clone(),
                    result: it.manifest.as_ref().map(|m| m.result.clone()),
                    parts: it
                        .manifest
                        .as_ref()
                        .map(|m| m.parts.iter().map(|(k, v)| (k.clone(), v.digest.clone())).collect())
                        .unwrap_or_default(),
                })
                .collect(),
        };
        // Compact: an index has one entry per item (tens of thousands on a real run).
        let bytes = serde_json::to_vec(&index).expect("index serialises");
        self.store.write_if_changed(&root.join("index").join(format!("{}{suffix}.json", node.name)), &bytes)?;
        if let Some(dir) = &node.publish {
            if s.complete && s.clean {
                self.publish(node, s, dir)?;
            }
        }
        Ok(())
    }

    /// Materialises a stage's outputs under `DIR/<publish>/`: `<part>` for a global stage,
    /// `<item>/<part>` otherwise. Unchanged files are not rewritten.
    fn publish(&self, node: &Node, s: &StageState, dir: &str) -> Result<(), StoreError> {
        let base = self.store.root().join(dir);
        for it in &s.items {
            let Some(m) = &it.manifest else { continue };
            for (name, part) in &m.parts {
                let path = if node.info.shape == Shape::Global { base.join(name) } else { base.join(&it.task.key).join(name) };
                let same = std::fs::read(&path).map(|b| digest_bytes(&b) == part.digest).unwrap_or(false);
                if !same {
                    let bytes = self.store.read_blob(part)?;
                    self.store.write_atomic(&path, &bytes)?;
                }
            }
        }
        Ok(())
    }
}

/// The audit table of a stage: fixed columns, then the stage's metrics.
pub fn audit_schema(node: &Node) -> TableSchema {
    audit_schema_for(&node.name, &node.info)
}

pub fn audit_schema_for(table: &str, info: &crate::stage::StageInfo) -> TableSchema {
    let mut fields = vec![
        Field::new("item", ColumnType::Utf8, "item key"),
        Field::new("outcome", ColumnType::Utf8, "ok, rejected, failed, skipped or pending"),
        Field::new("reason", ColumnType::Utf8, "why the item was rejected, failed, skipped or is pending").nullable(),
        Field::new("wall_ms", ColumnType::Float64, "wall time of the execution that produced the result").unit("ms").nullable(),
        Field::new("executed", ColumnType::Bool, "executed by the last run (false: cached or not run)"),
    ];
    fields.extend(info.metrics.iter().map(|m| m.field()));
    TableSchema::new(
        table,
        &format!("audit table of a `{}` stage: one row per item, sorted by item key", info.kind),
        fields,
    )
}

fn read_index(store: &Store, stage: &str) -> Option<StageIndex> {
    let bytes = std::fs::read(store.root().join("index").join(format!("{stage}.json"))).ok()?;
    serde_json::from_slice(&bytes).ok()
}

fn explain(node: &Node, seed: u64, it: &ItemState, old: Option<&StageIndex>) -> String {
    let Some(old) = old else { return "new (the stage never ran here)".into() };
    let Some(prev) = old.items.iter().find(|i| i.item == it.task.key) else { return "new item".into() };
    let mut why = Vec::new();
    if old.code_version != node.info.code_version {
        why.push(format!("code version changed ({} -> {})", old.code_version, node.info.code_version));
    }
    if old.params_digest != node.params_digest {
        let changed = diff_params(&old.params, &node.params_json);
        why.push(format!("params changed ({changed})"));
    }
    if old.seed != seed {
        why.push(format!("seed changed ({} -> {seed})", old.seed));
    }
    if prev.inputs.is_some() && prev.inputs != it.inputs_digest {
        why.push("input changed".into());
    }
    if why.is_empty() {
        match prev.outcome.as_str() {
            "failed" => "failed last time".into(),
            "ok" | "rejected" => "output missing from the store".into(),
            _ => "not done yet".into(),
        }
    } else {
        why.join(", ")
    }
}

fn diff_params(old: &serde_json::Value, new: &serde_json::Value) -> String {
    let (Some(o), Some(n)) = (old.as_object(), new.as_object()) else { return "value".into() };
    let mut keys: Vec<&String> = o.keys().chain(n.keys()).collect();
    keys.sort();
    keys.dedup();
    let changed: Vec<String> = keys
        .into_iter()
        .filter(|k| o.get(*k) != n.get(*k))
        .map(|k| format!("{k}: {} -> {}", o.get(k).map(|v| v.to_string()).unwrap_or("-".into()), n.get(k).map(|v| v.to_string()).unwrap_or("-".into())))
        .collect();
    changed.join("; ")
}

struct View<'e, 'a> {
    exec: &'e Exec<'a>,
    node: &'e Node,
    prev: &'e [StageState],
    ups: &'e [(&'e String, usize)],
    lists: BTreeMap<String, Vec<UpstreamItem>>,
}

impl<'e, 'a> View<'e, 'a> {
    fn slot(&self, slot: &str) -> anyhow::Result<usize> {
        self.ups
            .iter()
            .find(|(s, _)| *s == slot)
            .map(|(_, u)| *u)
            .ok_or_else(|| anyhow::anyhow!("stage `{}` has no input slot `{slot}` bound", self.node.name))
    }
}

impl<'e, 'a> PlanView for View<'e, 'a> {
    fn upstream(&self, slot: &str) -> anyhow::Result<&[UpstreamItem]> {
        self.slot(slot)?;
        Ok(self.lists.get(slot).map(|v| v.as_slice()).unwrap_or(&[]))
    }
    fn load(&self, slot: &str, key: &str) -> anyhow::Result<ItemData> {
        let u = self.slot(slot)?;
        self.exec.load_item(u, key, self.prev)
    }
    fn list_files(&self, input: &str, dir: &str) -> anyhow::Result<Vec<String>> {
        Ok(self.exec.files.list(input, dir)?)
    }
    fn read_file(&self, input: &str, path: &str) -> anyhow::Result<Arc<Vec<u8>>> {
        Ok(self.exec.files.read(input, path)?)
    }
    fn file_exists(&self, input: &str, path: &str) -> bool {
        self.exec.files.exists(input, path)
    }
    fn rng(&self, salt: &str) -> rand_chacha::ChaCha8Rng {
        task_rng(self.exec.p.seed, &self.node.name, &format!("plan:{salt}"))
    }
    fn run_info(&self) -> serde_json::Value {
        let p = self.exec.p;
        let file = std::path::Path::new(&p.config.file).file_name().map(|f| f.to_string_lossy().to_string()).unwrap_or_default();
        serde_json::json!({
            "seed": p.seed,
            "config_file": file,
            "config": p.config.source,
            "overrides": p.config.overrides,
            "stages": p.nodes.iter().map(|n| serde_json::json!({
                "name": n.name, "kind": n.info.kind, "code_version": n.info.code_version, "params": n.params_json,
            })).collect::<Vec<_>>(),
        })
    }
}
