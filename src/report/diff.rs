//! What changed between two runs: the config, per stage the code version and params, the
//! items added, removed and changed (same item key, another result digest; for those whose
//! outcome stayed, which metrics and parts differ), and every metric's distribution side by
//! side.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use serde_json::{json, Value};

use super::run::{RunDir, StageData};
use super::summary::quantile;

/// The manifest of an action in a run, if it is readable.
fn manifest(run: &RunDir, action: &str) -> Option<pipeline::store::Manifest> {
    serde_json::from_slice(&std::fs::read(run.manifest_path(action)).ok()?).ok()
}

/// Lines only in `a` and only in `b`, in order (a longest-common-subsequence line diff).
pub fn line_diff(a: &str, b: &str) -> Vec<(char, String)> {
    let (x, y): (Vec<&str>, Vec<&str>) = (a.lines().collect(), b.lines().collect());
    let (n, m) = (x.len(), y.len());
    let mut l = vec![vec![0u32; m + 1]; n + 1];
    for i in (0..n).rev() {
        for j in (0..m).rev() {
            l[i][j] = if x[i] == y[j] { l[i + 1][j + 1] + 1 } else { l[i + 1][j].max(l[i][j + 1]) };
        }
    }
    let (mut i, mut j, mut out) = (0, 0, Vec::new());
    while i < n || j < m {
        if i < n && j < m && x[i] == y[j] {
            i += 1;
            j += 1;
        } else if j < m && (i == n || l[i][j + 1] >= l[i + 1][j]) {
            out.push(('+', y[j].to_string()));
            j += 1;
        } else {
            out.push(('-', x[i].to_string()));
            i += 1;
        }
    }
    out
}

fn changed_params(a: &Value, b: &Value) -> Vec<String> {
    let flat = |v: &Value| -> BTreeMap<String, String> {
        let mut out = BTreeMap::new();
        fn walk(p: &str, v: &Value, out: &mut BTreeMap<String, String>) {
            match v {
                Value::Object(m) => {
                    for (k, x) in m {
                        walk(&if p.is_empty() { k.clone() } else { format!("{p}.{k}") }, x, out);
                    }
                }
                other => {
                    out.insert(p.to_string(), other.to_string());
                }
            }
        }
        walk("", v, &mut out);
        out
    };
    let (fa, fb) = (flat(a), flat(b));
    let keys: BTreeSet<&String> = fa.keys().chain(fb.keys()).collect();
    keys.into_iter()
        .filter(|k| fa.get(*k) != fb.get(*k))
        .map(|k| {
            format!(
                "{k}: {} -> {}",
                fa.get(k).map(String::as_str).unwrap_or("-"),
                fb.get(k).map(String::as_str).unwrap_or("-")
            )
        })
        .collect()
}

fn distribution(s: Option<&StageData>, metric: &str) -> Value {
    let Some(audit) = s.and_then(|s| s.audit.as_ref()) else { return Value::Null };
    let Some(col) = audit.get(metric) else { return Value::Null };
    let mut v: Vec<f64> = (0..audit.rows).filter_map(|i| col.num(i)).collect();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return json!({ "n": 0 });
    }
    let r = |x: f64| serde_json::Number::from_f64(x).map(Value::Number).unwrap_or(Value::Null);
    json!({
        "n": v.len(), "mean": r(v.iter().sum::<f64>() / v.len() as f64),
        "p05": r(quantile(&v, 0.05)), "p50": r(quantile(&v, 0.5)), "p95": r(quantile(&v, 0.95)),
    })
}

fn metric_names(s: Option<&StageData>) -> Vec<String> {
    let Some(s) = s else { return Vec::new() };
    match (&s.info, &s.audit) {
        (Some(info), _) => info.metrics.iter().map(|m| m.name.to_string()).collect(),
        (None, Some(a)) => a.names.iter().skip(5).cloned().collect(),
        _ => Vec::new(),
    }
}

