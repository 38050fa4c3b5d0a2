//! `mogras decimate` and `mogras mesh-metrics` through the binary: targets, settings and the
//! `--json` line, attributes through the file formats, and the exit codes of bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use geom::Mesh;

mod support;

fn mogras(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mogras")).args(args).output().expect("runs mogras")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: Output) -> Output {
    assert!(o.status.success(), "{}\n{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    o
}

fn json(o: &Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(text.lines().count(), 1, "--json prints one line: {text}");
    serde_json::from_str(text.trim()).expect("the line is JSON")
}

fn dir(name: &str) -> PathBuf {
    support::scratch(&format!("cli-mesh-{name}"))
}

/// A UV sphere of `2 n (n - 1)` triangles with a colour ramp from bottom to top and a UV
/// layout with one seam.
fn sphere(n: usize) -> Mesh {
    let (mut positions, mut colors, mut uvs, mut triangles) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..=n {
        let theta = std::f32::consts::PI * i as f32 / n as f32;
        for j in 0..=n {
            let phi = std::f32::consts::TAU * j as f32 / n as f32;
            positions.push([theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()]);
            let t = i as f32 / n as f32;
            colors.push([(255.0 * t) as u8, 40, (255.0 * (1.0 - t)) as u8, 255]);
            uvs.push([j as f32 / n as f32, 1.0 - t]);
        }
    }
    let id = |i: usize, j: usize| (i * (n + 1) + j) as u32;
    for i in 0..n {
        for j in 0..n {
            if i > 0 {
                triangles.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
            }
            if i + 1 < n {
                triangles.push([id(i, j + 1), id(i + 1, j), id(i + 1, j + 1)]);
            }
        }
    }
    Mesh { positions, triangles, colors: Some(colors), uvs: Some(uvs), ..Mesh::default() }
}

fn write(path: &Path, mesh: &Mesh) {
    match path.extension().and_then(|e| e.to_str()) {
        Some("ply") => geom::ply::write_ply(path, mesh, geom::ply::PlyLayout::Full).unwrap(),
        Some("glb") => geom::gltf_io::write_glb(path, mesh).unwrap(),
        Some("obj") => geom::obj::write_obj(path, mesh).unwrap(),
        _ => unreachable!(),
    }
}

fn read(path: &Path) -> Mesh {
    match path.extension().and_then(|e| e.to_str()) {
        Some("ply") => geom::ply::read_ply(path).unwrap(),
        Some("glb") => geom::gltf_io::read_gltf(path).unwrap(),
        Some("obj") => geom::obj::read_obj(path).unwrap(),
        _ => unreachable!(),
    }
}

#[test]
fn decimate_reaches_each_kind_of_target_and_reports_it() {
    let d = dir("targets");
    let input = d.join("sphere.ply");
    let mesh = sphere(48);
    write(&input, &mesh);
    let nf = mesh.triangles.len();
    let s = |p: &Path| p.to_str().unwrap().to_string();

    // --ratio, into GLB, with colours and UVs carried.
    let out = d.join("ratio.glb");
    let j = json(&ok(mogras(&["decimate", &s(&input), &s(&out), "--ratio", "0.1", "--json"])));
    assert_eq!(j["input_faces"].as_u64().unwrap() as usize, nf);
    let target = (0.1 * nf as f64).round();
    let got = j["output_faces"].as_f64().unwrap();
    assert!((got - target).abs() <= 0.01 * target, "{got} faces for a target of {target}");
    assert_eq!(j["stop"], "target");
    assert!(j["time_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(j["settings"]["target"]["ratio"], 0.1);
    assert_eq!(j["settings"]["attributes"], true);
    for key in ["area", "plane_area", "boundary", "normal", "curvature"] {
        assert!(j["settings"]["weights"][key].is_number(), "weights.{key} in {j}");
    }
    let m = read(&out);
    assert_eq!(m.triangles.len() as f64, got);
    let (colors, uvs) = (m.colors.expect("colours kept"), m.uvs.expect("UVs kept"));
    assert_eq!(colors.len(), m.positions.len());
    assert!(colors.iter().all(|c| c[1] == 40), "colour channels stay within the input's range");
    assert!(uvs.iter().flatten().all(|x| (-1e-6..=1.0 + 1e-6).contains(x)), "UVs stay within the input's range");

    // --faces, with plain-QEM weights, into OBJ.
    let out = d.join("faces.obj");
    let j = json(&ok(mogras(&[
        "decimate",
        &s(&input),
        &s(&out),
        "--faces",
        "500",
        "--weights",
        "area=0,plane_area=0,boundary=0,normal=0,curvature=0",
        "--json",
    ])));
    assert!((j["output_faces"].as_f64().unwrap() - 500.0).abs() <= 5.0);
    assert_eq!(j["settings"]["weights"]["area"], 0.0);
    assert_eq!(read(&out).triangles.len() as u64, j["output_faces"].as_u64().unwrap());

    // --max-error stops at the bound; --no-attributes drops colours and UVs.
    let out = d.join("error.ply");
    let j = json(&ok(mogras(&["decimate", &s(&input), &s(&out), "--max-error", "0.002", "--no-attributes", "--json"])));
    assert_eq!(j["stop"], "max_error");
    assert!(j["max_error"].as_f64().unwrap() <= 0.002);
    assert!(j["output_faces"].as_u64().unwrap() < nf as u64);
    let m = read(&out);
    assert!(m.colors.is_none() && m.uvs.is_none());

    // --no-refit: the same faces, the vertices where the collapses put them (the default
    // moves some of them towards the input surface).
    let (fitted, plain) = (d.join("fitted.ply"), d.join("plain.ply"));
    let j = json(&ok(mogras(&["decimate", &s(&input), &s(&fitted), "--ratio", "0.05", "--json"])));
    assert_eq!(j["settings"]["refit"], true);
    let j = json(&ok(mogras(&["decimate", &s(&input), &s(&plain), "--ratio", "0.05", "--no-refit", "--json"])));
    assert_eq!(j["settings"]["refit"], false);
    let (fitted, plain) = (read(&fitted), read(&plain));
    assert_eq!(fitted.triangles, plain.triangles);
    assert_ne!(fitted.positions, plain.positions);

    // The text report names the settings.
    let o = ok(mogras(&["decimate", &s(&input), &s(&d.join("text.ply")), "--ratio", "0.5"]));
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert!(text.contains("weights") && text.contains("max normal rotation") && text.contains("refit"), "{text}");
}

#[test]
fn mesh_metrics_measures_and_prints_its_settings() {
    let d = dir("metrics");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (a, b) = (d.join("a.ply"), d.join("b.ply"));
    write(&a, &sphere(32));
    ok(mogras(&["decimate", &s(&a), &s(&b), "--ratio", "0.05"]));
    let j = json(&ok(mogras(&["mesh-metrics", &s(&a), &s(&b), "--samples", "20000", "--seed", "5", "--json"])));
    let (h, c) = (j["hausdorff"].as_f64().unwrap(), j["chamfer"].as_f64().unwrap());
    assert!(h > 0.0 && c > 0.0 && c < h && h < 0.1, "hausdorff {h}, chamfer {c}");
    assert!(h >= j["hausdorff_ab"].as_f64().unwrap() && h >= j["hausdorff_ba"].as_f64().unwrap());
    // A unit-scale mesh: the f32 spacing is about 10⁻⁷ of the diagonal, far below a real error.
    let res = j["f32_resolution"].as_f64().unwrap();
    assert!(res > 1e-8 && res < 1e-6 && res < c, "f32 resolution {res}");
    let nc = j["normal_consistency"].as_f64().unwrap();
    assert!(nc > 0.9 && nc <= 1.0, "normal consistency {nc}");
    assert!(j["color_error"].as_f64().is_some() && j["uv_error"].as_f64().is_some(), "{j}");
    assert_eq!(j["settings"]["samples"], 20000);
    assert_eq!(j["settings"]["seed"], 5);
    // A mesh against itself: no distance; the same seed gives the same figures.
    let same = json(&ok(mogras(&["mesh-metrics", &s(&a), &s(&a), "--samples", "5000", "--json"])));
    assert!(same["hausdorff"].as_f64().unwrap() < 1e-6, "{same}");
    let again = json(&ok(mogras(&["mesh-metrics", &s(&a), &s(&b), "--samples", "20000", "--seed", "5", "--json"])));
    assert_eq!(again["chamfer"], j["chamfer"]);
    let o = ok(mogras(&["mesh-metrics", &s(&a), &s(&b), "--samples", "2000"]));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("samples 2000") && text.contains("seed 0") && text.contains("not squared"), "{text}");
}

#[test]
fn bad_input_is_a_clear_error_with_its_exit_code() {
    let d = dir("bad");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let good = d.join("good.obj");
    write(&good, &sphere(8));
    let out = d.join("out.ply");
    let cases: Vec<(&str, &[u8], i32, &str)> = vec![
        ("nan.obj", b"v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 4, "non-finite"),
        ("index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", 4, "index"),
        ("empty.obj", b"", 4, "no triangles"),
        ("junk.ply", b"\x00\x01garbage", 4, "not a PLY file"),
        ("short.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n", 4, "truncated"),
        ("junk.glb", b"glTF\x02\x00\x00\x00\xff\xff\x00\x00", 4, "glb"),
    ];
    for (name, bytes, code, needle) in cases {
        let path = d.join(name);
        std::fs::write(&path, bytes).unwrap();
        let o = mogras(&["decimate", &s(&path), &s(&out), "--ratio", "0.5"]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(code), "{name}: {e}");
        assert!(e.contains(name), "{name}: the error names the file: {e}");
        assert!(e.to_lowercase().contains(&needle.to_lowercase()), "{name}: `{needle}` in {e}");
        assert!(!e.contains("panicked"), "{e}");
        assert!(!out.exists(), "{name}: no output written");
    }
    // A missing file is an I/O failure; settings and extensions are usage errors.
    let o = mogras(&["decimate", &s(&d.join("missing.obj")), &s(&out), "--ratio", "0.5"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(stderr(&o).contains("missing.obj"));
    for args in [
        vec!["--ratio", "0"],
        vec!["--ratio", "1.5"],
        vec!["--ratio", "0.5", "--faces", "10"],
        vec!["--ratio", "0.5", "--weights", "area=x"],
        vec!["--ratio", "0.5", "--weights", "volume=1"],
        vec![],
    ] {
        let mut all = vec!["decimate", good.to_str().unwrap(), out.to_str().unwrap()];
        all.extend(args.iter().copied());
        let o = mogras(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(!out.exists());
    }
    let o = mogras(&["decimate", &s(&good), &s(&d.join("out.xyz")), "--ratio", "0.5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("out.xyz"));
    let o = mogras(&["mesh-metrics", &s(&good), &s(&d.join("nan.obj"))]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
}
