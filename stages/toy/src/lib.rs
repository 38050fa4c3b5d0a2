//! Test stages for the engine: small numeric stages of every shape (source, map, fan-out,
//! group, global), used by the engine's tests, its benchmark and the engine demo config.
//! They carry no domain meaning; they exercise the engine's caching, determinism, failure
//! handling and sharding on thousands of items.

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};
use pipeline::{Metric, MetricType, Outcome, PlanView, Registry, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The table every toy stage writes: one row per value.
pub fn values_schema() -> TableSchema {
    TableSchema::new(
        "toy_values",
        "values produced by the engine's test stages",
        vec![
            Field::new("key", ColumnType::Utf8, "item key the value belongs to"),
            Field::new("value", ColumnType::Int64, "the value"),
            Field::new("noise", ColumnType::Float64, "a draw from the task's seeded generator"),
        ],
    )
}

fn encode(rows: &[(String, i64, f64)]) -> anyhow::Result<Vec<u8>> {
    let schema = values_schema();
    let mut b = TableBuilder::new(&schema);
    for (k, v, n) in rows {
        b.push(vec![Cell::Str(k.clone()), Cell::I64(*v), Cell::F64(*n)])?;
    }
    Ok(b.to_parquet()?)
}

fn decode(bytes: &[u8]) -> anyhow::Result<Vec<i64>> {
    let t = Table::from_parquet(bytes, &values_schema())?;
    Ok(t.i64s("value")?)
}

/// Deterministic CPU work of about `iters` multiply-adds, so benchmarks have a stage cost.
fn busy_work(seed: i64, iters: u64) -> i64 {
    let mut x = seed as u64 | 1;
    for _ in 0..iters {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    }
    (x >> 60) as i64
}

fn metric_value() -> Vec<Metric> {
    vec![Metric::new("value", MetricType::I64, "", "the item's value")]
}

/// Source: `count` items `n00000`.., value = index (+ the digest of an optional dataset file).
pub struct ToySource;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceParams {
    #[serde(default = "default_count")]
    pub count: usize,
    /// A dataset file (`input:path`) whose length is added to every value.
    #[serde(default)]
    pub salt_file: Option<String>,
}

fn default_count() -> usize {
    100
}

impl Stage for ToySource {
    type Params = SourceParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "toy_source",
            code_version: "1",
            shape: Shape::Source,
            description: "numbered items (engine test stage)",
            inputs: vec![],
            output: "toy_number",
            metrics: metric_value(),
            datasets: vec![],
        }
    }
    fn plan(&self, p: &SourceParams, _view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let salt = match &p.salt_file {
            Some(s) => Some(s.split_once(':').ok_or_else(|| anyhow::anyhow!("salt_file `{s}`: expected input:path"))?),
            None => None,
        };
        Ok((0..p.count)
            .map(|i| {
                let t = TaskSpec::new(format!("n{i:05}")).args(serde_json::json!({ "i": i }));
                match salt {
                    Some((input, path)) => t.file(input, path),
                    None => t,
                }
            })
            .collect())
    }
    fn run(&self, p: &SourceParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let i = task.args["i"].as_i64().ok_or_else(|| anyhow::anyhow!("missing arg i"))?;
        let salt = match &p.salt_file {
            Some(s) => {
                let (input, path) = s.split_once(':').expect("checked in plan");
                task.file(input, path)?.len() as i64
            }
            None => 0,
        };
        let v = i + salt;
        let noise: f64 = task.rng.random();
        Ok(Outcome::ok().part("values.parquet", encode(&[(task.key.to_string(), v, noise)])?).metric("value", v))
    }
}

/// Map: value × factor (+ optional CPU work); optional rejections and failures for tests.
pub struct ToyMap;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapParams {
    #[serde(default = "default_factor")]
    pub factor: i64,
    /// Iterations of busy work per item (benchmarks).
    #[serde(default)]
    pub work: u64,
    /// Reject items whose value is divisible by this.
    #[serde(default)]
    pub reject_every: Option<i64>,
    /// Fail items whose value is divisible by this.
    #[serde(default)]
    pub fail_every: Option<i64>,
    /// The first attempt at each item in this process fails with an I/O error (tests of
    /// `--retries`).
    #[serde(default)]
    pub io_error_first: bool,
}

/// Items that already had their simulated I/O error in this process.
static IO_FAILED_ONCE: std::sync::Mutex<Option<std::collections::HashSet<String>>> = std::sync::Mutex::new(None);

fn default_factor() -> i64 {
    3
}

impl Stage for ToyMap {
    type Params = MapParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "toy_map",
            code_version: "1",
            shape: Shape::Map,
            description: "multiplies each value (engine test stage)",
            inputs: vec![Slot { name: "values", accepts: "toy_number", description: "numbers" }],
            output: "toy_number",
            metrics: metric_value(),
            datasets: vec![],
        }
    }
    fn plan(&self, _p: &MapParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        Ok(view.upstream("values")?.iter().map(|u| TaskSpec::new(u.key.clone()).item("values", &u.key)).collect())
    }
    fn run(&self, p: &MapParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        if p.io_error_first {
            let mut seen = IO_FAILED_ONCE.lock().expect("lock");
            if seen.get_or_insert_with(Default::default).insert(task.key.to_string()) {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::Interrupted,
                    "simulated I/O error on the first attempt",
                )
                .into());
            }
        }
        let vals = decode(task.one("values")?.part("values.parquet")?)?;
        let v: i64 = vals.iter().sum::<i64>() * p.factor + busy_work(vals[0], p.work);
        if let Some(n) = p.fail_every {
            if n > 0 && v > 0 && v % n == 0 {
                anyhow::bail!("value {v} is divisible by fail_every = {n}");
            }
        }
        if let Some(n) = p.reject_every {
            if n > 0 && v > 0 && v % n == 0 {
                return Ok(
                    Outcome::rejected(format!("value {v} is divisible by reject_every = {n}")).metric("value", v)
                );
            }
        }
        let noise: f64 = task.rng.random();
        Ok(Outcome::ok().part("values.parquet", encode(&[(task.key.to_string(), v, noise)])?).metric("value", v))
    }
}

