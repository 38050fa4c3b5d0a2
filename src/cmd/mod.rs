pub mod engine;
pub mod convert;
pub mod decimate;
pub mod body;
pub mod synth;
pub mod report;
pub mod diff;
