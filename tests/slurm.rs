//! `mogras slurm --submit` on a real SLURM controller: munged, slurmctld and slurmd from
//! Debian's `slurm-wlm`, configured in a temporary folder for one node with 4 CPUs (more than
//! the host has, through `SlurmdParameters=config_overrides`), each daemon started and stopped
//! by its pid. The demo pipeline on a small synthetic world runs as a chain of 3-shard arrays:
//! (a) the dataset and the audit tables are byte-identical to a local run's; (b) every per-item
//! stage ran inside the arrays, and no array task did more than 1.5 x its fair share of its
//! step's per-item core time; (c) after a `scancel` of one running array task the chain still
//! ends with the same bytes, and submitting again finds nothing left to submit.
//!
//! Where the host cannot run the daemons (not root, the programs missing), the test says so
//! and passes; `MOGRAS_REQUIRE_TOOLS=1` (set by `make test`, which installs `slurm-wlm`) turns
//! that into a failure.

mod support;
use support::files_under;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_mogras")
}

fn ok(o: Output, what: &str) -> Output {
    assert!(
        o.status.success(),
        "{what}: {}\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn mogras(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().expect("runs mogras")
}

/// Skips the test with a message, or fails it under `MOGRAS_REQUIRE_TOOLS=1`.
fn skip(why: &str) {
    assert!(std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"), "{why}, but MOGRAS_REQUIRE_TOOLS=1");
    eprintln!("skipped the real-SLURM test: {why}");
}

/// A one-node SLURM cluster living in a temporary folder.
struct Slurm {
    dir: PathBuf,
    conf: PathBuf,
    pids: Vec<(&'static str, PathBuf)>,
}

impl Slurm {
    fn pid(path: &Path) -> Option<i32> {
        std::fs::read_to_string(path).ok()?.trim().parse().ok()
    }

    fn alive(pid: i32) -> bool {
        unsafe { libc::kill(pid, 0) == 0 }
    }

    fn log_tail(&self) -> String {
        let mut s = String::new();
        for f in ["log/slurmctld.log", "log/slurmd.log", "munge/munged.log"] {
            let text = std::fs::read_to_string(self.dir.join(f)).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            s.push_str(&format!("--- {f}\n{}\n", lines[lines.len().saturating_sub(15)..].join("\n")));
        }
        s
    }

    /// Starts the three daemons, or says why it cannot.
    fn start(dir: &Path) -> Result<Slurm, String> {
        if unsafe { libc::geteuid() } != 0 {
            return Err("the SLURM daemons need root (munged runs as the munge user)".into());
        }
        for p in ["/usr/sbin/munged", "/usr/sbin/slurmctld", "/usr/sbin/slurmd", "/usr/bin/sbatch"] {
            if !Path::new(p).exists() {
                return Err(format!("{p} is missing (Debian package slurm-wlm; `make test` installs it)"));
            }
        }
        let key = Path::new("/etc/munge/munge.key");
        if !key.exists() {
            return Err("/etc/munge/munge.key is missing (installing munge creates it)".into());
        }
        let _ = std::fs::remove_dir_all(dir);
        for sub in ["munge", "state", "spool", "log"] {
            std::fs::create_dir_all(dir.join(sub)).map_err(|e| e.to_string())?;
        }
        let run = |cmd: &mut Command| -> Result<(), String> {
            let o = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
            if o.status.success() {
                Ok(())
            } else {
                Err(format!("{cmd:?}: {}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)))
            }
        };
        // munged checks that its socket's folder chain is traversable by everyone.
        let m = dir.join("munge");
        std::fs::copy(key, m.join("munge.key")).map_err(|e| e.to_string())?;
        run(Command::new("chown").args(["-R", "munge:munge"]).arg(&m))?;
        run(Command::new("chmod").arg("755").arg(&m).arg(dir))?;
        run(Command::new("chmod").arg("600").arg(m.join("munge.key")))?;
        let socket = m.join("munge.socket");
        let mut slurm = Slurm { dir: dir.to_path_buf(), conf: dir.join("slurm.conf"), pids: Vec::new() };
        run(Command::new("runuser")
            .args(["-u", "munge", "--", "/usr/sbin/munged"])
            .arg(format!("--socket={}", socket.display()))
            .arg(format!("--key-file={}", m.join("munge.key").display()))
            .arg(format!("--pid-file={}", m.join("munged.pid").display()))
            .arg(format!("--log-file={}", m.join("munged.log").display()))
            .arg(format!("--seed-file={}", m.join("munged.seed").display())))?;
        slurm.pids.push(("munged", m.join("munged.pid")));
        let host =
            String::from_utf8_lossy(&Command::new("hostname").arg("-s").output().map_err(|e| e.to_string())?.stdout)
                .trim()
                .to_string();
        let port = || std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port());
        let (p1, p2) = (port().map_err(|e| e.to_string())?, port().map_err(|e| e.to_string())?);
        let d = dir.display();
        let conf = format!(
            "ClusterName=mograstest\nSlurmctldHost={host}\nSlurmctldPort={p1}\nSlurmdPort={p2}\nSlurmUser=root\n\
             SlurmdUser=root\nAuthType=auth/munge\nAuthInfo=socket={socket}\nCredType=cred/munge\nMpiDefault=none\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nReturnToService=2\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\nSlurmdSpoolDir={d}/spool\n\
             StateSaveLocation={d}/state\nSchedulerType=sched/backfill\nSelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core\nAccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/none\n\
             JobAcctGatherType=jobacct_gather/none\nSlurmctldLogFile={d}/log/slurmctld.log\n\
             SlurmdLogFile={d}/log/slurmd.log\nSlurmdParameters=config_overrides\nMessageTimeout=30\n\
             SchedulerParameters=sched_interval=2\n\
             NodeName={host} CPUs=4 Boards=1 SocketsPerBoard=1 CoresPerSocket=4 ThreadsPerCore=1 RealMemory=4000 State=UNKNOWN\n\
             PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            socket = socket.display(),
        );
        std::fs::write(&slurm.conf, conf).map_err(|e| e.to_string())?;
        run(Command::new("/usr/sbin/slurmctld").arg("-f").arg(&slurm.conf))?;
        slurm.pids.push(("slurmctld", dir.join("slurmctld.pid")));
        run(Command::new("/usr/sbin/slurmd").arg("-f").arg(&slurm.conf))?;
        slurm.pids.push(("slurmd", dir.join("slurmd.pid")));
        // Wait for the node to be idle.
        let t = Instant::now();
        loop {
            let o = slurm.cmd("sinfo").args(["-h", "-o", "%t"]).output().map_err(|e| e.to_string())?;
            let state = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if state == "idle" {
                return Ok(slurm);
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err(format!("the node did not become idle (state `{state}`):\n{}", slurm.log_tail()));
            }
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// A SLURM client command pointed at this cluster.
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Job ids and states in the queue: `(id, state)`, e.g. `("12_1", "R")`.
    fn queue(&self) -> Vec<(String, String)> {
        let o = self.cmd("squeue").args(["-h", "-r", "-o", "%i %t"]).output().expect("squeue runs");
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| l.split_once(' ').map(|(a, b)| (a.to_string(), b.to_string())))
            .collect()
    }

    /// Waits until the queue is empty.
    fn wait_empty(&self, limit: Duration) {
        let t = Instant::now();
        while !self.queue().is_empty() {
            assert!(t.elapsed() < limit, "jobs still queued after {limit:?}: {:?}\n{}", self.queue(), self.log_tail());
            std::thread::sleep(Duration::from_secs(1));
        }
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        for (name, file) in self.pids.iter().rev() {
            let Some(pid) = Slurm::pid(file) else { continue };
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
            let t = Instant::now();
            while Slurm::alive(pid) && t.elapsed() < Duration::from_secs(10) {
                std::thread::sleep(Duration::from_millis(100));
            }
            if Slurm::alive(pid) {
                eprintln!("{name} (pid {pid}) did not stop on SIGTERM; killing it");
                unsafe {
                    libc::kill(pid, libc::SIGKILL);
                }
            }
        }
    }
}

/// The dataset's files and the whole-run audit tables without `wall_ms` and `executed`.
fn outputs(out: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m: BTreeMap<String, Vec<u8>> =
        files_under(&out.join("dataset")).into_iter().map(|(k, v)| (format!("dataset/{k}"), v)).collect();
    for (name, bytes) in files_under(&out.join("audit")) {
        if name.contains(".shard-") || name.contains(".step-") {
            continue;
        }
        let b = pipeline::table::parquet_without_columns(&bytes, &["wall_ms", "executed"], &name).unwrap();
        m.insert(format!("audit/{name}"), b);
    }
    m
}

fn assert_same(want: &BTreeMap<String, Vec<u8>>, got: &BTreeMap<String, Vec<u8>>, what: &str) {
    assert_eq!(want.keys().collect::<Vec<_>>(), got.keys().collect::<Vec<_>>(), "{what}: different files");
    let differ: Vec<_> = want.iter().filter(|(k, v)| got[*k] != **v).map(|(k, _)| k.clone()).collect();
    assert!(differ.is_empty(), "{what}: differ from the local run: {differ:?}");
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

fn stages(v: &serde_json::Value) -> Vec<serde_json::Value> {
    v["stages"].as_array().unwrap().clone()
}

/// Extra cuts: walks (8 per placement, their number known only once the placements exist)
/// and grasps (made only for the walks that align, a few of them, and the costliest items)
/// each start a step, so that a fresh run with no recorded costs still spreads them evenly.
const CUTS: [&str; 4] = ["--cut", "walks", "--cut", "grasps"];

fn submit(slurm: &Slurm, cfg: &Path, out: &Path) -> String {
    let o = slurm
        .cmd(bin())
        .args(["slurm", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--shards", "3", "--cpus", "1"])
        .args(CUTS)
        .arg("--submit")
        .output()
        .unwrap();
    String::from_utf8_lossy(&ok(o, "mogras slurm --submit").stdout).to_string()
}

#[test]
fn demo_chain_on_a_real_slurm_controller() {
    let d = support::scratch("slurm");
    let slurm = match Slurm::start(&d.join("cluster")) {
        Ok(s) => s,
        Err(why) => return skip(&why),
    };
    let w = d.join("world");
    let args =
        ["synth", "--out", w.to_str().unwrap(), "--scenes", "3", "--clips", "24", "--objects", "4", "--seed", "5"];
    ok(mogras(&args), "mogras synth");
    let demo = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap();
    let cfg = d.join("pipeline.toml");
    std::fs::write(&cfg, demo.replace("../data/synth", w.to_str().unwrap())).unwrap();
    let local = d.join("local");
    ok(mogras(&["run", cfg.to_str().unwrap(), "--out", local.to_str().unwrap(), "-q", "--jobs", "2"]), "local run");
    let want = outputs(&local);

    // The plan: step 0 (sources, scenes, floors, collision copies), step 2 (placements),
    // step 3 (walks) and step 4 (grasps, infill, filter) are 3-task arrays, step 1 (split) one
    // task, and the assembling run does export.
    let out = d.join("run");
    let o = slurm
        .cmd(bin())
        .args(["slurm", cfg.to_str().unwrap(), "--out"])
        .arg(&out)
        .args(CUTS)
        .args(["--shards", "3", "--json"])
        .output()
        .unwrap();
    let plan: serde_json::Value = serde_json::from_slice(&ok(o, "plan").stdout).unwrap();
    let jobs = plan["jobs"].as_array().unwrap();
    let names: Vec<&str> = jobs.iter().map(|j| j["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["step-0", "step-1", "step-2", "step-3", "step-4", "assemble"], "{plan}");
    assert_eq!(jobs.iter().map(|j| j["tasks"].as_u64().unwrap()).collect::<Vec<_>>(), [3, 1, 3, 3, 3, 1]);

    // (a) and (b): a clean chain.
    let t = Instant::now();
    let said = submit(&slurm, &cfg, &out);
    assert!(said.contains("submitted: step-0 "), "{said}");
    slurm.wait_empty(Duration::from_secs(900));
    eprintln!("the chain took {:.1} s", t.elapsed().as_secs_f64());
    let whole = report(&out.join("status.json"));
    for s in stages(&whole) {
        assert_eq!(s["failed"], 0, "{s}");
        assert_eq!(s["pending"], 0, "{s}");
        if s["kind"] != "export" {
            assert_eq!(s["executed_last_run"], 0, "every stage before export ran in the steps: {s}");
        }
    }
    assert_same(&want, &outputs(&out), "the SLURM chain's dataset and audit tables");
    let mut spread = Vec::new();
    for step in [0, 2, 3, 4] {
        let shares: Vec<f64> = (0..3)
            .map(|i| {
                let r = report(&out.join(format!("status.step-{step}.shard-{i}-of-3.json")));
                assert!(r["job"].as_str().is_some_and(|j| j.ends_with(&format!("_{i}"))), "array index recorded: {r}");
                stages(&r).iter().map(|s| s["task_ms"].as_f64().unwrap()).sum::<f64>() / 1e3
            })
            .collect();
        let fair = shares.iter().sum::<f64>() / 3.0;
        eprintln!("step {step}: per-item core seconds per array task {shares:.2?} (fair share {fair:.2})");
        spread.push((step, shares.clone(), fair));
        assert!(
            shares.iter().all(|&s| s <= 1.5 * fair),
            "step {step}: an array task did more than 1.5 x its fair share: {shares:?}"
        );
    }
    let single = report(&out.join("status.step-1.json"));
    assert_eq!(stages(&single).len(), 1, "step 1 is the split alone: {single}");
    let st = ok(mogras(&["status", out.to_str().unwrap()]), "status");
    let text = String::from_utf8_lossy(&st.stdout);
    assert!(text.contains("step") && text.contains("0/3") && text.contains("2/3"), "{text}");

    // (c): one array task of step 4 (grasps) cancelled while it runs.
    let out2 = d.join("cancelled");
    let said = submit(&slurm, &cfg, &out2);
    let line = said.lines().find(|l| l.starts_with("submitted:")).unwrap_or_else(|| panic!("{said}"));
    let step4 = line.split("step-4 ").nth(1).and_then(|s| s.split(',').next()).unwrap().trim().to_string();
    let victim = format!("{step4}_1");
    let t = Instant::now();
    loop {
        let q = slurm.queue();
        if q.iter().any(|(id, st)| id == &victim && st == "R") {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(600), "{victim} never ran: {q:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(1));
    ok(slurm.cmd("scancel").arg(&victim).output().unwrap(), "scancel");
    slurm.wait_empty(Duration::from_secs(900));
    assert!(!out2.join("status.step-4.shard-1-of-3.json").exists(), "the cancelled task did not finish");
    let whole = report(&out2.join("status.json"));
    let after: u64 =
        stages(&whole).iter().filter(|s| s["kind"] != "export").map(|s| s["executed_last_run"].as_u64().unwrap()).sum();
    assert!(after > 0, "the assembling run computed what the cancelled task left: {whole}");
    assert_same(&want, &outputs(&out2), "after a scancel");
    let again = submit(&slurm, &cfg, &out2);
    assert!(again.contains("nothing to submit"), "a resubmission of a finished run submits nothing: {again}");
    slurm.wait_empty(Duration::from_secs(60));
    eprintln!("work spread: {spread:?}");
    drop(slurm);
    let _ = std::fs::remove_dir_all(&d);
}

/// The step table needs no controller: the demo cut at its global stages, and with extra cuts.
#[test]
fn the_demo_plan_cuts_at_the_global_stages() {
    let d = support::scratch("slurm-plan");
    let w = d.join("world");
    let args = ["synth", "--out", w.to_str().unwrap(), "--scenes", "1", "--clips", "4", "--objects", "2"];
    ok(mogras(&args), "mogras synth");
    let demo = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/demo.toml")).unwrap();
    let cfg = d.join("pipeline.toml");
    std::fs::write(&cfg, demo.replace("../data/synth", w.to_str().unwrap())).unwrap();
    let out = d.join("run");
    let plan = |extra: &[&str]| -> Vec<(String, u64, Vec<String>, String)> {
        let mut args = vec!["slurm", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--shards", "4", "--json"];
        args.extend_from_slice(extra);
        let v: serde_json::Value = serde_json::from_slice(&ok(mogras(&args), "plan").stdout).unwrap();
        v["jobs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| {
                let stages = j["stages"].as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect();
                let cmd: Vec<&str> = j["command"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
                (j["name"].as_str().unwrap().to_string(), j["tasks"].as_u64().unwrap(), stages, cmd.join(" "))
            })
            .collect()
    };
    let jobs = plan(&[]);
    let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    assert_eq!(jobs[0].2, s(&["clips", "objects", "scenes", "floors", "collision"]));
    assert_eq!(jobs[1].2, s(&["split"]));
    assert_eq!(jobs[2].2, s(&["placements", "walks", "grasps", "infill", "filter"]));
    assert_eq!(jobs[3].2, s(&["export"]));
    assert_eq!(jobs.iter().map(|j| j.1).collect::<Vec<_>>(), [4, 1, 4, 1]);
    assert!(jobs[0].3.contains("--step 0 --shard {index}/4"), "{}", jobs[0].3);
    assert!(jobs[1].3.contains("--step 1") && !jobs[1].3.contains("--shard"), "{}", jobs[1].3);
    assert!(!jobs[3].3.contains("--step"), "the assembling run runs whatever is left: {}", jobs[3].3);
    let cut = plan(&["--cut", "grasps"]);
    assert_eq!(cut.len(), 5);
    assert_eq!(cut[3].2, s(&["grasps", "infill", "filter"]));
    assert!(cut[3].3.contains("--cut grasps"), "every run of the chain gets the cuts: {}", cut[3].3);
    // A cut that names no stage, or a source, is an error; so is a step that does not exist.
    let o = mogras(&["slurm", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--cut", "nope"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    let o = mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--cut", "clips"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    let o = mogras(&["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--step", "4"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    // The printed plan: the script, then the step table.
    let o = ok(mogras(&["slurm", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--shards", "4"]), "script");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.starts_with("#!/usr/bin/env bash"), "{text}");
    assert!(
        text.contains("--array=0-3") && text.contains("--dependency=afterok:$step_0 --kill-on-invalid-dep=yes"),
        "{text}"
    );
    assert!(text.contains("--dependency=afterany:$step_0:$step_1:$step_2"), "{text}");
    assert!(
        text.contains("# steps:") && text.lines().any(|l| l.starts_with("step-2") && l.contains("placements")),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
