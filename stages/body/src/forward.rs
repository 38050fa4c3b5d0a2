//! The SMPL-X forward pass (FORMATS.md): shape and expression blend, joint regression, pose
//! correctives, forward kinematics, linear blend skinning, translation.
use crate::error::BodyError;
use crate::model::{BodyModel, PoseDirs};
use crate::rotation::{axis_angle_to_matrix, row_major};
use glam::{DMat3, DVec3};
use ndarray::{Array2, Array3, ArrayView2, Axis};
use rayon::prelude::*;

/// The body after the shape and expression blend: depends on betas and expression only,
/// so a sequence with one shape computes it once.
#[derive(Clone, Debug)]
pub struct ShapedBody {
    /// 3V, vertex-major.
    pub v_shaped: Vec<f64>,
    /// Rest joints regressed from `v_shaped`.
    pub joints_rest: Vec<DVec3>,
}

impl ShapedBody {
    pub fn pelvis(&self) -> DVec3 {
        self.joints_rest[0]
    }
}

/// World transforms of all joints for one pose, before `transl`.
#[derive(Clone, Debug)]
pub struct Kinematics {
    pub local_rot: Vec<DMat3>,
    pub world_rot: Vec<DMat3>,
    /// Posed joint positions without `transl`.
    pub world_pos: Vec<DVec3>,
}

/// Vertices and joints of a batch of frames.
#[derive(Clone, Debug)]
pub struct PosedBatch {
    /// N x V x 3.
    pub vertices: Array3<f64>,
    /// N x J x 3.
    pub joints: Array3<f64>,
}

fn blend(dirs: &Array2<f64>, coeffs: &[f64], what: &str, out: &mut [f64]) -> Result<(), BodyError> {
    let n = dirs.ncols();
    if let Some((i, x)) = coeffs.iter().enumerate().skip(n).find(|(_, x)| **x != 0.0) {
        return Err(BodyError::Params(format!("{what}[{i}] = {x} but the model has only {n} {what} directions")));
    }
    if let Some(x) = coeffs.iter().find(|x| !x.is_finite()) {
        return Err(BodyError::Params(format!("{what} contains {x}")));
    }
    let used = coeffs.len().min(n);
    if used == 0 {
        return Ok(());
    }
    for (r, row) in dirs.axis_iter(Axis(0)).enumerate() {
        let mut acc = 0.0;
        for k in 0..used {
            acc += row[k] * coeffs[k];
        }
        out[r] += acc;
    }
    Ok(())
}

impl BodyModel {
    /// Shape and expression blend, then joint regression. Coefficients past the model's
    /// directions must be zero (AMASS stores 16 betas, older model files have 10).
    pub fn shape(&self, betas: &[f64], expression: &[f64]) -> Result<ShapedBody, BodyError> {
        let mut v = self.v_template.clone();
        blend(&self.shape_dirs, betas, "betas", &mut v)?;
        blend(&self.expr_dirs, expression, "expression", &mut v)?;
        let joints_rest = self
            .j_regressor
            .iter()
            .map(|row| {
                let mut j = DVec3::ZERO;
                for &(i, w) in row {
                    let i = i as usize;
                    j += w * DVec3::new(v[3 * i], v[3 * i + 1], v[3 * i + 2]);
                }
                j
            })
            .collect();
        Ok(ShapedBody { v_shaped: v, joints_rest })
    }

    fn check_pose(&self, full_pose: &[f64]) -> Result<(), BodyError> {
        if full_pose.len() != 3 * self.num_joints() {
            return Err(BodyError::Params(format!(
                "full pose has {} values, expected {} (3 per joint)",
                full_pose.len(),
                3 * self.num_joints()
            )));
        }
        if let Some(x) = full_pose.iter().find(|x| !x.is_finite()) {
            return Err(BodyError::Params(format!("full pose contains {x}")));
        }
        Ok(())
    }

    /// Forward kinematics along `kintree_table`; the root rotates about the pelvis joint.
    pub fn kinematics(&self, shaped: &ShapedBody, full_pose: &[f64]) -> Kinematics {
        let nj = self.num_joints();
        let mut local_rot = Vec::with_capacity(nj);
        let mut world_rot: Vec<DMat3> = Vec::with_capacity(nj);
        let mut world_pos: Vec<DVec3> = Vec::with_capacity(nj);
        for j in 0..nj {
            let r = axis_angle_to_matrix(DVec3::new(full_pose[3 * j], full_pose[3 * j + 1], full_pose[3 * j + 2]));
            local_rot.push(r);
            match self.parents[j] {
                None => {
                    world_rot.push(r);
                    world_pos.push(shaped.joints_rest[j]);
                }
                Some(p) => {
                    let offset = shaped.joints_rest[j] - shaped.joints_rest[p];
                    world_pos.push(world_pos[p] + world_rot[p] * offset);
                    world_rot.push(world_rot[p] * r);
                }
            }
        }
        Kinematics { local_rot, world_rot, world_pos }
    }

