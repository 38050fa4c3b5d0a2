pub mod body;
pub mod convert;
pub mod decimate;
pub mod diff;
pub mod engine;
pub mod report;
pub mod synth;
