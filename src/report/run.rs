//! A run directory as the report reads it: `status.json`, `index/<stage>.json`,
//! `audit/<stage>.parquet`, the manifests' times in `actions/`, artifacts in `store/`, and the
//! config the export stage wrote into the dataset card.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use pipeline::run::{RunReport, StageIndex, StageStatus};

use super::table::{read_parquet, read_parquet_file, Columns};

/// One stage of a run.
pub struct StageData {
    pub status: StageStatus,
    pub index: Option<StageIndex>,
    pub audit: Option<Columns>,
    /// Why the audit table could not be read (the page says so).
    pub audit_error: Option<String>,
    /// What this binary declares about the stage's kind (None: a kind it does not know).
    pub info: Option<pipeline::StageInfo>,
}

impl StageData {
    /// Index items by key.
    pub fn item(&self, key: &str) -> Option<&pipeline::run::IndexItem> {
        let idx = self.index.as_ref()?;
        idx.items.binary_search_by(|i| i.item.as_str().cmp(key)).ok().map(|k| &idx.items[k])
    }

    pub fn output_type(&self) -> Option<&'static str> {
        self.info.as_ref().map(|i| i.output)
    }
}

/// The config as the run recorded it (in the dataset card).
#[derive(Clone, Debug, Default)]
pub struct RunConfig {
    pub file: String,
    pub source: String,
    pub overrides: String,
}

pub struct RunDir {
    pub root: PathBuf,
    pub status: RunReport,
    pub stages: Vec<StageData>,
    pub config: Option<RunConfig>,
    /// (upstream, downstream, slot) from the config.
    pub edges: Vec<(String, String, String)>,
    /// The dataset card (markdown), when an export stage wrote one.
    pub card: Option<String>,
}

impl RunDir {
    pub fn open(root: &Path, config_override: Option<&Path>) -> Result<RunDir> {
        if !root.is_dir() {
            anyhow::bail!("{}: no such run directory", root.display());
        }
        let status_path = root.join("status.json");
        let bytes = std::fs::read(&status_path).with_context(|| {
            format!("{}: cannot read (has `mogras run` run into this directory?)", status_path.display())
        })?;
        let status: RunReport =
            serde_json::from_slice(&bytes).with_context(|| format!("{}: not a status file", status_path.display()))?;
        let registry = crate::registry::registry();
        let mut stages = Vec::new();
        for st in &status.stages {
            let index_path = root.join("index").join(format!("{}.json", st.name));
            let index = match std::fs::read(&index_path) {
                Ok(b) => {
                    let mut idx: StageIndex = serde_json::from_slice(&b)
                        .with_context(|| format!("{}: not a stage index", index_path.display()))?;
                    idx.items.sort_by(|a, b| a.item.cmp(&b.item));
                    Some(idx)
                }
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
                Err(e) => return Err(e).with_context(|| format!("reading {}", index_path.display())),
            };
            let audit_path = root.join("audit").join(format!("{}.parquet", st.name));
            let (audit, audit_error) = if audit_path.exists() {
                match read_parquet_file(&audit_path) {
                    Ok(t) => (Some(t), None),
                    Err(e) => (None, Some(format!("{e:#}"))),
                }
            } else {
                (None, Some(format!("{}: no audit table", audit_path.display())))
            };
            let info = registry.get(&st.kind).map(|s| s.info());
            stages.push(StageData { status: st.clone(), index, audit, audit_error, info });
        }
        let mut run = RunDir { root: root.to_path_buf(), status, stages, config: None, edges: Vec::new(), card: None };
        run.card = run.find_card()?;
        run.config = match config_override {
            Some(p) => Some(RunConfig {
                file: p.file_name().map(|f| f.to_string_lossy().to_string()).unwrap_or_default(),
                source: std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
                overrides: String::new(),
            }),
            None => run.card.as_deref().and_then(config_from_card),
        };
        if let Some(c) = &run.config {
            run.edges = edges_from_config(&c.source).with_context(|| format!("the config {}", c.file))?;
        }
        Ok(run)
    }

    pub fn stage(&self, name: &str) -> Option<&StageData> {
        self.stages.iter().find(|s| s.status.name == name)
    }

    pub fn blob_path(&self, digest: &str) -> PathBuf {
        self.root.join("store").join(digest.get(..2).unwrap_or("")).join(digest)
    }

    /// An artifact by digest (`what` names it in errors).
    pub fn blob(&self, digest: &str, what: &str) -> Result<Vec<u8>> {
        let p = self.blob_path(digest);
        std::fs::read(&p).with_context(|| format!("{what}: artifact {}", p.display()))
    }

    /// The part `part` of `item` in `stage`.
    pub fn part(&self, stage: &StageData, item: &str, part: &str) -> Result<Vec<u8>> {
        let it =
            stage.item(item).ok_or_else(|| anyhow::anyhow!("stage `{}` has no item `{item}`", stage.status.name))?;
        let digest = it
            .parts
            .get(part)
            .ok_or_else(|| anyhow::anyhow!("stage `{}`, item `{item}`: no part `{part}`", stage.status.name))?;
        self.blob(digest, &format!("{}/{item}/{part}", stage.status.name))
    }

    pub fn part_table(&self, stage: &StageData, item: &str, part: &str) -> Result<Columns> {
        let bytes = self.part(stage, item, part)?;
        read_parquet(&bytes, &format!("{}/{item}/{part}", stage.status.name))
    }

    /// The manifest file of an action.
    pub fn manifest_path(&self, action: &str) -> PathBuf {
        self.root.join("actions").join(action.get(..2).unwrap_or("")).join(format!("{action}.json"))
    }

