//! Scene stages: scene preparation, piecewise-rigid floor refinement, receptacle
//! extraction and object placement.
//!
//! The algorithms are plain functions over meshes; the engine glue (stage kinds with typed
//! params) lives in [`stages`].

pub mod floor;
pub mod prep;
pub mod placement;
pub mod scene_io;
pub mod motion;
pub mod stages;

pub use stages::{register, schemas};
pub mod walk;
pub mod cache;
pub mod export;
pub mod filter;
