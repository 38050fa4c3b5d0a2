//! The contract between the engine and a stage.
//!
//! A stage is a pure function of (params, inputs, seeded RNG) to (outputs, metrics). It never
//! opens files, caches or schedules: the engine hands it the bytes of the artifacts and
//! dataset files it declared, and stores what it returns.

use std::any::Any;
use std::collections::BTreeMap;
use std::sync::Arc;

use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::table::{ColumnType, Field};

/// How a stage's tasks relate to its inputs. The engine uses the shape for sharding and for
/// deciding when a stage can be planned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// Tasks come from the dataset inputs (files), not from upstream stages.
    Source,
    /// One task per upstream item, with the same key.
    Map,
    /// One upstream item to many tasks (keys extend the parent's key).
    FanOut,
    /// One task per group of upstream items (e.g. per scene); planned once its inputs are complete.
    Group,
    /// One task over all upstream items (e.g. split assignment); planned once its inputs are complete.
    Global,
}

impl Shape {
    /// Group and global stages need every upstream item resolved before they are planned.
    pub fn needs_complete_inputs(self) -> bool {
        matches!(self, Shape::Group | Shape::Global)
    }
}

/// A named input of a stage kind: which upstream stage output types it accepts.
#[derive(Clone, Debug)]
pub struct Slot {
    pub name: &'static str,
    /// The output type this slot accepts (see [`StageInfo::output`]).
    pub accepts: &'static str,
    pub description: &'static str,
}

/// A metric column a stage writes into its audit table.
#[derive(Clone, Debug)]
pub struct Metric {
    pub name: &'static str,
    pub ty: MetricType,
    pub unit: &'static str,
    pub description: &'static str,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetricType {
    F64,
    I64,
    Str,
    Bool,
}

impl Metric {
    pub const fn new(name: &'static str, ty: MetricType, unit: &'static str, description: &'static str) -> Metric {
        Metric { name, ty, unit, description }
    }

    pub fn field(&self) -> Field {
        let ty = match self.ty {
            MetricType::F64 => ColumnType::Float64,
            MetricType::I64 => ColumnType::Int64,
            MetricType::Str => ColumnType::Utf8,
            MetricType::Bool => ColumnType::Bool,
        };
        Field::new(self.name, ty, self.description).unit(self.unit).nullable()
    }
}

/// What a stage kind declares about itself.
#[derive(Clone, Debug)]
pub struct StageInfo {
    /// The kind name used in configs (`uses = "..."`).
    pub kind: &'static str,
    /// Bump when the stage's code changes its outputs: part of every action key.
    pub code_version: &'static str,
    pub shape: Shape,
    pub description: &'static str,
    pub inputs: Vec<Slot>,
    /// The type of item this stage produces, matched against downstream slots.
    pub output: &'static str,
    pub metrics: Vec<Metric>,
    /// Dataset inputs (`[inputs]` names in the config) the stage reads, e.g. `babel`.
    pub datasets: Vec<&'static str>,
}

/// A dependency of one task.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dep {
    /// The output of an upstream item, read through the named slot.
    Item { slot: String, key: String },
    /// A file of a dataset input, by path relative to that input's root.
    File { input: String, path: String },
}

/// One task as planned by a stage.
#[derive(Clone, Debug)]
pub struct TaskSpec {
    /// Stable, readable item key, e.g. `scene0003_00/mug/walk_0412`.
    pub key: String,
    pub deps: Vec<Dep>,
    /// Small per-task arguments computed while planning (part of the action key).
    pub args: serde_json::Value,
}

impl TaskSpec {
    pub fn new(key: impl Into<String>) -> Self {
        TaskSpec { key: key.into(), deps: Vec::new(), args: serde_json::Value::Null }
    }
    pub fn item(mut self, slot: &str, key: &str) -> Self {
        self.deps.push(Dep::Item { slot: slot.to_string(), key: key.to_string() });
        self
    }
    pub fn file(mut self, input: &str, path: &str) -> Self {
        self.deps.push(Dep::File { input: input.to_string(), path: path.to_string() });
        self
    }
    pub fn args(mut self, args: serde_json::Value) -> Self {
        self.args = args;
        self
    }
}

