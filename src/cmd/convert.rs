//! `mogras convert IN OUT`: converts a mesh between PLY, OBJ and GLB, chosen by the file
//! extensions, keeping colours, UVs, normals, labels and instance ids where both formats
//! hold them.

use anyhow::{bail, Context, Result};
use geom::Mesh;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct ConvertArgs {
    /// Input mesh (.ply, .obj, .glb or .gltf with embedded buffers).
    pub input: PathBuf,
    /// Output mesh (.ply, .obj or .glb).
    pub output: PathBuf,
    /// PLY vertex layout: every attribute, or ScanNet's `_vh_clean_2.ply` /
    /// `_vh_clean_2.labels.ply` layouts.
    #[arg(long, value_enum, default_value_t = PlyLayoutArg::Full)]
    pub ply_layout: PlyLayoutArg,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyLayoutArg {
    Full,
    Scannet,
    ScannetLabels,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ply,
    Obj,
    Glb,
}

fn format_of(path: &Path, writing: bool) -> Result<Format> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    Ok(match ext.as_str() {
        "ply" => Format::Ply,
        "obj" => Format::Obj,
        "glb" => Format::Glb,
        "gltf" if !writing => Format::Glb,
        _ => bail!(
            "{}: unknown mesh extension `.{ext}` (expected .ply, .obj or .glb{})",
            path.display(),
            if writing { "" } else { " or .gltf" }
        ),
    })
}

fn attributes(m: &Mesh) -> String {
    let names: Vec<&str> = [
        ("normals", m.normals.is_some()),
        ("colours", m.colors.is_some()),
        ("uvs", m.uvs.is_some()),
        ("labels", m.labels.is_some()),
        ("instances", m.instances.is_some()),
    ]
    .into_iter()
    .filter_map(|(n, has)| has.then_some(n))
    .collect();
    if names.is_empty() {
        "positions only".into()
    } else {
        names.join(", ")
    }
}

fn convert(args: &ConvertArgs) -> Result<()> {
    let (from, to) = (format_of(&args.input, false)?, format_of(&args.output, true)?);
    let mut mesh = match from {
        Format::Ply => geom::ply::read_ply(&args.input)?,
        Format::Obj => geom::obj::read_obj(&args.input)?,
        Format::Glb => geom::gltf_io::read_gltf(&args.input)?,
    };
    println!(
        "read {}: {} vertices, {} triangles ({})",
        args.input.display(),
        mesh.vertex_count(),
        mesh.triangle_count(),
        attributes(&mesh)
    );
    let mut dropped = Vec::new();
    match to {
        Format::Obj => {
            if mesh.labels.take().is_some() {
                dropped.push("labels");
            }
            if mesh.instances.take().is_some() {
                dropped.push("instances");
            }
            geom::obj::write_obj(&args.output, &mesh)?;
        }
        Format::Ply => {
            let layout = match args.ply_layout {
                PlyLayoutArg::Full => geom::ply::PlyLayout::Full,
                PlyLayoutArg::Scannet => geom::ply::PlyLayout::ScanNetMesh,
                PlyLayoutArg::ScannetLabels => geom::ply::PlyLayout::ScanNetLabels,
            };
            if layout != geom::ply::PlyLayout::Full {
                for (name, had) in [
                    ("normals", mesh.normals.is_some()),
                    ("uvs", mesh.uvs.is_some()),
                    ("instances", mesh.instances.is_some()),
                ] {
                    if had {
                        dropped.push(name);
                    }
                }
                if layout == geom::ply::PlyLayout::ScanNetMesh && mesh.labels.is_some() {
                    dropped.push("labels");
                }
            }
            geom::ply::write_ply(&args.output, &mesh, layout)?;
        }
        Format::Glb => geom::gltf_io::write_glb(&args.output, &mesh)?,
    }
    print!("wrote {}: {} vertices, {} triangles", args.output.display(), mesh.vertex_count(), mesh.triangle_count());
    if dropped.is_empty() {
        println!();
    } else {
        println!(" (not kept, the format cannot hold them: {})", dropped.join(", "));
    }
    Ok(())
}

/// Runs the command; returns the process exit code.
pub fn run(args: ConvertArgs) -> i32 {
    match convert(&args)
        .with_context(|| format!("cannot convert {} to {}", args.input.display(), args.output.display()))
    {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("mogras convert: {e:#}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(input: &Path, output: &Path) -> ConvertArgs {
        ConvertArgs { input: input.to_path_buf(), output: output.to_path_buf(), ply_layout: PlyLayoutArg::Full }
    }

    #[test]
    fn ply_to_glb_to_obj_to_ply_keeps_what_each_format_holds() {
        let dir = std::env::temp_dir().join(format!("mogras-convert-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = geom::shapes::grid(1.0, 1.0, 0.0, 3, 3);
        m.colors = Some(vec![[9, 8, 7, 255]; m.vertex_count()]);
        m.labels = Some(vec![4; m.vertex_count()]);
        let ply = dir.join("in.ply");
        geom::ply::write_ply(&ply, &m, geom::ply::PlyLayout::Full).unwrap();
        let glb = dir.join("out.glb");
        convert(&args(&ply, &glb)).unwrap();
        let back = geom::gltf_io::read_gltf(&glb).unwrap();
        assert_eq!((back.labels.as_ref(), back.colors.as_ref()), (m.labels.as_ref(), m.colors.as_ref()));
        let obj = dir.join("out.obj");
        convert(&args(&glb, &obj)).unwrap();
        let ply2 = dir.join("back.ply");
        convert(&args(&obj, &ply2)).unwrap();
        let back = geom::ply::read_ply(&ply2).unwrap();
        assert_eq!(back.triangle_count(), m.triangle_count());
        assert!(back.labels.is_none() && back.colors.is_some() && back.uvs.is_some());
        let e = convert(&args(&ply, &dir.join("out.stl"))).unwrap_err().to_string();
        assert!(e.contains("out.stl") && e.contains(".stl"), "{e}");
        std::fs::write(dir.join("cut.ply"), &std::fs::read(&ply).unwrap()[..100]).unwrap();
        let e = format!("{:#}", convert(&args(&dir.join("cut.ply"), &glb)).unwrap_err());
        assert!(e.contains("cut.ply") && e.contains("truncated"), "{e}");
        assert_eq!(run(args(&dir.join("missing.ply"), &glb)), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
