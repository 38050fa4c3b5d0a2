//! Vertex part sets derived from the skinning weights (dominant joint), so that the same code
//! serves the official and the synthetic model. Geometry tests use the rest template (y up).
use crate::error::BodyError;
use crate::model::BodyModel;
use crate::params::{joint_index, SMPLX_NUM_JOINTS};
use glam::DVec3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PartOptions {
    /// A foot vertex is on the sole when within this height (m) of the foot's lowest vertex
    /// and its normal points down.
    pub sole_height: f64,
    /// A hand vertex is on the palm when its normal is within acos(palm_cos) of the palm normal.
    pub palm_cos: f64,
    /// A distal-segment vertex is a fingertip when its distance past the last joint along the
    /// finger is at least this fraction of the segment's largest.
    pub fingertip_fraction: f64,
}

impl Default for PartOptions {
    fn default() -> Self {
        PartOptions { sole_height: 0.02, palm_cos: 0.5, fingertip_fraction: 0.5 }
    }
}

/// Vertex indices of body parts, each sorted.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PartSets {
    pub left_foot: Vec<u32>,
    pub right_foot: Vec<u32>,
    pub left_sole: Vec<u32>,
    pub right_sole: Vec<u32>,
    pub left_hand: Vec<u32>,
    pub right_hand: Vec<u32>,
    pub left_palm: Vec<u32>,
    pub right_palm: Vec<u32>,
    pub left_fingertips: Vec<u32>,
    pub right_fingertips: Vec<u32>,
    pub head: Vec<u32>,
}

const FINGERS: [&str; 5] = ["index", "middle", "pinky", "ring", "thumb"];

fn idx(name: &str) -> usize {
    joint_index(name).expect("name from the SMPL-X joint list")
}

impl BodyModel {
    /// Joint with the largest skinning weight, per vertex.
    pub fn dominant_joints(&self) -> Vec<usize> {
        self.weights
            .outer_iter()
            .map(|row| {
                let mut best = 0;
                for (j, &w) in row.iter().enumerate() {
                    if w > row[best] {
                        best = j;
                    }
                }
                best
            })
            .collect()
    }

    /// Area-weighted vertex normals of the rest template.
    pub fn template_normals(&self) -> Vec<DVec3> {
        let v = |i: u32| {
            let i = i as usize;
            DVec3::new(self.v_template[3 * i], self.v_template[3 * i + 1], self.v_template[3 * i + 2])
        };
        let mut n = vec![DVec3::ZERO; self.num_vertices()];
        for f in self.faces.outer_iter() {
            let (a, b, c) = (v(f[0]), v(f[1]), v(f[2]));
            let fn_ = (b - a).cross(c - a);
            for &i in f.iter() {
                n[i as usize] += fn_;
            }
        }
        n.into_iter().map(|x| x.normalize_or_zero()).collect()
    }

    /// Part sets of an SMPL-X-layout model (55 joints).
    pub fn part_sets(&self, opts: &PartOptions) -> Result<PartSets, BodyError> {
        if self.num_joints() != SMPLX_NUM_JOINTS {
            return Err(BodyError::Params(format!(
                "part sets need the SMPL-X joint layout ({SMPLX_NUM_JOINTS} joints), the model has {}",
                self.num_joints()
            )));
        }
        let dom = self.dominant_joints();
        let normals = self.template_normals();
        let rest = self.shape(&[], &[])?.joints_rest;
        let pos = |i: usize| DVec3::new(self.v_template[3 * i], self.v_template[3 * i + 1], self.v_template[3 * i + 2]);
        let select = |joints: &[usize]| -> Vec<u32> {
            (0..dom.len()).filter(|&v| joints.contains(&dom[v])).map(|v| v as u32).collect()
        };
        let mut out = PartSets::default();
        for (side, foot, sole) in
            [("left", &mut out.left_foot, &mut out.left_sole), ("right", &mut out.right_foot, &mut out.right_sole)]
        {
            *foot = select(&[idx(&format!("{side}_ankle")), idx(&format!("{side}_foot"))]);
            let min_y = foot.iter().map(|&v| pos(v as usize).y).fold(f64::INFINITY, f64::min);
            *sole = foot
                .iter()
                .copied()
                .filter(|&v| pos(v as usize).y <= min_y + opts.sole_height && normals[v as usize].y < -0.5)
                .collect();
        }
        for (side, sign) in [("left", 1.0), ("right", -1.0)] {
            let wrist = idx(&format!("{side}_wrist"));
            let mut hand_joints = vec![wrist];
            for f in FINGERS {
                for s in 1..=3 {
                    hand_joints.push(idx(&format!("{side}_{f}{s}")));
                }
            }
            let hand = select(&hand_joints);
            // Palm side from the hand's joints: fingers along a, across the knuckles b.
            let a = rest[idx(&format!("{side}_middle1"))] - rest[wrist];
            let b = rest[idx(&format!("{side}_index1"))] - rest[idx(&format!("{side}_pinky1"))];
            let palm_normal = (sign * a.cross(b)).normalize_or_zero();
            let palm: Vec<u32> = hand
                .iter()
                .copied()
                .filter(|&v| dom[v as usize] == wrist && normals[v as usize].dot(palm_normal) >= opts.palm_cos)
                .collect();
            let mut tips = Vec::new();
            for f in FINGERS {
                let j2 = idx(&format!("{side}_{f}2"));
                let j3 = idx(&format!("{side}_{f}3"));
                let dir = (rest[j3] - rest[j2]).normalize_or_zero();
                let seg: Vec<(u32, f64)> = (0..dom.len())
                    .filter(|&v| dom[v] == j3)
                    .map(|v| (v as u32, (pos(v) - rest[j3]).dot(dir)))
                    .collect();
                let far = seg.iter().map(|s| s.1).fold(0.0, f64::max);
                tips.extend(seg.iter().filter(|s| s.1 >= opts.fingertip_fraction * far && far > 0.0).map(|s| s.0));
            }
            tips.sort_unstable();
            if side == "left" {
                out.left_hand = hand;
                out.left_palm = palm;
                out.left_fingertips = tips;
            } else {
                out.right_hand = hand;
                out.right_palm = palm;
                out.right_fingertips = tips;
            }
        }
        out.head = select(&[idx("head"), idx("jaw"), idx("left_eye_smplhf"), idx("right_eye_smplhf")]);
        Ok(out)
    }
}