    /// vec(R_j - I) of the non-root joints, row-major: the input of `posedirs`.
    pub fn pose_features(&self, kin: &Kinematics) -> Vec<f64> {
        let mut f = Vec::with_capacity(9 * (self.num_joints() - 1));
        for r in &kin.local_rot[1..] {
            f.extend_from_slice(&row_major(*r - DMat3::IDENTITY));
        }
        f
    }

    /// Adds the pose correctives of one frame to `v` (3V) for the sparse layout.
    fn add_sparse_pose_offsets(&self, features: &[f64], v: &mut [f64]) {
        if let PoseDirs::Sparse { offsets, blocks, coeffs } = &self.pose_dirs {
            for vi in 0..self.num_vertices() {
                let d = PoseDirs::sparse_offset(offsets, blocks, coeffs, vi, features);
                v[3 * vi] += d[0];
                v[3 * vi + 1] += d[1];
                v[3 * vi + 2] += d[2];
            }
        }
    }

    /// Rest-pose vertices with pose correctives for one pose (3V).
    pub fn posed_rest_vertices(&self, shaped: &ShapedBody, kin: &Kinematics) -> Vec<f64> {
        let features = self.pose_features(kin);
        let mut v = shaped.v_shaped.clone();
        match &self.pose_dirs {
            PoseDirs::Sparse { .. } => self.add_sparse_pose_offsets(&features, &mut v),
            PoseDirs::Dense(m) => {
                let off = m.dot(&ndarray::ArrayView1::from(&features));
                for (a, b) in v.iter_mut().zip(off.iter()) {
                    *a += b;
                }
            }
        }
        v
    }

    /// 3 x 4 row-major skinning transforms G_j [I, -J_j], with `transl` folded in.
    fn skinning_transforms(&self, shaped: &ShapedBody, kin: &Kinematics, transl: DVec3) -> Vec<[f64; 12]> {
        (0..self.num_joints())
            .map(|j| {
                let r = kin.world_rot[j];
                let t = kin.world_pos[j] - r * shaped.joints_rest[j] + transl;
                [
                    r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x, //
                    r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y, //
                    r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z,
                ]
            })
            .collect()
    }

    /// Linear blend skinning of `v_posed` (3V) into `out` (3V).
    fn skin(&self, transforms: &[[f64; 12]], v_posed: &[f64], out: &mut [f64]) {
        for vi in 0..self.num_vertices() {
            let p = [v_posed[3 * vi], v_posed[3 * vi + 1], v_posed[3 * vi + 2]];
            self.skin_vertex(transforms, vi, p, &mut out[3 * vi..3 * vi + 3]);
        }
    }

    #[inline(always)]
    fn skin_vertex(&self, transforms: &[[f64; 12]], vi: usize, p: [f64; 3], out: &mut [f64]) {
        let (s, e) = (self.skin_offsets[vi] as usize, self.skin_offsets[vi + 1] as usize);
        let mut m = [0.0f64; 12];
        for (&j, &wt) in self.skin_joints[s..e].iter().zip(&self.skin_weights[s..e]) {
            let a = &transforms[j as usize];
            for t in 0..12 {
                m[t] += wt * a[t];
            }
        }
        let [x, y, z] = p;
        out[0] = m[0] * x + m[1] * y + m[2] * z + m[3];
        out[1] = m[4] * x + m[5] * y + m[6] * z + m[7];
        out[2] = m[8] * x + m[9] * y + m[10] * z + m[11];
    }

    /// Sparse correctives and skinning in one pass over the vertices, so that the posed rest
    /// mesh is never stored: the frame's cost is then dominated by arithmetic, not memory.
    fn correct_and_skin_sparse(
        &self,
        shaped: &ShapedBody,
        features: &[f64],
        transforms: &[[f64; 12]],
        out: &mut [f64],
    ) {
        if let PoseDirs::Sparse { offsets, blocks, coeffs } = &self.pose_dirs {
            let rows = out.chunks_exact_mut(3).zip(shaped.v_shaped.chunks_exact(3)).enumerate();
            for (vi, (o, v)) in rows {
                let d = PoseDirs::sparse_offset(offsets, blocks, coeffs, vi, features);
                self.skin_vertex(transforms, vi, [v[0] + d[0], v[1] + d[1], v[2] + d[2]], o);
            }
        }
    }

    /// One frame, a subset of the vertices only (with their pose correctives): the posed
    /// positions of `vertices`, in order. The same values as [`BodyModel::forward`]'s for
    /// those vertices, bit for bit, at a cost that scales with the subset (for solvers that
    /// evaluate a sample many times).
    pub fn forward_vertices(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
        transl: [f64; 3],
        vertices: &[usize],
    ) -> Result<Vec<DVec3>, BodyError> {
        Ok(self.forward_subset(shaped, full_pose, transl, vertices)?.0)
    }

