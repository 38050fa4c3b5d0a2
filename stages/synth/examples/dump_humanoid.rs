//! Writes the synthetic model's rest mesh and a posed copy as PLY, for looking at:
//! `cargo run --profile fast -p mogras-synth --example dump_humanoid OUT_DIR`.
use body::BodyModel;
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "humanoid_dump".into()));
    std::fs::create_dir_all(&out).expect("output folder");
    let model = BodyModel::from_arrays(synth::humanoid::synthetic_model_arrays()).expect("model");
    println!("V = {}, F = {}", model.num_vertices(), model.faces().nrows());
    let shaped = model.shape(&[], &[]).expect("shape");
    let mut pose = vec![0.0; 165];
    pose[3 * 16 + 2] = -1.2; // left shoulder down
    pose[3 * 18 + 1] = -1.0; // left elbow
    pose[3 * 4] = 0.8; // left knee
    for f in 0..4 {
        for s in 0..3 {
            pose[3 * (25 + 3 * f + s) + 2] = -0.6;
        }
    }
    for (name, p) in [("rest", vec![0.0; 165]), ("posed", pose)] {
        let (v, _) = model.forward(&shaped, &p, [0.0; 3]).expect("forward");
        let positions = v.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect();
        let tris = model.faces().outer_iter().map(|r| [r[0], r[1], r[2]]).collect();
        let mesh = geom::Mesh::new(positions, tris);
        std::fs::write(out.join(format!("{name}.ply")), geom::ply::write_ply_bytes(&mesh)).expect("write");
    }
    dump_walk(&model, &out);
}

/// Writes every 15th frame of a walk as PLY (`walk_NN.ply`).
#[allow(dead_code)]
pub fn dump_walk(model: &BodyModel, out: &std::path::Path) {
    use synth::motion::{generate, MotionKind, MotionSpec, PathShape};
    let spec = MotionSpec {
        kind: MotionKind::Walk {
            path: PathShape::Turn { after: 0.8, angle: 1.6, radius: 0.6 },
            speed: 0.9,
            speed_change: 0.0,
        },
        duration: 2.5,
        start: [0.0, 0.0],
        heading: 0.0,
        betas: vec![],
    };
    let m = generate(model, &spec).expect("walk");
    let shaped = model.shape(&[], &[]).expect("shape");
    for (k, f) in (0..m.poses.len()).step_by(15).enumerate() {
        let (v, _) = model.forward(&shaped, &m.poses[f], m.trans[f]).expect("forward");
        let positions = v.chunks(3).map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect();
        let tris = model.faces().outer_iter().map(|r| [r[0], r[1], r[2]]).collect();
        std::fs::write(
            out.join(format!("walk_{k:02}.ply")),
            geom::ply::write_ply_bytes(&geom::Mesh::new(positions, tris)),
        )
        .expect("write");
    }
}
