//! The TOML config: dataset inputs, a run seed and stage instances.
//!
//! ```toml
//! seed = 7
//! [inputs]
//! synth = "../data/synth"        # relative to this file's folder
//! [stages.clips]
//! uses = "walk_clips"            # the stage kind
//! inputs = { babel = "..." }     # slot = upstream stage (or a list when the kind has one slot)
//! min_seconds = 1.0              # every other key is a typed parameter of the kind
//! ```
//! Errors name the file, line:column, the key and what was expected.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

/// Where a config value came from.
#[derive(Clone, Debug, PartialEq)]
pub enum Location {
    File { file: String, line: usize, col: usize },
    Override(String),
    Unknown(String),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File { file, line, col } => write!(f, "{file}:{line}:{col}"),
            Location::Override(s) => write!(f, "--set {s}"),
            Location::Unknown(file) => write!(f, "{file}"),
        }
    }
}

/// A config error: where, which key, and what was wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigError {
    pub at: Location,
    pub key: String,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}: {}", self.at, self.message)
        } else {
            write!(f, "{}: `{}`: {}", self.at, self.key, self.message)
        }
    }
}

impl std::error::Error for ConfigError {}

/// Several config errors, reported together.
#[derive(Debug)]
pub struct ConfigErrors(pub Vec<ConfigError>);

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigErrors {}

/// A value with where it came from.
#[derive(Clone, Debug)]
pub struct Located<T> {
    pub value: T,
    pub at: Location,
}

/// One `[stages.NAME]` table.
#[derive(Clone, Debug)]
pub struct StageDecl {
    pub name: String,
    pub at: Location,
    pub uses: Located<String>,
    /// slot name (or `""` for the list form, resolved against the kind's only slot) → stage.
    pub inputs: Vec<(String, Located<String>)>,
    pub inputs_at: Location,
    /// Sub-folder of the run directory where this stage's outputs are materialised.
    pub publish: Option<Located<String>>,
    pub params: toml::Table,
    pub param_locs: BTreeMap<String, Location>,
}

/// A parsed config file (not yet validated against the stage registry).
#[derive(Clone, Debug)]
pub struct Config {
    pub file: String,
    pub base_dir: PathBuf,
    pub seed: u64,
    pub description: String,
    /// Dataset inputs: name → resolved path.
    pub inputs: BTreeMap<String, Located<PathBuf>>,
    pub stages: BTreeMap<String, StageDecl>,
    /// The config text as given (digested into the dataset card).
    pub source: String,
    pub overrides: Vec<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    seed: Option<Spanned<i64>>,
    #[serde(default)]
    description: Option<String>,
    #[serde(default)]
    inputs: BTreeMap<String, Spanned<String>>,
    #[serde(default)]
    stages: BTreeMap<String, Spanned<BTreeMap<String, Spanned<toml::Value>>>>,
}

fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(src.len());
    let before = &src[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map(|i| offset - i).unwrap_or(offset + 1);
    (line, col)
}

