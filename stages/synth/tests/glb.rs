//! A scene and a posed, skinned and animated body from the synthetic world, written as GLB by
//! geom's writer, pass the Khronos glTF-Validator (`MOGRAS_GLTF_VALIDATOR` names
//! tools/gltf/validate.mjs; without it the test says that it skipped, unless
//! `MOGRAS_REQUIRE_TOOLS=1`).
#[path = "../../../tests/support/mod.rs"]
mod support;
use support::khronos_validate;

use body::{BodyModel, SMPLX_JOINT_NAMES};
use geom::gltf_io::{top4_skin, BodyAnimation, GlbWriter, SkinnedBody};
use synth::humanoid::synthetic_model_arrays;
use synth::motion::{generate, MotionKind, MotionSpec, PathShape, FPS};
use synth::scene::{generate_scene, SceneOptions};

#[test]
fn scene_glb_passes_the_validator() {
    let s = generate_scene(&SceneOptions { name: "scene0000_00".into(), seed: 3, kind: 2, with_alignment: true });
    let mut mesh = geom::Mesh::new(s.positions.clone(), s.triangles.clone());
    mesh.colors = Some(s.colors.clone());
    mesh.labels = Some(s.labels.clone());
    mesh.instances = Some(s.instances.clone());
    let bytes = geom::gltf_io::write_glb_bytes(&mesh).unwrap();
    khronos_validate(&bytes, "scene");
    let back = geom::gltf_io::read_gltf_bytes(&bytes, "scene.glb").unwrap();
    assert_eq!(back.triangle_count(), s.triangles.len());
}

#[test]
fn posed_and_animated_body_glb_pass_the_validator() {
    let model = BodyModel::from_arrays(synthetic_model_arrays()).unwrap();
    let spec = MotionSpec {
        kind: MotionKind::Walk { path: PathShape::Curved { curvature: 0.3 }, speed: 0.9, speed_change: 0.0 },
        duration: 1.5,
        start: [0.0, 0.0],
        heading: 0.0,
        betas: vec![0.3],
    };
    let motion = generate(&model, &spec).unwrap();
    let shaped = model.shape(&spec.betas, &[]).unwrap();
    // a posed frame as a plain mesh
    let (v, _) = model.forward(&shaped, &motion.poses[60], motion.trans[60]).unwrap();
    let tris: Vec<[u32; 3]> = model.faces().outer_iter().map(|r| [r[0], r[1], r[2]]).collect();
    let mut posed =
        geom::Mesh::new(v.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect(), tris.clone());
    posed.normals = Some(posed.compute_normals());
    khronos_validate(&geom::gltf_io::write_glb_bytes(&posed).unwrap(), "posed_body");
    // the clip as a skinned, animated body
    let rest =
        geom::Mesh::new(shaped.v_shaped.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect(), tris);
    let weights: Vec<f32> = model.weights().iter().map(|&w| w as f32).collect();
    let (sj, sw) = top4_skin(&weights, model.num_joints());
    let names: Vec<String> = SMPLX_JOINT_NAMES.iter().map(|s| s.to_string()).collect();
    let joints: Vec<[f32; 3]> = shaped.joints_rest.iter().map(|j| j.as_vec3().to_array()).collect();
    let times: Vec<f32> = (0..motion.poses.len()).map(|i| i as f32 / FPS as f32).collect();
    let rotations: Vec<[f32; 4]> = motion
        .poses
        .iter()
        .flat_map(|p| {
            p.chunks(3)
                .map(|aa| glam::DQuat::from_scaled_axis(glam::DVec3::new(aa[0], aa[1], aa[2])).as_quat().to_array())
                .collect::<Vec<_>>()
        })
        .collect();
    let root: Vec<[f32; 3]> =
        motion.trans.iter().map(|t| (shaped.pelvis() + glam::DVec3::from(*t)).as_vec3().to_array()).collect();
    let mut w = GlbWriter::new();
    w.add_skinned_body(&SkinnedBody {
        name: "walk",
        mesh: &rest,
        joint_names: &names,
        parents: model.parents(),
        joint_positions: &joints,
        skin_joints: &sj,
        skin_weights: &sw,
        animation: Some(BodyAnimation { name: "walk", times: &times, rotations: &rotations, root_translations: &root }),
    })
    .unwrap();
    khronos_validate(&w.to_bytes(), "animated_body");
}
