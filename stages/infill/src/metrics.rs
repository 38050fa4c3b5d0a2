//! Motion-quality measures over a span of frames, defined as `pen_filter` defines them
//! (scene/src/filter.rs), so that the infill's audit and the filter's are comparable:
//! - floor contact of a foot in a frame: its lowest vertex within `contact_height_m` of the
//!   floor and its centre moving slower than `contact_speed_mps` (to the next frame);
//! - foot skating: mean horizontal travel per frame of a foot in contact in both frames, cm;
//! - jerk: mean norm of the third finite difference of the 22 body joints, m/s^3;
//! - root speed: largest root step between frames times the frame rate, m/s;
//! - scene penetration: share of body vertices in occupied voxels, mean over frames, %.

use std::ops::Range;

use body::{BodyModel, ShapedBody};
use items::Motion;

/// Which frames each measure looks at.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Spans {
    /// Frames whose penetration is averaged.
    pub frames: Range<usize>,
    /// Frames f whose step from f - 1 counts (skating, root speed).
    pub steps: Range<usize>,
    /// Frames f whose window f - 3 ..= f counts (jerk).
    pub jerk: Range<usize>,
}

impl Spans {
    /// The transition between known frames `a` (last before) and `b` (first after) of an
    /// `n`-frame motion: the frames strictly between them, every step from `a` to `b`, and
    /// every jerk window that contains a transition frame.
    pub fn transition(a: usize, b: usize, n: usize) -> Spans {
        Spans { frames: a + 1..b, steps: a + 1..(b + 1).min(n), jerk: (a + 1).max(3)..(b + 3).min(n) }
    }
    /// Every frame of an `n`-frame motion (a walk's own figures).
    pub fn whole(n: usize) -> Spans {
        Spans { frames: 0..n, steps: 1.min(n)..n, jerk: 3.min(n)..n }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Quality {
    pub foot_skate_cm: f64,
    pub jerk: f64,
    pub max_root_speed_mps: f64,
    pub scene_penetration_pct: f64,
}

/// The contact thresholds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactRule {
    pub height_m: f64,
    pub speed_mps: f64,
}

/// Measures `motion` over `spans`. `feet` are the left and right foot vertex sets,
/// `occupied` the scene's occupancy (none: penetration 0).
#[allow(clippy::too_many_arguments)]
pub fn quality(
    motion: &Motion,
    spans: &Spans,
    model: &BodyModel,
    shaped: &ShapedBody,
    feet: [&[u32]; 2],
    floor: &dyn Fn(f64, f64) -> f64,
    occupied: Option<&dyn Fn([f32; 3]) -> bool>,
    rule: ContactRule,
) -> anyhow::Result<Quality> {
    let n = motion.frames();
    anyhow::ensure!(
        spans.frames.end <= n && spans.steps.end <= n && spans.jerk.end <= n,
        "spans past the motion's {n} frames"
    );
    let first = [spans.frames.start, spans.steps.start.saturating_sub(1), spans.jerk.start.saturating_sub(3)]
        .into_iter()
        .min()
        .unwrap_or(0);
    let last = [spans.frames.end, spans.steps.end, spans.jerk.end].into_iter().max().unwrap_or(0);
    // One frame past the spans for the speed of the last frame's contact.
    let last = (last + 1).min(n);
    if last <= first {
        return Ok(Quality::default());
    }
    let m = last - first;
    let poses = ndarray::Array2::from_shape_fn((m, 165), |(i, k)| motion.poses[first + i][k] as f64);
    let transl = ndarray::Array2::from_shape_fn((m, 3), |(i, k)| motion.transl[first + i][k] as f64);
    let posed = model.forward_batch(shaped, poses.view(), transl.view())?;
    let nv = model.num_vertices();
    let fps = motion.fps;
    // Foot lowest height and centre per local frame.
    let mut lowest = vec![[0f64; 2]; m];
    let mut centre = vec![[[0f64; 3]; 2]; m];
    for f in 0..m {
        for (k, foot) in feet.iter().enumerate() {
            let mut low = f64::INFINITY;
            let mut c = [0f64; 3];
            for &v in foot.iter() {
                let q = [0, 1, 2].map(|cc| posed.vertices[[f, v as usize, cc]]);
                low = low.min(q[2] - floor(q[0], q[1]));
                for cc in 0..3 {
                    c[cc] += q[cc] / foot.len().max(1) as f64;
                }
            }
            lowest[f][k] = low;
            centre[f][k] = c;
        }
    }
    let contact = |f: usize, k: usize| -> bool {
        let g = if f + 1 < m { f + 1 } else { f.saturating_sub(1) };
        let d = (0..3).map(|c| (centre[g][k][c] - centre[f][k][c]).powi(2)).sum::<f64>().sqrt();
        let speed = if g == f { 0.0 } else { d * fps };
        lowest[f][k] < rule.height_m && speed < rule.speed_mps
    };
    let (mut skate, mut skate_n) = (0.0, 0usize);
    let mut max_speed = 0f64;
    for f in spans.steps.clone() {
        let (l, p) = (f - first, f - 1 - first);
        for k in 0..2 {
            if contact(l, k) && contact(p, k) {
                skate += (centre[l][k][0] - centre[p][k][0]).hypot(centre[l][k][1] - centre[p][k][1]);
                skate_n += 1;
            }
        }
        let step = (0..3).map(|c| ((motion.transl[f][c] - motion.transl[f - 1][c]) as f64).powi(2)).sum::<f64>().sqrt();
        max_speed = max_speed.max(step * fps);
    }
    let (mut jerk, mut jerk_n) = (0.0, 0usize);
    for f in spans.jerk.clone() {
        let l = f - first;
        for j in 0..22 {
            let d = [0, 1, 2].map(|c| {
                posed.joints[[l, j, c]] - 3.0 * posed.joints[[l - 1, j, c]] + 3.0 * posed.joints[[l - 2, j, c]]
                    - posed.joints[[l - 3, j, c]]
            });
            jerk += (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * fps.powi(3);
            jerk_n += 1;
        }
    }
    let mut pen = 0.0;
    if let Some(occ) = occupied {
        for f in spans.frames.clone() {
            let l = f - first;
            let inside = (0..nv).filter(|&v| occ([0, 1, 2].map(|c| posed.vertices[[l, v, c]] as f32))).count();
            pen += 100.0 * inside as f64 / nv.max(1) as f64;
        }
    }
    Ok(Quality {
        foot_skate_cm: if skate_n > 0 { 100.0 * skate / skate_n as f64 } else { 0.0 },
        jerk: if jerk_n > 0 { jerk / jerk_n as f64 } else { 0.0 },
        max_root_speed_mps: max_speed,
        scene_penetration_pct: if spans.frames.is_empty() { 0.0 } else { pen / spans.frames.len() as f64 },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_of_a_transition() {
        let s = Spans::transition(9, 40, 50);
        assert_eq!((s.frames, s.steps, s.jerk), (10..40, 10..41, 10..43));
        let s = Spans::transition(1, 3, 4);
        assert_eq!((s.frames, s.steps, s.jerk), (2..3, 2..4, 3..4));
        assert_eq!(Spans::whole(2).jerk, 2..2);
    }
}