impl Config {
    /// Reads and parses a config file, applying `--set KEY=VALUE` overrides.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Config, ConfigErrors> {
        let file = path.display().to_string();
        let source = std::fs::read_to_string(path).map_err(|e| {
            ConfigErrors(vec![ConfigError {
                at: Location::Unknown(file.clone()),
                key: String::new(),
                message: format!("cannot read the config: {e}"),
            }])
        })?;
        let base_dir = path.parent().map(|p| p.to_path_buf()).unwrap_or_default();
        Config::parse(&file, &source, &base_dir, overrides)
    }

    /// Parses config text; `file` names it in errors, `base_dir` resolves relative inputs.
    pub fn parse(file: &str, source: &str, base_dir: &Path, overrides: &[String]) -> Result<Config, ConfigErrors> {
        let loc = |span: std::ops::Range<usize>| {
            let (line, col) = line_col(source, span.start);
            Location::File { file: file.to_string(), line, col }
        };
        let raw: RawConfig = toml::from_str(source).map_err(|e| {
            let at = match e.span() {
                Some(s) => loc(s),
                None => Location::Unknown(file.to_string()),
            };
            ConfigErrors(vec![ConfigError { at, key: String::new(), message: e.message().trim().to_string() }])
        })?;
        let mut errors = Vec::new();

        let mut seed = 0u64;
        if let Some(s) = &raw.seed {
            if *s.get_ref() < 0 {
                errors.push(ConfigError {
                    at: loc(s.span()),
                    key: "seed".into(),
                    message: "expected a non-negative integer".into(),
                });
            } else {
                seed = *s.get_ref() as u64;
            }
        }
        let mut inputs = BTreeMap::new();
        for (name, p) in &raw.inputs {
            inputs.insert(name.clone(), Located { value: base_dir.join(p.get_ref()), at: loc(p.span()) });
        }
        let mut stages = BTreeMap::new();
        for (name, table) in raw.stages {
            let at = loc(table.span());
            let mut uses = None;
            let mut stage_inputs = Vec::new();
            let mut inputs_at = at.clone();
            let mut publish = None;
            let mut params = toml::Table::new();
            let mut param_locs = BTreeMap::new();
            for (key, value) in table.into_inner() {
                let vat = loc(value.span());
                let v = value.into_inner();
                match key.as_str() {
                    "uses" => match v {
                        toml::Value::String(s) => uses = Some(Located { value: s, at: vat }),
                        other => errors.push(ConfigError {
                            at: vat,
                            key: format!("stages.{name}.uses"),
                            message: format!("expected a stage kind name (string), found {}", other.type_str()),
                        }),
                    },
                    "inputs" => {
                        inputs_at = vat.clone();
                        match parse_inputs(v) {
                            Ok(list) => {
                                stage_inputs = list
                                    .into_iter()
                                    .map(|(s, st)| (s, Located { value: st, at: vat.clone() }))
                                    .collect()
                            }
                            Err(m) => {
                                errors.push(ConfigError { at: vat, key: format!("stages.{name}.inputs"), message: m })
                            }
                        }
                    }
                    "publish" => match v {
                        toml::Value::String(s) if is_safe_relative(&s) => publish = Some(Located { value: s, at: vat }),
                        _ => errors.push(ConfigError {
                            at: vat,
                            key: format!("stages.{name}.publish"),
                            message: "expected a relative folder name inside the run directory".into(),
                        }),
                    },
                    _ => {
                        param_locs.insert(key.clone(), vat);
                        params.insert(key, v);
                    }
                }
            }
            let Some(uses) = uses else {
                errors.push(ConfigError {
                    at: at.clone(),
                    key: format!("stages.{name}"),
                    message: "missing `uses = \"<stage kind>\"`".into(),
                });
                continue;
            };
            stages.insert(
                name.clone(),
                StageDecl { name, at, uses, inputs: stage_inputs, inputs_at, publish, params, param_locs },
            );
        }
        let mut cfg = Config {
            file: file.to_string(),
            base_dir: base_dir.to_path_buf(),
            seed,
            description: raw.description.unwrap_or_default(),
            inputs,
            stages,
            source: source.to_string(),
            overrides: overrides.to_vec(),
        };
        for o in overrides {
            if let Err(e) = cfg.apply_override(o) {
                errors.push(e);
            }
        }
        if errors.is_empty() {
            Ok(cfg)
        } else {
            Err(ConfigErrors(errors))
        }
    }

    /// Applies one `KEY=VALUE` override: `seed=N`, `inputs.NAME=PATH`, `stages.NAME.PARAM=VALUE`
    /// (VALUE in TOML syntax; bare words are strings).
    fn apply_override(&mut self, spec: &str) -> Result<(), ConfigError> {
        let err = |m: String| ConfigError { at: Location::Override(spec.to_string()), key: String::new(), message: m };
        let (key, value) = spec.split_once('=').ok_or_else(|| err("expected KEY=VALUE".into()))?;
        let key = key.trim();
        let value = parse_value(value.trim());
        let at = Location::Override(spec.to_string());
        let parts: Vec<&str> = key.split('.').collect();
        match parts.as_slice() {
            ["seed"] => match value {
                toml::Value::Integer(i) if i >= 0 => self.seed = i as u64,
                _ => return Err(err("`seed` expects a non-negative integer".into())),
            },
            ["inputs", name] => {
                let toml::Value::String(p) = value else { return Err(err("an input expects a path".into())) };
                self.inputs.insert(name.to_string(), Located { value: PathBuf::from(p), at });
            }
            ["stages", stage, rest @ ..] if !rest.is_empty() => {
                let decl = self
                    .stages
                    .get_mut(*stage)
                    .ok_or_else(|| err(format!("no stage named `{stage}` in {}", self.file)))?;
                match rest {
                    ["uses"] => {
                        let toml::Value::String(s) = value else { return Err(err("`uses` expects a string".into())) };
                        decl.uses = Located { value: s, at };
                    }
                    ["inputs", slot] => {
                        let toml::Value::String(s) = value else {
                            return Err(err("an input expects a stage name".into()));
                        };
                        decl.inputs.retain(|(sl, _)| sl != slot);
                        decl.inputs.push((slot.to_string(), Located { value: s, at }));
                    }
                    [param, nested @ ..] => {
                        let mut slot = decl.params.entry(param.to_string()).or_insert_with(|| {
                            if nested.is_empty() {
                                toml::Value::Boolean(false)
                            } else {
                                toml::Value::Table(Default::default())
                            }
                        });
                        for n in nested {
                            let toml::Value::Table(t) = slot else {
                                return Err(err(format!("`{param}` is not a table")));
                            };
                            slot = t.entry(n.to_string()).or_insert_with(|| toml::Value::Table(Default::default()));
                        }
                        *slot = value;
                        decl.param_locs.insert(param.to_string(), at);
                    }
                    [] => unreachable!("rest is not empty"),
                }
            }
            _ => return Err(err("expected `seed`, `inputs.NAME` or `stages.NAME.PARAM`".into())),
        }
        Ok(())
    }
}

