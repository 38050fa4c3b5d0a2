//! Motion infilling between a walk and a grasp pose (METHOD.md 6; thesis 4.2.2 step 5).
//!
//! A sequence is a [`items::Motion`] (per frame the 165-value SMPL-X full pose in
//! axis-angle and the root translation, z up) with a known-frame mask; every gap of unknown
//! frames between known ones is filled, and known frames come out bit-exactly as they went in.
//! - [`classical`]: cubic Hermite root, eased shortest-arc slerps, foot locking by leg IK,
//!   floor guard (the default backend);
//! - [`diffusion`]: the inpainting sampling loop of a motion diffusion model that predicts the
//!   clean motion (PriorMDM-style) around any [`diffusion::Denoiser`], with [`onnx`] running a
//!   denoiser exported to ONNX through ONNX Runtime (loaded at run time from `ORT_DYLIB_PATH`);
//! - [`clear`]: the clearance pass that bends the arms and the grasping hand's fingers of the
//!   transition out of the scene and the object (either backend);
//! - [`metrics`]: foot skating, jerk, root speed and scene penetration over a span of frames;
//! - [`stage`]: the `infill` stage kind.

pub mod classical;
pub mod clear;
pub mod diffusion;
pub mod legs;
pub mod metrics;
pub mod onnx;
pub mod rot;
pub mod stage;

pub use stage::{register, Backend, Infill, InfillParams};
