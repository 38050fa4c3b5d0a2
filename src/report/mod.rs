//! `mogras report` and `mogras diff`: a static HTML audit of a run directory, and the
//! comparison of two runs. Reads only what a run directory holds.

pub mod diff;
pub mod enc;
pub mod run;
pub mod site;
pub mod summary;
pub mod table;
