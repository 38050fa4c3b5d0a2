//! The run summary the index page shows first: the DAG with per-stage status and counts,
//! per stage the rejections by reason, the wall-time distribution and slowest items, every
//! metric's histogram with its threshold, and the task timeline.

use std::collections::BTreeMap;
use std::time::UNIX_EPOCH;

use serde_json::{json, Value};

use super::run::{threshold, RunDir, StageData};
use super::table::{Column, Columns};

/// Histogram bins of a metric.
pub const BINS: usize = 30;

/// The stage's colour on the DAG: `failed` (a task failed or planning failed), `partial`
/// (pending or skipped items, or waiting on upstream), `stale` (recorded by another code
/// version of its kind than this binary's, or a kind this binary does not know), `done`.
pub fn stage_state(s: &StageData) -> &'static str {
    let st = &s.status;
    let note = st.note.as_deref().unwrap_or("");
    if st.failed > 0 || note.starts_with("failed") {
        return "failed";
    }
    if st.pending > 0 || st.skipped > 0 || note.starts_with("waiting") || note.starts_with("skipped") {
        return "partial";
    }
    match (&s.info, &s.index) {
        (None, _) => "stale",
        (Some(info), Some(idx)) if idx.code_version != info.code_version => "stale",
        _ => "done",
    }
}

/// A reason with its numbers replaced by `#`, so that "4.2 % > 3 %" and "5.1 % > 3 %" group.
pub fn reason_group(reason: &str) -> String {
    let mut out = String::with_capacity(reason.len());
    let mut in_num = false;
    for c in reason.chars() {
        let numeric = c.is_ascii_digit() || (in_num && (c == '.' || c == 'e' || c == '-'));
        if numeric {
            if !in_num {
                out.push('#');
            }
            in_num = true;
        } else {
            in_num = false;
            out.push(c);
        }
    }
    out
}

fn finite(v: f64) -> Value {
    serde_json::Number::from_f64(v).map(Value::Number).unwrap_or(Value::Null)
}

/// Quantile of sorted values (linear interpolation).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let x = q * (sorted.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    if i + 1 < sorted.len() {
        sorted[i] * (1.0 - f) + sorted[i + 1] * f
    } else {
        sorted[i]
    }
}

/// Histogram of `values` split by outcome: edges (BINS + 1) and per-bin counts of ok and of
/// rejected items.
fn histogram(values: &[(f64, bool)], lo: f64, hi: f64, log: bool) -> (Vec<f64>, Vec<usize>, Vec<usize>) {
    let (a, b) = if log { (lo.max(1e-3).ln(), hi.max(1e-3).ln()) } else { (lo, hi) };
    let width = if b > a { (b - a) / BINS as f64 } else { 1.0 };
    let edges: Vec<f64> = (0..=BINS).map(|k| a + k as f64 * width).map(|e| if log { e.exp() } else { e }).collect();
    let (mut ok, mut rej) = (vec![0usize; BINS], vec![0usize; BINS]);
    for &(v, rejected) in values {
        let x = if log { v.max(1e-3).ln() } else { v };
        let k = (((x - a) / width).floor().max(0.0) as usize).min(BINS - 1);
        if rejected {
            rej[k] += 1;
        } else {
            ok[k] += 1;
        }
    }
    (edges, ok, rej)
}

fn outcome_of(audit: &Columns) -> Vec<String> {
    audit.strings("outcome").unwrap_or_else(|_| vec![String::new(); audit.rows])
}

