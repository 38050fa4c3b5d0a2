//! `geom`: the mesh type, the dataset and output file formats, and the spatial queries that
//! every stage uses.
//!
//! Readers are pure functions over bytes (`read_*_bytes(bytes, name)`), where `name` is only
//! used in error messages; the `read_*(path)` wrappers read the file and call them. Stages
//! receive bytes from the engine and never open files themselves.

// `!(x >= 0.0)` and friends are used on purpose: unlike `x < 0.0` they also reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// `usize::is_multiple_of` is newer than the workspace's declared rust-version (1.85).
#![allow(clippy::manual_is_multiple_of)]
// Index loops walk several parallel arrays (SoA node slots, joints and their nodes).
#![allow(clippy::needless_range_loop)]

pub mod babel;
pub mod error;
pub mod gltf_io;
pub mod mesh;
pub mod npz;
pub mod obj;
pub mod ply;
pub mod scannet;
pub mod shapes;
pub mod spatial;

pub use error::{Error, Result};
pub use mesh::{Mesh, MeshError};