fn stage_diff(runs: (&RunDir, &RunDir), a: Option<&StageData>, b: Option<&StageData>) -> Value {
    let name = a.or(b).map(|s| s.status.name.clone()).unwrap_or_default();
    let items = |s: Option<&StageData>| -> BTreeMap<String, (String, Option<String>, Option<String>)> {
        s.and_then(|s| s.index.as_ref())
            .map(|i| {
                i.items
                    .iter()
                    .map(|it| (it.item.clone(), (it.outcome.clone(), it.result.clone(), it.action.clone())))
                    .collect()
            })
            .unwrap_or_default()
    };
    let (ia, ib) = (items(a), items(b));
    let added: Vec<&String> = ib.keys().filter(|k| !ia.contains_key(*k)).collect();
    let removed: Vec<&String> = ia.keys().filter(|k| !ib.contains_key(*k)).collect();
    let (mut changed, mut same, mut recomputed_same) = (Vec::new(), 0usize, 0usize);
    let mut outcome_changes: BTreeMap<String, usize> = BTreeMap::new();
    let (mut changed_metrics, mut changed_parts): (BTreeMap<String, usize>, BTreeMap<String, usize>) =
        Default::default();
    let mut same_outcome = 0usize;
    for (k, (oa, ra, aa)) in &ia {
        let Some((ob, rb, ab)) = ib.get(k) else { continue };
        if ra != rb {
            changed.push(k);
            if oa != ob {
                *outcome_changes.entry(format!("{oa} -> {ob}")).or_default() += 1;
                continue;
            }
            same_outcome += 1;
            if let (Some(x), Some(y)) =
                (aa.as_deref().and_then(|k| manifest(runs.0, k)), ab.as_deref().and_then(|k| manifest(runs.1, k)))
            {
                // Same outcome, another result: which metrics and parts differ.
                let before = changed_metrics.values().sum::<usize>() + changed_parts.values().sum::<usize>();
                for (m, v) in &x.metrics {
                    if y.metrics.get(m) != Some(v) {
                        *changed_metrics.entry(m.clone()).or_default() += 1;
                    }
                }
                for m in y.metrics.keys().filter(|m| !x.metrics.contains_key(*m)) {
                    *changed_metrics.entry(m.clone()).or_default() += 1;
                }
                for (p, r) in &x.parts {
                    if y.parts.get(p).map(|q| &q.digest) != Some(&r.digest) {
                        *changed_parts.entry(p.clone()).or_default() += 1;
                    }
                }
                if oa == "rejected" && x.reason != y.reason {
                    *changed_metrics.entry("(reason)".into()).or_default() += 1;
                }
                if changed_metrics.values().sum::<usize>() + changed_parts.values().sum::<usize>() == before {
                    // Equal once parsed: the manifests' numbers differ below what JSON parsing
                    // resolves (the last digit of a float), which the result digest still sees.
                    *changed_metrics.entry("(a float's last digit)".into()).or_default() += 1;
                }
            }
        } else {
            same += 1;
            if aa != ab {
                recomputed_same += 1;
            }
        }
    }
    let outcomes = |s: Option<&StageData>| {
        s.map(|s| {
            let st = &s.status;
            json!({ "total": st.total, "ok": st.done.saturating_sub(st.rejected), "rejected": st.rejected, "failed": st.failed, "skipped": st.skipped, "pending": st.pending })
        })
    };
    let mut names = metric_names(b);
    for m in metric_names(a) {
        if !names.contains(&m) {
            names.push(m);
        }
    }
    let metrics: Vec<Value> =
        names.iter().map(|m| json!({ "name": m, "a": distribution(a, m), "b": distribution(b, m) })).collect();
    fn idx(s: Option<&StageData>) -> Option<&pipeline::run::StageIndex> {
        s.and_then(|s| s.index.as_ref())
    }
    let take = |v: &[&String]| v.iter().take(10).map(|s| s.to_string()).collect::<Vec<_>>();
    json!({
        "name": name,
        "in": if a.is_none() { "b" } else if b.is_none() { "a" } else { "both" },
        "kind": [a.map(|s| s.status.kind.clone()), b.map(|s| s.status.kind.clone())],
        "code_version": [idx(a).map(|i| i.code_version.clone()), idx(b).map(|i| i.code_version.clone())],
        "params_changed": match (idx(a), idx(b)) { (Some(x), Some(y)) => changed_params(&x.params, &y.params), _ => Vec::new() },
        "outcomes": [outcomes(a), outcomes(b)],
        "items": {
            "added": added.len(), "removed": removed.len(), "changed": changed.len(), "same": same, "recomputed_same": recomputed_same,
            "outcome_changes": outcome_changes,
            "same_outcome": same_outcome, "same_outcome": same_outcome, "same_outcome_changed_metrics": changed_metrics, "same_outcome_changed_parts": changed_parts,
            "examples": { "added": take(&added), "removed": take(&removed), "changed": take(&changed) },
        },
        "metrics": metrics,
    })
}

/// The comparison of run `a` with run `b`.
pub fn diff(a: &RunDir, b: &RunDir) -> Value {
    let mut names: Vec<String> = b.stages.iter().map(|s| s.status.name.clone()).collect();
    for s in &a.stages {
        if !names.contains(&s.status.name) {
            names.push(s.status.name.clone());
        }
    }
    let config = match (&a.config, &b.config) {
        (Some(x), Some(y)) => json!({
            "files": [x.file, y.file],
            "lines": line_diff(&x.source, &y.source).into_iter().map(|(c, l)| format!("{c} {l}")).collect::<Vec<_>>(),
            "overrides": [x.overrides, y.overrides],
        }),
        _ => json!({ "missing": [a.config.is_none(), b.config.is_none()] }),
    };
    json!({
        "a": a.root.display().to_string(), "b": b.root.display().to_string(),
        "config": config,
        "stages": names.iter().map(|n| stage_diff((a, b), a.stage(n), b.stage(n))).collect::<Vec<_>>(),
    })
}

