//! Wavefront OBJ through tobj (polygons fan-triangulated, one index per corner so UV and
//! normal seams become split vertices), and a plain OBJ writer.
//!
//! Materials are not loaded: the geometry, vertex colours (`v x y z r g b`), UVs and
//! normals are what the pipeline uses, and a bytes-level reader cannot open `.mtl` files.

use crate::error::{read_file, write_file, Error, Result};
use crate::mesh::Mesh;
use std::fmt::Write as _;
use std::path::Path;

fn load_options() -> tobj::LoadOptions {
    tobj::LoadOptions { single_index: true, triangulate: true, ignore_points: true, ignore_lines: true }
}

/// Reads every object of an OBJ file as one named mesh each.
pub fn read_obj_models_bytes(bytes: &[u8], name: &str) -> Result<Vec<(String, Mesh)>> {
    // tobj reports invalid UTF-8 as a bare "read error"; say what it is.
    if let Err(e) = std::str::from_utf8(bytes) {
        return Err(Error::format(name, format!("OBJ file is not valid UTF-8 (at byte {})", e.valid_up_to())));
    }
    let mut reader = std::io::BufReader::new(bytes);
    let (models, _materials) =
        tobj::load_obj_buf(&mut reader, &load_options(), |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| Error::format(name, format!("OBJ: {e}")))?;
    let mut out = Vec::with_capacity(models.len());
    for model in models {
        let m = &model.mesh;
        let n = m.positions.len() / 3;
        let positions: Vec<[f32; 3]> = m.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let triangles: Vec<[u32; 3]> = m.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let mut mesh = Mesh::new(positions, triangles);
        if m.normals.len() == 3 * n && n > 0 {
            mesh.normals = Some(m.normals.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
        }
        if m.texcoords.len() == 2 * n && n > 0 {
            mesh.uvs = Some(m.texcoords.chunks_exact(2).map(|c| [c[0], c[1]]).collect());
        }
        if m.vertex_color.len() == 3 * n && n > 0 {
            let to_u8 = |c: f32| (c * 255.0).round().clamp(0.0, 255.0) as u8;
            mesh.colors =
                Some(m.vertex_color.chunks_exact(3).map(|c| [to_u8(c[0]), to_u8(c[1]), to_u8(c[2]), 255]).collect());
        }
        out.push((model.name, mesh));
    }
    Ok(out)
}

/// Reads an OBJ file as one mesh (all its objects merged).
pub fn read_obj_bytes(bytes: &[u8], name: &str) -> Result<Mesh> {
    let models = read_obj_models_bytes(bytes, name)?;
    let mut mesh = Mesh::default();
    for (_, m) in &models {
        mesh.append(m);
    }
    mesh.validate().map_err(|e| Error::invalid_mesh(name, e))?;
    Ok(mesh)
}

/// Reads an OBJ file from disk.
pub fn read_obj(path: &Path) -> Result<Mesh> {
    read_obj_bytes(&read_file(path)?, &path.display().to_string())
}

/// Writes positions (with `r g b` vertex colours when present), UVs, normals and faces.
/// Labels and instance ids have no place in OBJ and are not written.
pub fn write_obj_bytes(mesh: &Mesh) -> Vec<u8> {
    let mut s = String::with_capacity(mesh.positions.len() * 40 + mesh.triangles.len() * 30);
    s.push_str("# mogras\n");
    // An attribute with the wrong length is left out rather than half written.
    let n = mesh.positions.len();
    let colors = mesh.colors.as_ref().filter(|c| c.len() == n);
    let uvs = mesh.uvs.as_ref().filter(|c| c.len() == n);
    let normals = mesh.normals.as_ref().filter(|c| c.len() == n);
    for (i, p) in mesh.positions.iter().enumerate() {
        // `{}` prints the shortest representation that reads back to the same f32.
        let _ = write!(s, "v {} {} {}", p[0], p[1], p[2]);
        if let Some(c) = colors {
            let c = c[i];
            let _ = write!(s, " {} {} {}", c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0);
        }
        s.push('\n');
    }
    if let Some(uvs) = uvs {
        for t in uvs {
            let _ = writeln!(s, "vt {} {}", t[0], t[1]);
        }
    }
    if let Some(normals) = normals {
        for n in normals {
            let _ = writeln!(s, "vn {} {} {}", n[0], n[1], n[2]);
        }
    }
    let (has_uv, has_n) = (uvs.is_some(), normals.is_some());
    for t in &mesh.triangles {
        s.push('f');
        for &i in t {
            let i = i + 1;
            let _ = match (has_uv, has_n) {
                (false, false) => write!(s, " {i}"),
                (true, false) => write!(s, " {i}/{i}"),
                (false, true) => write!(s, " {i}//{i}"),
                (true, true) => write!(s, " {i}/{i}/{i}"),
            };
        }
        s.push('\n');
    }
    s.into_bytes()
}

/// Writes an OBJ file to disk (through a temporary file and a rename).
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<()> {
    write_file(path, &write_obj_bytes(mesh))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quads_are_triangulated_and_uv_seams_split_vertices() {
        // Two quads sharing an edge whose UVs differ on each side (a seam).
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\n\
                    vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0\nvt 0.5 1\n\
                    f 1/1 2/2 3/3 4/4\nf 2/5 5/2 6/3 3/6\n";
        let m = read_obj_bytes(text.as_bytes(), "seam.obj").unwrap();
        assert_eq!(m.triangle_count(), 4);
        // Vertices 2 and 3 appear with two UVs each: 6 + 2 split vertices.
        assert_eq!(m.vertex_count(), 8);
        let uvs = m.uvs.as_ref().unwrap();
        let at = |p: [f32; 3]| -> Vec<[f32; 2]> {
            (0..m.vertex_count()).filter(|&i| m.positions[i] == p).map(|i| uvs[i]).collect()
        };
        let mut seam = at([1.0, 0.0, 0.0]);
        seam.sort_by(|a, b| a[0].total_cmp(&b[0]));
        assert_eq!(seam, vec![[0.5, 0.0], [1.0, 0.0]]);
    }

    #[test]
    fn round_trip_keeps_positions_colours_uvs_normals() {
        let mut m = crate::shapes::grid(1.0, 2.0, 0.3, 3, 2);
        m.normals = Some(vec![[0.0, 0.0, 1.0]; m.vertex_count()]);
        m.colors = Some((0..m.vertex_count()).map(|i| [(i * 20) as u8, 255, 0, 255]).collect());
        let back = read_obj_bytes(&write_obj_bytes(&m), "rt.obj").unwrap();
        // tobj numbers vertices in order of first use by a face, so compare what each
        // triangle corner carries.
        let corners = |m: &Mesh| -> Vec<String> {
            m.triangles
                .iter()
                .flatten()
                .map(|&i| {
                    let i = i as usize;
                    format!(
                        "{:?} {:?} {:?} {:?}",
                        m.positions[i],
                        m.uvs.as_ref().unwrap()[i],
                        m.normals.as_ref().unwrap()[i],
                        m.colors.as_ref().unwrap()[i]
                    )
                })
                .collect()
        };
        assert_eq!(back.triangle_count(), m.triangle_count());
        assert_eq!(corners(&back), corners(&m));
    }

    #[test]
    fn bad_obj_input_names_the_file() {
        let cases: [(&[u8], &str); 4] = [
            (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "out of bounds"),
            (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles"),
            (b"v 0 0 \xff\nf 1 1 1\n", "UTF-8"),
            (b"v 0 nan 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "non-finite"),
        ];
        for (bytes, expect) in cases {
            let err = read_obj_bytes(bytes, "bad.obj").unwrap_err().to_string();
            assert!(err.starts_with("bad.obj: ") && err.contains(expect), "{err}");
        }
    }
}

#[cfg(test)]
mod public_meshes {
    use super::*;
    use crate::spatial::TriangleBvh;

    /// The public test meshes: `$MOGRAS_SHARED_MESHES`, else `../shared/data/meshes` beside
    /// the workspace root.
    pub(crate) fn shared_meshes_dir() -> std::path::PathBuf {
        match std::env::var_os("MOGRAS_SHARED_MESHES") {
            Some(p) => p.into(),
            None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/meshes"),
        }
    }

    #[test]
    fn reads_the_public_test_meshes() {
        let dir = shared_meshes_dir();
        if !dir.is_dir() {
            eprintln!("skipped: the public test meshes folder {} is absent", dir.display());
            return;
        }
        let expected = [
            ("stanford-bunny.obj", 69_451),
            ("fandisk.obj", 12_946),
            ("rocker-arm.obj", 20_088),
            ("teapot.obj", 6_320),
            ("cow.obj", 5_804),
            ("homer.obj", 12_000),
            ("alligator.obj", 5_981),
            ("spot/spot_triangulated.obj", 5_856),
        ];
        for (file, triangles) in expected {
            let path = dir.join(file);
            let m = read_obj(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(m.triangle_count(), triangles, "{file}");
            if file.starts_with("spot") {
                let uvs = m.uvs.as_ref().expect("spot has UVs");
                assert!(uvs.iter().all(|t| (-0.1..=1.1).contains(&t[0]) && (-0.1..=1.1).contains(&t[1])));
                // Seams: more vertices than distinct positions.
                let welded: std::collections::HashSet<u32> = m.weld_map().into_iter().collect();
                assert!(welded.len() < m.vertex_count(), "spot's UV seams are kept as split vertices");
                let png = std::fs::read(dir.join("spot/spot_texture.png")).unwrap();
                let mut w = crate::gltf_io::GlbWriter::new();
                let id = w.add_textured_mesh("spot", &m, &png).unwrap();
                let mut node = crate::gltf_io::NodeDesc::named("spot");
                node.mesh = Some(id);
                w.add_node(node).unwrap();
                crate::gltf_io::tests::khronos_validate(&w.to_bytes(), "spot_textured");
            }
            // Round trip through binary PLY keeps the mesh bit for bit.
            let back = crate::ply::read_ply_bytes(&crate::ply::write_ply_bytes(&m), file).unwrap();
            assert_eq!(back, m, "{file}");
            if file == "fandisk.obj" {
                let bvh = TriangleBvh::new(&m.positions, &m.triangles);
                let (lo, hi) = m.bounds().unwrap();
                for i in 0..50 {
                    let f = i as f32 / 49.0;
                    let p = [0, 1, 2].map(|k| lo[k] + (hi[k] - lo[k]) * (f * (k as f32 + 1.3)).fract());
                    let bf = crate::spatial::bvh::tests::brute_force(&m.positions, &m.triangles, p);
                    assert_eq!(bvh.closest(p).unwrap().dist_sq, bf);
                }
            }
        }
    }
}
