//! Scene-aware whole-body grasp synthesis in the manner of FLEX (METHOD.md 5; thesis 4.2.2
//! step 4, 4.5.4), without learned priors: analytic hand candidates around the object
//! ([`approach`]), fingers closed on the object's signed distance ([`hand`]), a
//! Levenberg–Marquardt whole-body solve on the body model's analytic Jacobians with restarts
//! ([`solve`]), MOGRAS's post-processing and the grasp-frame metrics ([`synth`]), and the
//! `grasp` stage kind ([`stage`]).
pub mod approach;
pub mod geometry;
pub mod hand;
pub mod onnx;
pub mod pinch;
pub mod quality;
pub mod solve;
pub mod stage;
pub mod synth;
pub mod world;

pub use approach::{ObjectGeom, SceneGeom};
pub use hand::{HandModel, Side};
pub use stage::register;
pub use synth::{synthesize, synthesize_with, Grasp, GraspMetrics, GraspSettings, HandChoice, Outcome, Proposals};
pub use world::World;
