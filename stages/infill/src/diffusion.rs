//! Diffusion inpainting (METHOD.md 6, PriorMDM-style): a denoiser predicts the clean motion
//! x0 from a noisy one; at every sampling step the known frames overwrite that prediction,
//! and the known frames of x_t carry no noise (they are sqrt(alpha_bar_t) times the known
//! features, as PriorMDM's masked `q_sample`). The final sample is the last x0 prediction,
//! and the known frames of the output motion are copied from the input, never decoded.
//!
//! # Features (the denoiser's contract)
//! One row per frame, [`FEATURES`] = 333 values, raw (not normalised; a model trained on
//! normalised data carries its normalisation inside the graph):
//! - 0..3: the root translation (m, z up) minus the x, y of the anchor frame's translation
//!   (the known frame before the first gap; z is kept absolute, the floor is at z = 0);
//! - 3..333: for each of the 55 SMPL-X joints in model order (root, 21 body joints, jaw,
//!   eyes, 15 + 15 finger joints), its local rotation in the 6D representation of
//!   `pytorch3d.transforms.matrix_to_rotation_6d` (the first two rows of the matrix).
//!
//! # Sampling
//! Cosine schedule (Nichol and Dhariwal 2021) of `train_steps` steps; `steps` timesteps evenly
//! spaced from `train_steps - 1` down to 0; generalised DDIM updates with `eta` (1 = the
//! ancestral sampler of the respaced DDPM, PriorMDM's; 0 = deterministic DDIM); fresh noise
//! only on unknown frames. Every random number comes from the generator handed in.

use anyhow::{bail, ensure};
use glam::{DMat3, DQuat};
use items::Motion;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::classical::{check_input, gaps};
use crate::rot::{aa_from_quat, from_6d, quat_from_aa, to_6d};

/// Features per frame: root translation and 55 joints in 6D.
pub const FEATURES: usize = 3 + 55 * 6;

/// A model of the clean motion given a noisy one.
pub trait Denoiser {
    /// Frames the model takes per call when it has a fixed window (`None`: any length).
    fn window(&self) -> Option<usize>;
    /// x0 prediction for `x_t` (frames x [`FEATURES`], row-major) at timestep `t` of the
    /// training schedule; `known` holds the known frames' features (zeros elsewhere) and
    /// `mask` is 1 on known frames, 0 elsewhere (one value per frame).
    fn predict_x0(
        &mut self,
        x_t: &[f32],
        t: usize,
        known: &[f32],
        mask: &[f32],
        frames: usize,
    ) -> anyhow::Result<Vec<f32>>;
}

/// The sampler's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SamplerSettings {
    /// Length of the model's training schedule.
    pub train_steps: usize,
    /// Sampling steps (at most `train_steps`).
    pub steps: usize,
    /// DDIM eta: 1 = ancestral (DDPM on the respaced schedule), 0 = deterministic.
    pub eta: f64,
}

impl Default for SamplerSettings {
    fn default() -> Self {
        SamplerSettings { train_steps: 1000, steps: 50, eta: 1.0 }
    }
}

/// alpha_bar_t of the cosine schedule, t = 0 .. train_steps - 1 (betas capped at 0.999).
pub fn cosine_alpha_bar(train_steps: usize) -> Vec<f64> {
    let f = |t: f64| (((t + 0.008) / 1.008) * std::f64::consts::FRAC_PI_2).cos().powi(2);
    let mut out = Vec::with_capacity(train_steps);
    let mut prod = 1.0;
    for i in 0..train_steps {
        let t1 = i as f64 / train_steps as f64;
        let t2 = (i + 1) as f64 / train_steps as f64;
        let beta = (1.0 - f(t2) / f(t1)).min(0.999);
        prod *= 1.0 - beta;
        out.push(prod);
    }
    out
}

/// The sampling timesteps, from `train_steps - 1` down to 0, evenly spaced, distinct.
pub fn timesteps(train_steps: usize, steps: usize) -> Vec<usize> {
    if steps <= 1 {
        return vec![train_steps - 1];
    }
    let mut ts: Vec<usize> = (0..steps)
        .map(|k| ((train_steps - 1) as f64 * (1.0 - k as f64 / (steps - 1) as f64)).round() as usize)
        .collect();
    ts.dedup();
    ts
}

