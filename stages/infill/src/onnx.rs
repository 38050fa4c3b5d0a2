//! A [`Denoiser`] exported to ONNX, run by ONNX Runtime through `ort`.
//!
//! # The model's contract
//! Inputs (by name; `T` frames, fixed or dynamic, `D` = [`FEATURES`] = 333):
//! - `x_t`: float32 `[1, T, D]`, the noisy motion at timestep `t`;
//! - `t`: int64 `[1]`, the timestep on the model's training schedule (0 = least noise);
//! - `known`: float32 `[1, T, D]`, the known frames' features, zeros on unknown frames;
//! - `mask`: float32 `[1, T, 1]`, 1 on known frames, 0 elsewhere.
//!
//! Output `x0`: float32 `[1, T, D]`, the prediction of the clean motion. The feature layout is
//! the one of [`crate::diffusion`] (root translation relative to the anchor frame's x, y; 55
//! joints in 6D). A fixed `T` in the model's input shape is its window; the loop then
//! inpaints each gap in a window of that many frames.
//!
//! # The runtime
//! The process's ONNX Runtime environment comes from [`onnxrt::runtime`] (loaded at run time
//! from `ORT_DYLIB_PATH`), shared with the grasp stage's ONNX candidates.

use anyhow::{anyhow, bail, ensure};
use ort::session::Session;
use ort::value::{Tensor, TensorElementType, ValueType};

use crate::diffusion::{Denoiser, FEATURES};

/// A denoiser running an ONNX model of the documented contract.
pub struct OnnxDenoiser {
    session: Session,
    window: Option<usize>,
    name: String,
}

/// The dimensions of a tensor input or output, with its element type.
fn tensor_dims(v: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match v {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.iter().copied().collect())),
        _ => None,
    }
}

impl OnnxDenoiser {
    /// Loads a model from its bytes (`name` for messages) and checks its inputs and output
    /// against the contract.
    pub fn from_bytes(bytes: &[u8], name: &str) -> anyhow::Result<OnnxDenoiser> {
        let env = onnxrt::runtime()?;
        let mut builder = Session::builder(env).map_err(|e| anyhow!("{name}: {e}"))?;
        // One thread per session: the engine already runs one task per core.
        builder = builder.with_intra_threads(1).map_err(|e| anyhow!("{name}: {e}"))?;
        let session = builder
            .commit_from_memory(bytes)
            .map_err(|e| anyhow!("{name} is not a model ONNX Runtime can load: {e}"))?;
        let mut window = None;
        let describe = |n: &str| -> String {
            format!("{name}: the denoiser contract (x_t [1,T,{FEATURES}] f32, t [1] i64, known [1,T,{FEATURES}] f32, mask [1,T,1] f32 -> x0 [1,T,{FEATURES}] f32) is not met: {n}")
        };
        for (input, ty, last) in [
            ("x_t", TensorElementType::Float32, Some(FEATURES as i64)),
            ("t", TensorElementType::Int64, None),
            ("known", TensorElementType::Float32, Some(FEATURES as i64)),
            ("mask", TensorElementType::Float32, Some(1)),
        ] {
            let Some(o) = session.inputs().iter().find(|o| o.name() == input) else {
                let have: Vec<&str> = session.inputs().iter().map(|o| o.name()).collect();
                bail!(describe(&format!("no input `{input}` (the model has {have:?})")));
            };
            let Some((got, dims)) = tensor_dims(o.dtype()) else {
                bail!(describe(&format!("input `{input}` is not a tensor")))
            };
            ensure!(got == ty, describe(&format!("input `{input}` is {got:?}, not {ty:?}")));
            if let Some(last) = last {
                ensure!(dims.len() == 3, describe(&format!("input `{input}` has shape {dims:?}")));
                ensure!(dims[2] == last || dims[2] < 0, describe(&format!("input `{input}` has shape {dims:?}")));
                if dims[1] > 0 {
                    let w = dims[1] as usize;
                    ensure!(window.is_none_or(|x| x == w), describe("the inputs disagree on T"));
                    window = Some(w);
                }
            }
        }
        ensure!(session.outputs().iter().any(|o| o.name() == "x0"), describe("no output `x0`"));
        Ok(OnnxDenoiser { session, window, name: name.to_string() })
    }
}

impl Denoiser for OnnxDenoiser {
    fn window(&self) -> Option<usize> {
        self.window
    }
    fn predict_x0(
        &mut self,
        x_t: &[f32],
        t: usize,
        known: &[f32],
        mask: &[f32],
        frames: usize,
    ) -> anyhow::Result<Vec<f32>> {
        let name = &self.name;
        let err = |e: ort::Error| anyhow!("{name}: {e}");
        let x = Tensor::from_array(([1usize, frames, FEATURES], x_t.to_vec())).map_err(err)?;
        let tt = Tensor::from_array(([1usize], vec![t as i64])).map_err(err)?;
        let k = Tensor::from_array(([1usize, frames, FEATURES], known.to_vec())).map_err(err)?;
        let m = Tensor::from_array(([1usize, frames, 1], mask.to_vec())).map_err(err)?;
        let outputs = self
            .session
            .run(ort::inputs!["x_t" => x, "t" => tt, "known" => k, "mask" => m])
            .map_err(|e| anyhow!("{name}: running the denoiser: {e}"))?;
        let (shape, data) = outputs["x0"].try_extract_tensor::<f32>().map_err(|e| anyhow!("{name}: output x0: {e}"))?;
        let dims: Vec<i64> = shape.iter().copied().collect();
        ensure!(
            dims == [1, frames as i64, FEATURES as i64],
            "{name}: output x0 has shape {dims:?}, expected [1, {frames}, {FEATURES}]"
        );
        Ok(data.to_vec())
    }
}