fn stage_summary(s: &StageData) -> Value {
    let st = &s.status;
    let mut v = json!({
        "name": st.name, "kind": st.kind, "state": stage_state(s), "status": st,
        "ok": st.done.saturating_sub(st.rejected),
        "code_version": s.index.as_ref().map(|i| i.code_version.clone()),
        "code_version_now": s.info.as_ref().map(|i| i.code_version),
        "description": s.info.as_ref().map(|i| i.description),
        "params": s.index.as_ref().map(|i| i.params.clone()),
        "audit_error": s.audit_error,
    });
    let Some(audit) = &s.audit else { return v };
    let outcomes = outcome_of(audit);
    let reasons = audit.strings("reason").unwrap_or_else(|_| vec![String::new(); audit.rows]);
    let items = audit.strings("item").unwrap_or_else(|_| vec![String::new(); audit.rows]);
    // Rejections (and failures) grouped by reason.
    let mut groups: BTreeMap<(String, String), (usize, String)> = BTreeMap::new();
    for i in 0..audit.rows {
        if matches!(outcomes[i].as_str(), "rejected" | "failed" | "skipped") {
            let e = groups.entry((outcomes[i].clone(), reason_group(&reasons[i]))).or_insert((0, reasons[i].clone()));
            e.0 += 1;
        }
    }
    let mut groups: Vec<Value> = groups
        .into_iter()
        .map(|((outcome, group), (n, example))| json!({ "outcome": outcome, "reason": group, "example": example, "count": n }))
        .collect();
    groups.sort_by_key(|g| std::cmp::Reverse(g["count"].as_u64().unwrap_or(0)));
    v["reasons"] = Value::from(groups);
    // Wall time.
    if let Some(wall) = audit.get("wall_ms") {
        let mut w: Vec<(f64, usize)> = (0..audit.rows).filter_map(|i| wall.num(i).map(|x| (x, i))).collect();
        w.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut sorted: Vec<f64> = w.iter().map(|x| x.0).collect();
        sorted.reverse();
        if !sorted.is_empty() {
            let vals: Vec<(f64, bool)> = w.iter().map(|&(x, i)| (x, outcomes[i] == "rejected")).collect();
            let (lo, hi) = (sorted[0], sorted[sorted.len() - 1]);
            let (edges, ok, rej) = histogram(&vals, lo, hi, hi > 20.0 * lo.max(1e-3));
            v["wall"] = json!({
                "n": sorted.len(), "sum_ms": sorted.iter().sum::<f64>(),
                "p50": finite(quantile(&sorted, 0.5)), "p95": finite(quantile(&sorted, 0.95)), "max": finite(hi),
                "edges": edges.into_iter().map(finite).collect::<Vec<_>>(), "ok": ok, "rejected": rej,
                "slowest": w.iter().take(10).map(|&(x, i)| json!({ "item": items[i], "wall_ms": finite(x), "outcome": outcomes[i] })).collect::<Vec<_>>(),
            });
        }
    }
    // Metrics.
    let params = s.index.as_ref().map(|i| i.params.clone()).unwrap_or(Value::Null);
    let mut metrics = Vec::new();
    let declared: Vec<(String, String, String)> = match &s.info {
        Some(info) => {
            info.metrics.iter().map(|m| (m.name.to_string(), m.unit.to_string(), m.description.to_string())).collect()
        }
        None => audit.names.iter().skip(5).map(|n| (n.clone(), String::new(), String::new())).collect(),
    };
    for (name, unit, description) in declared {
        let Some(col) = audit.get(&name) else { continue };
        if !col.is_numeric() {
            continue;
        }
        let vals: Vec<(f64, bool)> =
            (0..audit.rows).filter_map(|i| col.num(i).map(|x| (x, outcomes[i] == "rejected"))).collect();
        let mut m = json!({ "name": name, "unit": unit, "description": description, "n": vals.len(), "nulls": audit.rows - vals.len(), "bool": matches!(col, Column::Bool(_)) });
        let th = threshold(&params, &name);
        if !vals.is_empty() {
            let mut sorted: Vec<f64> = vals.iter().map(|v| v.0).collect();
            sorted.sort_by(f64::total_cmp);
            let (mut lo, mut hi) = (sorted[0], sorted[sorted.len() - 1]);
            if let Some((_, t, _)) = &th {
                lo = lo.min(*t);
                hi = hi.max(*t);
            }
            let (edges, ok, rej) = histogram(&vals, lo, hi, false);
            m["edges"] = edges.into_iter().map(finite).collect();
            m["ok"] = json!(ok);
            m["rejected"] = json!(rej);
            m["mean"] = finite(sorted.iter().sum::<f64>() / sorted.len() as f64);
            m["p50"] = finite(quantile(&sorted, 0.5));
            m["min"] = finite(sorted[0]);
            m["max"] = finite(sorted[sorted.len() - 1]);
        }
        if let Some((param, t, upper)) = th {
            let over = vals.iter().filter(|(x, _)| if upper { *x > t } else { *x < t }).count();
            m["threshold"] = json!({
                "param": param, "value": finite(t), "upper": upper, "over": over,
                "share": if vals.is_empty() { 0.0 } else { over as f64 / vals.len() as f64 },
            });
        }
        metrics.push(m);
    }
    v["metrics"] = Value::from(metrics);
    v
}

/// The DAG: stages as nodes (in pipeline order) and the config's bindings as edges.
fn dag(run: &RunDir) -> Value {
    json!({
        "nodes": run.stages.iter().map(|s| s.status.name.clone()).collect::<Vec<_>>(),
        "edges": run.edges.iter().map(|(a, b, slot)| json!({ "from": a, "to": b, "slot": slot })).collect::<Vec<_>>(),
    })
}

