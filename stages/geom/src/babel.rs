//! BABEL action labels (`train.json`, `val.json`): walking-segment extraction by the
//! HUMANISE rules, the AMASS path mapping, and resampling of motions to a target rate.

use crate::error::{read_file, Error, Result};
use crate::npz::AmassMotion;
use glam::{Quat, Vec3};
use ndarray::Array2;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// One BABEL sequence (`{sid: {babel_sid, dur, feat_p, url, seq_ann, frame_ann}}`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct BabelSequence {
    #[serde(default)]
    pub babel_sid: Option<serde_json::Value>,
    /// Duration in seconds.
    pub dur: f64,
    /// AMASS path such as `CMU/CMU/141/141_05_poses.npz`.
    pub feat_p: String,
    #[serde(default)]
    pub url: Option<String>,
    #[serde(default)]
    pub seq_ann: Option<BabelAnnotation>,
    /// May be null: only sequence-level labels then.
    #[serde(default)]
    pub frame_ann: Option<BabelAnnotation>,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct BabelAnnotation {
    #[serde(default)]
    pub anntr_id: Option<String>,
    #[serde(default)]
    pub babel_lid: Option<String>,
    #[serde(default)]
    pub mul_act: Option<bool>,
    #[serde(default)]
    pub labels: Vec<BabelLabel>,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
pub struct BabelLabel {
    /// Action categories; null in some entries.
    #[serde(default)]
    pub act_cat: Option<Vec<String>>,
    #[serde(default)]
    pub proc_label: Option<String>,
    #[serde(default)]
    pub raw_label: Option<String>,
    #[serde(default)]
    pub seg_id: Option<String>,
    /// Frame labels only: segment start and end in seconds.
    #[serde(default)]
    pub start_t: Option<f64>,
    #[serde(default)]
    pub end_t: Option<f64>,
}

/// Parses a BABEL label file. A malformed file is reported with the JSON path of the
/// offending value.
pub fn read_babel_bytes(bytes: &[u8], name: &str) -> Result<BTreeMap<String, BabelSequence>> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::format(name, format!("BABEL JSON is not valid UTF-8 (at byte {})", e.valid_up_to())))?;
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de)
        .map_err(|e| Error::format(name, format!("malformed BABEL JSON at `{}`: {}", e.path(), e.inner())))
}

/// Reads a BABEL label file from disk.
pub fn read_babel(path: &Path) -> Result<BTreeMap<String, BabelSequence>> {
    read_babel_bytes(&read_file(path)?, &path.display().to_string())
}

/// The AMASS subsets HUMANISE keeps.
pub const HUMANISE_SUBSETS: [&str; 7] = ["ACCAD", "BMLmovi", "BMLrub", "CMU", "EyesJapanDataset", "MPIHDM05", "KIT"];

/// What to do with a walking segment longer than the maximum.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LongSegments {
    /// Leave it out.
    Drop,
    /// Keep its first `max_s` seconds.
    Crop,
}

/// The walking-segment rules (defaults: HUMANISE's).
#[derive(Debug, Clone, PartialEq)]
pub struct WalkRules {
    pub min_s: f64,
    pub max_s: f64,
    pub long_segments: LongSegments,
    /// AMASS subsets (first component of `feat_p`) to keep; empty keeps all.
    pub subsets: Vec<String>,
}