    /// [`BodyModel::forward_vertices`] and every joint's world position (with `transl`), as
    /// [`BodyModel::forward`] returns them: both bit for bit the full pass's values.
    pub fn forward_subset(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
        transl: [f64; 3],
        vertices: &[usize],
    ) -> Result<(Vec<DVec3>, Vec<DVec3>), BodyError> {
        self.check_pose(full_pose)?;
        let nv = self.num_vertices();
        if let Some(&v) = vertices.iter().find(|&&v| v >= nv) {
            return Err(BodyError::Params(format!("vertex {v} out of range for {nv} vertices")));
        }
        let kin = self.kinematics(shaped, full_pose);
        let features = self.pose_features(&kin);
        let t = DVec3::from(transl);
        let transforms = self.skinning_transforms(shaped, &kin, t);
        let features_view = ndarray::ArrayView1::from(&features);
        let mut out = Vec::with_capacity(vertices.len());
        for &vi in vertices {
            let v = &shaped.v_shaped[3 * vi..3 * vi + 3];
            let d = match &self.pose_dirs {
                PoseDirs::Sparse { offsets, blocks, coeffs } => {
                    PoseDirs::sparse_offset(offsets, blocks, coeffs, vi, &features)
                }
                // The full pass's matrix product is one ndarray dot per row: the same sums.
                PoseDirs::Dense(m) => {
                    let row = |r: usize| m.row(r).dot(&features_view);
                    [row(3 * vi), row(3 * vi + 1), row(3 * vi + 2)]
                }
            };
            let mut o = [0.0; 3];
            self.skin_vertex(&transforms, vi, [v[0] + d[0], v[1] + d[1], v[2] + d[2]], &mut o);
            out.push(DVec3::from(o));
        }
        Ok((out, kin.world_pos.iter().map(|p| *p + t).collect()))
    }

    /// One frame: returns vertices (3V) and joints (world, with `transl`).
    pub fn forward(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
        transl: [f64; 3],
    ) -> Result<(Vec<f64>, Vec<DVec3>), BodyError> {
        self.check_pose(full_pose)?;
        let kin = self.kinematics(shaped, full_pose);
        let v_posed = self.posed_rest_vertices(shaped, &kin);
        let t = DVec3::from(transl);
        let transforms = self.skinning_transforms(shaped, &kin, t);
        let mut out = vec![0.0; v_posed.len()];
        self.skin(&transforms, &v_posed, &mut out);
        Ok((out, kin.world_pos.iter().map(|p| *p + t).collect()))
    }

    /// [`BodyModel::forward_batch`] for a subset of the vertices: per frame, the posed
    /// positions of `vertices` in order and every joint, bit for bit the batch's values.
    /// With sparse correctives only the subset is posed, frame by frame (the same sums as
    /// the batch's); dense ones run the batch's one matrix product for all frames, whose sums
    /// a per-vertex pass would not repeat bit for bit, and pick the subset from it.
    #[allow(clippy::type_complexity)]
    pub fn forward_batch_subset(
        &self,
        shaped: &ShapedBody,
        poses: ArrayView2<f64>,
        transl: ArrayView2<f64>,
        vertices: &[usize],
    ) -> Result<Vec<(Vec<DVec3>, Vec<DVec3>)>, BodyError> {
        let n = poses.nrows();
        if transl.shape() != [n, 3] {
            return Err(BodyError::Params(format!("transl has shape {:?}, expected {n} x 3", transl.shape())));
        }
        if let Some(x) = transl.iter().find(|x| !x.is_finite()) {
            return Err(BodyError::Params(format!("transl contains {x}")));
        }
        if let PoseDirs::Dense(_) = &self.pose_dirs {
            let nv = self.num_vertices();
            if let Some(&v) = vertices.iter().find(|&&v| v >= nv) {
                return Err(BodyError::Params(format!("vertex {v} out of range for {nv} vertices")));
            }
            let posed = self.forward_batch(shaped, poses, transl)?;
            let at = |a: &Array3<f64>, f: usize, i: usize| DVec3::new(a[[f, i, 0]], a[[f, i, 1]], a[[f, i, 2]]);
            return Ok((0..n)
                .map(|f| {
                    let v = vertices.iter().map(|&i| at(&posed.vertices, f, i)).collect();
                    (v, (0..self.num_joints()).map(|j| at(&posed.joints, f, j)).collect())
                })
                .collect());
        }
        (0..n)
            .into_par_iter()
            .map(|f| {
                let t = [transl[[f, 0]], transl[[f, 1]], transl[[f, 2]]];
                self.forward_subset(shaped, &poses.row(f).to_vec(), t, vertices)
            })
            .collect()
    }

