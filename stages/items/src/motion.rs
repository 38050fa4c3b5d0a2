//! SMPL-X motions as tables: one row per frame, the standard SMPL-X parameter names.

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};

/// Number of shape coefficients stored per frame (AMASS SMPL-X files carry 16).
pub const BETAS: usize = 16;

/// The SMPL-X pose parameters of a 165-value full pose: (name, offset, width).
pub const POSE_PARAMS: [(&str, usize, usize); 7] = [
    ("global_orient", 0, 3),
    ("body_pose", 3, 63),
    ("jaw_pose", 66, 3),
    ("leye_pose", 69, 3),
    ("reye_pose", 72, 3),
    ("left_hand_pose", 75, 45),
    ("right_hand_pose", 120, 45),
];

/// The `smplx_motion` table: a motion in the scene (or AMASS) frame, z up.
pub fn motion_schema() -> TableSchema {
    let f = |name: &str, n: usize, desc: &str| Field::new(name, ColumnType::F32Vec(n), desc).unit("rad").frame("z up");
    TableSchema::new(
        "smplx_motion",
        "an SMPL-X motion, one row per frame; rotations axis-angle (radians), the root rotating about the pelvis joint",
        vec![
            Field::new("frame", ColumnType::Int64, "frame index from 0"),
            Field::new("time_s", ColumnType::Float64, "time of the frame").unit("s"),
            Field::new("transl", ColumnType::F32Vec(3), "root translation").unit("m").frame("z up"),
            f("global_orient", 3, "root orientation"),
            f("body_pose", 63, "21 body joints"),
            f("jaw_pose", 3, "jaw"),
            f("leye_pose", 3, "left eye"),
            f("reye_pose", 3, "right eye"),
            f("left_hand_pose", 45, "15 left-hand joints, full axis-angle (no PCA, no hand mean)"),
            f("right_hand_pose", 45, "15 right-hand joints, full axis-angle (no PCA, no hand mean)"),
            Field::new("betas", ColumnType::F32Vec(BETAS), "shape coefficients (constant over a motion)"),
        ],
    )
}

/// A motion in memory: per frame, the 165-value full pose and the translation.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    pub fps: f64,
    /// N × 165, layout of FORMATS.md (global_orient, body_pose, jaw, eyes, hands).
    pub poses: Vec<[f32; 165]>,
    pub transl: Vec<[f32; 3]>,
    pub betas: [f32; BETAS],
}

impl Motion {
    pub fn frames(&self) -> usize {
        self.poses.len()
    }

    pub fn from_amass(m: &geom::npz::AmassMotion) -> Motion {
        let n = m.frame_count();
        let mut poses = Vec::with_capacity(n);
        let mut transl = Vec::with_capacity(n);
        for i in 0..n {
            let mut p = [0f32; 165];
            for (k, v) in m.poses.row(i).iter().take(165).enumerate() {
                p[k] = *v;
            }
            poses.push(p);
            transl.push([m.trans[[i, 0]], m.trans[[i, 1]], m.trans[[i, 2]]]);
        }
        let mut betas = [0f32; BETAS];
        for (k, b) in m.betas.iter().take(BETAS).enumerate() {
            betas[k] = *b;
        }
        Motion { fps: m.mocap_frame_rate, poses, transl, betas }
    }

    /// The body's vertices and joints in every frame (and the shaped body, for its pelvis).
    pub fn pose(&self, model: &body::BodyModel) -> anyhow::Result<(body::ShapedBody, body::PosedBatch)> {
        let (shaped, poses, transl) = self.batch_inputs(model)?;
        let posed = model.forward_batch(&shaped, poses.view(), transl.view())?;
        Ok((shaped, posed))
    }

    /// [`Motion::pose`] for a subset of the vertices (`BodyModel::forward_batch_subset`): per
    /// frame, the positions of `vertices` in order and every joint, the full pass's bits.
    #[allow(clippy::type_complexity)]
    pub fn pose_subset(
        &self,
        model: &body::BodyModel,
        vertices: &[usize],
    ) -> anyhow::Result<(body::ShapedBody, Vec<(Vec<glam::DVec3>, Vec<glam::DVec3>)>)> {
        let (shaped, poses, transl) = self.batch_inputs(model)?;
        let posed = model.forward_batch_subset(&shaped, poses.view(), transl.view(), vertices)?;
        Ok((shaped, posed))
    }