impl Default for WalkRules {
    fn default() -> Self {
        WalkRules {
            min_s: 1.0,
            max_s: 4.0,
            long_segments: LongSegments::Drop,
            subsets: HUMANISE_SUBSETS.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// A walking segment of one AMASS motion.
#[derive(Debug, Clone, PartialEq)]
pub struct WalkSegment {
    /// The BABEL sequence id (key of the JSON object).
    pub sid: String,
    pub feat_p: String,
    /// The SMPL-X stageii path ([`amass_smplx_path`]).
    pub smplx_path: String,
    pub start_t: f64,
    pub end_t: f64,
    /// True when the segment is the whole clip, taken from the sequence label because the
    /// sequence has no frame labels.
    pub from_sequence_label: bool,
    pub proc_label: Option<String>,
}

/// `\bwalk\b`: "walk" not preceded or followed by a word character.
pub fn mentions_walk(s: &str) -> bool {
    let word = |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_');
    s.match_indices("walk").any(|(i, _)| !word(s[..i].chars().next_back()) && !word(s[i + 4..].chars().next()))
}

fn is_walk(label: &BabelLabel) -> bool {
    label.act_cat.as_ref().is_some_and(|cats| cats.iter().any(|c| mentions_walk(c)))
}

/// Maps a BABEL `feat_p` to the AMASS SMPL-X file the way HUMANISE does: drop the second
/// path component, spaces become `_`, `_poses.` becomes `_stageii.`.
pub fn amass_smplx_path(feat_p: &str) -> String {
    let parts: Vec<&str> = feat_p.split('/').collect();
    let kept: Vec<&str> =
        if parts.len() > 2 { std::iter::once(parts[0]).chain(parts[2..].iter().copied()).collect() } else { parts };
    kept.join("/").replace(' ', "_").replace("_poses.", "_stageii.")
}

/// Walking segments of all sequences, in sequence-id order then time order.
pub fn walking_segments(babel: &BTreeMap<String, BabelSequence>, rules: &WalkRules) -> Vec<WalkSegment> {
    let mut out = Vec::new();
    for (sid, seq) in babel {
        let subset = seq.feat_p.split('/').next().unwrap_or("");
        if !rules.subsets.is_empty() && !rules.subsets.iter().any(|s| s == subset) {
            continue;
        }
        let mut candidates: Vec<(f64, f64, bool, Option<String>)> = Vec::new();
        match &seq.frame_ann {
            Some(frames) => {
                for l in frames.labels.iter().filter(|l| is_walk(l)) {
                    if let (Some(s), Some(e)) = (l.start_t, l.end_t) {
                        candidates.push((s.max(0.0), e.min(seq.dur), false, l.proc_label.clone()));
                    }
                }
            }
            None => {
                if let Some(l) = seq.seq_ann.as_ref().and_then(|a| a.labels.iter().find(|l| is_walk(l))) {
                    candidates.push((0.0, seq.dur, true, l.proc_label.clone()));
                }
            }
        }
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (start, mut end, whole, proc_label) in candidates {
            if !(start.is_finite() && end.is_finite()) || end - start < rules.min_s {
                continue;
            }
            if end - start > rules.max_s {
                match rules.long_segments {
                    LongSegments::Drop => continue,
                    LongSegments::Crop => end = start + rules.max_s,
                }
            }
            out.push(WalkSegment {
                sid: sid.clone(),
                feat_p: seq.feat_p.clone(),
                smplx_path: amass_smplx_path(&seq.feat_p),
                start_t: start,
                end_t: end,
                from_sequence_label: whole,
                proc_label,
            });
        }
    }
    out
}

/// Resamples a motion to `fps` over `[start_t, end_t]` seconds (clamped to the clip).
///
/// Rotations are interpolated per joint by quaternion slerp between the two nearest
/// source frames (axis-angle in and out), translations linearly; output frame i is at
/// `start_t + i / fps`. Slerp rather than nearest-frame, so that 120 → 30 fps keeps the
/// exact source poses at common instants and never duplicates frames from 25 → 30 fps.
///
/// A motion without frames, or a non-positive rate on either side, gives a motion without
/// frames.
pub fn resample(motion: &AmassMotion, start_t: f64, end_t: f64, fps: f64) -> AmassMotion {
    let n = motion.frame_count();
    let src = motion.mocap_frame_rate;
    let width = motion.poses.ncols();
    if n == 0 || !(fps > 0.0 && fps.is_finite()) || !(src > 0.0 && src.is_finite()) || motion.trans.nrows() < n {
        return AmassMotion {
            poses: Array2::zeros((0, width)),
            trans: Array2::zeros((0, 3)),
            betas: motion.betas.clone(),
            mocap_frame_rate: fps,
            gender: motion.gender.clone(),
            surface_model_type: motion.surface_model_type.clone(),
        };
    }
    let last_t = (n.saturating_sub(1)) as f64 / src;
    let start = start_t.clamp(0.0, last_t);
    let end = end_t.clamp(start, last_t);
    // A little slack so that an end time on a frame boundary keeps that frame.
    let out_n = ((end - start) * fps + 1e-6).floor() as usize + 1;
    let joints = width / 3;
    let mut poses = Array2::<f32>::zeros((out_n, width));
    let mut trans = Array2::<f32>::zeros((out_n, 3));
    for i in 0..out_n {
        let f = (start + i as f64 / fps) * src;
        let f0 = (f.floor() as usize).min(n - 1);
        let f1 = (f0 + 1).min(n - 1);
        let w = if f1 == f0 { 0.0 } else { (f - f0 as f64).clamp(0.0, 1.0) as f32 };
        for j in 0..joints {
            let aa = |fr: usize| {
                Vec3::new(motion.poses[[fr, 3 * j]], motion.poses[[fr, 3 * j + 1]], motion.poses[[fr, 3 * j + 2]])
            };
            let r = if w == 0.0 {
                aa(f0)
            } else {
                let q0 = Quat::from_scaled_axis(aa(f0));
                let q1 = Quat::from_scaled_axis(aa(f1));
                // Shortest arc, so that an axis-angle sign flip between frames does not spin.
                let q1 = if q0.dot(q1) < 0.0 { -q1 } else { q1 };
                q0.slerp(q1, w).to_scaled_axis()
            };
            poses[[i, 3 * j]] = r.x;
            poses[[i, 3 * j + 1]] = r.y;
            poses[[i, 3 * j + 2]] = r.z;
        }
        for k in 0..3 {
            trans[[i, k]] = motion.trans[[f0, k]] * (1.0 - w) + motion.trans[[f1, k]] * w;
        }
    }
    AmassMotion {
        poses,
        trans,
        betas: motion.betas.clone(),
        mocap_frame_rate: fps,
        gender: motion.gender.clone(),
        surface_model_type: motion.surface_model_type.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array;

    const SAMPLE: &str = r#"{
      "7": {"babel_sid": 7, "dur": 10.0, "feat_p": "CMU/CMU/141/141_05_poses.npz", "url": "u",
            "seq_ann": {"anntr_id": "a", "babel_lid": "l", "mul_act": true, "labels": [{"act_cat": ["walk"], "proc_label": "walk", "raw_label": "walk", "seg_id": "s"}]},
            "frame_ann": {"anntr_id": "a", "babel_lid": "l", "mul_act": true, "labels": [
              {"act_cat": ["walk", "forward movement"], "proc_label": "walk forward", "raw_label": "x", "seg_id": "1", "start_t": 2.0, "end_t": 4.5},
              {"act_cat": ["walking"], "proc_label": "not a match", "raw_label": "x", "seg_id": "2", "start_t": 5.0, "end_t": 7.0},
              {"act_cat": ["stand"], "proc_label": "stand", "raw_label": "x", "seg_id": "3", "start_t": 0.0, "end_t": 2.0},
              {"act_cat": ["walk"], "proc_label": "too short", "raw_label": "x", "seg_id": "4", "start_t": 7.0, "end_t": 7.5},
              {"act_cat": ["walk"], "proc_label": "too long", "raw_label": "x", "seg_id": "5", "start_t": 0.5, "end_t": 9.9},
              {"act_cat": null, "proc_label": null, "raw_label": null, "seg_id": "6", "start_t": 1.0, "end_t": 3.0}]}},
      "8": {"babel_sid": 8, "dur": 3.2, "feat_p": "BMLmovi/BMLmovi/Subject_1_F_MoSh/Subject_1_F_1_poses.npz", "url": "u",
            "seq_ann": {"labels": [{"act_cat": ["turn", "walk"], "proc_label": "walk and turn", "raw_label": "x", "seg_id": "s"}]},
            "frame_ann": null},
      "9": {"babel_sid": 9, "dur": 3.0, "feat_p": "SFU/SFU/0005/0005_Walking001_poses.npz", "url": "u",
            "seq_ann": {"labels": [{"act_cat": ["walk"], "proc_label": "walk", "raw_label": "x", "seg_id": "s"}]},
            "frame_ann": null}
    }"#;

    #[test]
    fn walking_segments_follow_the_humanise_rules() {
        let babel = read_babel_bytes(SAMPLE.as_bytes(), "train.json").unwrap();
        let segs = walking_segments(&babel, &WalkRules::default());
        let summary: Vec<(&str, f64, f64, bool)> =
            segs.iter().map(|s| (s.sid.as_str(), s.start_t, s.end_t, s.from_sequence_label)).collect();
        // 7: the 2.5 s "walk" frame label only ("walking" is not \bwalk\b, short and long
        // ones are dropped); 8: no frame labels, whole 3.2 s clip from the sequence label;
        // 9: SFU is not a HUMANISE subset.
        assert_eq!(summary, vec![("7", 2.0, 4.5, false), ("8", 0.0, 3.2, true)]);
        assert_eq!(segs[0].smplx_path, "CMU/141/141_05_stageii.npz");
        assert_eq!(segs[1].smplx_path, "BMLmovi/Subject_1_F_MoSh/Subject_1_F_1_stageii.npz");
        let crop = WalkRules { long_segments: LongSegments::Crop, ..Default::default() };
        let segs = walking_segments(&babel, &crop);
        assert!(segs.iter().any(|s| s.start_t == 0.5 && s.end_t == 4.5));
    }

    #[test]
    fn walk_word_boundaries_and_path_mapping() {
        assert!(mentions_walk("walk") && mentions_walk("fast walk") && mentions_walk("walk-back"));
        assert!(!mentions_walk("walking") && !mentions_walk("sidewalk") && !mentions_walk("walks"));
        assert_eq!(
            amass_smplx_path("Eyes Japan Dataset/Eyes Japan Dataset/aita/walk-01-normal-aita_poses.npz"),
            "Eyes_Japan_Dataset/aita/walk-01-normal-aita_stageii.npz"
        );
    }

    #[test]
    fn malformed_babel_names_file_and_path() {
        let e = read_babel_bytes(br#"{"7": {"dur": "long", "feat_p": "x"}}"#, "val.json").unwrap_err().to_string();
        assert!(e.contains("val.json") && e.contains("7.dur"), "{e}");
        let e = read_babel_bytes(b"{\"7\": {", "val.json").unwrap_err().to_string();
        assert!(e.contains("val.json") && e.contains("malformed"), "{e}");
        let e = read_babel_bytes(b"{\"\xff\": 1}", "val.json").unwrap_err().to_string();
        assert!(e.contains("val.json") && e.contains("UTF-8"), "{e}");
    }

    fn motion(n: usize, fps: f64) -> AmassMotion {
        AmassMotion {
            // Joint 0 turns about z at 1 rad/s; the rest stay still.
            poses: Array::from_shape_fn((n, 165), |(f, k)| if k == 2 { f as f32 / fps as f32 } else { 0.0 }),
            trans: Array::from_shape_fn((n, 3), |(f, k)| if k == 0 { f as f32 / fps as f32 } else { 0.0 }),
            betas: vec![0.0; 16],
            mocap_frame_rate: fps,
            gender: None,
            surface_model_type: None,
        }
    }

    #[test]
    fn resampling_120_to_30_fps_keeps_common_frames() {
        let m = motion(481, 120.0);
        let r = resample(&m, 1.0, 3.0, 30.0);
        assert_eq!(r.frame_count(), 61);
        assert_eq!(r.mocap_frame_rate, 30.0);
        for i in 0..61 {
            let t = 1.0 + i as f32 / 30.0;
            assert!((r.poses[[i, 2]] - t).abs() < 1e-4, "frame {i}");
            assert!((r.trans[[i, 0]] - t).abs() < 1e-4);
        }
    }

    #[test]
    fn resampling_up_interpolates_rotations() {
        let m = motion(26, 25.0);
        let r = resample(&m, 0.0, 1.0, 30.0);
        assert_eq!(r.frame_count(), 31);
        for i in 0..31 {
            assert!((r.poses[[i, 2]] - i as f32 / 30.0).abs() < 1e-4, "frame {i}: {}", r.poses[[i, 2]]);
        }
        // Past the clip end the interval is clamped.
        assert_eq!(resample(&m, 0.5, 9.0, 30.0).frame_count(), 16);
        assert_eq!(resample(&m, 0.0, 1.0, 0.0).frame_count(), 0);
        assert_eq!(resample(&motion(0, 30.0), 0.0, 1.0, 30.0).frame_count(), 0);
    }
}