fn parse_value(s: &str) -> toml::Value {
    let doc = format!("v = {s}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(s.to_string())),
        Err(_) => toml::Value::String(s.to_string()),
    }
}

fn parse_inputs(v: toml::Value) -> Result<Vec<(String, String)>, String> {
    match v {
        toml::Value::String(s) => Ok(vec![(String::new(), s)]),
        toml::Value::Array(a) => a
            .into_iter()
            .map(|x| match x {
                toml::Value::String(s) => Ok((String::new(), s)),
                other => Err(format!("expected stage names, found {}", other.type_str())),
            })
            .collect(),
        toml::Value::Table(t) => t
            .into_iter()
            .map(|(slot, x)| match x {
                toml::Value::String(s) => Ok((slot, s)),
                other => Err(format!("slot `{slot}`: expected a stage name, found {}", other.type_str())),
            })
            .collect(),
        other => Err(format!(
            "expected a table `{{ slot = \"stage\" }}`, a stage name or a list of names, found {}",
            other.type_str()
        )),
    }
}

/// A relative path with no `..`, no absolute root and no empty components.
pub fn is_safe_relative(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with('/')
        && !s.contains('\\')
        && s.split('/').all(|c| !c.is_empty() && c != "." && c != "..")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(src: &str) -> Result<Config, ConfigErrors> {
        Config::parse("t.toml", src, Path::new("/base"), &[])
    }

    #[test]
    fn parses_stages_params_and_inputs() {
        let c = parse(
            "seed = 3\n[inputs]\nd = \"data\"\n[stages.a]\nuses = \"k\"\nx = 1\n[stages.b]\nuses = \"m\"\ninputs = [\"a\"]\n",
        )
        .unwrap();
        assert_eq!(c.seed, 3);
        assert_eq!(c.inputs["d"].value, PathBuf::from("/base/data"));
        assert_eq!(c.stages["a"].params["x"].as_integer(), Some(1));
        assert_eq!(c.stages["b"].inputs[0].1.value, "a");
        assert_eq!(c.stages["a"].param_locs["x"], Location::File { file: "t.toml".into(), line: 6, col: 5 });
    }

    #[test]
    fn unknown_top_level_key_names_the_place() {
        let e = parse("seed = 1\nsede = 2\n").unwrap_err().to_string();
        assert!(e.starts_with("t.toml:2:1"), "{e}");
        assert!(e.contains("sede"), "{e}");
    }

    #[test]
    fn duplicate_stage_names_are_refused() {
        let e = parse("[stages.a]\nuses = \"k\"\n[stages.a]\nuses = \"k\"\n").unwrap_err().to_string();
        assert!(e.starts_with("t.toml:3:"), "{e}");
        assert!(e.to_lowercase().contains("duplicate") || e.contains("defined"), "{e}");
    }

    #[test]
    fn overrides_set_params_seed_and_inputs() {
        let c = Config::parse(
            "t.toml",
            "[stages.a]\nuses = \"k\"\nx = 1\n",
            Path::new("."),
            &["stages.a.x=5".into(), "seed=9".into(), "stages.a.name=hello".into(), "inputs.d=/x".into()],
        )
        .unwrap();
        assert_eq!(c.stages["a"].params["x"].as_integer(), Some(5));
        assert_eq!(c.stages["a"].params["name"].as_str(), Some("hello"));
        assert_eq!(c.seed, 9);
        assert_eq!(c.inputs["d"].value, PathBuf::from("/x"));
        let e = Config::parse("t.toml", "[stages.a]\nuses = \"k\"\n", Path::new("."), &["stages.b.x=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--set stages.b.x=1") && e.contains("no stage named `b`"), "{e}");
    }

    #[test]
    fn missing_uses_is_an_error() {
        let e = parse("[stages.a]\nx = 1\n").unwrap_err().to_string();
        assert!(e.contains("stages.a") && e.contains("uses"), "{e}");
    }
}
