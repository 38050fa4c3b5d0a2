//! The invariants of ARCHITECTURE.md that a test can check:
//! - crate edges: the engine depends on no workspace crate; no stage crate depends (normal, dev
//!   or build) on another stage crate; the libraries depend on no stage crate, and the
//!   numeric libraries not on the engine either;
//! - every crate under `stages/` is either a library (listed below) or a stage crate that
//!   registers its stage kinds, and no library implements a stage;
//! - no import circle between the modules of a crate;
//! - stage crates do no file, environment or store I/O of their own.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The crates under `stages/` that hold no stage kind, and whether they may use the engine.
const LIBRARIES: [(&str, bool); 6] = [
    ("mogras-geom", false),
    ("mogras-body", false),
    ("mogras-decimate", false),
    ("mogras-synth", false),
    ("mogras-onnxrt", false),
    // The vocabulary crate: its records are engine tables, its caches read task inputs.
    ("mogras-items", true),
];

struct Crate {
    name: String,
    dir: PathBuf,
    deps: Vec<String>,
}

fn workspace() -> Vec<Crate> {
    let out = std::process::Command::new(env!("CARGO"))
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON");
    let members: BTreeSet<&str> =
        meta["workspace_members"].as_array().unwrap().iter().filter_map(|m| m.as_str()).collect();
    meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| members.contains(p["id"].as_str().unwrap_or_default()))
        .map(|p| Crate {
            name: p["name"].as_str().unwrap().to_string(),
            dir: Path::new(p["manifest_path"].as_str().unwrap()).parent().unwrap().to_path_buf(),
            deps: p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["path"].is_string())
                .map(|d| d["name"].as_str().unwrap().to_string())
                .collect(),
        })
        .collect()
}

fn is_stage_dir(c: &Crate) -> bool {
    c.dir.parent().and_then(|p| p.file_name()).is_some_and(|n| n == "stages")
}

fn library(name: &str) -> Option<bool> {
    LIBRARIES.iter().find(|(n, _)| *n == name).map(|(_, engine)| *engine)
}

/// The crate-edge rules over a workspace, as messages (empty: all hold).
fn edge_violations(crates: &[Crate]) -> Vec<String> {
    let stage_crates: BTreeSet<&str> =
        crates.iter().filter(|c| is_stage_dir(c) && library(&c.name).is_none()).map(|c| c.name.as_str()).collect();
    let mut bad = Vec::new();
    for c in crates {
        let workspace_deps: Vec<&String> = c.deps.iter().filter(|d| crates.iter().any(|o| &o.name == *d)).collect();
        if c.name == "mogras-pipeline" && !workspace_deps.is_empty() {
            bad.push(format!("the engine depends on {workspace_deps:?}"));
        }
        for d in &workspace_deps {
            if stage_crates.contains(c.name.as_str()) && stage_crates.contains(d.as_str()) {
                bad.push(format!("stage crate {} depends on stage crate {d}", c.name));
            }
            if let Some(may_use_engine) = library(&c.name) {
                if stage_crates.contains(d.as_str()) {
                    bad.push(format!("library {} depends on stage crate {d}", c.name));
                }
                if !may_use_engine && d.as_str() == "mogras-pipeline" {
                    bad.push(format!("library {} depends on the engine", c.name));
                }
            }
        }
    }
    bad
}

#[test]
fn no_stage_crate_depends_on_another() {
    let crates = workspace();
    assert!(crates.len() >= 10, "cargo metadata lists the workspace");
    let bad = edge_violations(&crates);
    assert!(bad.is_empty(), "crate edges that ARCHITECTURE.md forbids:\n{}", bad.join("\n"));
}

#[test]
fn the_edge_rules_catch_a_forbidden_edge() {
    let mk = |name: &str, dir: &str, deps: &[&str]| Crate {
        name: name.into(),
        dir: PathBuf::from(dir),
        deps: deps.iter().map(|d| d.to_string()).collect(),
    };
    let crates = vec![
        mk("mogras-pipeline", "/w/pipeline", &[]),
        mk("mogras-items", "/w/stages/items", &["mogras-pipeline"]),
        mk("mogras-geom", "/w/stages/geom", &["mogras-pipeline"]),
        mk("mogras-grasp", "/w/stages/grasp", &["mogras-items", "mogras-infill"]),
        mk("mogras-infill", "/w/stages/infill", &["mogras-items"]),
    ];
    let bad = edge_violations(&crates);
    assert_eq!(bad.len(), 2, "{bad:?}");
    assert!(bad[0].contains("library mogras-geom depends on the engine"), "{bad:?}");
    assert!(bad[1].contains("stage crate mogras-grasp depends on stage crate mogras-infill"), "{bad:?}");
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else { return out };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(rust_files(&p));
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// A source file without its comments and without its test module (by convention the last
/// item of a file, after `#[cfg(test)]`).
fn code_of(text: &str) -> String {
    let body = match text.find("#[cfg(test)]") {
        Some(i) => &text[..i],
        None => text,
    };
    body.lines().map(|l| l.find("//").map_or(l, |i| &l[..i])).collect::<Vec<_>>().join("\n")
}

#[test]
fn stage_crates_register_kinds_and_libraries_hold_none() {
    for c in workspace().iter().filter(|c| is_stage_dir(c)) {
        let code: String =
            rust_files(&c.dir.join("src")).iter().map(|f| code_of(&std::fs::read_to_string(f).unwrap())).collect();
        let implements = code.contains("impl Stage for") || code.contains("impl pipeline::Stage for");
        match library(&c.name) {
            Some(_) => assert!(!implements, "library {} implements a stage kind", c.name),
            None => {
                assert!(implements, "{} is under stages/ but is neither a listed library nor a stage crate", c.name);
                let lib = std::fs::read_to_string(c.dir.join("src/lib.rs")).unwrap();
                let exports = lib.contains("pub fn register(")
                    || lib.lines().any(|l| l.starts_with("pub use ") && l.contains("register"));
                assert!(exports, "stage crate {} exports no `register` from its lib.rs", c.name);
            }
        }
    }
}

/// The module path of a source file (`src/run/exec.rs` → `run::exec`; `lib.rs`, `main.rs` and
/// `mod.rs` name their folder).
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap();
    let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string()).collect();
    if matches!(parts.last().map(String::as_str), Some("lib" | "main" | "mod")) {
        parts.pop();
    }
    parts
}

