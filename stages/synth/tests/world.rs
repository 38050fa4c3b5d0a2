//! The whole synthetic world, written and read back by the project's readers (geom's), with
//! its statistics asserted; and determinism: two runs with one seed give identical bytes.
use body::BodyModel;
use geom::babel::{read_babel_bytes, walking_segments, WalkRules};
use geom::scannet::{load_scannet_scene, ScanNetFiles};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use synth::{generate, Preset, SynthOptions};

fn small() -> SynthOptions {
    SynthOptions { preset: Preset::Demo, scenes: 2, clips: 11, objects: 5, seed: 17 }
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mogras-synth-world-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn the_world_reads_back_with_the_expected_statistics() {
    let dir = out_dir("stats");
    let manifest = generate(&small(), &dir).unwrap();
    // every file listed exists with its size and digest
    for f in &manifest.files {
        let bytes = read(&dir.join(&f.path));
        assert_eq!(bytes.len() as u64, f.bytes, "{}", f.path);
        assert_eq!(blake3::hash(&bytes).to_hex().to_string(), f.blake3, "{}", f.path);
    }
    // body model
    let model = BodyModel::load(&dir.join("body/SMPLX_NEUTRAL.npz")).unwrap();
    assert_eq!(model.num_joints(), 55);

    // BABEL + AMASS: the walk filter keeps exactly the segments the truth says it must
    let mut babel = BTreeMap::new();
    for split in ["train", "val"] {
        let b = read_babel_bytes(&read(&dir.join(format!("babel/{split}.json"))), split).unwrap();
        assert!(!b.is_empty(), "{split}.json has sequences");
        babel.extend(b);
    }
    let kept = walking_segments(&babel, &WalkRules::default());
    let truth: Value = serde_json::from_slice(&read(&dir.join("babel/walk_truth.json"))).unwrap();
    let mut expect = Vec::new();
    let mut rejected = 0;
    for clip in truth["clips"].as_array().unwrap() {
        let path = clip["smplx_path"].as_str().unwrap();
        let m = geom::npz::read_amass(&dir.join("amass").join(path)).unwrap();
        let dur = m.frame_count() as f64 / m.mocap_frame_rate;
        assert_eq!(m.mocap_frame_rate, 120.0);
        assert!((dur - clip["duration"].as_f64().unwrap()).abs() < 0.01, "{path}: {dur} s");
        assert_eq!(m.betas.len(), 16);
        assert!(clip["max_reach_deficit_m"].as_f64().unwrap() < 0.005, "{path}: a foot target out of reach");
        // walks alternate their feet; standing clips keep both down throughout
        let contact = &clip["foot_contact"];
        let (l, r) = (contact["left"].as_array().unwrap().len(), contact["right"].as_array().unwrap().len());
        if clip["motion"].get("walk").is_some() {
            assert!(l >= 2 && r >= 2, "{path}: {l} left and {r} right stances");
        } else {
            assert_eq!((l, r), (1, 1), "{path}");
        }
        for s in clip["segments"].as_array().unwrap() {
            if s["keep"].as_bool().unwrap() {
                expect.push((
                    clip["sid"].as_str().unwrap().to_string(),
                    s["start_t"].as_f64().unwrap(),
                    s["end_t"].as_f64().unwrap(),
                ));
            } else {
                rejected += 1;
            }
        }
    }
    let mut got: Vec<(String, f64, f64)> = kept.iter().map(|s| (s.sid.clone(), s.start_t, s.end_t)).collect();
    got.sort_by(|a, b| a.partial_cmp(b).unwrap());
    expect.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert_eq!(got, expect, "walk segments kept by the HUMANISE rules");
    assert!(expect.len() >= 4 && rejected >= 6, "{} kept, {rejected} rejected", expect.len());
    for s in &kept {
        assert!((1.0..=4.0).contains(&(s.end_t - s.start_t)));
        assert!(dir.join("amass").join(&s.smplx_path).exists(), "{} maps to a written file", s.feat_p);
    }

    // scenes: geometry, labels, instances, receptacles
    let tsv = read(&dir.join("scannet/scannetv2-labels.combined.tsv"));
    for k in 0..2 {
        let id = format!("scene{k:04}_00");
        let sd = dir.join("scannet/scans").join(&id);
        let f = |suffix: &str| read(&sd.join(format!("{id}{suffix}")));
        let (mesh, labels, segs, agg, txt) = (
            f("_vh_clean_2.ply"),
            f("_vh_clean_2.labels.ply"),
            f("_vh_clean_2.0.010000.segs.json"),
            f(".aggregation.json"),
            f(".txt"),
        );
        let mut scene = load_scannet_scene(&ScanNetFiles {
            scene_id: &id,
            mesh_ply: &mesh,
            labels_ply: Some(&labels),
            segs_json: Some(&segs),
            aggregation_json: Some(&agg),
            scene_txt: Some(&txt),
            label_map_tsv: Some(&tsv),
        })
        .unwrap();
        let tris = scene.mesh.triangle_count();
        assert!(tris >= 100_000, "{id}: {tris} triangles");
        let labelled = scene.mesh.labels.as_ref().unwrap().iter().filter(|&&l| l != 0).count();
        assert!(labelled as f64 / scene.mesh.vertex_count() as f64 > 0.99, "{id}: label coverage");
        assert!(scene.mesh.colors.is_some());
        assert!(scene.axis_alignment.is_some(), "{id} has an axisAlignment");
        scene.apply_axis_alignment();
        let floor: Value = serde_json::from_slice(&read(&sd.join("floor_truth.json"))).unwrap();
        let z0 = floor["z0"].as_f64().unwrap();
        // floor vertices lie on the described warp, within the noise
        let grid = &floor["grid"];
        let (ox, oy, sp) = (
            grid["origin"][0].as_f64().unwrap(),
            grid["origin"][1].as_f64().unwrap(),
            grid["spacing"].as_f64().unwrap(),
        );
        let heights = grid["heights"].as_array().unwrap();
        let floor_at = |x: f64, y: f64| {
            let ix = (((x - ox) / sp).round().max(0.0) as usize).min(heights[0].as_array().unwrap().len() - 1);
            let iy = (((y - oy) / sp).round().max(0.0) as usize).min(heights.len() - 1);
            heights[iy][ix].as_f64().unwrap()
        };
        let ml = scene.mesh.labels.as_ref().unwrap();
        let inst = scene.mesh.instances.as_ref().unwrap();
        let mut worst: f64 = 0.0;
        let mut warp_range = (f64::INFINITY, f64::NEG_INFINITY);
        for (v, p) in scene.mesh.positions.iter().enumerate() {
            if ml[v] == 2 {
                let h = floor_at(p[0] as f64, p[1] as f64);
                worst = worst.max((p[2] as f64 - h).abs());
                warp_range = (warp_range.0.min(h - z0), warp_range.1.max(h - z0));
            }
        }
        assert!(worst < 0.03, "{id}: floor vertices within {worst} m of the truth grid");
        assert!(warp_range.1 - warp_range.0 > 0.01, "{id}: the floor is warped ({warp_range:?})");
        // receptacles: at least three per scene, tops between 0.4 and 1.8 m above the floor
        let receptacle_ids = [3u32, 7, 10, 12, 14, 15];
        let mut tops = Vec::new();
        for i in &scene.instances {
            if receptacle_ids.contains(&i.nyu40) {
                let (mut top, mut fx, mut fy) = (f64::NEG_INFINITY, 0.0, 0.0);
                for (v, p) in scene.mesh.positions.iter().enumerate() {
                    if inst[v] == i.id && p[2] as f64 > top {
                        top = p[2] as f64;
                        fx = p[0] as f64;
                        fy = p[1] as f64;
                    }
                }
                tops.push(top - floor_at(fx, fy));
            }
        }
        assert!(tops.len() >= 3, "{id}: {} receptacles", tops.len());
        assert!(tops.iter().all(|t| (0.38..1.82).contains(t)), "{id}: receptacle tops {tops:?}");
        let truth: Value = serde_json::from_slice(&read(&sd.join("scene_truth.json"))).unwrap();
        let clutter: usize =
            truth["instances"].as_array().unwrap().iter().map(|i| i["clutter_on_top"].as_array().unwrap().len()).sum();
        assert!(scene.instances.len() >= 10, "{id}: {} instances", scene.instances.len());
        // clutter pieces on one top do not overlap each other
        let inst = truth["instances"].as_array().unwrap();
        let fp = |oid: u64| -> Vec<f64> {
            let i = inst.iter().find(|i| i["object_id"].as_u64() == Some(oid)).unwrap();
            i["footprint"]
                .as_array()
                .unwrap()
                .iter()
                .chain(i["height_range"].as_array().unwrap())
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        for r in inst {
            let c: Vec<u64> = r["clutter_on_top"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
            for a in 0..c.len() {
                for b in a + 1..c.len() {
                    let (p, q) = (fp(c[a]), fp(c[b]));
                    let apart =
                        p[2] <= q[0] || q[2] <= p[0] || p[3] <= q[1] || q[3] <= p[1] || p[5] <= q[4] || q[5] <= p[4];
                    assert!(apart, "{id}: clutter {} and {} overlap", c[a], c[b]);
                }
            }
        }
        eprintln!(
            "{id}: {tris} triangles, {} instances, receptacle tops {:?} m, clutter {clutter}",
            scene.instances.len(),
            tops.iter().map(|t| (t * 100.0).round() / 100.0).collect::<Vec<_>>()
        );
    }

    // objects: closed meshes in metres
    for name in ["mug", "cup", "wineglass", "bottle", "bowl"] {
        let m = geom::ply::read_ply(&dir.join(format!("objects/{name}.ply"))).unwrap();
        let (lo, hi) = m.bounds().unwrap();
        assert!((0..3).all(|k| hi[k] - lo[k] < 0.4), "{name} in metres");
    }
    let splits: Value = serde_json::from_slice(&read(&dir.join("splits.json"))).unwrap();
    assert_eq!(
        splits["objects"]["train"].as_array().unwrap().len()
            + splits["objects"]["val"].as_array().unwrap().len()
            + splits["objects"]["test"].as_array().unwrap().len(),
        5
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn one_seed_gives_identical_bytes() {
    let o = SynthOptions { preset: Preset::Demo, scenes: 1, clips: 4, objects: 3, seed: 5 };
    let (a, b) = (out_dir("det-a"), out_dir("det-b"));
    let ma = generate(&o, &a).unwrap();
    let mb = generate(&o, &b).unwrap();
    assert_eq!(ma, mb);
    assert_eq!(read(&a.join("manifest.json")), read(&b.join("manifest.json")));
    let other = generate(&SynthOptions { seed: 6, ..o.clone() }, &b).unwrap();
    assert_ne!(ma.files, other.files, "another seed gives another world");
    // a smaller world written over a larger one leaves none of the larger one's files
    let smaller = generate(&SynthOptions { scenes: 0, clips: 2, objects: 1, ..o.clone() }, &b).unwrap();
    for f in &other.files {
        let listed = smaller.files.iter().any(|g| g.path == f.path);
        assert_eq!(b.join(&f.path).exists(), listed, "{}", f.path);
    }
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}
