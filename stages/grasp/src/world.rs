//! What one grasp is solved against: the body model with its shape and part sets, the placed
//! object and the scene around it. The solver ([`crate::solve`]) and the synthesis loop
//! ([`crate::synth`]) both read it; it depends on neither.

use body::{BodyModel, PartSets, ShapedBody};

use crate::geometry::{ObjectGeom, SceneGeom};

/// What every step of one grasp reads: the body, its part sets, the object and the scene.
#[derive(Clone, Copy)]
pub struct World<'a> {
    pub model: &'a BodyModel,
    pub shaped: &'a ShapedBody,
    pub parts: &'a PartSets,
    pub object: &'a ObjectGeom,
    pub scene: &'a SceneGeom<'a>,
}
