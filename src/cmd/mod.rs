pub mod engine;
pub mod decimate;
