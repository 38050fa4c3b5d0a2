//! Building and validating the stage graph before any work is done.

use std::any::Any;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::Arc;

use crate::config::{Config, ConfigError, ConfigErrors, Location};
use crate::hash::{digest_bytes, Digest};
use crate::stage::{DynStage, Registry, StageInfo};

/// One validated stage instance.
pub struct Node {
    pub name: String,
    pub info: StageInfo,
    pub stage: Arc<dyn DynStage>,
    pub params: Box<dyn Any + Send + Sync>,
    /// The params with defaults filled in, canonical JSON: what action keys hash.
    pub params_json: serde_json::Value,
    pub params_digest: Digest,
    /// slot → upstream stage name.
    pub inputs: BTreeMap<String, String>,
    pub publish: Option<String>,
}

/// A validated pipeline, stages in a topological order.
pub struct Pipeline {
    pub nodes: Vec<Node>,
    pub seed: u64,
    pub datasets: BTreeMap<String, PathBuf>,
    pub config: Config,
}

impl Pipeline {
    pub fn node(&self, name: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// Validates `config` against the known stage kinds. Every problem found is reported.
    pub fn build(config: Config, registry: &Registry) -> Result<Pipeline, ConfigErrors> {
        let mut errors = Vec::new();
        let mut nodes: BTreeMap<String, Node> = BTreeMap::new();
        let file_loc = Location::Unknown(config.file.clone());
        if config.stages.is_empty() {
            errors.push(ConfigError {
                at: file_loc.clone(),
                key: "stages".into(),
                message: "no stages are defined".into(),
            });
        }
        for (name, decl) in &config.stages {
            let Some(stage) = registry.get(&decl.uses.value) else {
                errors.push(ConfigError {
                    at: decl.uses.at.clone(),
                    key: format!("stages.{name}.uses"),
                    message: format!(
                        "unknown stage kind `{}`; known kinds: {}",
                        decl.uses.value,
                        registry.kinds().join(", ")
                    ),
                });
                continue;
            };
            let info = stage.info();
            let (params, params_json) = match stage.parse_params(toml::Value::Table(decl.params.clone())) {
                Ok(p) => p,
                Err(pe) => {
                    let top = pe.path.split(['.', '[']).next().unwrap_or("").to_string();
                    let unknown = pe.message.split('`').nth(1).map(|s| s.to_string());
                    let at = decl
                        .param_locs
                        .get(&top)
                        .or_else(|| unknown.as_ref().and_then(|u| decl.param_locs.get(u)))
                        .cloned()
                        .unwrap_or_else(|| decl.at.clone());
                    let key = if pe.path.is_empty() || pe.path == "." {
                        format!("stages.{name}")
                    } else {
                        format!("stages.{name}.{}", pe.path)
                    };
                    errors.push(ConfigError {
                        at,
                        key,
                        message: format!("{} (stage kind `{}`)", pe.message, info.kind),
                    });
                    continue;
                }
            };
            let params_digest = digest_bytes(serde_json::to_string(&params_json).expect("json").as_bytes());
            // Resolve inputs against the kind's slots.
            let mut inputs = BTreeMap::new();
            for (slot, upstream) in &decl.inputs {
                let slot_name = if slot.is_empty() {
                    if info.inputs.len() == 1 {
                        info.inputs[0].name.to_string()
                    } else {
                        errors.push(ConfigError {
                            at: upstream.at.clone(),
                            key: format!("stages.{name}.inputs"),
                            message: format!(
                                "kind `{}` has {} input slots ({}); name them: inputs = {{ slot = \"stage\" }}",
                                info.kind,
                                info.inputs.len(),
                                info.inputs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                            ),
                        });
                        continue;
                    }
                } else {
                    slot.clone()
                };
                if !info.inputs.iter().any(|s| s.name == slot_name) {
                    errors.push(ConfigError {
                        at: upstream.at.clone(),
                        key: format!("stages.{name}.inputs.{slot_name}"),
                        message: format!(
                            "kind `{}` has no input slot `{slot_name}`; its slots: {}",
                            info.kind,
                            if info.inputs.is_empty() {
                                "none".to_string()
                            } else {
                                info.inputs.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                            }
                        ),
                    });
                    continue;
                }
                if inputs.insert(slot_name.clone(), upstream.value.clone()).is_some() {
                    errors.push(ConfigError {
                        at: upstream.at.clone(),
                        key: format!("stages.{name}.inputs.{slot_name}"),
                        message: "slot bound twice".into(),
                    });
                }
            }
            for slot in &info.inputs {
                if !inputs.contains_key(slot.name) {
                    errors.push(ConfigError {
                        at: decl.inputs_at.clone(),
                        key: format!("stages.{name}.inputs"),
                        message: format!(
                            "missing input slot `{}` (accepts `{}` items: {})",
                            slot.name, slot.accepts, slot.description
                        ),
                    });
                }
            }
            for ds in &info.datasets {
                if !config.inputs.contains_key(*ds) {
                    errors.push(ConfigError {
                        at: decl.at.clone(),
                        key: format!("stages.{name}"),
                        message: format!(
                            "kind `{}` reads the dataset input `{ds}`, which [inputs] does not define",
                            info.kind
                        ),
                    });
                }
            }
            nodes.insert(
                name.clone(),
                Node {
                    name: name.clone(),
                    info,
                    stage: stage.clone(),
                    params,
                    params_json,
                    params_digest,
                    inputs,
                    publish: decl.publish.as_ref().map(|p| p.value.clone()),
                },
            );
        }
        // Upstream references and their types.
        for (name, node) in &nodes {
            let decl = &config.stages[name];
            for (slot, upstream) in &node.inputs {
                let at = decl
                    .inputs
                    .iter()
                    .find(|(s, l)| (s == slot || s.is_empty()) && &l.value == upstream)
                    .map(|(_, l)| l.at.clone())
                    .unwrap_or_else(|| decl.inputs_at.clone());
                match nodes.get(upstream) {
                    None if config.stages.contains_key(upstream) => {} // reported where it is defined
                    None => errors.push(ConfigError {
                        at,
                        key: format!("stages.{name}.inputs.{slot}"),
                        message: format!(
                            "no stage named `{upstream}`; stages: {}",
                            config.stages.keys().cloned().collect::<Vec<_>>().join(", ")
                        ),
                    }),
                    Some(up) => {
                        let accepts = node.info.inputs.iter().find(|s| s.name == slot).map(|s| s.accepts).unwrap_or("");
                        if up.info.output != accepts {
                            errors.push(ConfigError {
                                at,
                                key: format!("stages.{name}.inputs.{slot}"),
                                message: format!(
                                    "stage `{upstream}` (kind `{}`) produces `{}` items, but slot `{slot}` of kind `{}` accepts `{accepts}`",
                                    up.info.kind, up.info.output, node.info.kind
                                ),
                            });
                        }
                    }
                }
            }
        }
        if !errors.is_empty() {
            return Err(ConfigErrors(errors));
        }
        // Topological order (Kahn, ties by name so the order is stable), cycles reported.
        let order = match topo_order(&nodes) {
            Ok(o) => o,
            Err(cycle) => {
                return Err(ConfigErrors(vec![ConfigError {
                    at: config.stages[&cycle[0]].at.clone(),
                    key: format!("stages.{}", cycle[0]),
                    message: format!("the stages form a cycle: {}", cycle.join(" -> ")),
                }]))
            }
        };
        let mut nodes = nodes;
        let nodes = order.into_iter().map(|n| nodes.remove(&n).expect("node")).collect();
        let datasets = config.inputs.iter().map(|(k, v)| (k.clone(), v.value.clone())).collect();
        Ok(Pipeline { nodes, seed: config.seed, datasets, config })
    }

    /// The graph in Graphviz dot.
    pub fn to_dot(&self) -> String {
        let mut s = String::from("digraph mogras {\n  rankdir=LR;\n  node [shape=box];\n");
        for n in &self.nodes {
            s.push_str(&format!("  \"{}\" [label=\"{}\\n({}, {:?})\"];\n", n.name, n.name, n.info.kind, n.info.shape));
            for (slot, up) in &n.inputs {
                s.push_str(&format!("  \"{up}\" -> \"{}\" [label=\"{slot}\"];\n", n.name));
            }
        }
        s.push_str("}\n");
        s
    }

    /// The graph as a Mermaid flowchart.
    pub fn to_mermaid(&self) -> String {
        let mut s = String::from("flowchart LR\n");
        for n in &self.nodes {
            s.push_str(&format!("  {}[\"{}<br/>{} ({:?})\"]\n", n.name, n.name, n.info.kind, n.info.shape));
            for (slot, up) in &n.inputs {
                s.push_str(&format!("  {up} -->|{slot}| {}\n", n.name));
            }
        }
        s
    }
}

fn topo_order(nodes: &BTreeMap<String, Node>) -> Result<Vec<String>, Vec<String>> {
    let mut indeg: BTreeMap<&str, usize> = nodes.keys().map(|k| (k.as_str(), 0)).collect();
    let mut down: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for (name, n) in nodes {
        let ups: BTreeSet<&str> = n.inputs.values().map(|s| s.as_str()).collect();
        for up in ups {
            *indeg.get_mut(name.as_str()).expect("node") += 1;
            down.entry(up).or_default().insert(name);
        }
    }
    let mut ready: BTreeSet<&str> = indeg.iter().filter(|(_, d)| **d == 0).map(|(k, _)| *k).collect();
    let mut order = Vec::new();
    while let Some(n) = ready.pop_first() {
        order.push(n.to_string());
        for d in down.get(n).into_iter().flatten() {
            let e = indeg.get_mut(d).expect("node");
            *e -= 1;
            if *e == 0 {
                ready.insert(d);
            }
        }
    }
    if order.len() == nodes.len() {
        return Ok(order);
    }
    // Walk upstream from a node left over until a node repeats: that is a cycle.
    let left: BTreeSet<&str> = indeg.iter().filter(|(_, d)| **d > 0).map(|(k, _)| *k).collect();
    let start = *left.iter().next().expect("a node in the cycle");
    let mut path = vec![start];
    let mut cur = start;
    loop {
        let next = nodes[cur].inputs.values().map(|s| s.as_str()).find(|u| left.contains(u)).expect("cyclic input");
        if let Some(pos) = path.iter().position(|p| *p == next) {
            let mut cycle: Vec<String> = path[pos..].iter().rev().map(|s| s.to_string()).collect();
            cycle.push(cycle[0].clone());
            return Err(cycle);
        }
        path.push(next);
        cur = next;
    }
}
