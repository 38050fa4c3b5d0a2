//! Whole-engine behaviour through the `mogras` binary, on the test stages.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use rand::{Rng, SeedableRng};

mod support;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_mogras")
}

fn tmp(name: &str) -> PathBuf {
    support::scratch(&format!("engine-{name}"))
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn mogras(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().expect("runs mogras")
}

fn run_ok(config: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["run", config.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"];
    args.extend_from_slice(extra);
    let o = mogras(&args);
    assert!(
        o.status.success(),
        "mogras run failed: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn status(out: &Path) -> BTreeMap<String, serde_json::Value> {
    let o = mogras(&["status", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    v["stages"].as_array().unwrap().iter().map(|s| (s["name"].as_str().unwrap().to_string(), s.clone())).collect()
}

fn executed(out: &Path) -> BTreeMap<String, u64> {
    status(out).into_iter().map(|(k, v)| (k, v["executed_last_run"].as_u64().unwrap())).collect()
}

/// (stage, item) → result digest and part digests, from the run's index files.
fn digests(out: &Path, stages: &[&str]) -> BTreeMap<(String, String), String> {
    let mut m = BTreeMap::new();
    for s in stages {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("index").join(format!("{s}.json"))).unwrap()).unwrap();
        for it in v["items"].as_array().unwrap() {
            let parts = it["parts"].to_string();
            m.insert(
                (s.to_string(), it["item"].as_str().unwrap().to_string()),
                format!("{} {} {parts}", it["outcome"], it["result"]),
            );
        }
    }
    m
}

/// Every file in the store must hash to its name: nothing partial is ever visible.
fn assert_store_consistent(out: &Path) {
    let store = out.join("store");
    let Ok(dirs) = std::fs::read_dir(&store) else { return };
    for d in dirs.flatten() {
        for f in std::fs::read_dir(d.path()).unwrap().flatten() {
            let name = f.file_name().to_string_lossy().to_string();
            let bytes = std::fs::read(f.path()).unwrap();
            assert_eq!(
                blake3::hash(&bytes).to_hex().to_string(),
                name,
                "partial or corrupt file visible in the store: {}",
                f.path().display()
            );
        }
    }
    // Every manifest parses.
    let actions = out.join("actions");
    if let Ok(dirs) = std::fs::read_dir(&actions) {
        for d in dirs.flatten() {
            for f in std::fs::read_dir(d.path()).unwrap().flatten() {
                let b = std::fs::read(f.path()).unwrap();
                assert!(
                    serde_json::from_slice::<serde_json::Value>(&b).is_ok(),
                    "partial manifest {}",
                    f.path().display()
                );
            }
        }
    }
}

const PIPELINE: &str = r#"
seed = 11
[stages.numbers]
uses = "toy_source"
count = 300
[stages.children]
uses = "toy_fanout"
inputs = ["numbers"]
children = 3
[stages.scaled]
uses = "toy_map"
inputs = ["children"]
factor = 3
reject_every = 31
[stages.groups]
uses = "toy_group"
inputs = ["scaled"]
groups = 7
[stages.total]
uses = "toy_reduce"
inputs = ["scaled"]
publish = "summary"
"#;
const STAGES: &[&str] = &["numbers", "children", "scaled", "groups", "total"];

fn config_error(name: &str, text: &str, expect: &[&str]) {
    let d = tmp(name);
    let cfg = write(&d, "bad.toml", text);
    let out = d.join("out");
    let o = mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "config error must exit 2");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    for e in expect {
        assert!(err.contains(e), "message should contain `{e}`:\n{err}");
    }
    assert!(!out.exists(), "nothing may be written for an invalid config");
    // validate says the same.
    let v = mogras(&["validate", cfg.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(2));
}

#[test]
fn config_errors_name_the_place() {
    config_error(
        "cycle",
        "[stages.a]\nuses = \"toy_map\"\ninputs = [\"b\"]\n[stages.b]\nuses = \"toy_map\"\ninputs = [\"a\"]\n",
        &["bad.toml:4:1", "cycle", "b -> a -> b"],
    );
    config_error(
        "unknown-kind",
        "[stages.a]\nuses = \"toy_sauce\"\n",
        &["bad.toml:2:8", "stages.a.uses", "unknown stage kind `toy_sauce`", "toy_source"],
    );
    config_error(
        "unknown-key",
        "[stages.a]\nuses = \"toy_source\"\ncuont = 3\n",
        &["bad.toml:3:9", "stages.a", "unknown field `cuont`", "count"],
    );
    config_error(
        "wrong-type",
        "[stages.a]\nuses = \"toy_source\"\ncount = \"many\"\n",
        &["bad.toml:3:9", "stages.a.count", "invalid type: string \"many\""],
    );
    config_error(
        "missing-input",
        "[stages.a]\nuses = \"toy_source\"\n[stages.b]\nuses = \"toy_map\"\n",
        &["bad.toml:3:", "stages.b.inputs", "missing input slot `values`"],
    );
    config_error(
        "unknown-upstream",
        "[stages.b]\nuses = \"toy_map\"\ninputs = [\"nope\"]\n",
        &["bad.toml:3:10", "no stage named `nope`"],
    );
    config_error(
        "duplicate",
        "[stages.a]\nuses = \"toy_source\"\n[stages.a]\nuses = \"toy_source\"\n",
        &["bad.toml:3:"],
    );
    config_error("top-level", "seed = 1\nsed = 2\n[stages.a]\nuses = \"toy_source\"\n", &["bad.toml:2:1", "sed"]);
    // A --set override naming a stage that does not exist.
    let d = tmp("set");
    let cfg = write(&d, "c.toml", PIPELINE);
    let o = mogras(&["validate", cfg.to_str().unwrap(), "--set", "stages.nope.factor=2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--set stages.nope.factor=2"));
}

#[test]
fn determinism_across_jobs_and_shards() {
    let d = tmp("det");
    let cfg = write(&d, "c.toml", PIPELINE);
    let mut reference = None;
    for jobs in ["1", "2", "8"] {
        let out = d.join(format!("jobs{jobs}"));
        run_ok(&cfg, &out, &["--jobs", jobs]);
        let dg = digests(&out, STAGES);
        assert!(dg.len() > 2000);
        match &reference {
            None => reference = Some(dg),
            Some(r) => assert_eq!(r, &dg, "--jobs {jobs} differs from --jobs 1"),
        }
        let summary = std::fs::read(out.join("summary/values.parquet")).unwrap();
        let first = std::fs::read(d.join("jobs1/summary/values.parquet")).unwrap();
        assert_eq!(summary, first, "published Parquet bytes differ for --jobs {jobs}");
    }
    // Three shards into one directory, then an assembling run.
    let out = d.join("sharded");
    let mut executed_by_shard = Vec::new();
    for s in ["0/3", "1/3", "2/3"] {
        let o =
            mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--shard", s, "--jobs", "2"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let f = out.join(format!("status.shard-{}-of-3.json", &s[..1]));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(f).unwrap()).unwrap();
        let n = v["stages"][0]["executed_last_run"].as_u64().unwrap();
        executed_by_shard.push(n);
    }
    assert_eq!(executed_by_shard.iter().sum::<u64>(), 300, "each source item runs in exactly one shard");
    assert!(executed_by_shard.iter().all(|&n| n > 50), "shards share the work: {executed_by_shard:?}");
    run_ok(&cfg, &out, &[]);
    let ex = executed(&out);
    assert_eq!(ex["numbers"] + ex["children"] + ex["scaled"], 0, "the shards did all per-item work: {ex:?}");
    assert_eq!(&digests(&out, STAGES), reference.as_ref().unwrap(), "sharded run differs");
}

#[test]
fn incremental_reruns_and_early_cutoff() {
    let d = tmp("inc");
    let cfg = write(&d, "c.toml", PIPELINE);
    let out = d.join("out");
    run_ok(&cfg, &out, &[]);
    let ex = executed(&out);
    assert_eq!(ex["numbers"], 300);
    assert_eq!(ex["children"], 900);
    // No-op re-run.
    run_ok(&cfg, &out, &[]);
    assert!(executed(&out).values().all(|&n| n == 0));
    // One param: that stage and everything whose inputs changed.
    run_ok(&cfg, &out, &["--set", "stages.scaled.factor=4"]);
    let ex = executed(&out);
    assert_eq!((ex["numbers"], ex["children"], ex["scaled"], ex["groups"], ex["total"]), (0, 0, 900, 7, 1), "{ex:?}");
    // A param change that yields identical bytes: downstream stays cached.
    run_ok(&cfg, &out, &["--set", "stages.scaled.factor=4", "--set", "stages.scaled.fail_every=1000000007"]);
    let ex = executed(&out);
    assert_eq!((ex["scaled"], ex["groups"], ex["total"]), (900, 0, 0), "early cut-off: {ex:?}");
    // plan explains why.
    let o =
        mogras(&["plan", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--set", "stages.children.children=4"]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("params changed (children: 3 -> 4)"), "{text}");
    assert!(text.contains("stage scaled (toy_map)"), "{text}");
    // A moved run directory resumes with zero recomputation.
    let moved = d.join("moved");
    std::fs::rename(&out, &moved).unwrap();
    run_ok(&cfg, &moved, &["--set", "stages.scaled.factor=4", "--set", "stages.scaled.fail_every=1000000007"]);
    assert!(executed(&moved).values().all(|&n| n == 0), "{:?}", executed(&moved));
    // A changed dataset file reruns its dependants.
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("salt.txt"), "abc").unwrap();
    let cfg2 = write(
        &d,
        "c2.toml",
        &PIPELINE
            .replace("seed = 11", "seed = 11\n[inputs]\nd = \"data\"")
            .replace("count = 300", "count = 300\nsalt_file = \"d:salt.txt\""),
    );
    let out2 = d.join("out2");
    run_ok(&cfg2, &out2, &[]);
    run_ok(&cfg2, &out2, &[]);
    assert_eq!(executed(&out2)["numbers"], 0);
    std::fs::write(data.join("salt.txt"), "abcd").unwrap();
    let o = mogras(&["plan", cfg2.to_str().unwrap(), "--out", out2.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("input changed"), "{}", String::from_utf8_lossy(&o.stdout));
    run_ok(&cfg2, &out2, &[]);
    assert_eq!(executed(&out2)["numbers"], 300);
}

#[test]
fn corruption_is_detected_recomputed_and_reported() {
    let d = tmp("corrupt");
    let cfg = write(&d, "c.toml", PIPELINE);
    let out = d.join("out");
    run_ok(&cfg, &out, &[]);
    let before = digests(&out, STAGES);
    let idx: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("index/numbers.json")).unwrap()).unwrap();
    let flip = |digest: &str| {
        let p = out.join("store").join(&digest[..2]).join(digest);
        let mut b = std::fs::read(&p).unwrap();
        let n = b.len() / 2;
        b[n] ^= 0x40;
        std::fs::write(&p, b).unwrap();
    };
    // (1) --verify finds a flipped byte in a cached artifact.
    let d0 = idx["items"][5]["parts"]["values.parquet"].as_str().unwrap().to_string();
    flip(&d0);
    run_ok(&cfg, &out, &["--verify"]);
    let st = mogras(&["status", out.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    let repairs = v["repairs"].as_array().unwrap();
    assert_eq!(repairs.len(), 1, "{repairs:?}");
    assert!(repairs[0].as_str().unwrap().contains("n00005"), "{repairs:?}");
    assert_eq!(executed(&out)["numbers"], 1);
    assert_eq!(executed(&out)["children"], 0, "identical bytes: downstream stays cached");
    assert_eq!(digests(&out, STAGES), before);
    assert_store_consistent(&out);
    // (2) A flipped byte read by a task that must run is detected on read and never used.
    let d1 = idx["items"][9]["parts"]["values.parquet"].as_str().unwrap().to_string();
    flip(&d1);
    run_ok(&cfg, &out, &["--set", "stages.children.children=4"]);
    let st = mogras(&["status", out.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    let repairs = v["repairs"].as_array().unwrap();
    assert!(repairs.iter().any(|r| r.as_str().unwrap().contains("n00009")), "{repairs:?}");
    assert_store_consistent(&out);
    // Back to the original params: everything cached and equal.
    run_ok(&cfg, &out, &[]);
    assert_eq!(digests(&out, STAGES), before);
}

#[test]
fn failures_are_recorded_and_dependants_skipped() {
    let d = tmp("fail");
    let cfg = write(&d, "c.toml", &PIPELINE.replace("reject_every = 31", "reject_every = 31\nfail_every = 50"));
    let out = d.join("out");
    let o = mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q"]);
    assert_eq!(o.status.code(), Some(1), "a failed task gives exit 1");
    let st = status(&out);
    let failed = st["scaled"]["failed"].as_u64().unwrap();
    assert!(failed > 0);
    assert_eq!(st["scaled"]["done"].as_u64().unwrap() + failed, 900);
    assert!(st["groups"]["note"].as_str().unwrap().contains("failed"), "{:?}", st["groups"]);
    let v: serde_json::Value =
        serde_json::from_slice(&mogras(&["status", out.to_str().unwrap(), "--json"]).stdout).unwrap();
    let f = &v["failures"][0];
    assert_eq!(f["stage"], "scaled");
    assert!(f["error"][0].as_str().unwrap().contains("fail_every = 50"), "{f}");
    // Failed tasks are not cached: fixing the param runs exactly them.
    run_ok(&cfg, &out, &["--set", "stages.scaled.fail_every=1000000007"]);
    // --fail-fast stops early.
    let out2 = d.join("out2");
    let o =
        mogras(&["run", cfg.to_str().unwrap(), "--out", out2.to_str().unwrap(), "-q", "--fail-fast", "--jobs", "1"]);
    assert_eq!(o.status.code(), Some(1));
    let st = status(&out2);
    assert_eq!(st["scaled"]["failed"].as_u64().unwrap(), 1, "{:?}", st["scaled"]);
    assert!(st["scaled"]["pending"].as_u64().unwrap() > 0);
}

#[test]
fn retries_cover_io_errors() {
    let d = tmp("retries");
    let cfg = write(&d, "c.toml", &PIPELINE.replace("reject_every = 31", "reject_every = 31\nio_error_first = true"));
    let o = mogras(&["run", cfg.to_str().unwrap(), "--out", d.join("no-retry").to_str().unwrap(), "-q"]);
    assert_eq!(o.status.code(), Some(1), "without retries the I/O errors fail their tasks");
    assert_eq!(status(&d.join("no-retry"))["scaled"]["failed"].as_u64().unwrap(), 900);
    run_ok(&cfg, &d.join("retry"), &["--retries", "1"]);
    let st = status(&d.join("retry"));
    assert_eq!(st["scaled"]["failed"].as_u64().unwrap(), 0);
    assert_eq!(st["scaled"]["done"].as_u64().unwrap(), 900);
}

#[test]
fn crash_resume_with_sigkill() {
    let d = tmp("crash");
    let text = "seed = 5\n[stages.numbers]\nuses = \"toy_source\"\ncount = 2000\n[stages.children]\nuses = \"toy_fanout\"\ninputs = [\"numbers\"]\nchildren = 2\n[stages.total]\nuses = \"toy_reduce\"\ninputs = [\"children\"]\npublish = \"summary\"\n";
    let cfg = write(&d, "c.toml", text);
    let stages = &["numbers", "children", "total"];
    let reference = d.join("reference");
    let t = std::time::Instant::now();
    run_ok(&cfg, &reference, &["--jobs", "2"]);
    let full = t.elapsed();
    let want = digests(&reference, stages);
    assert_eq!(want.len(), 2000 + 4000 + 1);

    let out = d.join("out");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let span_ms = (full.as_millis() as u64).max(200);
    for _ in 0..20 {
        let mut child = Command::new(bin())
            .args(["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "-q", "--jobs", "2"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // A random moment within the span of a full run (a resumed run is shorter, so some
        // kills land after it finished: those are harmless).
        std::thread::sleep(Duration::from_millis(rng.random_range(20..span_ms / 4 + 40)));
        unsafe {
            libc::kill(child.id() as i32, libc::SIGKILL);
        }
        let _ = child.wait();
        assert_store_consistent(&out);
    }
    run_ok(&cfg, &out, &["--jobs", "2"]);
    assert_store_consistent(&out);
    assert_eq!(digests(&out, stages), want, "resumed run differs from the uninterrupted one");
    assert_eq!(
        std::fs::read(out.join("summary/values.parquet")).unwrap(),
        std::fs::read(reference.join("summary/values.parquet")).unwrap()
    );
    // And a final no-op run executes nothing.
    run_ok(&cfg, &out, &[]);
    assert!(executed(&out).values().all(|&n| n == 0));
}

#[test]
fn schemas_in_repo_match_the_code() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = mogras(&["schemas", "--check", "--out", root.join("schemas").to_str().unwrap()]);
    assert!(o.status.success(), "schemas/ is out of date: {}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn tables_read_with_pyarrow_and_duckdb() {
    let Some(py) = support::tool("MOGRAS_PYTHON", "reading the tables with pyarrow and DuckDB") else { return };
    let d = tmp("tables");
    let cfg = write(&d, "c.toml", PIPELINE);
    let out = d.join("out");
    run_ok(&cfg, &out, &[]);
    let schemas = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
    let mut args = Vec::new();
    for s in STAGES {
        let idx: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("index").join(format!("{s}.json"))).unwrap()).unwrap();
        let kind = idx["kind"].as_str().unwrap();
        args.push(format!(
            "{}={}",
            out.join("audit").join(format!("{s}.parquet")).display(),
            schemas.join(format!("audit_{kind}.json")).display()
        ));
    }
    args.push(format!(
        "{}={}",
        out.join("summary/values.parquet").display(),
        schemas.join("toy_values.json").display()
    ));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_tables.py");
    let o = Command::new(py).arg(script).args(&args).output().unwrap();
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("checked 6 tables"));
}

#[test]
fn slurm_chain_runs_every_step_in_shards_then_assembles() {
    let d = tmp("slurm");
    let cfg = write(&d, "c.toml", PIPELINE);
    let reference = d.join("reference");
    run_ok(&cfg, &reference, &["--jobs", "1"]);
    // `sbatch` on PATH is a test double that runs the array tasks at once, concurrently.
    let bin_dir = d.join("bin");
    std::fs::create_dir_all(&bin_dir).unwrap();
    let fake = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/fake-sbatch");
    std::fs::copy(&fake, bin_dir.join("sbatch")).unwrap();
    let log = d.join("sbatch.log");
    let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap_or_default());
    let out = d.join("cluster");
    let o = Command::new(bin())
        .args([
            "slurm",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--shards",
            "3",
            "--cpus",
            "1",
            "--submit",
        ])
        .env("PATH", path)
        .env("FAKE_SBATCH_LOG", &log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("submitted: step-0 4201, step-1 4202, assemble 4203"), "{stdout}");
    assert!(!stdout.lines().any(|l| l.trim() == "4203"), "no stray job id line: {stdout}");
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    // Step 0: numbers, children, scaled (per item); step 1: groups and total (after all of
    // scaled), both arrays; then the assembling run.
    assert_eq!(calls.len(), 3, "two arrays, one assembling run: {calls:?}");
    assert!(calls[0].contains("--array=0-2") && !calls[0].contains("--dependency"), "{}", calls[0]);
    assert!(calls[1].contains("--array=0-2") && calls[1].contains("--dependency=afterok:4201"), "{}", calls[1]);
    assert!(calls[2].contains("--dependency=afterany:4201:4202") && !calls[2].contains("--array"), "{}", calls[2]);
    for step in 0..2 {
        for i in 0..3 {
            let f = out.join(format!("status.step-{step}.shard-{i}-of-3.json"));
            let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&f).unwrap()).unwrap();
            let n: u64 = v["stages"].as_array().unwrap().iter().map(|s| s["executed_last_run"].as_u64().unwrap()).sum();
            assert!(n > 0, "step {step} shard {i} ran tasks: {v}");
        }
    }
    let ex = executed(&out);
    assert!(ex.values().all(|&n| n == 0), "the steps did every task, the assembling run none: {ex:?}");
    assert_store_consistent(&out);
    assert_eq!(
        digests(&out, STAGES),
        digests(&reference, STAGES),
        "concurrent shards + assembly differ from one process"
    );
}
