//! `mogras report` and `mogras diff` on a small synthetic run, through the binary; the report
//! opened from file:// in headless Chromium (tools/report/check.mjs, `MOGRAS_REPORT_CHECK`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod support;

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

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A small world, its config and one run of it, made once per test binary.
fn world() -> (PathBuf, PathBuf, PathBuf) {
    static WORLD: std::sync::OnceLock<(PathBuf, PathBuf, PathBuf)> = std::sync::OnceLock::new();
    WORLD
        .get_or_init(|| {
            let d = support::scratch("report");
            let cfg = support::demo_world(bin(), &d);
            let run = d.join("run");
            ok(mogras(&["run", s(&cfg), "--out", s(&run), "-q", "--jobs", "2"]));
            (d, cfg, run)
        })
        .clone()
}

/// Whether the report's page scripts are built (`make report-assets`); without them the
/// report cannot be written, which fails under `MOGRAS_REQUIRE_TOOLS=1`.
fn assets_built() -> bool {
    let dir = match std::env::var("MOGRAS_REPORT_ASSETS") {
        Ok(d) if !d.is_empty() => PathBuf::from(d),
        _ => Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/report/dist"),
    };
    if dir.join("report.js").is_file() {
        return true;
    }
    assert!(
        std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"),
        "the report's scripts are not built in {} but MOGRAS_REQUIRE_TOOLS=1",
        dir.display()
    );
    eprintln!("skipped: the report's scripts are not built in {} (`make report-assets`)", dir.display());
    false
}

/// The payload of a data file (`MOGRAS.data("name", {...});`).
fn data(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let start = text.find(',').expect("a data file") + 1;
    let end = text.rfind(");").expect("a data file");
    serde_json::from_str(&text[start..end]).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}

