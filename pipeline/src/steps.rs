//! The steps of a cluster run: the stage graph cut at its all-to-one stages.
//!
//! A stage that needs its inputs complete (a group or global stage) cannot start before every
//! item upstream of it is done, so a cluster run is a chain of steps: step 0 holds the sources
//! and every per-item stage reachable from them without crossing such a stage; a group stage
//! starts a new step (its tasks spread over the step's shards like any item); a global stage is
//! a step of its own, one task; a per-item stage downstream of a global stage starts the next
//! step. Within a step, every item follows the shard of its lineage root (the first upstream
//! item of the same step), so a shard never waits for another shard of its own step.
//!
//! A cut (`--cut STAGE`) also starts a new step at a per-item stage: its items become roots
//! spread over the shards one by one, once everything upstream is done. Cutting where a few
//! items carry most of the cost (a fan-out whose children are filtered, say) spreads that cost
//! evenly when the run has no recorded costs to spread it by.

use serde::{Deserialize, Serialize};

use crate::dag::Pipeline;
use crate::stage::Shape;

/// One step of a cluster run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Step {
    pub index: usize,
    /// The step's stages, in the pipeline's topological order.
    pub stages: Vec<String>,
    /// `true`: an array of shards (per-item or group stages); `false`: one task (global stages only).
    pub array: bool,
}

impl Pipeline {
    /// The step of every stage, in the order of `self.nodes`, with cuts at the stages `cuts`.
    pub fn stage_steps(&self, cuts: &[String]) -> Vec<usize> {
        let mut step: Vec<usize> = Vec::with_capacity(self.nodes.len());
        for node in &self.nodes {
            let barrier = node.info.shape.needs_complete_inputs() || cuts.contains(&node.name);
            let s = node
                .inputs
                .values()
                .map(|up| {
                    let u = self.nodes.iter().position(|n| &n.name == up).expect("validated");
                    let after_global = self.nodes[u].info.shape == Shape::Global;
                    step[u] + usize::from(barrier || after_global)
                })
                .max()
                .unwrap_or(0);
            step.push(s);
        }
        step
    }

    /// The steps, in order (every number from 0 to the last holds a stage: a stage's step is
    /// its inputs' step or one more).
    pub fn steps(&self, cuts: &[String]) -> Vec<Step> {
        let of = self.stage_steps(cuts);
        (0..=of.iter().copied().max().unwrap_or(0))
            .map(|s| {
                let nodes: Vec<usize> = (0..self.nodes.len()).filter(|&i| of[i] == s).collect();
                Step {
                    index: s,
                    stages: nodes.iter().map(|&i| self.nodes[i].name.clone()).collect(),
                    array: nodes.iter().any(|&i| self.nodes[i].info.shape != Shape::Global),
                }
            })
            .collect()
    }

    /// Checks that every cut names a stage that is not a source (a source has nothing upstream
    /// to cut from).
    pub fn check_cuts(&self, cuts: &[String]) -> Result<(), String> {
        for c in cuts {
            match self.node(c) {
                None => return Err(format!("--cut {c}: no stage `{c}` in the pipeline")),
                Some(n) if n.inputs.is_empty() => return Err(format!("--cut {c}: `{c}` is a source stage")),
                Some(_) => {}
            }
        }
        Ok(())
    }
}
