//! Verified artifact bytes kept for the rest of a run.
//!
//! Every task reads the parts of its upstream items from the store and checks their digest.
//! Some of those items are read by thousands of tasks: a scene (its mesh, collision copy and
//! occupancy grid, about 12 MB each on the `mogras` preset) is an input of every placement,
//! walk alignment, grasp, infill and filter task in it: about 10,800 reads of 11.7 MB on
//! average, each hashed again. Large parts are therefore kept here once read and verified, up
//! to a byte budget, least recently used out first. On the preset, run side by side, this
//! halved the engine's and idle core time (115.5 → 57.3 s) and cut the wall time from 776.9
//! to 746.4 s (docs/engine.md). An artifact's bytes never change under its digest, so a kept
//! copy is exactly what the store would return; a part that is corrupt or missing on disk is
//! never kept (the caller repairs it as before).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Parts at least this large are kept (smaller ones cost little to read again).
pub(super) const MIN_KEPT_BYTES: u64 = 256 * 1024;
/// Bytes kept at most.
pub(super) const BUDGET_BYTES: u64 = 1 << 30;

pub(super) struct BlobCache {
    inner: Mutex<Inner>,
    budget: u64,
    min_size: u64,
}

#[derive(Default)]
struct Inner {
    /// Digest → (bytes, last use).
    map: HashMap<String, (Arc<Vec<u8>>, u64)>,
    bytes: u64,
    tick: u64,
}

impl BlobCache {
    pub(super) fn new(budget: u64, min_size: u64) -> BlobCache {
        BlobCache { inner: Mutex::new(Inner::default()), budget, min_size }
    }

    /// The kept bytes of `digest`, if any.
    pub(super) fn get(&self, digest: &str) -> Option<Arc<Vec<u8>>> {
        let mut g = self.inner.lock().expect("lock");
        g.tick += 1;
        let tick = g.tick;
        g.map.get_mut(digest).map(|(b, last)| {
            *last = tick;
            b.clone()
        })
    }

    /// Keeps verified `bytes` of `digest` when they are large enough and fit the budget,
    /// dropping the least recently used parts to make room.
    pub(super) fn insert(&self, digest: &str, bytes: &Arc<Vec<u8>>) {
        let size = bytes.len() as u64;
        if size < self.min_size || size > self.budget {
            return;
        }
        let mut g = self.inner.lock().expect("lock");
        if g.map.contains_key(digest) {
            return;
        }
        while g.bytes + size > self.budget {
            let Some(oldest) = g.map.iter().min_by_key(|(_, (_, last))| *last).map(|(k, _)| k.clone()) else {
                break;
            };
            if let Some((b, _)) = g.map.remove(&oldest) {
                g.bytes -= b.len() as u64;
            }
        }
        g.tick += 1;
        let tick = g.tick;
        g.map.insert(digest.to_string(), (bytes.clone(), tick));
        g.bytes += size;
    }

    /// Bytes kept now.
    #[cfg(test)]
    fn kept_bytes(&self) -> u64 {
        self.inner.lock().expect("lock").bytes
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(n: usize, v: u8) -> Arc<Vec<u8>> {
        Arc::new(vec![v; n])
    }

    #[test]
    fn small_parts_are_not_kept_and_large_ones_are() {
        let c = BlobCache::new(1000, 100);
        c.insert("small", &blob(99, 1));
        assert!(c.get("small").is_none());
        c.insert("large", &blob(100, 2));
        assert_eq!(c.get("large").unwrap().as_slice(), &[2u8; 100][..]);
        // A part larger than the whole budget is not kept either.
        c.insert("huge", &blob(1001, 3));
        assert!(c.get("huge").is_none());
        assert_eq!(c.kept_bytes(), 100);
    }

    #[test]
    fn the_budget_holds_and_the_least_recently_used_part_goes_first() {
        let c = BlobCache::new(1000, 100);
        c.insert("a", &blob(400, 1));
        c.insert("b", &blob(400, 2));
        // `a` used after `b`: `b` is the one dropped for `c`.
        assert!(c.get("a").is_some());
        c.insert("c", &blob(400, 3));
        assert!(c.get("b").is_none(), "the least recently used part is dropped");
        assert_eq!(c.get("a").unwrap()[0], 1);
        assert_eq!(c.get("c").unwrap()[0], 3);
        assert_eq!(c.kept_bytes(), 800);
        // Inserting a digest already kept changes nothing.
        c.insert("c", &blob(400, 9));
        assert_eq!(c.get("c").unwrap()[0], 3);
        assert_eq!(c.kept_bytes(), 800);
    }
}
