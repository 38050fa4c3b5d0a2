//! `walk_clips` (source): BABEL walking segments of AMASS SMPL-X motions, resampled to the
//! pipeline's frame rate and checked (METHOD.md 1): a segment is rejected, with its reason,
//! for NaN or inf in the motion, a low source frame rate, too few frames once resampled, a
//! teleporting root or too little travel to be walking.

use items::Motion;
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

/// `walk_clips` (source): BABEL walking segments of AMASS SMPL-X motions, resampled.
pub struct WalkClips;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkClipsParams {
    /// BABEL label files inside the `babel` input.
    pub label_files: Vec<String>,
    pub min_seconds: f64,
    pub max_seconds: f64,
    /// AMASS subsets kept (HUMANISE's list by default); empty keeps all.
    pub subsets: Vec<String>,
    pub fps: f64,
    /// Source motions below this frame rate are rejected.
    pub min_source_fps: f64,
    /// A root step larger than this between output frames is a teleport.
    pub max_root_step_m: f32,
    /// A clip whose root travels less than this (xy) is not walking.
    pub min_travel_m: f32,
    /// Keep at most this many clips (0 = all), the first by key.
    pub max_clips: usize,
}

impl Default for WalkClipsParams {
    fn default() -> Self {
        let r = geom::babel::WalkRules::default();
        WalkClipsParams {
            label_files: vec!["train.json".into(), "val.json".into()],
            min_seconds: r.min_s,
            max_seconds: r.max_s,
            subsets: r.subsets,
            fps: 30.0,
            min_source_fps: 30.0,
            max_root_step_m: 0.5,
            min_travel_m: 0.3,
            max_clips: 0,
        }
    }
}