/// The tasks the last run executed, per stage: start and duration in ms from the earliest
/// start. A task's end is its manifest's modification time (the manifest is written as the
/// task ends) and its start is the end less its wall time.
pub fn timeline(run: &RunDir) -> Value {
    let mut tasks: Vec<(usize, f64, f64)> = Vec::new();
    for (si, s) in run.stages.iter().enumerate() {
        let (Some(audit), Some(idx)) = (&s.audit, &s.index) else { continue };
        let Ok(items) = audit.strings("item") else { continue };
        let executed = audit.get("executed");
        let wall = audit.get("wall_ms");
        for (i, key) in items.iter().enumerate() {
            if executed.and_then(|c| c.num(i)) != Some(1.0) {
                continue;
            }
            let Ok(k) = idx.items.binary_search_by(|x| x.item.as_str().cmp(key)) else { continue };
            let Some(action) = &idx.items[k].action else { continue };
            let Ok(meta) = std::fs::metadata(run.manifest_path(action)) else { continue };
            let Some(end) = meta.modified().ok().and_then(|t| t.duration_since(UNIX_EPOCH).ok()) else { continue };
            let end_ms = end.as_secs_f64() * 1e3;
            let dur = wall.and_then(|c| c.num(i)).unwrap_or(0.0);
            tasks.push((si, end_ms - dur, dur));
        }
    }
    let t0 = tasks.iter().map(|t| t.1).fold(f64::INFINITY, f64::min);
    let mut per_stage: Vec<Vec<[f64; 2]>> = vec![Vec::new(); run.stages.len()];
    for (si, start, dur) in &tasks {
        per_stage[*si].push([((start - t0) * 10.0).round() / 10.0, (dur * 10.0).round() / 10.0]);
    }
    for v in &mut per_stage {
        v.sort_by(|a, b| a[0].total_cmp(&b[0]));
    }
    json!({
        "stages": run.stages.iter().map(|s| s.status.name.clone()).collect::<Vec<_>>(),
        "tasks": per_stage,
        "jobs": run.status.jobs,
    })
}

/// Everything the index page shows without loading more.
pub fn summary(run: &RunDir) -> Value {
    json!({
        "run": run.root.display().to_string(),
        "mogras_version": env!("CARGO_PKG_VERSION"),
        "wall_s": run.status.wall_s,
        "jobs": run.status.jobs,
        "failures": run.status.failures,
        "repairs": run.status.repairs,
        "config": run.config.as_ref().map(|c| json!({ "file": c.file, "source": c.source, "overrides": c.overrides })),
        "dag": dag(run),
        "stages": run.stages.iter().map(stage_summary).collect::<Vec<_>>(),
        "card": run.card,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_group_by_their_words() {
        assert_eq!(reason_group("scene penetration 4.2 % > 3 %"), "scene penetration # % > # %");
        assert_eq!(reason_group("scene penetration 5.13 % > 3 %"), reason_group("scene penetration 4.2 % > 3 %"));
        assert_eq!(reason_group("no candidate"), "no candidate");
    }

    #[test]
    fn stage_states() {
        use pipeline::run::{StageIndex, StageStatus};
        let info = crate::registry::registry().get("split").map(|s| s.info());
        let index = |v: &str| StageIndex {
            stage: "split".into(),
            kind: "split".into(),
            code_version: v.into(),
            params: serde_json::Value::Null,
            params_digest: String::new(),
            seed: 0,
            items: Vec::new(),
        };
        let now = info.as_ref().unwrap().code_version;
        let st = |status: StageStatus, v: &str, info: Option<pipeline::StageInfo>| StageData {
            status,
            index: Some(index(v)),
            audit: None,
            audit_error: None,
            info,
        };
        let base = StageStatus { name: "split".into(), kind: "split".into(), total: 3, done: 3, ..Default::default() };
        assert_eq!(stage_state(&st(base.clone(), now, info.clone())), "done");
        assert_eq!(stage_state(&st(base.clone(), "old", info.clone())), "stale");
        assert_eq!(stage_state(&st(base.clone(), now, None)), "stale");
        assert_eq!(stage_state(&st(StageStatus { failed: 1, ..base.clone() }, now, info.clone())), "failed");
        assert_eq!(
            stage_state(&st(StageStatus { note: Some("failed to plan: x".into()), ..base.clone() }, now, info.clone())),
            "failed"
        );
        assert_eq!(stage_state(&st(StageStatus { pending: 2, ..base.clone() }, now, info.clone())), "partial");
        assert_eq!(
            stage_state(&st(StageStatus { note: Some("waiting: upstream".into()), ..base }, now, info)),
            "partial"
        );
    }

    #[test]
    fn histogram_counts_every_value_once() {
        let vals: Vec<(f64, bool)> = (0..100).map(|i| (i as f64, i % 3 == 0)).collect();
        let (edges, ok, rej) = histogram(&vals, 0.0, 99.0, false);
        assert_eq!(edges.len(), BINS + 1);
        assert_eq!(ok.iter().sum::<usize>() + rej.iter().sum::<usize>(), 100);
        assert_eq!(rej.iter().sum::<usize>(), 34);
        assert_eq!(quantile(&[1.0, 2.0, 3.0], 0.5), 2.0);
    }
}