/// The module edges of one crate: `from → to` for every `crate::` or `super::` path in `from`'s
/// code that names a module `to` other than `from` itself, its ancestors (the root and the
/// `mod.rs` files assemble their children and hold what they share) and its descendants.
fn module_edges(files: &[(Vec<String>, String)]) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let modules: BTreeSet<Vec<String>> = files.iter().map(|(m, _)| m.clone()).collect();
    let mut edges: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for (from, text) in files {
        let code = code_of(text);
        let mut targets = Vec::new();
        for (prefix, base) in [("crate::", Vec::new()), ("super::", from[..from.len().saturating_sub(1)].to_vec())] {
            for (i, _) in code.match_indices(prefix) {
                if i > 0 && code[..i].ends_with(|c: char| c.is_alphanumeric() || c == '_') {
                    continue;
                }
                let rest = &code[i + prefix.len()..];
                // `crate::{a, b::c}` names several paths.
                let paths: Vec<String> = if let Some(inner) = rest.strip_prefix('{') {
                    let inner = &inner[..inner.find('}').unwrap_or(inner.len())];
                    inner.split(',').map(|s| s.trim().to_string()).collect()
                } else {
                    vec![rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':').collect()]
                };
                for p in paths {
                    let mut path = base.clone();
                    for seg in p.split("::").filter(|s| !s.is_empty()) {
                        path.push(seg.to_string());
                        if !modules.contains(&path) {
                            path.pop();
                            break;
                        }
                    }
                    targets.push(path);
                }
            }
        }
        for to in targets {
            let related = to.starts_with(from) || from.starts_with(&to);
            if !related {
                edges.entry(from.clone()).or_default().insert(to);
            }
        }
    }
    edges
}

/// A cycle in the edges, if there is one.
fn find_cycle(edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Option<Vec<Vec<String>>> {
    fn visit(
        n: &Vec<String>,
        edges: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<Vec<String>>> {
        state.insert(n.clone(), 1);
        stack.push(n.clone());
        for m in edges.get(n).into_iter().flatten() {
            match state.get(m) {
                Some(1) => {
                    let start = stack.iter().position(|s| s == m).unwrap();
                    let mut cycle = stack[start..].to_vec();
                    cycle.push(m.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(m, edges, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(n.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in edges.keys() {
        if !state.contains_key(n) {
            if let Some(c) = visit(n, edges, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn no_import_circle_between_modules() {
    let mut circles = Vec::new();
    for c in workspace() {
        let src = c.dir.join("src");
        let files: Vec<(Vec<String>, String)> = rust_files(&src)
            .into_iter()
            .filter(|f| !f.starts_with(src.join("bin")))
            .map(|f| (module_of(&src, &f), std::fs::read_to_string(&f).unwrap()))
            .collect();
        if let Some(cycle) = find_cycle(&module_edges(&files)) {
            let names: Vec<String> = cycle.iter().map(|m| m.join("::")).collect();
            circles.push(format!("{}: {}", c.name, names.join(" → ")));
        }
    }
    assert!(circles.is_empty(), "import circles:\n{}", circles.join("\n"));
}

#[test]
fn the_circle_check_finds_a_circle() {
    let f = |m: &str, text: &str| (m.split("::").map(String::from).collect::<Vec<_>>(), text.to_string());
    let files = vec![
        f("solve", "use crate::synth::World;\n"),
        f("synth", "use crate::{hand::HandPose, solve::Problem};\n// crate::world in a comment is no edge\n"),
        f("hand", ""),
        f("world", "fn a() { crate::hand::x() }\n#[cfg(test)]\nmod tests { use crate::solve; }\n"),
    ];
    let cycle = find_cycle(&module_edges(&files)).expect("solve and synth use each other");
    assert_eq!(cycle.len(), 3, "{cycle:?}");
    let acyclic = vec![files[1].clone(), files[2].clone(), files[3].clone(), f("solve", "use crate::world::World;\n")];
    assert_eq!(find_cycle(&module_edges(&acyclic)), None);
}

/// Calls that would read or write files, the environment or the engine's store.
const IO: [&str; 8] =
    ["std::fs", "fs::read", "fs::write", "File::open", "File::create", "read_dir", "std::env::var", "pipeline::store"];

#[test]
fn stage_crates_do_no_io_of_their_own() {
    let mut found = Vec::new();
    for c in workspace().iter().filter(|c| is_stage_dir(c) && (library(&c.name).is_none() || c.name == "mogras-items"))
    {
        for f in rust_files(&c.dir.join("src")) {
            let code = code_of(&std::fs::read_to_string(&f).unwrap());
            for pat in IO.iter().filter(|p| code.contains(*p)) {
                found.push(format!("{}: {pat}", f.display()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "stage code doing I/O (everything arrives from the engine as bytes):\n{}",
        found.join("\n")
    );
}
