//! A small in-process cache of decoded artifacts keyed by content digest.
//!
//! Many tasks read the same scene or body model; decoding them once per process is an
//! optimisation only: the key is the content digest, so a cached value is exactly what
//! decoding the bytes again would give, and stages stay pure functions of their inputs.
//! [`prepared_scene`], [`body_model`] and [`body_parts`] are the caches the stages share.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use pipeline::TaskCtx;

use crate::scene::PreparedScene;

pub struct DigestCache<T> {
    entries: Mutex<VecDeque<(String, Arc<T>)>>,
    capacity: usize,
}

impl<T> DigestCache<T> {
    pub const fn new(capacity: usize) -> Self {
        DigestCache { entries: Mutex::new(VecDeque::new()), capacity }
    }

    /// The value for `digest`, building it with `make` on a miss (oldest entry evicted).
    pub fn get_or_try<E>(&self, digest: &str, make: impl FnOnce() -> Result<T, E>) -> Result<Arc<T>, E> {
        if let Some((_, v)) = self.entries.lock().expect("cache lock").iter().find(|(d, _)| d == digest) {
            return Ok(v.clone());
        }
        let v = Arc::new(make()?);
        let mut e = self.entries.lock().expect("cache lock");
        if !e.iter().any(|(d, _)| d == digest) {
            if e.len() >= self.capacity {
                e.pop_front();
            }
            e.push_back((digest.to_string(), v.clone()));
        }
        Ok(v)
    }
}

// The process-wide caches of what every scene- or body-reading stage decodes
// (walk_align, grasp, infill, pen_filter, export).
static PREPARED: DigestCache<PreparedScene> = DigestCache::new(4);
static MODELS: DigestCache<body::BodyModel> = DigestCache::new(2);
static PARTS: DigestCache<body::PartSets> = DigestCache::new(2);

/// A prepared-scene item, decoded once per process.
pub fn prepared_scene(item: &pipeline::ItemData) -> anyhow::Result<Arc<PreparedScene>> {
    PREPARED.get_or_try(&item.digest, || PreparedScene::decode(item))
}

/// The body model file of a task (dataset input `body`), parsed once per process.
pub fn body_model(task: &TaskCtx<'_>, file: &str) -> anyhow::Result<Arc<body::BodyModel>> {
    let digest = task.file_digest("body", file)?.to_string();
    MODELS.get_or_try(&digest, || {
        body::BodyModel::load_bytes(task.file("body", file)?, &format!("body/{file}")).map_err(anyhow::Error::from)
    })
}

/// The part sets (feet, soles, hands, ...) of a task's body model file, derived once per
/// process.
pub fn body_parts(task: &TaskCtx<'_>, file: &str) -> anyhow::Result<Arc<body::PartSets>> {
    let model = body_model(task, file)?;
    PARTS.get_or_try(task.file_digest("body", file)?, || {
        model.part_sets(&body::PartOptions::default()).map_err(anyhow::Error::from)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_once_and_evicts_the_oldest() {
        let c: DigestCache<u32> = DigestCache::new(2);
        let mut builds = 0;
        for d in ["a", "a", "b", "a", "c", "a"] {
            c.get_or_try::<()>(d, || {
                builds += 1;
                Ok(1)
            })
            .unwrap();
        }
        assert_eq!(builds, 4, "a, b, c, then a again after eviction");
    }
}
