//! Shared by the integration tests: the external tools `make test` provides, the small demo
//! world, and reading a folder's files (run_dir.rs: a run directory's indexes, store and audits,
//! for the root package's tests).
// Each test binary that includes this module uses a part of it.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The value of a tool variable (`MOGRAS_PYTHON`, `MOGRAS_GLTF_VALIDATOR`), or `None` with a
/// message saying what was skipped; with `MOGRAS_REQUIRE_TOOLS=1` a missing tool fails.
pub fn tool(var: &str, skipped: &str) -> Option<String> {
    match std::env::var(var) {
        Ok(v) if !v.is_empty() => Some(v),
        _ => {
            assert!(
                std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"),
                "{var} is not set but MOGRAS_REQUIRE_TOOLS=1"
            );
            eprintln!("skipped {skipped}: {var} is not set (run through `make test`)");
            None
        }
    }
}

/// Runs the Khronos glTF-Validator (`MOGRAS_GLTF_VALIDATOR`, tools/gltf/validate.mjs) on
/// `bytes`, written to a temporary `label.glb`; skipped with a message when the tool is not
/// set (failing under `MOGRAS_REQUIRE_TOOLS=1`).
pub fn khronos_validate(bytes: &[u8], label: &str) {
    let Some(script) = tool("MOGRAS_GLTF_VALIDATOR", &format!("Khronos validation of {label}")) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("mogras-gltf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("{label}.glb"));
    std::fs::write(&file, bytes).unwrap();
    let out = std::process::Command::new("node").arg(&script).arg(&file).output().expect("node runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator found errors in {label}:\n{report}");
    let _ = std::fs::remove_file(&file);
}

/// The small synthetic world of the end-to-end tests (2 scenes, 24 clips, 4 objects, seed 3)
/// written by the `mogras` binary `bin` into `dir/world`, and `configs/demo.toml` pointed at it
/// as `dir/pipeline.toml` (returned). For the root package's tests, whose manifest folder holds
/// `configs/`.
pub fn demo_world(bin: &str, dir: &Path) -> PathBuf {
    let w = dir.join("world");
    let w_str = w.to_str().unwrap();
    let args = ["synth", "--out", w_str, "--scenes", "2", "--clips", "24", "--objects", "4", "--seed", "3"];
    let o = std::process::Command::new(bin).args(args).output().unwrap();
    assert!(o.status.success(), "mogras synth: {}", String::from_utf8_lossy(&o.stderr));
    let demo = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap();
    let cfg = dir.join("pipeline.toml");
    std::fs::write(&cfg, demo.replace("../data/synth", w_str)).unwrap();
    cfg
}

/// Every file under `dir`, by path relative to it.
pub fn files_under(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())).flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(p.strip_prefix(root).unwrap().display().to_string(), std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}
