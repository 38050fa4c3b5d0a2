//! Faults, through the `mogras` binary: a demo run killed with SIGKILL part-way and resumed, a
//! run directory moved and rerun, and one copied (new inodes and mtimes) and rerun all give the
//! clean run's bytes: every file of the dataset and every audit table. The audit tables are
//! compared byte for byte after re-encoding them without the two columns that describe a run
//! rather than a result: `wall_ms` (a measured time) and `executed` (whether this run or an
//! earlier one executed the task). Two processes writing one store, and shards killed while
//! another shard writes, leave no corrupt entry and the same results.

mod support;
use support::files_under;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_mogras")
}

fn mogras(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().expect("runs mogras")
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    o
}

fn tmp(name: &str) -> PathBuf {
    support::scratch(&format!("faults-{name}"))
}

fn run(cfg: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"];
    args.extend_from_slice(extra);
    ok(mogras(&args))
}

fn spawn_run(cfg: &Path, out: &Path, extra: &[&str]) -> std::process::Child {
    Command::new(bin())
        .args(["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn kill(child: &mut std::process::Child) {
    unsafe {
        libc::kill(child.id() as i32, libc::SIGKILL);
    }
    let _ = child.wait();
}

fn status(out: &Path) -> Vec<serde_json::Value> {
    let o = ok(mogras(&["status", out.to_str().unwrap(), "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["stages"].as_array().unwrap().clone()
}

fn total(st: &[serde_json::Value], field: &str) -> u64 {
    st.iter().map(|s| s[field].as_u64().unwrap()).sum()
}

/// The audit tables of the last unsharded run, re-encoded without `wall_ms` and `executed`.
fn audit_tables(out: &Path) -> BTreeMap<String, Vec<u8>> {
    files_under(&out.join("audit"))
        .into_iter()
        .filter(|(name, _)| !name.contains(".shard-") && !name.contains(".step-"))
        .map(|(name, bytes)| {
            let b = pipeline::table::parquet_without_columns(&bytes, &["wall_ms", "executed"], &name)
                .unwrap_or_else(|e| panic!("{}: {e}", out.join("audit").join(&name).display()));
            (name, b)
        })
        .collect()
}

/// (stage, item) → outcome, result digest and part digests, from the run's index files.
fn results(out: &Path) -> BTreeMap<(String, String), String> {
    let mut m = BTreeMap::new();
    for (name, bytes) in files_under(&out.join("index")) {
        if name.contains(".shard-") || name.contains(".step-") {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        for it in v["items"].as_array().unwrap() {
            m.insert(
                (v["stage"].as_str().unwrap().to_string(), it["item"].as_str().unwrap().to_string()),
                format!("{} {} {}", it["outcome"], it["result"], it["parts"]),
            );
        }
    }
    m
}

fn assert_same_files(want: &BTreeMap<String, Vec<u8>>, got: &BTreeMap<String, Vec<u8>>, what: &str) {
    let wk: Vec<_> = want.keys().collect();
    let gk: Vec<_> = got.keys().collect();
    assert_eq!(wk, gk, "{what}: different files");
    let differ: Vec<_> = want.iter().filter(|(k, v)| got[*k] != **v).map(|(k, _)| k.clone()).collect();
    assert!(differ.is_empty(), "{what}: these files differ from the clean run's: {differ:?}");
}

/// The whole comparison with the clean run: dataset files, audit tables, every item's result.
fn assert_same_run(clean: &Path, other: &Path, what: &str) {
    assert_same_files(&files_under(&clean.join("dataset")), &files_under(&other.join("dataset")), what);
    assert_same_files(&audit_tables(clean), &audit_tables(other), &format!("{what} (audit tables)"));
    assert_eq!(results(clean), results(other), "{what}: item results differ");
}

/// Every file in the store hashes to its name and every manifest parses.
fn assert_store_consistent(out: &Path) {
    for (name, bytes) in files_under(&out.join("store")) {
        let digest = name.rsplit('/').next().unwrap();
        assert_eq!(blake3::hash(&bytes).to_hex().to_string(), digest, "partial or corrupt artifact {name}");
    }
    for (name, bytes) in files_under(&out.join("actions")) {
        assert!(serde_json::from_slice::<serde_json::Value>(&bytes).is_ok(), "partial manifest {name}");
    }
}

/// Files under `dir` (recursively; 0 when it does not exist yet).
fn count_files(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries.flatten().map(|e| if e.path().is_dir() { count_files(&e.path()) } else { 1 }).sum()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn killed_resumed_moved_and_copied_demo_runs_are_byte_identical() {
    let d = tmp("demo");
    let cfg = support::demo_world(bin(), &d);
    let clean = d.join("clean");
    let t = Instant::now();
    run(&cfg, &clean, &["--jobs", "2"]);
    let full = t.elapsed();
    let st = status(&clean);
    assert_eq!(total(&st, "failed") + total(&st, "pending") + total(&st, "skipped"), 0, "{st:?}");

    // Killed twice part-way (once a third and once two thirds of the clean run's tasks have
    // their manifests: by progress, not by time, since the machine's load changes between
    // runs), then resumed.
    let killed = d.join("killed");
    let tasks = count_files(&clean.join("actions"));
    for frac in [0.33, 0.66] {
        let mut child = spawn_run(&cfg, &killed, &["--jobs", "2"]);
        let want = (tasks as f64 * frac) as usize;
        let deadline = Instant::now() + full * 4 + Duration::from_secs(60);
        while count_files(&killed.join("actions")) < want && Instant::now() < deadline {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        kill(&mut child);
        assert_store_consistent(&killed);
    }
    run(&cfg, &killed, &["--jobs", "2"]);
    let st = status(&killed);
    assert!(
        total(&st, "executed_last_run") > 0 && total(&st, "cached_last_run") > 0,
        "the kills landed part-way (the resumed run found work done and work left): {st:?}"
    );
    assert_store_consistent(&killed);
    assert_same_run(&clean, &killed, "killed and resumed");

    // Moved, then rerun: nothing recomputed, the same bytes.
    let moved = d.join("moved");
    std::fs::rename(&killed, &moved).unwrap();
    run(&cfg, &moved, &["--jobs", "2"]);
    assert_eq!(total(&status(&moved), "executed_last_run"), 0, "a moved run directory recomputes nothing");
    assert_same_run(&clean, &moved, "moved and rerun");

    // Copied (new inodes and mtimes), then rerun: the same.
    let copied = d.join("copied");
    copy_dir(&clean, &copied);
    run(&cfg, &copied, &["--jobs", "1"]);
    assert_eq!(total(&status(&copied), "executed_last_run"), 0, "a copied run directory recomputes nothing");
    assert_same_run(&clean, &copied, "copied and rerun");
    // The copy carries the clean run's manifests, so even the measured times come back exactly.
    for (name, bytes) in files_under(&clean.join("audit")) {
        let strip = |b: &[u8]| pipeline::table::parquet_without_columns(b, &["executed"], &name).unwrap();
        let copy = std::fs::read(copied.join("audit").join(&name)).unwrap();
        assert_eq!(strip(&bytes), strip(&copy), "audit/{name}: wall_ms of the copy differs from the clean run's");
    }
    let _ = std::fs::remove_dir_all(&d);
}

const TOY: &str = r#"
seed = 3
[stages.numbers]
uses = "toy_source"
count = 1200
[stages.children]
uses = "toy_fanout"
inputs = ["numbers"]
children = 2
[stages.scaled]
uses = "toy_map"
inputs = ["children"]
factor = 5
reject_every = 17
[stages.total]
uses = "toy_reduce"
inputs = ["scaled"]
publish = "summary"
"#;

#[test]
fn two_processes_writing_the_same_keys_into_one_store() {
    let d = tmp("concurrent");
    let cfg = d.join("c.toml");
    std::fs::write(&cfg, TOY).unwrap();
    let reference = d.join("reference");
    run(&cfg, &reference, &["--jobs", "1"]);
    let out = d.join("shared");
    for round in 0..2 {
        let mut a = spawn_run(&cfg, &out, &["--jobs", "1"]);
        let mut b = spawn_run(&cfg, &out, &["--jobs", "1"]);
        assert!(a.wait().unwrap().success(), "round {round}: first writer failed");
        assert!(b.wait().unwrap().success(), "round {round}: second writer failed");
        assert_store_consistent(&out);
        assert_eq!(results(&out), results(&reference), "round {round}: two writers differ from one");
        assert_eq!(
            std::fs::read(out.join("summary/values.parquet")).unwrap(),
            std::fs::read(reference.join("summary/values.parquet")).unwrap()
        );
        let left: Vec<_> = std::fs::read_dir(out.join("tmp")).unwrap().flatten().map(|e| e.path()).collect();
        assert!(left.is_empty(), "temporary files left behind: {left:?}");
    }
    run(&cfg, &out, &[]);
    assert_eq!(total(&status(&out), "executed_last_run"), 0);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn shards_killed_mid_write_leave_no_corrupt_entry() {
    let d = tmp("shards");
    let cfg = d.join("c.toml");
    std::fs::write(&cfg, TOY).unwrap();
    let reference = d.join("reference");
    let t = Instant::now();
    run(&cfg, &reference, &["--jobs", "2"]);
    let span_ms = (t.elapsed().as_millis() as u64).max(200);
    let out = d.join("out");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
    // Shard 1 writes throughout while shard 0 is killed again and again at random moments.
    let mut other = spawn_run(&cfg, &out, &["--shard", "1/2", "--jobs", "1"]);
    for _ in 0..8 {
        let mut child = spawn_run(&cfg, &out, &["--shard", "0/2", "--jobs", "1"]);
        std::thread::sleep(Duration::from_millis(rng.random_range(10..span_ms / 3 + 30)));
        kill(&mut child);
        assert_store_consistent(&out);
    }
    assert!(other.wait().unwrap().success());
    run(&cfg, &out, &["--shard", "0/2", "--jobs", "2"]);
    run(&cfg, &out, &["--jobs", "2"]);
    assert_store_consistent(&out);
    let st = status(&out);
    assert_eq!(
        st.iter().filter(|s| s["name"] != "total").map(|s| s["executed_last_run"].as_u64().unwrap()).sum::<u64>(),
        0,
        "the shards did every per-item task: {st:?}"
    );
    assert_eq!(results(&out), results(&reference), "killed shards then assembly differ from one process");
    let _ = std::fs::remove_dir_all(&d);
}
