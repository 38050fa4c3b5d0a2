pub mod body;
pub mod convert;
pub mod decimate;
pub mod engine;
pub mod synth;
