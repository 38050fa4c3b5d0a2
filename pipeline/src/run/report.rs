//! What a stage leaves beside its results: the status line of the run report, the audit table
//! (one row per item, the stage's metrics as columns) and the stage index.

use crate::dag::Node;
use crate::stage::MetricValue;
use crate::store::StoreError;
use crate::table::{Cell, ColumnType, Field, TableBuilder, TableSchema};

use super::{Exec, IndexItem, StageIndex, StageState, StageStatus, Status};

impl Exec<'_> {
    pub(super) fn stage_status(&self, node: &Node, s: &StageState, wall_s: f64) -> StageStatus {
        let count = |st: Status| s.items.iter().filter(|i| i.status == st).count();
        let executed = s.items.iter().filter(|i| i.executed).count();
        let task_ms =
            s.items.iter().filter(|i| i.executed).filter_map(|i| i.manifest.as_ref()).map(|m| m.wall_ms).sum();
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
            task_ms,
            note: s.note.clone(),
        }
    }

    pub(super) fn log_stage_end(&self, s: &StageStatus) {
        let note = s.note.as_ref().map(|n| format!(" ({n})")).unwrap_or_default();
        self.log(&format!(
            "stage `{}`: {} done ({} executed, {} cached), {} rejected, {} failed, {} skipped, {} pending in {:.2} s{note}",
            s.name, s.done, s.executed_last_run, s.cached_last_run, s.rejected, s.failed, s.skipped, s.pending, s.wall_s
        ));
    }

    /// Audit table, index and published outputs of a stage.
    pub(super) fn write_stage_files(&self, node: &Node, s: &StageState) -> Result<(), StoreError> {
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
            Ok(bytes) => self
                .store
                .write_if_changed(&root.join("audit").join(format!("{}{suffix}.parquet", node.name)), &bytes)?,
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
                    root: (it.shard_root != it.task.key).then(|| it.shard_root.clone()),
                    wall_ms: it.manifest.as_ref().map(|m| m.wall_ms),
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
        Field::new("wall_ms", ColumnType::Float64, "wall time of the execution that produced the result")
            .unit("ms")
            .nullable(),
        Field::new("executed", ColumnType::Bool, "executed by the last run (false: cached or not run)"),
    ];
    fields.extend(info.metrics.iter().map(|m| m.field()));
    TableSchema::new(
        table,
        &format!("audit table of a `{}` stage: one row per item, sorted by item key", info.kind),
        fields,
    )
}