/// Fan-out: each item to `children` items `<parent>/c<j>`.
pub struct ToyFanOut;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FanOutParams {
    #[serde(default = "default_children")]
    pub children: usize,
}

fn default_children() -> usize {
    2
}

impl Stage for ToyFanOut {
    type Params = FanOutParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "toy_fanout",
            code_version: "1",
            shape: Shape::FanOut,
            description: "splits each item into children (engine test stage)",
            inputs: vec![Slot { name: "parents", accepts: "toy_number", description: "numbers" }],
            output: "toy_number",
            metrics: metric_value(),
            datasets: vec![],
        }
    }
    fn plan(&self, p: &FanOutParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let mut out = Vec::new();
        for u in view.upstream("parents")? {
            for j in 0..p.children {
                out.push(
                    TaskSpec::new(format!("{}/c{j}", u.key))
                        .item("parents", &u.key)
                        .args(serde_json::json!({ "j": j })),
                );
            }
        }
        Ok(out)
    }
    fn run(&self, _p: &FanOutParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let vals = decode(task.one("parents")?.part("values.parquet")?)?;
        let j = task.args["j"].as_i64().unwrap_or(0);
        let v = vals[0] * 10 + j;
        let noise: f64 = task.rng.random();
        Ok(Outcome::ok().part("values.parquet", encode(&[(task.key.to_string(), v, noise)])?).metric("value", v))
    }
}

/// Group: items grouped by the first segment of their key modulo `groups`; one sum per group.
pub struct ToyGroup;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupParams {
    #[serde(default = "default_groups")]
    pub groups: usize,
}

fn default_groups() -> usize {
    10
}

impl Stage for ToyGroup {
    type Params = GroupParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "toy_group",
            code_version: "1",
            shape: Shape::Group,
            description: "sums items per group (engine test stage)",
            inputs: vec![Slot { name: "values", accepts: "toy_number", description: "numbers" }],
            output: "toy_number",
            metrics: metric_value(),
            datasets: vec![],
        }
    }
    fn plan(&self, p: &GroupParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let groups = p.groups.max(1);
        let mut tasks: Vec<TaskSpec> = (0..groups).map(|g| TaskSpec::new(format!("g{g:03}"))).collect();
        for u in view.upstream("values")? {
            let g = (pipeline::hash::stable_hash64(u.key.split('/').next().unwrap_or("")) % groups as u64) as usize;
            tasks[g] = std::mem::replace(&mut tasks[g], TaskSpec::new("")).item("values", &u.key);
        }
        Ok(tasks.into_iter().filter(|t| !t.deps.is_empty()).collect())
    }
    fn run(&self, _p: &GroupParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let mut sum = 0i64;
        for item in task.items("values") {
            sum += decode(item.part("values.parquet")?)?.iter().sum::<i64>();
        }
        Ok(Outcome::ok().part("values.parquet", encode(&[(task.key.to_string(), sum, 0.0)])?).metric("value", sum))
    }
}

/// Global: one sum over all items, plus a text summary.
pub struct ToyReduce;

#[derive(Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ReduceParams {}

impl Stage for ToyReduce {
    type Params = ReduceParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "toy_reduce",
            code_version: "1",
            shape: Shape::Global,
            description: "sums all items (engine test stage)",
            inputs: vec![Slot { name: "values", accepts: "toy_number", description: "numbers" }],
            output: "toy_number",
            metrics: vec![
                Metric::new("value", MetricType::I64, "", "the sum"),
                Metric::new("items", MetricType::I64, "", "items summed"),
            ],
            datasets: vec![],
        }
    }
    fn plan(&self, _p: &ReduceParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let mut t = TaskSpec::new("all");
        for u in view.upstream("values")? {
            t = t.item("values", &u.key);
        }
        Ok(vec![t])
    }
    fn run(&self, _p: &ReduceParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let mut rows = Vec::new();
        let mut sum = 0i64;
        for item in task.items("values") {
            let v: i64 = decode(item.part("values.parquet")?)?.iter().sum();
            sum += v;
            rows.push((item.key.clone(), v, 0.0));
        }
        let n = rows.len();
        let summary = format!("{n} items, sum {sum}\n");
        Ok(Outcome::ok()
            .part("values.parquet", encode(&rows)?)
            .part("summary.txt", summary.into_bytes())
            .metric("value", sum)
            .metric("items", n))
    }
}

/// Registers the test stages.
pub fn register(r: &mut Registry) {
    r.register(ToySource).register(ToyMap).register(ToyFanOut).register(ToyGroup).register(ToyReduce);
}
