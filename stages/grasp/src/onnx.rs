//! Hand-grasp proposals from an ONNX model, run by ONNX Runtime through `ort` (the runtime is
//! the one process-wide environment of `infill::onnx::runtime`, loaded from `ORT_DYLIB_PATH`).
//!
//! # The model's contract
//! Input `points`: float32 `[1, N, 3]`, points on the object's surface (area-weighted, seeded),
//! in the object's own frame (its file's, z up) shifted so that its bounding-box centre is the
//! origin, metres. A fixed `N` in the model's input shape is used; a dynamic one gets
//! [`DEFAULT_POINTS`].
//!
//! Outputs, for `K` proposals (K >= 1):
//! - `wrist`: float32 `[1, K, 4, 4]`, row-major rigid transforms in the same frame: the
//!   rotation is the grasping wrist joint's world rotation (it maps the body model's rest-pose
//!   hand onto the grasp; identity = the rest pose's orientation), the translation is the
//!   wrist joint's position;
//! - `hand_pose`: float32 `[1, K, 45]`, the grasping hand's 15 joints, axis-angle, SMPL-X order
//!   (no PCA, no hand mean).
//!
//! Each proposal then goes through the analytic candidates' checks (reach, hand in the object,
//! blocked by the scene) and, with `refine_fingers`, its fingers are closed onto the object.

use anyhow::{anyhow, bail, ensure};
use glam::{DMat3, DVec3};
use ort::session::Session;
use ort::value::{Tensor, TensorElementType, ValueType};
use rand::{Rng, SeedableRng};

/// Points given to a model whose `points` input has a dynamic length.
pub const DEFAULT_POINTS: usize = 1024;

/// One proposal in the object's centred frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Proposal {
    pub wrist_rot: DMat3,
    pub wrist_pos: DVec3,
    pub fingers: [f64; 45],
}

/// A grasp model of the documented contract.
pub struct OnnxGraspModel {
    session: Session,
    points: usize,
    name: String,
}

impl OnnxGraspModel {
    /// Loads a model from its bytes (`name` for messages) and checks its input and outputs.
    pub fn from_bytes(bytes: &[u8], name: &str) -> anyhow::Result<OnnxGraspModel> {
        let env = onnxrt::runtime()?;
        let describe = |what: &str| {
            format!("{name}: the grasp-model contract (points [1,N,3] f32 -> wrist [1,K,4,4] f32, hand_pose [1,K,45] f32) is not met: {what}")
        };
        // One thread per session: the engine already runs one task per core.
        let mut builder = Session::builder(env)
            .map_err(|e| anyhow!("{name}: {e}"))?
            .with_intra_threads(1)
            .map_err(|e| anyhow!("{name}: {e}"))?;
        let session = builder
            .commit_from_memory(bytes)
            .map_err(|e| anyhow!("{name} is not a model ONNX Runtime can load: {e}"))?;
        let Some(input) = session.inputs().iter().find(|i| i.name() == "points") else {
            bail!(describe("no input `points`"));
        };
        let points = match input.dtype() {
            ValueType::Tensor { ty: TensorElementType::Float32, shape, .. }
                if shape.len() == 3 && (shape[2] == 3 || shape[2] < 0) =>
            {
                if shape[1] > 0 {
                    shape[1] as usize
                } else {
                    DEFAULT_POINTS
                }
            }
            other => bail!(describe(&format!("input `points` is {other:?}"))),
        };
        for out in ["wrist", "hand_pose"] {
            ensure!(session.outputs().iter().any(|o| o.name() == out), describe(&format!("no output `{out}`")));
        }
        Ok(OnnxGraspModel { session, points, name: name.to_string() })
    }

    /// Points the model takes.
    pub fn points(&self) -> usize {
        self.points
    }

