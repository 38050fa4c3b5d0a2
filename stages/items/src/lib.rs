//! The records the stages pass to each other, each beside its schema and produced and
//! consumed through it, and the decoded artifacts they share:
//! - [`motion`]: SMPL-X motions (`smplx_motion`), the clip, walk, grasp and sequence tables;
//! - [`grids`] and [`scene`]: the prepared scene (mesh, occupancy, floor height field,
//!   receptacle signed distances) and its artifact;
//! - [`split`], [`poses`], [`placement`], [`contacts`]: the split assignment, an object's
//!   resting poses, its placement, a grasp's intended contacts;
//! - [`sequence`]: the keys of the items from `walk_align` on;
//! - [`cache`]: decoded artifacts per content digest, shared within one process.
//!
//! No stage kind lives here, and no stage crate depends on another: they meet in these types.

pub mod cache;
pub mod contacts;
pub mod grids;
pub mod motion;
pub mod placement;
pub mod poses;
pub mod scene;
pub mod sequence;
pub mod split;

pub use motion::Motion;
pub use placement::PlacementRow;
pub use scene::PreparedScene;
pub use sequence::SequenceKey;

/// The schema of every record defined here.
pub fn schemas() -> Vec<pipeline::table::TableSchema> {
    vec![
        motion::motion_schema(),
        split::split_schema(),
        placement::placement_schema(),
        contacts::contacts_schema(),
        poses::poses_schema(),
    ]
}
