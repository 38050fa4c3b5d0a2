//! The synthetic world: a body model, motions, action labels, scenes and objects written in
//! the real datasets' on-disk layouts (FORMATS.md), so that the readers and stages that run
//! on SMPL-X, AMASS, BABEL, ScanNet and GRAB run unchanged on it.
pub mod cage;
pub mod humanoid;
pub mod motion;
pub mod objects;
pub mod scene;
pub mod world;
pub use world::{generate, Manifest, ManifestEntry, Preset, SynthError, SynthOptions};