/// A metric value.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum MetricValue {
    Bool(bool),
    I64(i64),
    F64(f64),
    Str(String),
}

impl From<f64> for MetricValue {
    fn from(v: f64) -> Self {
        MetricValue::F64(v)
    }
}
impl From<f32> for MetricValue {
    fn from(v: f32) -> Self {
        MetricValue::F64(v as f64)
    }
}
impl From<i64> for MetricValue {
    fn from(v: i64) -> Self {
        MetricValue::I64(v)
    }
}
impl From<usize> for MetricValue {
    fn from(v: usize) -> Self {
        MetricValue::I64(v as i64)
    }
}
impl From<u32> for MetricValue {
    fn from(v: u32) -> Self {
        MetricValue::I64(v as i64)
    }
}
impl From<bool> for MetricValue {
    fn from(v: bool) -> Self {
        MetricValue::Bool(v)
    }
}
impl From<&str> for MetricValue {
    fn from(v: &str) -> Self {
        MetricValue::Str(v.to_string())
    }
}
impl From<String> for MetricValue {
    fn from(v: String) -> Self {
        MetricValue::Str(v)
    }
}

/// What one task produced.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    /// Named output parts (`clip.parquet`, `scene.glb`, `occupancy.npy`): encoded bytes.
    pub parts: BTreeMap<String, Vec<u8>>,
    pub metrics: BTreeMap<String, MetricValue>,
    /// `Some(reason)` when a filter stage rejected the item: an outcome, not a failure.
    pub rejected: Option<String>,
}

impl Outcome {
    pub fn ok() -> Self {
        Outcome::default()
    }
    pub fn rejected(reason: impl Into<String>) -> Self {
        Outcome { rejected: Some(reason.into()), ..Default::default() }
    }
    pub fn part(mut self, name: &str, bytes: Vec<u8>) -> Self {
        self.parts.insert(name.to_string(), bytes);
        self
    }
    pub fn metric(mut self, name: &str, value: impl Into<MetricValue>) -> Self {
        self.metrics.insert(name.to_string(), value.into());
        self
    }
}

/// The output of an upstream item as a stage sees it: verified bytes and metrics.
#[derive(Clone, Debug)]
pub struct ItemData {
    pub key: String,
    /// The result digest of the item: equal digests mean equal outputs (a cache key for
    /// decoded artifacts).
    pub digest: String,
    pub parts: BTreeMap<String, Arc<Vec<u8>>>,
    pub metrics: BTreeMap<String, MetricValue>,
}

