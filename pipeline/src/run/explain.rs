//! `--explain`: why a task runs again, from the stage index the last run wrote.

use crate::dag::Node;
use crate::store::Store;

use super::{IndexItem, ItemState, StageIndex};

/// A stage index with its items by key (a dry run explains every task of a stage from it).
pub(super) struct OldIndex {
    pub(super) index: StageIndex,
    by_key: std::collections::HashMap<String, usize>,
}

impl OldIndex {
    pub(super) fn read(store: &Store, stage: &str) -> Option<OldIndex> {
        let index = read_index(store, stage)?;
        let by_key = index.items.iter().enumerate().map(|(i, it)| (it.item.clone(), i)).collect();
        Some(OldIndex { index, by_key })
    }

    fn item(&self, key: &str) -> Option<&IndexItem> {
        self.by_key.get(key).map(|&i| &self.index.items[i])
    }
}

pub(super) fn read_index(store: &Store, stage: &str) -> Option<StageIndex> {
    let bytes = std::fs::read(store.root().join("index").join(format!("{stage}.json"))).ok()?;
    serde_json::from_slice(&bytes).ok()
}

pub(super) fn explain(node: &Node, seed: u64, it: &ItemState, old: Option<&OldIndex>) -> String {
    let Some(oi) = old else { return "new (the stage never ran here)".into() };
    let Some(prev) = oi.item(&it.task.key) else { return "new item".into() };
    let old = &oi.index;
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
        .map(|k| {
            format!(
                "{k}: {} -> {}",
                o.get(k).map(|v| v.to_string()).unwrap_or("-".into()),
                n.get(k).map(|v| v.to_string()).unwrap_or("-".into())
            )
        })
        .collect();
    changed.join("; ")
}
