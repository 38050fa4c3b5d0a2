//! The executor of one stage: plan, resolve each task to an action key, skip what is cached,
//! run the rest in parallel (failures, retries, repairs of corrupt artifacts), and the
//! [`PlanView`] stages plan through.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::config::is_safe_relative;
use crate::dag::{Node, Pipeline};
use crate::files::DatasetFiles;
use crate::hash::{stable_hash64, task_rng};
use crate::stage::{
    Dep, ItemData, MetricType, MetricValue, PlanView, RejectedItem, Shape, TaskCtx, TaskSpec, UpstreamItem,
};
use crate::store::{result_digest, Manifest, Store, StoreError, MANIFEST_FORMAT};

use super::explain::{explain, OldIndex};
use super::key::Blocked;
use super::{Failure, ItemState, PlannedRun, Progress, RunOptions, StageState, Status};

pub(super) struct Exec<'a> {
    pub(super) p: &'a Pipeline,
    pub(super) store: Store,
    pub(super) files: DatasetFiles,
    pub(super) opts: &'a RunOptions,
    pub(super) stop: AtomicBool,
    pub(super) repairs: Mutex<Vec<String>>,
    pub(super) failures: Mutex<Vec<Failure>>,
    pub(super) progress: Option<MultiProgress>,
    /// The step of every stage ([`Pipeline::stage_steps`]).
    pub(super) step_of: Vec<usize>,
    /// Per step, the recorded cost of each lineage root (empty when not sharded).
    pub(super) costs: Vec<HashMap<String, f64>>,
    pub(super) assignment: Mutex<Assignment>,
    /// Large upstream parts already read and verified in this run ([`super::blobs`]).
    pub(super) blobs: super::blobs::BlobCache,
}

/// Which shard runs each lineage root: the roots of a step, heaviest first, each to the shard
/// with the least cost so far (longest-processing-time first). Every shard computes the same
/// assignment from the same plan and the same recorded costs.
#[derive(Default)]
pub(super) struct Assignment {
    loads: HashMap<usize, Vec<f64>>,
    shard_of: HashMap<String, u32>,
}

pub(super) fn error_chain(e: &anyhow::Error) -> Vec<String> {
    e.chain().map(|c| c.to_string()).collect()
}

pub(super) fn is_io_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some()
            || matches!(c.downcast_ref::<StoreError>(), Some(StoreError::Io { .. }))
    })
}