impl ItemData {
    pub fn part(&self, name: &str) -> anyhow::Result<&[u8]> {
        self.parts.get(name).map(|b| b.as_slice()).ok_or_else(|| {
            anyhow::anyhow!(
                "item `{}` has no part `{name}` (it has: {})",
                self.key,
                self.parts.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })
    }
}

/// An upstream item as listed at planning time.
#[derive(Clone, Debug)]
pub struct UpstreamItem {
    pub key: String,
    pub metrics: BTreeMap<String, MetricValue>,
}

/// An upstream item its stage rejected.
#[derive(Clone, Debug, PartialEq)]
pub struct RejectedItem {
    pub key: String,
    pub reason: String,
    pub metrics: BTreeMap<String, MetricValue>,
}

/// What a stage can see while planning its tasks.
pub trait PlanView {
    /// The ok (not rejected) items of the upstream stage bound to `slot`, sorted by key.
    fn upstream(&self, slot: &str) -> anyhow::Result<&[UpstreamItem]>;
    /// The items the upstream stage bound to `slot` rejected, with their reasons and metrics,
    /// sorted by key: for stages that report on what was left out (a dataset card). What a
    /// task derives from them belongs in its args, so that its action key follows them.
    fn rejected(&self, slot: &str) -> anyhow::Result<Vec<RejectedItem>>;
    /// Loads an upstream item's output (verified); planning that depends on content must
    /// also list that item as a dependency of the tasks it derives from it.
    fn load(&self, slot: &str, key: &str) -> anyhow::Result<ItemData>;
    /// Files under `dir` of a dataset input, as sorted paths relative to the input's root.
    fn list_files(&self, input: &str, dir: &str) -> anyhow::Result<Vec<String>>;
    /// The bytes of a dataset file.
    fn read_file(&self, input: &str, path: &str) -> anyhow::Result<Arc<Vec<u8>>>;
    /// Whether a dataset file exists.
    fn file_exists(&self, input: &str, path: &str) -> bool;
    /// A random generator for planning choices, seeded by (run seed, stage name, `salt`).
    fn rng(&self, salt: &str) -> ChaCha8Rng;
    /// What the run is: `{seed, config_file (file name), config (text), overrides, stages:
    /// [{name, kind, code_version, params}]}`, for provenance records such as a dataset card.
    /// A task that uses it must carry it in its args, so that it is part of the task's key.
    fn run_info(&self) -> serde_json::Value;
}

/// What a stage sees while running one task.
pub struct TaskCtx<'a> {
    pub key: &'a str,
    pub args: &'a serde_json::Value,
    pub(crate) items: BTreeMap<(String, String), ItemData>,
    pub(crate) files: BTreeMap<(String, String), (Arc<Vec<u8>>, String)>,
    pub(crate) deps: &'a [Dep],
    /// Seeded by (run seed, stage name, item key): the only source of randomness.
    pub rng: ChaCha8Rng,
}

impl<'a> TaskCtx<'a> {
    /// A context for running a stage outside the engine (unit tests, benchmarks): the items
    /// and files are given directly, the generator is seeded as the engine would seed it.
    pub fn detached(
        stage: &str,
        key: &'a str,
        args: &'a serde_json::Value,
        deps: &'a [Dep],
        items: Vec<(String, ItemData)>,
        files: Vec<(String, String, Vec<u8>)>,
        run_seed: u64,
    ) -> TaskCtx<'a> {
        TaskCtx {
            key,
            args,
            items: items.into_iter().map(|(slot, d)| ((slot, d.key.clone()), d)).collect(),
            files: files
                .into_iter()
                .map(|(input, path, bytes)| {
                    let digest = crate::hash::digest_bytes(&bytes);
                    ((input, path), (Arc::new(bytes), digest))
                })
                .collect(),
            deps,
            rng: crate::hash::task_rng(run_seed, stage, key),
        }
    }

    /// The declared upstream item `key` read through `slot`.
    pub fn item(&self, slot: &str, key: &str) -> anyhow::Result<&ItemData> {
        self.items
            .get(&(slot.to_string(), key.to_string()))
            .ok_or_else(|| anyhow::anyhow!("task `{}` did not declare item `{key}` of slot `{slot}`", self.key))
    }
    /// All declared items of `slot`, in declaration order.
    pub fn items(&self, slot: &str) -> Vec<&ItemData> {
        self.deps
            .iter()
            .filter_map(|d| match d {
                Dep::Item { slot: s, key } if s == slot => self.items.get(&(s.clone(), key.clone())),
                _ => None,
            })
            .collect()
    }
    /// The single declared item of `slot` (map stages).
    pub fn one(&self, slot: &str) -> anyhow::Result<&ItemData> {
        let mut it = self.items(slot).into_iter();
        match (it.next(), it.next()) {
            (Some(i), None) => Ok(i),
            _ => anyhow::bail!("task `{}` expects exactly one item in slot `{slot}`", self.key),
        }
    }
    /// (slot, key, result digest) of every declared item, in key order.
    pub fn item_digests(&self) -> Vec<(String, String, String)> {
        self.items.iter().map(|((slot, key), d)| (slot.clone(), key.clone(), d.digest.clone())).collect()
    }
    /// A declared dataset file.
    pub fn file(&self, input: &str, path: &str) -> anyhow::Result<&[u8]> {
        self.files
            .get(&(input.to_string(), path.to_string()))
            .map(|(b, _)| b.as_slice())
            .ok_or_else(|| anyhow::anyhow!("task `{}` did not declare file `{input}:{path}`", self.key))
    }
    /// The content digest of a declared dataset file (a cache key for what is parsed from it).
    pub fn file_digest(&self, input: &str, path: &str) -> anyhow::Result<&str> {
        self.files
            .get(&(input.to_string(), path.to_string()))
            .map(|(_, d)| d.as_str())
            .ok_or_else(|| anyhow::anyhow!("task `{}` did not declare file `{input}:{path}`", self.key))
    }
}