#[test]
fn the_report_shows_what_the_run_directory_holds() {
    if !assets_built() {
        return;
    }
    let (d, _, run) = world();
    let out = d.join("report");
    let o = ok(mogras(&["report", s(&run), "--out", s(&out)]));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("index.html"), "{stdout}");
    for f in [
        "index.html",
        "assets/report.js",
        "assets/report.css",
        "data/run.js",
        "data/items.js",
        "data/timeline.js",
        "data/body.js",
    ] {
        assert!(out.join(f).is_file(), "{f} is missing");
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(!html.contains("http://") && !html.contains("https://"), "the page must not reference the network: {html}");

    // The summary's counts are status.json's, stage by stage, in order.
    let status = json(&run.join("status.json"));
    let summary = data(&out.join("data/run.js"));
    let (st, sm) = (status["stages"].as_array().unwrap(), summary["stages"].as_array().unwrap());
    assert_eq!(st.len(), sm.len());
    for (a, b) in st.iter().zip(sm) {
        assert_eq!(a, &b["status"], "stage {}", a["name"]);
        assert_eq!(b["state"], "done", "stage {} of a clean run", a["name"]);
    }
    // Every stage but the sources has an edge from the config in the card.
    let edges = summary["dag"]["edges"].as_array().unwrap();
    for s in ["floors", "placements", "walks", "grasps", "infill", "filter", "export"] {
        assert!(edges.iter().any(|e| e["to"] == s), "no edge into {s}");
    }
    // Rejections by reason add up to the stage's rejected count.
    for b in sm {
        let sum: u64 = b["reasons"]
            .as_array()
            .map(|r| r.iter().filter(|g| g["outcome"] == "rejected").map(|g| g["count"].as_u64().unwrap()).sum())
            .unwrap_or(0);
        assert_eq!(sum, b["status"]["rejected"].as_u64().unwrap(), "stage {}", b["name"]);
    }
    // Thresholds: the filter's scene penetration is drawn with its param.
    let filter = sm.iter().find(|s| s["name"] == "filter").unwrap();
    let pen = filter["metrics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == "transition_scene_penetration_max_pct")
        .unwrap();
    assert_eq!(pen["threshold"]["param"], "max_transition_scene_penetration_max_pct");
    assert_eq!(pen["ok"].as_array().unwrap().len(), 30);

    // The item table: every sequence key of the sequence stages once, each with its file.
    let items = data(&out.join("data/items.js"));
    let mut keys = BTreeSet::new();
    for stage in ["walks", "grasps", "infill", "filter"] {
        for it in json(&run.join("index").join(format!("{stage}.json")))["items"].as_array().unwrap() {
            keys.insert(it["item"].as_str().unwrap().to_string());
        }
    }
    let rows = items["rows"].as_u64().unwrap() as usize;
    assert_eq!(rows, keys.len());
    let col = |name: &str| {
        items["columns"].as_array().unwrap().iter().find(|c| c["name"] == name).unwrap()["values"]
            .as_array()
            .unwrap()
            .clone()
    };
    let shown: BTreeSet<String> = col("sequence").iter().map(|v| v.as_str().unwrap().to_string()).collect();
    assert_eq!(shown, keys);
    let statuses = col("status");
    let accepted = statuses.iter().filter(|v| *v == "accepted").count();
    let filter_status = st.iter().find(|s| s["name"] == "filter").unwrap();
    assert_eq!(accepted as u64, filter_status["done"].as_u64().unwrap() - filter_status["rejected"].as_u64().unwrap());
    assert!(statuses.iter().any(|v| v == "rejected"), "the small world rejects some walks");
    let sequences = col("sequence");
    assert_eq!(statuses.len(), rows);
    for (r, (status, key)) in statuses.iter().zip(&sequences).enumerate() {
        let seq = data(&out.join("data/seq").join(format!("{r}.js")));
        assert_eq!(&seq["key"], key);
        if status == "accepted" {
            let m = &seq["motion"];
            assert_eq!(m["from"], "filter");
            assert!(m["frames"].as_u64().unwrap() > 10);
            assert_eq!(m["pose"]["n"].as_u64().unwrap(), m["frames"].as_u64().unwrap() * 165);
        }
    }
    // Scenes and objects the sequences use, the body model the run read.
    assert_eq!(summary["scene_files"].as_object().unwrap().len(), 2);
    assert!(!summary["object_files"].as_object().unwrap().is_empty());
    assert!(summary["body"]["file"].as_str().unwrap().ends_with("SMPLX_NEUTRAL.npz"));
    let body = data(&out.join("data/body.js"));
    assert!(body["vertices"].as_u64().unwrap() > 100 && body["joints"].as_u64().unwrap() == 55);

    // The timeline has one bar per task the run executed.
    let tl = data(&out.join("data/timeline.js"));
    let bars: usize = tl["tasks"].as_array().unwrap().iter().map(|t| t.as_array().unwrap().len()).sum();
    let executed: u64 = st.iter().map(|s| s["executed_last_run"].as_u64().unwrap()).sum();
    assert_eq!(bars as u64, executed);

    // The decimated scene copies, where the run made them (the demo config's `collision` stage).
    let full = data(&out.join("data/scene/0.js"));
    assert_eq!(full["mesh"], "floors/scene.glb");
    let small = d.join("report-decimated");
    ok(mogras(&["report", s(&run), "--out", s(&small), "--scene-mesh", "decimated"]));
    let dec = data(&small.join("data/scene/0.js"));
    assert_eq!(dec["mesh"], "collision/collision.glb");
    assert_eq!(dec["scene"], full["scene"]);
    assert!(
        dec["glb"]["n"].as_u64().unwrap() * 2 < full["glb"]["n"].as_u64().unwrap(),
        "the decimated copy is smaller"
    );
    assert_eq!(dec["occupancy"], full["occupancy"], "the penetration colours use the same grid");

    // In the browser.
    let Some(check) = support::tool("MOGRAS_REPORT_CHECK", "the report's browser test") else { return };
    let chromium = std::env::var("MOGRAS_CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&chromium).is_file() {
        assert!(
            std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"),
            "{chromium} is missing but MOGRAS_REQUIRE_TOOLS=1"
        );
        eprintln!("skipped the report's browser test: no {chromium}");
        return;
    }
    let o = Command::new("node")
        .arg(&check)
        .arg(&out)
        .arg(run.join("status.json"))
        .arg("--chromium")
        .arg(&chromium)
        .output()
        .expect("node runs");
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "the report failed in the browser:\n{text}");
    eprintln!("browser: {text}");
}