impl<'a> Exec<'a> {
    pub(super) fn log(&self, msg: &str) {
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

    /// Whether this process runs an item: global stages run in shard 0, every other item in
    /// the shard its lineage root was assigned to (by hash when it was not assigned).
    pub(super) fn shard_mine(&self, shape: Shape, shard_root: &str) -> bool {
        let Some(s) = self.opts.shard else { return true };
        if shape == Shape::Global {
            return s.index == 0;
        }
        let a = self.assignment.lock().expect("lock");
        let shard = a.shard_of.get(shard_root).copied();
        shard.unwrap_or_else(|| (stable_hash64(shard_root) % s.count as u64) as u32) == s.index
    }

    /// Assigns the lineage roots a stage brings (items that are their own root) to shards, by
    /// their recorded cost (the mean recorded cost when an item has none, 1 when the step has
    /// no record: then the roots are spread by count).
    fn assign_roots(&self, idx: usize, node: &Node, items: &[ItemState]) {
        let Some(sh) = self.opts.shard else { return };
        if node.info.shape == Shape::Global {
            return;
        }
        let step = self.step_of[idx];
        let empty = HashMap::new();
        let costs = self.costs.get(step).unwrap_or(&empty);
        let mean = if costs.is_empty() { 1.0 } else { costs.values().sum::<f64>() / costs.len() as f64 };
        let mut a = self.assignment.lock().expect("lock");
        let mut roots: Vec<(f64, &str)> = items
            .iter()
            .filter(|it| it.shard_root == it.task.key && !a.shard_of.contains_key(&it.task.key))
            .map(|it| (costs.get(&it.task.key).copied().unwrap_or(mean), it.task.key.as_str()))
            .collect();
        roots.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(y.1)));
        let mut loads = a.loads.remove(&step).unwrap_or_else(|| vec![0.0; sh.count as usize]);
        for (cost, key) in roots {
            let j = (0..loads.len()).fold(0, |best, j| if loads[j] < loads[best] { j } else { best });
            loads[j] += cost;
            a.shard_of.insert(key.to_string(), j as u32);
        }
        a.loads.insert(step, loads);
    }

    /// Plans, resolves and executes the tasks of one stage.
    pub(super) fn stage(
        &self,
        idx: usize,
        node: &Node,
        prev: &[StageState],
        would_run: &mut Vec<PlannedRun>,
    ) -> StageState {
        let mut state = StageState::default();
        let ups: Vec<(&String, usize)> = node
            .inputs
            .iter()
            .map(|(slot, up)| (slot, self.p.nodes.iter().position(|n| &n.name == up).expect("validated")))
            .collect();
        let step = self.step_of[idx];
        // A step run resolves the stages of earlier steps without running them.
        let resolve_only = self.opts.step.is_some_and(|k| step < k);
        for (_, u) in &ups {
            let us = &prev[*u];
            if self.opts.step == Some(step) && self.step_of[*u] < step && !(us.planned && us.complete) {
                state.note = Some(format!(
                    "failed: upstream `{}` (step {}) is not done; run that step (or the whole pipeline) first",
                    self.p.nodes[*u].name, self.step_of[*u]
                ));
                return state;
            }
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
                self.failures.lock().expect("lock").push(Failure {
                    stage: node.name.clone(),
                    item: "(plan)".into(),
                    error: chain.clone(),
                });
                state.note = Some(format!("failed to plan: {}", chain.join(": ")));
                return state;
            }
        };
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        if let Some(w) = tasks.windows(2).find(|w| w[0].key == w[1].key) {
            let msg = format!("planned the item key `{}` twice", w[0].key);
            self.failures.lock().expect("lock").push(Failure {
                stage: node.name.clone(),
                item: "(plan)".into(),
                error: vec![msg.clone()],
            });
            state.note = Some(format!("failed to plan: {msg}"));
            return state;
        }
        state.planned = true;

        // Resolve every task: action key and cached/run/pending/skipped.
        let resolved: Vec<ItemState> =
            tasks.into_par_iter().map(|task| self.resolve(idx, node, task, prev, &ups)).collect();
        state.items = resolved;
        state.by_key = state.items.iter().enumerate().map(|(i, it)| (it.task.key.clone(), i)).collect();
        if resolve_only {
            state.complete = state.items.iter().all(|it| it.status != Status::Pending);
            state.clean = state.items.iter().all(|it| !matches!(it.status, Status::Failed | Status::Skipped));
            return state;
        }
        self.assign_roots(idx, node, &state.items);

        let to_run: Vec<usize> = state
            .items
            .iter()
            .enumerate()
            .filter(|(_, it)| {
                it.status == Status::Pending && it.action.is_some() && self.shard_mine(node.info.shape, &it.shard_root)
            })
            .map(|(i, _)| i)
            .collect();
        let cached = state.items.iter().filter(|it| it.manifest.is_some()).count();
        if self.opts.dry_run {
            let old = OldIndex::read(&self.store, &node.name);
            for &i in &to_run {
                let it = &state.items[i];
                would_run.push(PlannedRun {
                    stage: node.name.clone(),
                    item: it.task.key.clone(),
                    reason: explain(node, self.p.seed, it, old.as_ref()),
                });
            }
            self.log(&format!(
                "stage `{}` ({}): {} tasks: {} would run, {} cached",
                node.name,
                node.info.kind,
                state.items.len(),
                to_run.len(),
                cached
            ));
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
                            self.log(&format!(
                                "stage `{}` item `{}`: I/O error, retry {attempt}: {e:#}",
                                node.name, it.task.key
                            ));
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
                    self.failures.lock().expect("lock").push(Failure {
                        stage: node.name.clone(),
                        item: it.task.key.clone(),
                        error: chain,
                    });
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

    pub(super) fn bar(&self, name: &str, len: usize) -> Option<ProgressBar> {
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
    pub(super) fn resolve(
        &self,
        idx: usize,
        node: &Node,
        task: TaskSpec,
        prev: &[StageState],
        ups: &[(&String, usize)],
    ) -> ItemState {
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
        match self.action_key(idx, node, &st.task, prev, ups) {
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
                if matches!(node.info.shape, Shape::Map | Shape::FanOut) {
                    if let Some(r) = root {
                        st.shard_root = r;
                    }
                }
                st.reason = Some("waiting for upstream items".into());
            }
        }
        st
    }

    /// A done task's manifest, after checking its parts (presence, or digests with --verify).
    pub(super) fn cached(&self, node: &Node, action: &str, key: &str) -> Option<Manifest> {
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

    /// Loads an upstream item's verified output; a corrupt or missing artifact is discarded
    /// and its producer recomputed (stages are deterministic, so the bytes come back equal).
    pub(super) fn load_item(&self, stage_idx: usize, key: &str, prev: &[StageState]) -> anyhow::Result<ItemData> {
        let node = &self.p.nodes[stage_idx];
        let item =
            prev[stage_idx].get(key).ok_or_else(|| anyhow::anyhow!("upstream `{}` has no item `{key}`", node.name))?;
        let m = item
            .manifest
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("upstream `{}` item `{key}` is not done", node.name))?;
        let mut parts = BTreeMap::new();
        for (name, part) in &m.parts {
            if let Some(bytes) = self.blobs.get(&part.digest) {
                parts.insert(name.clone(), bytes);
                continue;
            }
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
            let bytes = Arc::new(bytes);
            self.blobs.insert(&part.digest, &bytes);
            parts.insert(name.clone(), bytes);
        }
        Ok(ItemData { key: key.to_string(), digest: m.result.clone(), parts, metrics: m.metrics.clone() })
    }

    pub(super) fn recompute(&self, stage_idx: usize, item: &ItemState, prev: &[StageState]) -> anyhow::Result<()> {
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
    pub(super) fn execute(
        &self,
        idx: usize,
        node: &Node,
        it: &ItemState,
        prev: &[StageState],
        ups: &[(&String, usize)],
    ) -> anyhow::Result<Manifest> {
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
                (t, v) => {
                    anyhow::bail!("stage kind `{}`: metric `{name}` is declared {t:?} but got {v:?}", node.info.kind)
                }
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
    fn rejected(&self, slot: &str) -> anyhow::Result<Vec<RejectedItem>> {
        let u = self.slot(slot)?;
        let mut out: Vec<RejectedItem> = self.prev[u]
            .items
            .iter()
            .filter(|i| i.status == Status::Rejected)
            .map(|i| RejectedItem {
                key: i.task.key.clone(),
                reason: i.reason.clone().unwrap_or_default(),
                metrics: i.manifest.as_ref().map(|m| m.metrics.clone()).unwrap_or_default(),
            })
            .collect();
        out.sort_by(|a, b| a.key.cmp(&b.key));
        Ok(out)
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
        let file = std::path::Path::new(&p.config.file)
            .file_name()
            .map(|f| f.to_string_lossy().to_string())
            .unwrap_or_default();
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