/// A stage kind, with typed params.
pub trait Stage: Send + Sync + 'static {
    /// Parsed from the stage's table in the config with `deny_unknown_fields`; defaults fill
    /// missing keys, and the filled-in value is what the action key hashes.
    type Params: Serialize + DeserializeOwned + Send + Sync + 'static;
    fn info(&self) -> StageInfo;
    fn plan(&self, params: &Self::Params, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>>;
    fn run(&self, params: &Self::Params, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome>;
}

/// Object-safe form of [`Stage`], used by the registry.
pub trait DynStage: Send + Sync {
    fn info(&self) -> StageInfo;
    fn parse_params(&self, value: toml::Value) -> Result<(Box<dyn Any + Send + Sync>, serde_json::Value), ParamError>;
    fn plan(&self, params: &(dyn Any + Send + Sync), view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>>;
    fn run(&self, params: &(dyn Any + Send + Sync), task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome>;
}

/// A parameter that did not deserialize: the path of the key and serde's message.
#[derive(Debug)]
pub struct ParamError {
    pub path: String,
    pub message: String,
}

impl<S: Stage> DynStage for S {
    fn info(&self) -> StageInfo {
        Stage::info(self)
    }
    fn parse_params(&self, value: toml::Value) -> Result<(Box<dyn Any + Send + Sync>, serde_json::Value), ParamError> {
        let params: S::Params = serde_path_to_error::deserialize(value)
            .map_err(|e| ParamError { path: e.path().to_string(), message: e.inner().to_string() })?;
        let canonical = crate::hash::canonical_json(&params)
            .map_err(|e| ParamError { path: String::new(), message: format!("params do not serialise: {e}") })?;
        Ok((Box::new(params), canonical))
    }
    fn plan(&self, params: &(dyn Any + Send + Sync), view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let p = params.downcast_ref::<S::Params>().expect("params parsed by this stage");
        Stage::plan(self, p, view)
    }
    fn run(&self, params: &(dyn Any + Send + Sync), task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let p = params.downcast_ref::<S::Params>().expect("params parsed by this stage");
        Stage::run(self, p, task)
    }
}

/// The set of stage kinds a binary knows.
/// The columns every audit table has before the stage's metrics.
pub const AUDIT_COLUMNS: [&str; 5] = ["item", "outcome", "reason", "wall_ms", "executed"];

#[derive(Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Arc<dyn DynStage>>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }
    /// Registers a stage kind. Its metric names must not repeat and must not be one of the
    /// audit table's own columns (a programming error, so it panics at start-up).
    pub fn register<S: Stage>(&mut self, stage: S) -> &mut Self {
        let info = Stage::info(&stage);
        let kind = info.kind;
        let mut seen = std::collections::BTreeSet::new();
        for m in &info.metrics {
            assert!(!AUDIT_COLUMNS.contains(&m.name), "stage kind `{kind}`: metric `{}` is an audit column", m.name);
            assert!(seen.insert(m.name), "stage kind `{kind}`: metric `{}` listed twice", m.name);
        }
        self.kinds.insert(kind, Arc::new(stage));
        self
    }
    pub fn get(&self, kind: &str) -> Option<&Arc<dyn DynStage>> {
        self.kinds.get(kind)
    }
    pub fn kinds(&self) -> Vec<&'static str> {
        self.kinds.keys().copied().collect()
    }
    pub fn iter(&self) -> impl Iterator<Item = &Arc<dyn DynStage>> {
        self.kinds.values()
    }
}
