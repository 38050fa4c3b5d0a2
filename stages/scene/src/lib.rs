//! The scene stages: `scene_prep` (ScanNet scene to a prepared scene), `floor_refine`
//! (piecewise-rigid floor refinement) and `decimate` (the FA-QEM collision copy), one file
//! each, over the algorithm modules [`align`] (alignment, floor offset, collision copy),
//! [`floor`] (the floor field) and [`interaction`] (where bodies and hands touch a scene, as
//! decimation importance). The prepared scene itself is `items::scene`.

pub mod align;
pub mod collision;
pub mod floor;
pub mod floor_refine;
pub mod interaction;
pub mod scene_prep;

pub use collision::DecimateStage;
pub use floor_refine::FloorRefine;
pub use scene_prep::ScenePrep;

/// Registers `scene_prep`, `floor_refine` and `decimate`.
pub fn register(r: &mut pipeline::Registry) {
    r.register(ScenePrep).register(FloorRefine).register(DecimateStage);
}
