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

/// A fresh, empty folder `name` for this test process: `<temp>/mogras-tests-<pid>/<name>`.
/// The shared worlds live for the whole process (statics are not dropped), so nothing removes
/// them at its end; instead the first call of each process removes the folders of processes
/// that have ended (on Linux, where `/proc` tells), so a run leaves at most its own behind
/// instead of the demo worlds of every earlier run (about 1 GB each).
pub fn scratch(name: &str) -> PathBuf {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    let temp = std::env::temp_dir();
    SWEPT.call_once(|| sweep_ended(&temp));
    let d = temp.join(format!("mogras-tests-{}", std::process::id())).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("creating {}: {e}", d.display()));
    d
}

/// Removes `temp/mogras-tests-<pid>` for every `pid` that is no longer running.
fn sweep_ended(temp: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(temp) else { return };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.strip_prefix("mogras-tests-")) else { continue };
        if pid.parse::<u32>().is_ok() && !Path::new("/proc").join(pid).exists() {
            let _ = std::fs::remove_dir_all(e.path());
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
    let dir = scratch(&format!("gltf-{label}"));
    let file = dir.join(format!("{label}.glb"));
    std::fs::write(&file, bytes).unwrap();
    let out = std::process::Command::new("node").arg(&script).arg(&file).output().expect("node runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator found errors in {label}:\n{report}");
    let _ = std::fs::remove_dir_all(&dir);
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
