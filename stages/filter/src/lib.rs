//! The `pen_filter` stage: every quality measure over every frame of a sequence, and the
//! rejection of sequences over their thresholds (METHOD.md 7; thesis 4.6.1, table 4.3).

pub mod measures;
pub mod pen_filter;

pub use pen_filter::{PenFilter, PenFilterParams};

/// Registers `pen_filter`.
pub fn register(r: &mut pipeline::Registry) {
    r.register(PenFilter);
}
