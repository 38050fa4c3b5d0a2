pub mod engine;
pub mod convert;
pub mod decimate;