impl Stage for WalkClips {
    type Params = WalkClipsParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "walk_clips",
            code_version: "1",
            shape: Shape::Source,
            description: "BABEL walking segments of AMASS SMPL-X motions, resampled, checked",
            inputs: vec![],
            output: "walk_clip",
            metrics: vec![
                Metric::new("frames", MetricType::I64, "", "frames after resampling"),
                Metric::new("duration_s", MetricType::F64, "s", "segment length"),
                Metric::new("source_fps", MetricType::F64, "Hz", "frame rate of the AMASS file"),
                Metric::new("travel_m", MetricType::F64, "m", "root travel in xy over the clip"),
                Metric::new("max_root_step_m", MetricType::F64, "m", "largest root step between output frames"),
                Metric::new("babel_sid", MetricType::Str, "", "BABEL sequence id"),
                Metric::new("label", MetricType::Str, "", "BABEL processed label"),
            ],
            datasets: vec!["babel", "amass"],
        }
    }
    fn plan(&self, p: &WalkClipsParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        let rules = geom::babel::WalkRules {
            min_s: p.min_seconds,
            max_s: p.max_seconds,
            subsets: p.subsets.clone(),
            ..Default::default()
        };
        let mut tasks = Vec::new();
        for file in &p.label_files {
            if !view.file_exists("babel", file) {
                continue;
            }
            let bytes = view.read_file("babel", file)?;
            let babel = geom::babel::read_babel_bytes(&bytes, &format!("babel/{file}"))?;
            for seg in geom::babel::walking_segments(&babel, &rules) {
                let key = format!("{}_{:05}", seg.sid, (seg.start_t * 1000.0).round() as i64);
                let t = TaskSpec::new(format!("walk_{key}")).args(serde_json::json!({
                    "sid": seg.sid, "path": seg.smplx_path, "start_t": seg.start_t, "end_t": seg.end_t,
                    "label": seg.proc_label.clone().unwrap_or_default(),
                }));
                // A segment whose AMASS file is absent is planned anyway: it fails with the path.
                tasks.push(t.file("amass", &seg.smplx_path));
            }
        }
        if tasks.is_empty() && !p.label_files.iter().any(|f| view.file_exists("babel", f)) {
            anyhow::bail!("none of the BABEL label files {:?} exists in the `babel` input", p.label_files);
        }
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        tasks.dedup_by(|a, b| a.key == b.key);
        if p.max_clips > 0 {
            tasks.truncate(p.max_clips);
        }
        Ok(tasks)
    }
    fn run(&self, p: &WalkClipsParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let a = task.args;
        let path = a["path"].as_str().unwrap_or_default();
        let (start, end) = (a["start_t"].as_f64().unwrap_or(0.0), a["end_t"].as_f64().unwrap_or(0.0));
        let amass = match geom::npz::read_amass_bytes(task.file("amass", path)?, &format!("amass/{path}")) {
            Ok(m) => m,
            // The reader refuses non-finite arrays (a format error); for clip selection that
            // is a rejection with its reason (METHOD.md 1), not a failure of the run.
            Err(geom::Error::Format { problem, .. }) if problem.contains("not finite") => {
                return Ok(Outcome::rejected(format!("NaN or inf in the motion: {problem}"))
                    .metric("babel_sid", a["sid"].as_str().unwrap_or_default()));
            }
            Err(e) => return Err(e.into()),
        };
        let base = Outcome::ok()
            .metric("duration_s", end - start)
            .metric("source_fps", amass.mocap_frame_rate)
            .metric("babel_sid", a["sid"].as_str().unwrap_or_default())
            .metric("label", a["label"].as_str().unwrap_or_default());
        let reject = |reason: String| Outcome { rejected: Some(reason), ..base.clone() };
        if amass.poses.iter().chain(amass.trans.iter()).any(|v| !v.is_finite()) {
            return Ok(reject("NaN or inf in the motion".into()));
        }
        if amass.mocap_frame_rate < p.min_source_fps {
            return Ok(reject(format!("low frame rate: {} Hz < {} Hz", amass.mocap_frame_rate, p.min_source_fps)));
        }
        let res = geom::babel::resample(&amass, start, end, p.fps);
        let motion = Motion::from_amass(&res);
        if (motion.frames() as f64) < p.min_seconds * p.fps - 1.0 {
            return Ok(reject(format!(
                "too short: {} frames after resampling (the motion file ends at {:.2} s)",
                motion.frames(),
                amass.frame_count() as f64 / amass.mocap_frame_rate
            )));
        }
        let mut max_step = 0f32;
        for w in motion.transl.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2) + (w[1][2] - w[0][2]).powi(2)).sqrt();
            max_step = max_step.max(d);
        }
        let (f, l) = (motion.transl[0], motion.transl[motion.frames() - 1]);
        let travel = (l[0] - f[0]).hypot(l[1] - f[1]);
        let out = base
            .metric("frames", motion.frames())
            .metric("travel_m", travel as f64)
            .metric("max_root_step_m", max_step as f64);
        if max_step > p.max_root_step_m {
            return Ok(Outcome {
                rejected: Some(format!(
                    "teleporting root: a {max_step:.2} m step between frames (> {} m)",
                    p.max_root_step_m
                )),
                ..out
            });
        }
        if travel < p.min_travel_m {
            return Ok(Outcome {
                rejected: Some(format!("not walking: the root travels {travel:.2} m (< {} m)", p.min_travel_m)),
                ..out
            });
        }
        Ok(out.part("motion.parquet", motion.to_parquet()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pipeline::Dep;

    /// An AMASS motion walking along +x at `speed` m/s (pose zero), `seconds` long.
    fn amass(seconds: f64, fps: f64, speed: f32) -> geom::npz::AmassMotion {
        let n = (seconds * fps) as usize + 1;
        let poses = ndarray::Array2::<f32>::zeros((n, 165));
        let trans = ndarray::Array2::from_shape_fn((n, 3), |(i, k)| {
            if k == 0 {
                speed * i as f32 / fps as f32
            } else if k == 2 {
                0.9
            } else {
                0.0
            }
        });
        geom::npz::AmassMotion {
            poses,
            trans,
            betas: vec![0.0; 16],
            mocap_frame_rate: fps,
            gender: Some("neutral".into()),
            surface_model_type: Some("smplx".into()),
        }
    }

    fn run_clip(m: &geom::npz::AmassMotion, start: f64, end: f64) -> Outcome {
        let bytes = geom::npz::write_amass_bytes(m).unwrap();
        let args = serde_json::json!({ "sid": "1", "path": "S/a_stageii.npz", "start_t": start, "end_t": end, "label": "walk" });
        let deps = vec![Dep::File { input: "amass".into(), path: "S/a_stageii.npz".into() }];
        let mut ctx = TaskCtx::detached(
            "clips",
            "walk_1_00000",
            &args,
            &deps,
            vec![],
            vec![("amass".into(), "S/a_stageii.npz".into(), bytes)],
            0,
        );
        WalkClips.run(&WalkClipsParams::default(), &mut ctx).unwrap()
    }

    #[test]
    fn walk_clips_rejects_with_reasons() {
        let good = run_clip(&amass(3.0, 120.0, 1.2), 0.5, 2.5);
        assert!(good.rejected.is_none(), "{:?}", good.rejected);
        assert!(good.parts.contains_key("motion.parquet"));
        let mut nan = amass(3.0, 120.0, 1.2);
        nan.trans[[10, 1]] = f32::NAN;
        assert!(run_clip(&nan, 0.5, 2.5).rejected.unwrap().contains("NaN"));
        assert!(run_clip(&amass(3.0, 24.0, 1.2), 0.5, 2.5).rejected.unwrap().contains("low frame rate"));
        let mut jump = amass(3.0, 120.0, 1.2);
        for i in 150..jump.trans.nrows() {
            jump.trans[[i, 1]] += 1.0;
        }
        assert!(run_clip(&jump, 0.5, 2.5).rejected.unwrap().contains("teleporting root"));
        assert!(run_clip(&amass(3.0, 120.0, 0.05), 0.5, 2.5).rejected.unwrap().contains("not walking"));
        // The segment runs past the end of the motion file: too short once resampled.
        assert!(run_clip(&amass(1.2, 120.0, 1.2), 0.9, 2.9).rejected.unwrap().contains("too short"));
    }
}
