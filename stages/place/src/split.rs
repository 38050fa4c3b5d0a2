//! `split` (global): scenes and objects to train, val and test before any pairing, disjoint
//! in both, by largest remainder over the configured shares (thesis table 4.2), shuffled by
//! the run's seed. Only ids enter: a scene rerun under the same id keeps its split.

use items::split::{write_split, Assignment, SPLITS};
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

/// `split` (global): scenes and objects to train/val/test, disjoint in both.
pub struct Split;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SplitParams {
    /// train, val, test shares of the scenes (thesis table 4.2: 427 / 27 / 53).
    pub scene_ratios: [f64; 3],
    /// train, val, test shares of the objects (thesis table 4.2: 37 / 4 / 6).
    pub object_ratios: [f64; 3],
}

impl Default for SplitParams {
    fn default() -> Self {
        SplitParams { scene_ratios: [427.0, 27.0, 53.0], object_ratios: [37.0, 4.0, 6.0] }
    }
}

/// Counts per split by largest remainder, so that every split with a positive share gets at
/// least one member when there are enough.
fn split_counts(n: usize, ratios: [f64; 3]) -> [usize; 3] {
    let total: f64 = ratios.iter().map(|r| r.max(0.0)).sum();
    if n == 0 || total <= 0.0 {
        return [n, 0, 0];
    }
    let exact: Vec<f64> = ratios.iter().map(|r| r.max(0.0) / total * n as f64).collect();
    let mut c: [usize; 3] = [0, 1, 2].map(|k| exact[k].floor() as usize);
    let positive = ratios.iter().filter(|r| **r > 0.0).count();
    if n >= positive {
        for k in 0..3 {
            if ratios[k] > 0.0 && c[k] == 0 {
                c[k] = 1;
            }
        }
    }
    while c.iter().sum::<usize>() > n {
        let k = (0..3).max_by_key(|&k| c[k]).expect("three splits");
        c[k] -= 1;
    }
    while c.iter().sum::<usize>() < n {
        let k = (0..3)
            .max_by(|&a, &b| (exact[a] - c[a] as f64).total_cmp(&(exact[b] - c[b] as f64)))
            .expect("three splits");
        c[k] += 1;
    }
    c
}

impl Stage for Split {
    type Params = SplitParams;
    fn info(&self) -> StageInfo {
        let mut metrics = Vec::new();
        for (name, desc) in [
            ("scenes_train", "scenes in train"),
            ("scenes_val", "scenes in val"),
            ("scenes_test", "scenes in test"),
            ("objects_train", "objects in train"),
            ("objects_val", "objects in val"),
            ("objects_test", "objects in test"),
        ] {
            metrics.push(Metric::new(name, MetricType::I64, "", desc));
        }
        StageInfo {
            kind: "split",
            code_version: "1",
            shape: Shape::Global,
            description: "assigns scenes and objects to train/val/test before any pairing",
            inputs: vec![
                Slot { name: "scenes", accepts: "scene", description: "prepared scenes" },
                Slot { name: "objects", accepts: "object", description: "objects" },
            ],
            output: "split",
            metrics,
            datasets: vec![],
        }
    }
    fn plan(&self, _p: &SplitParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        // Only the ids matter: they travel as args, so a rerun of a scene that keeps its id
        // does not reshuffle the split.
        let scenes: Vec<&str> = view.upstream("scenes")?.iter().map(|u| u.key.as_str()).collect();
        let objects: Vec<&str> = view.upstream("objects")?.iter().map(|u| u.key.as_str()).collect();
        Ok(vec![TaskSpec::new("all").args(serde_json::json!({ "scenes": scenes, "objects": objects }))])
    }
    fn run(&self, p: &SplitParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let list = |k: &str| -> Vec<String> {
            task.args[k]
                .as_array()
                .map(|a| a.iter().filter_map(|v| v.as_str().map(String::from)).collect())
                .unwrap_or_default()
        };
        let (mut scenes, mut objects) = (list("scenes"), list("objects"));
        scenes.shuffle(&mut task.rng);
        objects.shuffle(&mut task.rng);
        let mut assignment = Assignment::new();
        let mut out = Outcome::ok();
        for (kind, ids, ratios) in [("scene", &scenes, p.scene_ratios), ("object", &objects, p.object_ratios)] {
            let counts = split_counts(ids.len(), ratios);
            let mut it = ids.iter();
            for (k, n) in counts.iter().enumerate() {
                for id in it.by_ref().take(*n) {
                    assignment.insert((kind.to_string(), id.clone()), SPLITS[k].to_string());
                }
                let metric = format!("{kind}s_{}", SPLITS[k]);
                out = out.metric(&metric, *n);
            }
        }
        Ok(out.part("split.parquet", write_split(&assignment)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use items::split::read_split;

    #[test]
    fn split_is_disjoint_deterministic_and_proportional() {
        let scenes: Vec<String> = (0..20).map(|i| format!("scene{i:04}_00")).collect();
        let objects: Vec<String> = (0..9).map(|i| format!("obj{i}")).collect();
        let args = serde_json::json!({ "scenes": scenes, "objects": objects });
        let run = |seed| {
            let mut ctx = TaskCtx::detached("split", "all", &args, &[], vec![], vec![], seed);
            let out = Split.run(&SplitParams::default(), &mut ctx).unwrap();
            read_split(&out.parts["split.parquet"]).unwrap()
        };
        let a = run(1);
        assert_eq!(a, run(1), "deterministic for a seed");
        assert_ne!(a, run(2), "another seed shuffles");
        assert_eq!(a.len(), 29, "each scene and object exactly once");
        let count = |kind: &str, split: &str| a.iter().filter(|((k, _), s)| k == kind && s.as_str() == split).count();
        assert_eq!(count("scene", "train") + count("scene", "val") + count("scene", "test"), 20);
        assert!(
            count("scene", "train") > count("scene", "test")
                && count("scene", "test") >= 1
                && count("scene", "val") >= 1
        );
        assert!(count("object", "val") >= 1 && count("object", "test") >= 1);
    }

    #[test]
    fn split_counts_follow_ratios_and_fill_every_split() {
        assert_eq!(split_counts(507, [427.0, 27.0, 53.0]), [427, 27, 53]);
        assert_eq!(split_counts(10, [427.0, 27.0, 53.0]).iter().sum::<usize>(), 10);
        assert!(split_counts(10, [427.0, 27.0, 53.0]).iter().all(|&c| c >= 1));
        assert_eq!(split_counts(3, [1.0, 1.0, 1.0]), [1, 1, 1]);
        assert_eq!(split_counts(2, [1.0, 1.0, 1.0]).iter().sum::<usize>(), 2);
        assert_eq!(split_counts(0, [1.0, 1.0, 1.0]), [0, 0, 0]);
    }
}
