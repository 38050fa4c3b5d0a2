//! The mogras engine: a config-driven DAG runner with a content-addressed cache.
//!
//! It knows nothing about bodies, meshes or scenes. Stages (see [`stage::Stage`]) are pure
//! functions of (params, inputs, seeded RNG); the engine owns configuration, validation,
//! scheduling, caching, randomness plumbing, audit tables and every file it writes.

pub mod config;
pub mod dag;
pub mod files;
pub mod hash;
pub mod run;
pub mod stage;
pub mod steps;
pub mod store;
pub mod table;

pub use config::{Config, ConfigError, ConfigErrors};
pub use dag::Pipeline;
pub use run::{run, Progress, RunOptions, RunReport, Shard, StageStatus};
pub use stage::{
    Dep, ItemData, Metric, MetricType, MetricValue, Outcome, PlanView, Registry, RejectedItem, Shape, Slot, Stage,
    StageInfo, TaskCtx, TaskSpec,
};
pub use steps::Step;