    fn find_card(&self) -> Result<Option<String>> {
        for s in &self.stages {
            let Some(idx) = &s.index else { continue };
            for it in &idx.items {
                if let Some(d) = it.parts.get("README.md") {
                    let bytes = self.blob(d, &format!("the dataset card of stage `{}`", s.status.name))?;
                    return Ok(Some(String::from_utf8_lossy(&bytes).to_string()));
                }
            }
        }
        Ok(None)
    }

    /// The stages upstream of `stage` bound to `slot`.
    pub fn input(&self, stage: &str, slot: &str) -> Option<&str> {
        self.edges.iter().find(|(_, to, s)| to == stage && s == slot).map(|(from, _, _)| from.as_str())
    }
}

/// The config block of a dataset card (`## Config` then a toml code block) and its file name
/// (`Generated by \`mogras run FILE\``).
pub fn config_from_card(card: &str) -> Option<RunConfig> {
    let start = card.find("## Config")?;
    let rest = &card[start..];
    let open = rest.find("```toml\n")? + "```toml\n".len();
    let close = rest[open..].find("```")?;
    let source = rest[open..open + close].to_string();
    let file = card
        .find("`mogras run ")
        .and_then(|i| card[i + 12..].split('`').next())
        .map(|s| s.to_string())
        .unwrap_or_default();
    let overrides = rest[open + close..]
        .lines()
        .find(|l| l.starts_with("Overrides on the command line:"))
        .map(|l| l.trim_start_matches("Overrides on the command line:").trim().to_string())
        .unwrap_or_default();
    Some(RunConfig { file, source, overrides })
}

/// (upstream, downstream, slot) of every `inputs` binding in a pipeline config.
pub fn edges_from_config(source: &str) -> Result<Vec<(String, String, String)>> {
    let v: toml::Value = toml::from_str(source).context("not valid TOML")?;
    let mut out = Vec::new();
    let Some(stages) = v.get("stages").and_then(|s| s.as_table()) else { return Ok(out) };
    for (name, st) in stages {
        match st.get("inputs") {
            Some(toml::Value::Array(a)) => {
                for (i, up) in a.iter().enumerate() {
                    if let Some(up) = up.as_str() {
                        out.push((
                            up.to_string(),
                            name.clone(),
                            if a.len() == 1 { String::new() } else { i.to_string() },
                        ));
                    }
                }
            }
            Some(toml::Value::Table(t)) => {
                for (slot, up) in t {
                    if let Some(up) = up.as_str() {
                        out.push((up.to_string(), name.clone(), slot.clone()));
                    }
                }
            }
            _ => {}
        }
    }
    Ok(out)
}

/// The sequence stages in pipeline order: those whose items are sequences (same key from
/// the walk to the filter).
pub fn sequence_stages(run: &RunDir) -> Vec<&StageData> {
    run.stages
        .iter()
        .filter(|s| matches!(s.output_type(), Some("aligned_walk" | "grasp" | "sequence")) && s.index.is_some())
        .collect()
}

/// Params flattened to dotted paths (`settings.max_x`), numbers only.
pub fn numeric_params(params: &serde_json::Value) -> BTreeMap<String, f64> {
    fn walk(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, f64>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    walk(&p, x, out);
                }
            }
            serde_json::Value::Number(n) => {
                if let Some(x) = n.as_f64() {
                    out.insert(prefix.to_string(), x);
                }
            }
            _ => {}
        }
    }
    let mut out = BTreeMap::new();
    walk("", params, &mut out);
    out
}

/// The threshold a stage's params set on a metric: a param named `max_<metric>` or
/// `min_<metric>` (at any depth), or the metric's own name when it begins with `max_`/`min_`.
/// Returns (param path, value, is an upper bound).
pub fn threshold(params: &serde_json::Value, metric: &str) -> Option<(String, f64, bool)> {
    let flat = numeric_params(params);
    let last = |p: &str| p.rsplit('.').next().unwrap_or(p).to_string();
    for (path, v) in &flat {
        let name = last(path);
        if name == format!("max_{metric}") || (name == metric && metric.starts_with("max_")) {
            return Some((path.clone(), *v, true));
        }
        if name == format!("min_{metric}") || (name == metric && metric.starts_with("min_")) {
            return Some((path.clone(), *v, false));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn card_config_and_edges() {
        let card = "# T\n\nGenerated by `mogras run demo.toml` (seed 1).\n\n## Config\n\n```toml\nseed = 1\n[stages.a]\nuses = \"x\"\n[stages.b]\nuses = \"y\"\ninputs = [\"a\"]\n[stages.c]\nuses = \"z\"\ninputs = { left = \"a\", right = \"b\" }\n```\n\nOverrides on the command line: `--set seed=2`\n";
        let c = config_from_card(card).unwrap();
        assert_eq!(c.file, "demo.toml");
        assert!(c.source.starts_with("seed = 1\n"));
        assert_eq!(c.overrides, "`--set seed=2`");
        let mut e = edges_from_config(&c.source).unwrap();
        e.sort();
        assert_eq!(
            e,
            vec![
                ("a".into(), "b".into(), String::new()),
                ("a".into(), "c".into(), "left".into()),
                ("b".into(), "c".into(), "right".into())
            ]
        );
    }

    #[test]
    fn thresholds_are_found_by_name() {
        let p = serde_json::json!({ "max_jerk": 500.0, "max_root_step_m": 0.5, "settings": { "min_valid": 2 }, "other": "x" });
        assert_eq!(threshold(&p, "jerk"), Some(("max_jerk".into(), 500.0, true)));
        assert_eq!(threshold(&p, "max_root_step_m"), Some(("max_root_step_m".into(), 0.5, true)));
        assert_eq!(threshold(&p, "valid"), Some(("settings.min_valid".into(), 2.0, false)));
        assert_eq!(threshold(&p, "frames"), None);
    }
}
