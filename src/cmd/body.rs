//! `mogras body-pose MODEL.npz PARAMS.json --out OUT.(npy|ply|glb) [--joints JOINTS.npy]`:
//! poses an SMPL-X model with the standard parameters (missing keys are zeros; hand poses
//! are full axis-angle, used as given) and writes the vertices.
use anyhow::{bail, Context, Result};
use body::{BodyModel, SmplxParams};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct BodyPoseArgs {
    /// SMPL-X model file (official layout).
    pub model: PathBuf,
    /// JSON with any of betas, expression, global_orient, body_pose, jaw_pose, leye_pose,
    /// reye_pose, left_hand_pose, right_hand_pose, transl.
    pub params: PathBuf,
    /// Output: .npy (V x 3 float32), .ply or .glb.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the 55 posed joints (55 x 3 float32 .npy).
    #[arg(long)]
    pub joints: Option<PathBuf>,
}

fn write(path: &PathBuf, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn body_pose(a: &BodyPoseArgs) -> Result<()> {
    let model = BodyModel::load(&a.model)?;
    let text = std::fs::read_to_string(&a.params).with_context(|| format!("reading {}", a.params.display()))?;
    let de = &mut serde_json::Deserializer::from_str(&text);
    let params: SmplxParams = serde_path_to_error::deserialize(de)
        .with_context(|| format!("{}: not SMPL-X parameters", a.params.display()))?;
    let shaped = model.shape(&params.betas, &params.expression)?;
    let (vertices, joints) = model.forward(&shaped, &params.full_pose()?, params.transl3()?)?;
    let ext = a.out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "npy" => write(&a.out, &body::output::npy_points_f32(&vertices))?,
        "ply" | "glb" => {
            let positions = vertices.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect();
            let triangles = model.faces().outer_iter().map(|r| [r[0], r[1], r[2]]).collect();
            let mut mesh = geom::Mesh::new(positions, triangles);
            mesh.normals = Some(mesh.compute_normals());
            let bytes =
                if ext == "ply" { geom::ply::write_ply_bytes(&mesh) } else { geom::gltf_io::write_glb_bytes(&mesh)? };
            write(&a.out, &bytes)?;
        }
        _ => bail!("{}: unknown output extension `.{ext}` (expected .npy, .ply or .glb)", a.out.display()),
    }
    if let Some(p) = &a.joints {
        let flat: Vec<f64> = joints.iter().flat_map(|j| j.to_array()).collect();
        write(p, &body::output::npy_points_f32(&flat))?;
    }
    Ok(())
}

pub fn run(args: BodyPoseArgs) -> i32 {
    match body_pose(&args)
        .with_context(|| format!("cannot pose {} with {}", args.model.display(), args.params.display()))
    {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("mogras body-pose: {e:#}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_the_synthetic_model_into_npy_ply_and_glb() {
        let dir = std::env::temp_dir().join(format!("mogras-cmd-body-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = dir.join("SMPLX_NEUTRAL.npz");
        std::fs::write(&model, synth::humanoid::model_npz_bytes(&synth::humanoid::synthetic_model_arrays()).unwrap())
            .unwrap();
        let params = dir.join("params.json");
        std::fs::write(&params, r#"{"global_orient": [1.5708, 0, 0], "transl": [0, 0, 1], "betas": [0.5], "body_pose": [0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0.4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]}"#).unwrap();
        for ext in ["npy", "ply", "glb"] {
            let out = dir.join(format!("posed.{ext}"));
            let joints = dir.join("joints.npy");
            body_pose(&BodyPoseArgs {
                model: model.clone(),
                params: params.clone(),
                out: out.clone(),
                joints: Some(joints.clone()),
            })
            .unwrap();
            let bytes = std::fs::read(&out).unwrap();
            match ext {
                "npy" => {
                    let header = String::from_utf8_lossy(&bytes[..128]);
                    assert!(
                        bytes.starts_with(b"\x93NUMPY") && header.contains("'<f4'") && header.contains("(7410, 3)"),
                        "{header}"
                    );
                }
                "ply" => assert_eq!(geom::ply::read_ply_bytes(&bytes, "posed.ply").unwrap().vertex_count(), 7410),
                _ => assert_eq!(geom::gltf_io::read_gltf_bytes(&bytes, "posed.glb").unwrap().vertex_count(), 7410),
            }
            let j = std::fs::read(&joints).unwrap();
            assert!(String::from_utf8_lossy(&j[..128]).contains("(55, 3)"));
        }
        std::fs::write(&params, r#"{"body_pose": [0.1, 0.2]}"#).unwrap();
        let err = body_pose(&BodyPoseArgs {
            model: model.clone(),
            params: params.clone(),
            out: dir.join("x.npy"),
            joints: None,
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("body_pose has 2 values, expected 63"), "{err:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