#[test]
fn bad_input_gets_a_message_naming_the_file() {
    if !assets_built() {
        return;
    }
    let (d, _, run) = world();
    let missing = d.join("no-such-run");
    let o = mogras(&["report", s(&missing), "--out", s(&d.join("r0"))]);
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-run"), "{}", String::from_utf8_lossy(&o.stderr));
    let o = mogras(&["diff", s(&run), s(&missing)]);
    assert_eq!(o.status.code(), Some(3));

    // A corrupt status file: exit 3, the file named.
    let bad = d.join("bad-status");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("status.json"), b"{ not json").unwrap();
    let o = mogras(&["report", s(&bad), "--out", s(&d.join("r1"))]);
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("status.json"), "{}", String::from_utf8_lossy(&o.stderr));

    // A folder holding other data is not overwritten.
    let other = d.join("r-other");
    std::fs::create_dir_all(other.join("data")).unwrap();
    std::fs::write(other.join("data/keep.txt"), b"x").unwrap();
    let o = mogras(&["report", s(&run), "--out", s(&other)]);
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is not the data folder of a report"));
    assert!(other.join("data/keep.txt").is_file());

    // A corrupt audit table: the report is written and says which table it could not read.
    let copy = d.join("corrupt-audit");
    copy_dir(&run, &copy);
    std::fs::write(copy.join("audit/placements.parquet"), b"PAR1 not parquet").unwrap();
    let out = d.join("r2");
    ok(mogras(&["report", s(&copy), "--out", s(&out)]));
    let summary = data(&out.join("data/run.js"));
    let pl = summary["stages"].as_array().unwrap().iter().find(|s| s["name"] == "placements").unwrap();
    assert!(pl["audit_error"].as_str().unwrap().contains("placements.parquet"), "{}", pl["audit_error"]);
}

