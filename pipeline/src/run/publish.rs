//! Publishing: a stage's outputs materialised as plain files under `DIR/<publish>/`.

use crate::dag::Node;
use crate::hash::digest_bytes;
use crate::stage::Shape;
use crate::store::StoreError;

use super::{Exec, StageState};

impl Exec<'_> {
    /// Materialises a stage's outputs under `DIR/<publish>/`: `<part>` for a global stage,
    /// `<item>/<part>` otherwise. Unchanged files are not rewritten.
    pub(super) fn publish(&self, node: &Node, s: &StageState, dir: &str) -> Result<(), StoreError> {
        let base = self.store.root().join(dir);
        for it in &s.items {
            let Some(m) = &it.manifest else { continue };
            for (name, part) in &m.parts {
                let path =
                    if node.info.shape == Shape::Global { base.join(name) } else { base.join(&it.task.key).join(name) };
                let same = std::fs::read(&path).map(|b| digest_bytes(&b) == part.digest).unwrap_or(false);
                if !same {
                    let bytes = self.store.read_blob(part)?;
                    self.store.write_atomic(&path, &bytes)?;
                }
            }
        }
        Ok(())
    }
}