    /// Runs the model on `points` (object's centred frame).
    pub fn propose(&mut self, points: &[[f32; 3]]) -> anyhow::Result<Vec<Proposal>> {
        let name = &self.name;
        ensure!(points.len() == self.points, "{name}: {} points given, the model takes {}", points.len(), self.points);
        let flat: Vec<f32> = points.iter().flatten().copied().collect();
        let input = Tensor::from_array(([1usize, points.len(), 3], flat)).map_err(|e| anyhow!("{name}: {e}"))?;
        let outputs = self
            .session
            .run(ort::inputs!["points" => input])
            .map_err(|e| anyhow!("{name}: running the grasp model: {e}"))?;
        let (ws, wrist) =
            outputs["wrist"].try_extract_tensor::<f32>().map_err(|e| anyhow!("{name}: output wrist: {e}"))?;
        let (hs, hand) =
            outputs["hand_pose"].try_extract_tensor::<f32>().map_err(|e| anyhow!("{name}: output hand_pose: {e}"))?;
        let (ws, hs): (Vec<i64>, Vec<i64>) = (ws.iter().copied().collect(), hs.iter().copied().collect());
        ensure!(
            ws.len() == 4 && ws[0] == 1 && ws[2] == 4 && ws[3] == 4 && ws[1] >= 1,
            "{name}: output wrist has shape {ws:?}, expected [1, K, 4, 4]"
        );
        let k = ws[1] as usize;
        ensure!(hs == [1, k as i64, 45], "{name}: output hand_pose has shape {hs:?}, expected [1, {k}, 45]");
        let mut out = Vec::with_capacity(k);
        for i in 0..k {
            let m = &wrist[16 * i..16 * i + 16];
            let v = |r: usize, c: usize| m[4 * r + c] as f64;
            ensure!(
                m.iter().all(|x| x.is_finite()) && hand[45 * i..45 * i + 45].iter().all(|x| x.is_finite()),
                "{name}: proposal {i} holds a non-finite value"
            );
            let rot = DMat3::from_cols(
                DVec3::new(v(0, 0), v(1, 0), v(2, 0)),
                DVec3::new(v(0, 1), v(1, 1), v(2, 1)),
                DVec3::new(v(0, 2), v(1, 2), v(2, 2)),
            );
            // A rotation, to a tolerance a float32 export keeps.
            let ortho =
                (rot.transpose() * rot - DMat3::IDENTITY).to_cols_array().iter().map(|x| x.abs()).fold(0.0, f64::max);
            ensure!(
                ortho < 1e-3 && rot.determinant() > 0.0,
                "{name}: proposal {i}'s wrist rotation is not a rotation (|RᵀR - I| = {ortho:.2e}, det {:.3})",
                rot.determinant()
            );
            let mut fingers = [0.0; 45];
            for (f, x) in fingers.iter_mut().zip(&hand[45 * i..45 * i + 45]) {
                *f = *x as f64;
            }
            out.push(Proposal { wrist_rot: rot, wrist_pos: DVec3::new(v(0, 3), v(1, 3), v(2, 3)), fingers });
        }
        Ok(out)
    }
}

/// `n` points on a triangle mesh, area-weighted, from a seeded generator (the same mesh and
/// seed give the same points).
pub fn surface_samples(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    n: usize,
    seed: u64,
) -> anyhow::Result<Vec<[f32; 3]>> {
    let p = |i: u32| DVec3::from(positions[i as usize].map(|x| x as f64));
    let mut cumulative = Vec::with_capacity(triangles.len());
    let mut total = 0.0;
    for t in triangles {
        ensure!(t.iter().all(|&i| (i as usize) < positions.len()), "a triangle refers to a missing vertex");
        total += 0.5 * (p(t[1]) - p(t[0])).cross(p(t[2]) - p(t[0])).length();
        cumulative.push(total);
    }
    ensure!(total > 0.0, "the mesh has no area to sample");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Ok((0..n)
        .map(|_| {
            let at = rng.random::<f64>() * total;
            let k = cumulative.partition_point(|c| *c < at).min(triangles.len() - 1);
            let (mut a, mut b) = (rng.random::<f64>(), rng.random::<f64>());
            if a + b > 1.0 {
                (a, b) = (1.0 - a, 1.0 - b);
            }
            let t = triangles[k];
            let q = p(t[0]) + (p(t[1]) - p(t[0])) * a + (p(t[2]) - p(t[0])) * b;
            q.as_vec3().to_array()
        })
        .collect())
}
