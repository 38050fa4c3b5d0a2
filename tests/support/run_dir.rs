//! Reading a run directory as the end-to-end tests of the root package do: its stage indexes,
//! the store's artifacts, items with their parts, and the audit tables. Included by path
//! (`#[path = "support/run_dir.rs"]`), apart from `mod.rs`, which crates without the pipeline
//! include too.
// Each test binary that includes this module uses a part of it.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::Path;

/// The stage index `DIR/index/<stage>.json` of a run directory.
pub fn index(out: &Path, stage: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join("index").join(format!("{stage}.json"))).unwrap()).unwrap()
}

/// The stored artifact `digest` of a run directory.
pub fn blob(out: &Path, digest: &str) -> Vec<u8> {
    std::fs::read(out.join("store").join(&digest[..2]).join(digest)).unwrap()
}

/// Item `key` of `stage`, with every part read from the store.
pub fn item_data(out: &Path, stage: &str, key: &str) -> pipeline::ItemData {
    let idx = index(out, stage);
    let it = idx["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["item"] == key)
        .unwrap_or_else(|| panic!("{stage}: no item {key}"));
    let parts = it["parts"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), std::sync::Arc::new(blob(out, v.as_str().unwrap()))))
        .collect();
    pipeline::ItemData {
        key: key.to_string(),
        digest: it["result"].as_str().unwrap_or_default().to_string(),
        parts,
        metrics: BTreeMap::new(),
    }
}

/// The audit table of `stage` (its kind's `info`).
pub fn audit(out: &Path, stage: &str, info: pipeline::StageInfo) -> pipeline::table::Table {
    let bytes = std::fs::read(out.join("audit").join(format!("{stage}.parquet"))).unwrap();
    pipeline::table::Table::from_parquet(&bytes, &pipeline::run::audit_schema_for(stage, &info)).unwrap()
}

/// The info of stage kind `kind`, from the registry of the MOGRAS stages.
pub fn info_of(kind: &str) -> pipeline::StageInfo {
    let mut r = pipeline::Registry::new();
    scene::register(&mut r);
    place::register(&mut r);
    walk::register(&mut r);
    filter::register(&mut r);
    export::register(&mut r);
    grasp::register(&mut r);
    infill::register(&mut r);
    r.get(kind).unwrap().info()
}
