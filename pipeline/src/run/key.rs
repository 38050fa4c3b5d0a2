//! Action keys: what a task's result depends on, and nothing else (stage kind, code version,
//! canonical params, upstream result digests, dataset file digests, item key, run seed).

use crate::dag::Node;
use crate::hash::{Digest, KeyHasher};
use crate::stage::{Dep, TaskSpec};

use super::{Exec, StageState, Status};

/// Why a task could not get an action key.
pub(super) enum Blocked {
    Skipped(String),
    Pending,
}

impl Exec<'_> {
    /// (action key, inputs digest, lineage root: the shard root of the first upstream item of
    /// the same step, `None` when no upstream item is of this step).
    #[allow(clippy::type_complexity)]
    pub(super) fn action_key(
        &self,
        idx: usize,
        node: &Node,
        task: &TaskSpec,
        prev: &[StageState],
        ups: &[(&String, usize)],
    ) -> Result<(Digest, Digest, Option<String>), (Blocked, Option<String>)> {
        let mut inputs = KeyHasher::new("mogras-inputs-v1");
        let args = serde_json::to_string(&crate::hash::canonical_json(&task.args).expect("json")).expect("json");
        inputs.str(&args);
        let mut root = None;
        let mut pending = false;
        for dep in &task.deps {
            match dep {
                Dep::Item { slot, key } => {
                    let Some((_, u)) = ups.iter().find(|(s, _)| *s == slot) else {
                        return Err((
                            Blocked::Skipped(format!(
                                "the task names slot `{slot}`, which stage `{}` does not bind",
                                node.name
                            )),
                            root,
                        ));
                    };
                    let up = &self.p.nodes[*u];
                    let Some(item) = prev[*u].get(key) else {
                        return Err((Blocked::Skipped(format!("upstream `{}` has no item `{key}`", up.name)), root));
                    };
                    if root.is_none() && self.step_of[*u] == self.step_of[idx] {
                        root = Some(item.shard_root.clone());
                    }
                    match item.status {
                        Status::Ok => {
                            let m = item.manifest.as_ref().expect("ok items have manifests");
                            inputs.str("item").str(slot).str(key).str(&m.result);
                        }
                        Status::Rejected => {
                            return Err((
                                Blocked::Skipped(format!("upstream `{}` item `{key}` was rejected", up.name)),
                                root,
                            ))
                        }
                        Status::Failed | Status::Skipped => {
                            return Err((
                                Blocked::Skipped(format!("upstream `{}` item `{key}` {}", up.name, item.status.word())),
                                root,
                            ))
                        }
                        Status::Pending => pending = true,
                    }
                }
                Dep::File { input, path } => match self.files.digest(input, path) {
                    Ok(d) => {
                        inputs.str("file").str(input).str(path).str(&d);
                    }
                    Err(e) => return Err((Blocked::Skipped(format!("dataset file `{input}:{path}`: {e}")), root)),
                },
            }
        }
        if pending {
            return Err((Blocked::Pending, root));
        }
        let inputs = inputs.finish();
        let action = KeyHasher::new("mogras-action-v1")
            .str(node.info.kind)
            .str(node.info.code_version)
            .str(&node.params_digest)
            .str(&node.name)
            .str(&task.key)
            .str(&self.p.seed.to_string())
            .str(&inputs)
            .finish();
        Ok((action, inputs, root))
    }
}
