//! SMPL-X parameters under their standard names, and the 165-value full pose layout.
use crate::error::BodyError;
use crate::model::BodyModel;
use crate::rotation::{axis_angle_to_matrix, matrix_to_axis_angle};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// Joint names of SMPL-X in model order.
pub const SMPLX_JOINT_NAMES: [&str; 55] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "jaw",
    "left_eye_smplhf",
    "right_eye_smplhf",
    "left_index1",
    "left_index2",
    "left_index3",
    "left_middle1",
    "left_middle2",
    "left_middle3",
    "left_pinky1",
    "left_pinky2",
    "left_pinky3",
    "left_ring1",
    "left_ring2",
    "left_ring3",
    "left_thumb1",
    "left_thumb2",
    "left_thumb3",
    "right_index1",
    "right_index2",
    "right_index3",
    "right_middle1",
    "right_middle2",
    "right_middle3",
    "right_pinky1",
    "right_pinky2",
    "right_pinky3",
    "right_ring1",
    "right_ring2",
    "right_ring3",
    "right_thumb1",
    "right_thumb2",
    "right_thumb3",
];

/// SMPL-X parents in model order (the root's is -1).
pub const SMPLX_PARENTS: [i64; 55] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15, //
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38, //
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
];

pub const SMPLX_NUM_JOINTS: usize = 55;
pub const FULL_POSE_LEN: usize = 165;

/// Joint index by SMPL-X name.
pub fn joint_index(name: &str) -> Option<usize> {
    SMPLX_JOINT_NAMES.iter().position(|n| *n == name)
}

/// SMPL-X parameters of one frame. Missing keys are zeros. Hand poses are full axis-angle,
/// used as given (no hand mean added).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SmplxParams {
    pub betas: Vec<f64>,
    pub expression: Vec<f64>,
    pub global_orient: Vec<f64>,
    pub body_pose: Vec<f64>,
    pub jaw_pose: Vec<f64>,
    pub leye_pose: Vec<f64>,
    pub reye_pose: Vec<f64>,
    pub left_hand_pose: Vec<f64>,
    pub right_hand_pose: Vec<f64>,
    pub transl: Vec<f64>,
}

fn put(out: &mut [f64], at: usize, len: usize, values: &[f64], name: &str) -> Result<(), BodyError> {
    if values.is_empty() {
        return Ok(());
    }
    if values.len() != len {
        return Err(BodyError::Params(format!("{name} has {} values, expected {len}", values.len())));
    }
    out[at..at + len].copy_from_slice(values);
    Ok(())
}

impl SmplxParams {
    /// The 165-value full pose: global_orient, body_pose, jaw, left eye, right eye, hands.
    pub fn full_pose(&self) -> Result<Vec<f64>, BodyError> {
        let mut p = vec![0.0; FULL_POSE_LEN];
        put(&mut p, 0, 3, &self.global_orient, "global_orient")?;
        put(&mut p, 3, 63, &self.body_pose, "body_pose")?;
        put(&mut p, 66, 3, &self.jaw_pose, "jaw_pose")?;
        put(&mut p, 69, 3, &self.leye_pose, "leye_pose")?;
        put(&mut p, 72, 3, &self.reye_pose, "reye_pose")?;
        put(&mut p, 75, 45, &self.left_hand_pose, "left_hand_pose")?;
        put(&mut p, 120, 45, &self.right_hand_pose, "right_hand_pose")?;
        Ok(p)
    }

    pub fn transl3(&self) -> Result<[f64; 3], BodyError> {
        let mut t = [0.0; 3];
        put(&mut t, 0, 3, &self.transl, "transl")?;
        Ok(t)
    }

    /// Splits a full pose into the named parameters (inverse of [`SmplxParams::full_pose`]).
    pub fn from_full_pose(full_pose: &[f64], transl: [f64; 3], betas: &[f64]) -> Result<Self, BodyError> {
        if full_pose.len() != FULL_POSE_LEN {
            return Err(BodyError::Params(format!(
                "full pose has {} values, expected {FULL_POSE_LEN}",
                full_pose.len()
            )));
        }
        let s = |a: usize, b: usize| full_pose[a..b].to_vec();
        Ok(SmplxParams {
            betas: betas.to_vec(),
            expression: Vec::new(),
            global_orient: s(0, 3),
            body_pose: s(3, 66),
            jaw_pose: s(66, 69),
            leye_pose: s(69, 72),
            reye_pose: s(72, 75),
            left_hand_pose: s(75, 120),
            right_hand_pose: s(120, 165),
            transl: transl.to_vec(),
        })
    }
}

/// Which hand a PCA pose is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hand {
    Left,
    Right,
}

impl BodyModel {
    /// Full 45-value axis-angle hand pose from PCA coefficients (the first `coeffs.len()`
    /// components), adding the hand mean unless `flat_hand_mean`.
    pub fn hand_pose_from_pca(&self, hand: Hand, coeffs: &[f64], flat_hand_mean: bool) -> Result<Vec<f64>, BodyError> {
        let h = self.hands().ok_or_else(|| BodyError::Params("the model file has no hand PCA arrays".into()))?;
        let (comp, mean) = match hand {
            Hand::Left => (&h.hands_componentsl, &h.hands_meanl),
            Hand::Right => (&h.hands_componentsr, &h.hands_meanr),
        };
        if coeffs.len() > comp.nrows() {
            return Err(BodyError::Params(format!(
                "{} hand PCA coefficients, the model has {}",
                coeffs.len(),
                comp.nrows()
            )));
        }
        let mut pose = if flat_hand_mean { vec![0.0; 45] } else { mean.to_vec() };
        for (k, c) in coeffs.iter().enumerate() {
            for (i, p) in pose.iter_mut().enumerate() {
                *p += c * comp[[k, i]];
            }
        }
        Ok(pose)
    }
}

/// Rigid re-placement of a posed body by (R, t) about the world origin (METHOD.md 4): the
/// root rotates about the pelvis joint, so with p = pelvis_rest (the shaped rest pelvis, i.e.
/// world pelvis minus transl), transl' = R (transl + p) - p + t and global_orient' = R global_orient.
pub fn replace_rigidly(pelvis_rest: DVec3, global_orient: DVec3, transl: DVec3, r: DMat3, t: DVec3) -> (DVec3, DVec3) {
    let orient = matrix_to_axis_angle(r * axis_angle_to_matrix(global_orient));
    let transl = r * (transl + pelvis_rest) - pelvis_rest + t;
    (orient, transl)
}
