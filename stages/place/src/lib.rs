//! The placement stages: `object_prep` (objects in their resting frame), `split` (scenes and
//! objects to train, val and test) and `placement` (objects on receptacle tops), one file
//! each, over [`support`] (top surfaces, support, clearance, standing spots).

pub mod object_prep;
pub mod placement;
pub mod resting;
pub mod split;
pub mod support;

pub use object_prep::ObjectPrep;
pub use placement::PlacementStage;
pub use split::Split;

/// Registers `object_prep`, `split` and `placement`.
pub fn register(r: &mut pipeline::Registry) {
    r.register(ObjectPrep).register(Split).register(PlacementStage);
}