fn num(v: &Value) -> String {
    match v.as_f64() {
        Some(x) if x.abs() >= 1000.0 || x.fract() == 0.0 => format!("{x:.0}"),
        Some(x) => {
            let s = format!("{x:.4}");
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        }
        None => "-".into(),
    }
}

/// The comparison as text.
pub fn to_text(d: &Value) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "A: {}\nB: {}\n", d["a"].as_str().unwrap_or(""), d["b"].as_str().unwrap_or(""));
    match d["config"]["lines"].as_array() {
        Some(lines) if lines.is_empty() => {
            let _ = writeln!(s, "config: same");
        }
        Some(lines) => {
            let _ = writeln!(
                s,
                "config ({} -> {}):",
                d["config"]["files"][0].as_str().unwrap_or("?"),
                d["config"]["files"][1].as_str().unwrap_or("?")
            );
            for l in lines {
                let _ = writeln!(s, "  {}", l.as_str().unwrap_or(""));
            }
        }
        None => {
            let _ = writeln!(s, "config: not recorded in both runs (no dataset card)");
        }
    }
    for st in d["stages"].as_array().into_iter().flatten() {
        let name = st["name"].as_str().unwrap_or("");
        match st["in"].as_str() {
            Some("a") => {
                let _ = writeln!(s, "\nstage {name}: only in A");
                continue;
            }
            Some("b") => {
                let _ = writeln!(s, "\nstage {name}: only in B");
                continue;
            }
            _ => {}
        }
        let cv = &st["code_version"];
        let it = &st["items"];
        let untouched = ["added", "removed", "changed"].iter().all(|k| it[*k] == 0)
            && cv[0] == cv[1]
            && st["params_changed"].as_array().is_none_or(|p| p.is_empty());
        if untouched {
            let _ = writeln!(s, "\nstage {name}: unchanged ({} items, same results)", it["same"]);
            continue;
        }
        let code = if cv[0] == cv[1] {
            format!("code v{}", cv[0].as_str().unwrap_or("?"))
        } else {
            format!("code v{} -> v{}", cv[0].as_str().unwrap_or("?"), cv[1].as_str().unwrap_or("?"))
        };
        let _ = writeln!(
            s,
            "\nstage {name} ({}, {code}): {} added, {} removed, {} changed, {} same",
            st["kind"][1].as_str().unwrap_or(""),
            it["added"],
            it["removed"],
            it["changed"],
            it["same"]
        );
        for p in st["params_changed"].as_array().into_iter().flatten() {
            let _ = writeln!(s, "  param {}", p.as_str().unwrap_or(""));
        }
        for (k, v) in it["outcome_changes"].as_object().into_iter().flatten() {
            let _ = writeln!(s, "  outcome {k}: {v}");
        }
        for (what, key) in [("metrics", "same_outcome_changed_metrics"), ("parts", "same_outcome_changed_parts")] {
            let list: Vec<String> =
                it[key].as_object().into_iter().flatten().map(|(k, v)| format!("{k} ({v})")).collect();
            if !list.is_empty() {
                let _ = writeln!(s, "  same outcome, other {what}: {}", list.join(", "));
            }
        }
        let (oa, ob) = (&st["outcomes"][0], &st["outcomes"][1]);
        let _ = writeln!(
            s,
            "  ok {} -> {}, rejected {} -> {}, failed {} -> {}",
            oa["ok"], ob["ok"], oa["rejected"], ob["rejected"], oa["failed"], ob["failed"]
        );
        let metrics: Vec<&Value> = st["metrics"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|m| m["a"]["n"].as_u64().unwrap_or(0) + m["b"]["n"].as_u64().unwrap_or(0) > 0)
            .collect();
        if !metrics.is_empty() {
            let _ = writeln!(s, "  {:<28} {:>22} {:>22} {:>22}", "metric (A -> B)", "mean", "p50", "p95");
            for m in metrics {
                let (a, b) = (&m["a"], &m["b"]);
                let cell = |k: &str| format!("{} -> {}", num(&a[k]), num(&b[k]));
                let _ = writeln!(
                    s,
                    "  {:<28} {:>22} {:>22} {:>22}",
                    m["name"].as_str().unwrap_or(""),
                    cell("mean"),
                    cell("p50"),
                    cell("p95")
                );
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_diff_keeps_order() {
        let d = line_diff("a\nb\nc\n", "a\nx\nc\nd\n");
        assert_eq!(d, vec![('+', "x".into()), ('-', "b".into()), ('+', "d".into())]);
        assert!(line_diff("a\nb", "a\nb").is_empty());
    }

    #[test]
    fn params_diff_names_nested_keys() {
        let a = json!({ "x": 1, "s": { "y": 2 } });
        let b = json!({ "x": 1, "s": { "y": 3 }, "z": true });
        assert_eq!(changed_params(&a, &b), vec!["s.y: 2 -> 3".to_string(), "z: - -> true".to_string()]);
    }
}