    /// All frames of a sequence with one shape: `poses` N x 3J (full pose), `transl` N x 3.
    /// Frames run in parallel on the current rayon pool.
    pub fn forward_batch(
        &self,
        shaped: &ShapedBody,
        poses: ArrayView2<f64>,
        transl: ArrayView2<f64>,
    ) -> Result<PosedBatch, BodyError> {
        let n = poses.nrows();
        let (nv, nj) = (self.num_vertices(), self.num_joints());
        let mut vertices = vec![0.0f64; n * nv * 3];
        let mut joints = vec![0.0f64; n * nj * 3];
        self.forward_batch_into(shaped, poses, transl, &mut vertices, &mut joints)?;
        let vertices = Array3::from_shape_vec((n, nv, 3), vertices).expect("sized N x V x 3 above");
        let joints = Array3::from_shape_vec((n, nj, 3), joints).expect("sized N x J x 3 above");
        Ok(PosedBatch { vertices, joints })
    }

    /// [`BodyModel::forward_batch`] into caller-owned buffers (N*V*3 and N*J*3, frame-major),
    /// so that repeated batches reuse memory.
    pub fn forward_batch_into(
        &self,
        shaped: &ShapedBody,
        poses: ArrayView2<f64>,
        transl: ArrayView2<f64>,
        vertices: &mut [f64],
        joints: &mut [f64],
    ) -> Result<(), BodyError> {
        let n = poses.nrows();
        let (nv, nj) = (self.num_vertices(), self.num_joints());
        if transl.shape() != [n, 3] {
            return Err(BodyError::Params(format!("transl has shape {:?}, expected {n} x 3", transl.shape())));
        }
        if vertices.len() != n * nv * 3 || joints.len() != n * nj * 3 {
            return Err(BodyError::Params(format!(
                "output buffers hold {} and {} values, expected {} and {}",
                vertices.len(),
                joints.len(),
                n * nv * 3,
                n * nj * 3
            )));
        }
        if let Some(x) = transl.iter().find(|x| !x.is_finite()) {
            return Err(BodyError::Params(format!("transl contains {x}")));
        }
        let poses: Vec<Vec<f64>> = poses.axis_iter(Axis(0)).map(|r| r.to_vec()).collect();
        for p in &poses {
            self.check_pose(p)?;
        }
        let kins: Vec<Kinematics> = poses.par_iter().map(|p| self.kinematics(shaped, p)).collect();
        // Dense correctives: one matrix product for all frames beats N matrix-vector products.
        let dense_offsets = match &self.pose_dirs {
            PoseDirs::Dense(m) => {
                let mut feats = Array2::zeros((n, m.ncols()));
                for (i, k) in kins.iter().enumerate() {
                    feats.row_mut(i).assign(&ndarray::ArrayView1::from(&self.pose_features(k)));
                }
                // vertex blocks in parallel: the product is single-threaded on its own
                let rows = m.nrows();
                let block = rows.div_ceil(4 * rayon::current_num_threads()).max(3).next_multiple_of(3);
                let parts: Vec<(usize, Array2<f64>)> = (0..rows)
                    .step_by(block)
                    .collect::<Vec<_>>()
                    .into_par_iter()
                    .map(|r0| (r0, feats.dot(&m.slice(ndarray::s![r0..(r0 + block).min(rows), ..]).t())))
                    .collect();
                let mut off = Array2::zeros((n, rows));
                for (r0, p) in parts {
                    off.slice_mut(ndarray::s![.., r0..r0 + p.ncols()]).assign(&p);
                }
                Some(off)
            }
            PoseDirs::Sparse { .. } => None,
        };
        vertices.par_chunks_mut(3 * nv.max(1)).zip(joints.par_chunks_mut(3 * nj)).enumerate().for_each(
            |(i, (vout, jout))| {
                let kin = &kins[i];
                let t = DVec3::new(transl[[i, 0]], transl[[i, 1]], transl[[i, 2]]);
                let transforms = self.skinning_transforms(shaped, kin, t);
                match &dense_offsets {
                    Some(off) => {
                        let mut v_posed = shaped.v_shaped.clone();
                        for (a, b) in v_posed.iter_mut().zip(off.row(i).iter()) {
                            *a += b;
                        }
                        self.skin(&transforms, &v_posed, vout);
                    }
                    None => self.correct_and_skin_sparse(shaped, &self.pose_features(kin), &transforms, vout),
                }
                for j in 0..nj {
                    let p = kin.world_pos[j] + t;
                    jout[3 * j..3 * j + 3].copy_from_slice(&[p.x, p.y, p.z]);
                }
            },
        );
        Ok(())
    }
}