    /// The shaped body and the frames' full poses and translations, as the batch passes take them.
    #[allow(clippy::type_complexity)]
    fn batch_inputs(
        &self,
        model: &body::BodyModel,
    ) -> anyhow::Result<(body::ShapedBody, ndarray::Array2<f64>, ndarray::Array2<f64>)> {
        let betas: Vec<f64> = self.betas.iter().map(|&b| b as f64).collect();
        let shaped = model.shape(&betas, &[])?;
        let n = self.frames();
        let poses = ndarray::Array2::from_shape_fn((n, 165), |(i, k)| self.poses[i][k] as f64);
        let transl = ndarray::Array2::from_shape_fn((n, 3), |(i, k)| self.transl[i][k] as f64);
        Ok((shaped, poses, transl))
    }

    pub fn to_parquet(&self) -> anyhow::Result<Vec<u8>> {
        let schema = motion_schema();
        let mut b = TableBuilder::new(&schema);
        for (i, (p, t)) in self.poses.iter().zip(&self.transl).enumerate() {
            b.push(vec![
                Cell::I64(i as i64),
                Cell::F64(i as f64 / self.fps),
                Cell::F32Vec(t.to_vec()),
                Cell::F32Vec(p[0..3].to_vec()),
                Cell::F32Vec(p[3..66].to_vec()),
                Cell::F32Vec(p[66..69].to_vec()),
                Cell::F32Vec(p[69..72].to_vec()),
                Cell::F32Vec(p[72..75].to_vec()),
                Cell::F32Vec(p[75..120].to_vec()),
                Cell::F32Vec(p[120..165].to_vec()),
                Cell::F32Vec(self.betas.to_vec()),
            ])?;
        }
        Ok(b.to_parquet()?)
    }

    pub fn from_parquet(bytes: &[u8]) -> anyhow::Result<Motion> {
        let t = Table::from_parquet(bytes, &motion_schema())?;
        let n = t.rows();
        let times = t.f64s("time_s")?;
        let fps = if n > 1 && times[1] > times[0] { 1.0 / (times[1] - times[0]) } else { 30.0 };
        let cols: Vec<(Vec<f32>, usize, usize)> = POSE_PARAMS
            .iter()
            .map(|(name, off, w)| Ok((t.f32_vecs(name)?, *off, *w)))
            .collect::<anyhow::Result<_>>()?;
        let tr = t.f32_vecs("transl")?;
        let be = t.f32_vecs("betas")?;
        let mut poses = vec![[0f32; 165]; n];
        for (vals, off, w) in &cols {
            for i in 0..n {
                poses[i][*off..off + w].copy_from_slice(&vals[i * w..(i + 1) * w]);
            }
        }
        let transl = (0..n).map(|i| [tr[3 * i], tr[3 * i + 1], tr[3 * i + 2]]).collect();
        let mut betas = [0f32; BETAS];
        if n > 0 {
            betas.copy_from_slice(&be[0..BETAS]);
        }
        // Round the rate recovered from float times to the nearest 1/1000 fps.
        Ok(Motion { fps: (fps * 1000.0).round() / 1000.0, poses, transl, betas })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_round_trips_through_parquet() {
        let mut poses = vec![[0f32; 165]; 5];
        for (i, p) in poses.iter_mut().enumerate() {
            for (k, v) in p.iter_mut().enumerate() {
                *v = (i * 165 + k) as f32 * 1e-3;
            }
        }
        let m =
            Motion { fps: 30.0, poses, transl: (0..5).map(|i| [i as f32, 0.5, 0.9]).collect(), betas: [0.1; BETAS] };
        let back = Motion::from_parquet(&m.to_parquet().unwrap()).unwrap();
        assert_eq!(back, m);
    }
}
