//! `geom`: the mesh type, the dataset and output file formats, and the spatial queries that
//! every stage uses.
//!
//! Readers are pure functions over bytes (`read_*_bytes(bytes, name)`), where `name` is only
//! used in error messages; the `read_*(path)` wrappers read the file and call them. Stages
//! receive bytes from the engine and never open files themselves.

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