/// A standard normal sample (Box-Muller; the generator is the only randomness).
fn normal<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The inpainting loop in feature space: `known` is frames x [`FEATURES`] (values on unknown
/// frames are ignored), `mask` per frame. Returns the final x0 (known frames equal to `known`).
pub fn inpaint<R: Rng>(
    known: &[f32],
    mask: &[bool],
    denoiser: &mut dyn Denoiser,
    s: &SamplerSettings,
    rng: &mut R,
) -> anyhow::Result<Vec<f32>> {
    let frames = mask.len();
    let d = FEATURES;
    ensure!(known.len() == frames * d, "{} feature values for {frames} frames of {d}", known.len());
    ensure!(
        s.train_steps >= 1 && s.steps >= 1 && s.steps <= s.train_steps,
        "steps = {} must be between 1 and train_steps = {}",
        s.steps,
        s.train_steps
    );
    ensure!((0.0..=1.0).contains(&s.eta), "eta = {} is not in [0, 1]", s.eta);
    let ab = cosine_alpha_bar(s.train_steps);
    let ts = timesteps(s.train_steps, s.steps);
    let m: Vec<f32> = mask.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    let cond: Vec<f32> = (0..frames * d).map(|i| if mask[i / d] { known[i] } else { 0.0 }).collect();
    let is_known = |i: usize| mask[i / d];
    // x_T: noise on unknown frames, the (scaled) known features on known frames.
    let mut x: Vec<f64> =
        (0..frames * d).map(|i| if is_known(i) { ab[ts[0]].sqrt() * cond[i] as f64 } else { normal(rng) }).collect();
    let mut x0 = vec![0f32; frames * d];
    for (k, &t) in ts.iter().enumerate() {
        let xt: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let pred = denoiser.predict_x0(&xt, t, &cond, &m, frames)?;
        ensure!(pred.len() == frames * d, "the denoiser returned {} values for {frames} x {d}", pred.len());
        if let Some(i) = pred.iter().position(|v| !v.is_finite()) {
            bail!("the denoiser predicted a non-finite value (frame {}, feature {}) at timestep {t}", i / d, i % d);
        }
        // The known frames overwrite the prediction of the clean motion.
        for i in 0..frames * d {
            x0[i] = if is_known(i) { cond[i] } else { pred[i] };
        }
        let Some(&t_prev) = ts.get(k + 1) else { break };
        let (a_t, a_p) = (ab[t], ab[t_prev]);
        let sigma = s.eta * ((1.0 - a_p) / (1.0 - a_t)).sqrt() * (1.0 - a_t / a_p).max(0.0).sqrt();
        let dir = (1.0 - a_p - sigma * sigma).max(0.0).sqrt();
        for i in 0..frames * d {
            x[i] = if is_known(i) {
                // Noise masked out: the known frames stay exactly on sqrt(alpha_bar) x0.
                a_p.sqrt() * cond[i] as f64
            } else {
                let eps = (x[i] - a_t.sqrt() * x0[i] as f64) / (1.0 - a_t).sqrt();
                a_p.sqrt() * x0[i] as f64 + dir * eps + sigma * normal(rng)
            };
        }
    }
    Ok(x0)
}

/// The features of frame `i` of `motion` (see the module documentation).
pub fn encode_frame(motion: &Motion, i: usize, anchor: [f32; 2], out: &mut [f32]) {
    let t = motion.transl[i];
    out[0] = t[0] - anchor[0];
    out[1] = t[1] - anchor[1];
    out[2] = t[2];
    for j in 0..55 {
        let p = &motion.poses[i][3 * j..3 * j + 3];
        let r = DMat3::from_quat(quat_from_aa([p[0] as f64, p[1] as f64, p[2] as f64]));
        for (k, v) in to_6d(r).iter().enumerate() {
            out[3 + 6 * j + k] = *v as f32;
        }
    }
}

/// Frame `i` of `motion` from features (inverse of [`encode_frame`]).
pub fn decode_frame(f: &[f32], anchor: [f32; 2], motion: &mut Motion, i: usize) -> anyhow::Result<()> {
    motion.transl[i] = [f[0] + anchor[0], f[1] + anchor[1], f[2]];
    for j in 0..55 {
        let d: [f64; 6] = std::array::from_fn(|k| f[3 + 6 * j + k] as f64);
        let Some(r) = from_6d(d) else { bail!("frame {i}, joint {j}: the predicted 6D rotation is degenerate") };
        let aa = aa_from_quat(DQuat::from_mat3(&r).normalize());
        motion.poses[i][3 * j..3 * j + 3].copy_from_slice(&aa.map(|x| x as f32));
    }
    Ok(())
}

/// Fills every gap of `motion` by inpainting with `denoiser`. A model with a fixed window of W
/// frames sees, per gap, the W frames centred on the gap (clamped to the motion; a motion
/// shorter than W is padded at the end with copies of its last frame, marked known); one
/// without sees the whole motion. Known frames are copied bit-exactly.
pub fn infill_diffusion<R: Rng>(
    motion: &Motion,
    known: &[bool],
    denoiser: &mut dyn Denoiser,
    s: &SamplerSettings,
    rng: &mut R,
) -> anyhow::Result<Motion> {
    check_input(motion, known)?;
    let n = motion.frames();
    let gs = gaps(known);
    let Some(first) = gs.first() else { return Ok(motion.clone()) };
    let a = first.before.or(first.after).expect("a known frame exists");
    let anchor = [motion.transl[a][0], motion.transl[a][1]];
    let mut out = motion.clone();
    // Frames filled so far count as known for the windows of later gaps.
    let mut filled = known.to_vec();
    for g in &gs {
        let w = denoiser.window().unwrap_or(n);
        ensure!(w >= 1, "the denoiser's window is empty");
        let need = g.end - g.start + g.before.is_some() as usize + g.after.is_some() as usize;
        ensure!(
            need <= w,
            "the denoiser's window of {w} frames cannot hold a gap of {} frames and its known neighbours",
            g.end - g.start
        );
        let centre = (g.start + g.end) / 2;
        let lo = centre.saturating_sub(w / 2).min(n.saturating_sub(w));
        let rows: Vec<usize> = (0..w).map(|k| (lo + k).min(n - 1)).collect();
        let mut feats = vec![0f32; w * FEATURES];
        let mut mask = vec![false; w];
        for (k, &i) in rows.iter().enumerate() {
            // Padding rows repeat the last frame and are known.
            mask[k] = filled[i] || lo + k >= n;
            if mask[k] {
                encode_frame(&out, i, anchor, &mut feats[k * FEATURES..(k + 1) * FEATURES]);
            }
        }
        let x0 = inpaint(&feats, &mask, denoiser, s, rng)?;
        for (k, &i) in rows.iter().enumerate() {
            if !mask[k] && (g.start..g.end).contains(&i) {
                decode_frame(&x0[k * FEATURES..(k + 1) * FEATURES], anchor, &mut out, i)?;
                filled[i] = true;
            }
        }
    }
    for (i, &k) in known.iter().enumerate() {
        if k {
            out.poses[i] = motion.poses[i];
            out.transl[i] = motion.transl[i];
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Predicts a fixed clean motion, and checks that the known frames of every x_t it sees
    /// are exactly sqrt(alpha_bar_t) times the known features (noise masked there).
    struct Oracle {
        target: Vec<f32>,
        ab: Vec<f64>,
        calls: Vec<usize>,
    }

    impl Denoiser for Oracle {
        fn window(&self) -> Option<usize> {
            None
        }
        fn predict_x0(
            &mut self,
            x_t: &[f32],
            t: usize,
            known: &[f32],
            mask: &[f32],
            frames: usize,
        ) -> anyhow::Result<Vec<f32>> {
            for f in 0..frames {
                if mask[f] == 1.0 {
                    for c in 0..FEATURES {
                        let want = (self.ab[t].sqrt() * known[f * FEATURES + c] as f64) as f32;
                        assert_eq!(x_t[f * FEATURES + c], want, "frame {f} feature {c} at t = {t}");
                    }
                }
            }
            self.calls.push(t);
            Ok(self.target.clone())
        }
    }

    fn walk(n: usize) -> Motion {
        let poses = (0..n)
            .map(|i| std::array::from_fn(|k| if k % 3 == 1 { 0.2 + 0.01 * i as f32 } else { 0.05 * (k % 5) as f32 }))
            .collect();
        Motion {
            fps: 30.0,
            poses,
            transl: (0..n).map(|i| [2.0 + 0.04 * i as f32, -1.0, 0.9]).collect(),
            betas: [0.0; items::motion::BETAS],
        }
    }

    #[test]
    fn schedule_is_cosine_and_decreasing() {
        let ab = cosine_alpha_bar(1000);
        assert!(ab[0] > 0.9999 && ab[999] < 1e-4);
        assert!(ab.windows(2).all(|w| w[1] < w[0]));
        assert_eq!(timesteps(1000, 50).len(), 50);
        assert_eq!(timesteps(1000, 50)[0], 999);
        assert_eq!(*timesteps(1000, 50).last().unwrap(), 0);
        assert_eq!(timesteps(50, 50), (0..50).rev().collect::<Vec<_>>());
    }

    #[test]
    fn features_round_trip() {
        let m = walk(3);
        let mut f = vec![0f32; FEATURES];
        encode_frame(&m, 1, [2.0, -1.0], &mut f);
        let mut back = m.clone();
        back.poses[1] = [0.0; 165];
        decode_frame(&f, [2.0, -1.0], &mut back, 1).unwrap();
        for k in 0..165 {
            assert!((back.poses[1][k] - m.poses[1][k]).abs() < 1e-5, "{k}");
        }
        assert!((back.transl[1][0] - m.transl[1][0]).abs() < 1e-6);
    }

    #[test]
    fn the_loop_keeps_known_frames_and_returns_the_last_prediction() {
        let n = 20;
        let m = walk(n);
        let known: Vec<bool> = (0..n).map(|i| !(6..14).contains(&i)).collect();
        let mut target = vec![0f32; n * FEATURES];
        for i in 0..n {
            encode_frame(&m, i, [m.transl[5][0], m.transl[5][1]], &mut target[i * FEATURES..(i + 1) * FEATURES]);
        }
        let s = SamplerSettings { train_steps: 100, steps: 10, eta: 1.0 };
        let mut oracle = Oracle { target: target.clone(), ab: cosine_alpha_bar(100), calls: vec![] };
        let mut garbage = m.clone();
        for i in 6..14 {
            garbage.poses[i] = [7.0; 165];
        }
        let out = infill_diffusion(&garbage, &known, &mut oracle, &s, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
        assert_eq!(oracle.calls, timesteps(100, 10));
        for i in 0..n {
            if known[i] {
                assert_eq!(out.poses[i].map(f32::to_bits), m.poses[i].map(f32::to_bits));
                assert_eq!(out.transl[i].map(f32::to_bits), m.transl[i].map(f32::to_bits));
            } else {
                // The oracle knows the walk: the gap is the walk again (up to 6D round trips).
                assert!(out.poses[i].iter().zip(&m.poses[i]).all(|(a, b)| (a - b).abs() < 1e-4), "frame {i}");
            }
        }
    }

    struct Fixed(usize);
    impl Denoiser for Fixed {
        fn window(&self) -> Option<usize> {
            Some(self.0)
        }
        fn predict_x0(
            &mut self,
            x_t: &[f32],
            _t: usize,
            _k: &[f32],
            _m: &[f32],
            frames: usize,
        ) -> anyhow::Result<Vec<f32>> {
            assert_eq!(frames, self.0);
            // Identity on x_t: the output is whatever the chain leaves, but 6D stays decodable.
            Ok(x_t.iter().map(|v| v + 1.0).collect())
        }
    }

    #[test]
    fn fixed_windows_pad_and_refuse_gaps_they_cannot_hold() {
        let m = walk(12);
        let known: Vec<bool> = (0..12).map(|i| !(4..8).contains(&i)).collect();
        let s = SamplerSettings { train_steps: 10, steps: 3, eta: 0.0 };
        let out = infill_diffusion(&m, &known, &mut Fixed(16), &s, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert_eq!(out.frames(), 12);
        assert!(out.poses[4..8].iter().flatten().all(|v| v.is_finite()));
        let e = infill_diffusion(&m, &known, &mut Fixed(5), &s, &mut ChaCha8Rng::seed_from_u64(1)).unwrap_err();
        assert!(e.to_string().contains("cannot hold"), "{e}");
        let bad = SamplerSettings { train_steps: 10, steps: 11, eta: 0.0 };
        assert!(infill_diffusion(&m, &known, &mut Fixed(16), &bad, &mut ChaCha8Rng::seed_from_u64(1)).is_err());
    }
}