#[test]
fn diff_names_what_changed_between_two_runs() {
    if !assets_built() {
        return;
    }
    let (d, cfg, run) = world();
    let b = d.join("run-b");
    copy_dir(&run, &b);
    ok(mogras(&["run", s(&cfg), "--out", s(&b), "-q", "--jobs", "2", "--set", "stages.filter.max_jerk=1"]));
    let o = ok(mogras(&["diff", s(&run), s(&b), "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let stage = |name: &str| v["stages"].as_array().unwrap().iter().find(|s| s["name"] == name).unwrap().clone();
    // Expected from the two indexes: same key, another result digest.
    let results = |dir: &Path, st: &str| -> BTreeMap<String, String> {
        json(&dir.join("index").join(format!("{st}.json")))["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| (i["item"].as_str().unwrap().to_string(), i["result"].as_str().unwrap_or("").to_string()))
            .collect()
    };
    for st in ["clips", "walks", "filter", "export"] {
        let (ra, rb) = (results(&run, st), results(&b, st));
        let changed = ra.iter().filter(|(k, r)| rb.get(*k).is_some_and(|x| x != *r)).count();
        let sd = stage(st);
        assert_eq!(sd["items"]["changed"].as_u64().unwrap() as usize, changed, "stage {st}");
        assert_eq!(sd["items"]["added"], 0);
        assert_eq!(sd["items"]["removed"], 0);
    }
    assert_eq!(stage("clips")["items"]["changed"], 0);
    let filter = stage("filter");
    assert!(filter["items"]["changed"].as_u64().unwrap() > 0, "a lower threshold rejects some sequences: {filter}");
    assert_eq!(filter["params_changed"][0], "max_jerk: 500.0 -> 1.0");
    let to_rejected = filter["items"]["outcome_changes"]["ok -> rejected"].as_u64().unwrap();
    assert!(to_rejected > 0);
    assert_eq!(
        to_rejected + filter["items"]["same_outcome"].as_u64().unwrap(),
        filter["items"]["changed"].as_u64().unwrap()
    );
    assert!(
        v["config"]["lines"].as_array().unwrap().is_empty(),
        "the config file is the same; the change is an override"
    );
    assert_eq!(v["config"]["overrides"][1], "`--set stages.filter.max_jerk=1`");
    let mean_a = filter["metrics"].as_array().unwrap().iter().find(|m| m["name"] == "scene_penetration_pct").unwrap();
    assert_eq!(mean_a["a"]["mean"], mean_a["b"]["mean"], "the metric is the same; only the verdict changed");

    let text = String::from_utf8_lossy(&ok(mogras(&["diff", s(&run), s(&b)])).stdout).to_string();
    assert!(text.contains("stage filter (pen_filter, code v"), "{text}");
    assert!(text.contains("param max_jerk: 500.0 -> 1.0"), "{text}");
    assert!(text.contains("outcome ok -> rejected"), "{text}");

    // The comparison as a section of the report.
    let out = d.join("report-compare");
    ok(mogras(&["report", s(&run), "--out", s(&out), "--compare", s(&b)]));
    let summary = data(&out.join("data/run.js"));
    assert_eq!(summary["compare"]["stages"], v["stages"]);
}

fn npy_f32(bytes: &[u8]) -> Vec<f32> {
    assert!(bytes.starts_with(b"\x93NUMPY\x01\x00"), "a version 1 .npy file");
    let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    bytes[10 + header..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

#[test]
fn the_viewer_skins_the_body_as_the_body_crate_does() {
    if !assets_built() {
        return;
    }
    let Some(check) = support::tool("MOGRAS_REPORT_CHECK", "the viewer's skinning against the body crate") else {
        return;
    };
    let skin = Path::new(&check).with_file_name("skin.mjs");
    let (d, _, run) = world();
    let out = d.join("report-skin");
    ok(mogras(&["report", s(&run), "--out", s(&out)]));
    let items = data(&out.join("data/items.js"));
    let status = items["columns"].as_array().unwrap().iter().find(|c| c["name"] == "status").unwrap()["values"].clone();
    let row = status.as_array().unwrap().iter().position(|v| v == "accepted").expect("an accepted sequence");
    let frames = data(&out.join("data/seq").join(format!("{row}.js")))["motion"]["frames"].as_u64().unwrap();
    // The page's vertices of the middle frame, and the parameters it plays.
    let tmp = d.join("skin");
    let o = Command::new("node")
        .arg(&skin)
        .arg(&out)
        .arg(row.to_string())
        .arg((frames / 2).to_string())
        .arg(&tmp)
        .output()
        .expect("node runs");
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    // The full forward pass (with pose correctives) of the same parameters.
    let summary = data(&out.join("data/run.js"));
    let model = summary["body"]["file"].as_str().unwrap();
    ok(mogras(&[
        "body-pose",
        model,
        s(&tmp.join("params.json")),
        "--out",
        s(&tmp.join("ref.npy")),
        "--joints",
        s(&tmp.join("ref-joints.npy")),
    ]));
    // The joints do not depend on the pose correctives: they agree to float precision.
    let f32s = |p: &Path| -> Vec<f32> {
        std::fs::read(p).unwrap().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    };
    let (joints, ref_joints) =
        (f32s(&tmp.join("joints.f32")), npy_f32(&std::fs::read(tmp.join("ref-joints.npy")).unwrap()));
    assert_eq!(joints.len(), ref_joints.len());
    let joint_err = joints.iter().zip(&ref_joints).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(joint_err < 1e-4, "the viewer's joints are {joint_err} m off the body crate's");
    let reference = npy_f32(&std::fs::read(tmp.join("ref.npy")).unwrap());
    let page = f32s(&tmp.join("vertices.f32"));
    assert_eq!(page.len(), reference.len());
    let dist: Vec<f32> = page
        .chunks_exact(3)
        .zip(reference.chunks_exact(3))
        .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt())
        .collect();
    let mean = dist.iter().sum::<f32>() / dist.len() as f32;
    let max = dist.iter().copied().fold(0f32, f32::max);
    eprintln!("viewer skinning against body-pose: mean {:.2} mm, max {:.1} mm", mean * 1e3, max * 1e3);
    // Only the pose correctives the viewer leaves out separate them.
    assert!(mean < 0.01 && max < 0.06, "the viewer's body is {mean} m off on average, {max} m at worst");
}
