//! The walking stages: `walk_clips` (BABEL walking segments of AMASS motions) and
//! `walk_align` (HUMANISE alignment of a clip to a placed object), one file each, over
//! [`humanise`] (candidates and checks).

pub mod humanise;
pub mod walk_align;
pub mod walk_clips;

pub use walk_align::WalkAlign;
pub use walk_clips::WalkClips;

/// Registers `walk_clips` and `walk_align`.
pub fn register(r: &mut pipeline::Registry) {
    r.register(WalkClips).register(WalkAlign);
}
