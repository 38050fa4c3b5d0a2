//! SMPL-X body model: loading from the official file layout, the forward pass (shape and
//! expression blend, joint regression, pose correctives, forward kinematics, linear blend
//! skinning), batched and parallel over frames, vertex part sets from the skinning weights,
//! and analytic Jacobians for solvers. Nothing assumes a vertex count.
pub mod error;
pub mod forward;
pub mod jacobian;
pub mod model;
pub mod npz;
pub mod output;
pub mod params;
pub mod parts;
pub mod rotation;

pub use error::BodyError;
pub use forward::{Kinematics, PosedBatch, ShapedBody};
pub use jacobian::PoseJacobian;
pub use model::{BodyModel, HandArrays, ModelArrays};
pub use npz::{read_model_arrays, read_model_arrays_bytes};
pub use params::{
    joint_index, replace_rigidly, Hand, SmplxParams, FULL_POSE_LEN, SMPLX_JOINT_NAMES, SMPLX_NUM_JOINTS, SMPLX_PARENTS,
};
pub use parts::{PartOptions, PartSets};
