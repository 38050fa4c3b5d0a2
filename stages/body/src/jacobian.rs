//! Analytic Jacobians of joint and vertex positions with respect to the full pose (axis-angle,
//! 3 per joint) and the root translation, for gradient-based solvers.
//!
//! Perturbing joint j's axis-angle by d rotates everything below j about joint j's world
//! position o_j by the world vector W_j J_r(theta_j) d (J_r: right Jacobian of SO(3)), so a
//! point p moved by joints below j changes by -[p - o_j]x W_j J_r d. Vertices also move
//! through their pose correctives, which depend on R_j.
use crate::error::BodyError;
use crate::forward::ShapedBody;
use crate::model::{BodyModel, PoseDirs};
use crate::rotation::{matrix_derivatives, right_jacobian, row_major, skew};
use glam::{DMat3, DVec3};
use ndarray::Array2;

/// Positions and their Jacobian. Rows 3i..3i+3 are point i; columns 0..3J are the full pose,
/// columns 3J..3J+3 are `transl`.
#[derive(Clone, Debug)]
pub struct PoseJacobian {
    pub points: Vec<DVec3>,
    pub jacobian: Array2<f64>,
}

fn put_block(jac: &mut Array2<f64>, row: usize, col: usize, m: DMat3) {
    for r in 0..3 {
        for c in 0..3 {
            jac[[row + r, col + c]] += m.col(c)[r];
        }
    }
}

impl BodyModel {
    fn pose_frames(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
    ) -> Result<(crate::forward::Kinematics, Vec<DMat3>), BodyError> {
        if full_pose.len() != 3 * self.num_joints() {
            return Err(BodyError::Params(format!(
                "full pose has {} values, expected {}",
                full_pose.len(),
                3 * self.num_joints()
            )));
        }
        if let Some(x) = full_pose.iter().find(|x| !x.is_finite()) {
            return Err(BodyError::Params(format!("full pose contains {x}")));
        }
        let kin = self.kinematics(shaped, full_pose);
        // World-frame rotation rate of each joint per unit change of its axis-angle.
        let rate = (0..self.num_joints())
            .map(|j| {
                let aa = DVec3::new(full_pose[3 * j], full_pose[3 * j + 1], full_pose[3 * j + 2]);
                kin.world_rot[j] * right_jacobian(aa)
            })
            .collect();
        Ok((kin, rate))
    }

    /// Jacobian of all posed joint positions (world, with `transl`).
    pub fn joint_jacobian(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
        transl: [f64; 3],
    ) -> Result<PoseJacobian, BodyError> {
        let nj = self.num_joints();
        let (kin, rate) = self.pose_frames(shaped, full_pose)?;
        let t = DVec3::from(transl);
        let mut jac = Array2::zeros((3 * nj, 3 * nj + 3));
        for k in 0..nj {
            put_block(&mut jac, 3 * k, 3 * nj, DMat3::IDENTITY);
            let mut a = self.parents[k];
            while let Some(j) = a {
                put_block(&mut jac, 3 * k, 3 * j, -skew(kin.world_pos[k] - kin.world_pos[j]) * rate[j]);
                a = self.parents[j];
            }
        }
        Ok(PoseJacobian { points: kin.world_pos.iter().map(|p| *p + t).collect(), jacobian: jac })
    }

    /// Pose-corrective coefficients of vertex `v`: (feature index, 3 coordinates).
    fn vertex_pose_coeffs(&self, v: usize) -> Vec<(usize, DVec3)> {
        match &self.pose_dirs {
            PoseDirs::Sparse { offsets, blocks, coeffs } => (offsets[v] as usize..offsets[v + 1] as usize)
                .flat_map(|i| {
                    (0..9).map(move |m| {
                        (9 * blocks[i] as usize + m, DVec3::new(coeffs[i][0][m], coeffs[i][1][m], coeffs[i][2][m]))
                    })
                })
                .filter(|(_, c)| *c != DVec3::ZERO)
                .collect(),
            PoseDirs::Dense(m) => (0..m.ncols())
                .map(|k| (k, DVec3::new(m[[3 * v, k]], m[[3 * v + 1, k]], m[[3 * v + 2, k]])))
                .filter(|(_, c)| *c != DVec3::ZERO)
                .collect(),
        }
    }

    /// Jacobian of the chosen posed vertices (world, with `transl`).
    pub fn vertex_jacobian(
        &self,
        shaped: &ShapedBody,
        full_pose: &[f64],
        transl: [f64; 3],
        vertices: &[usize],
    ) -> Result<PoseJacobian, BodyError> {
        let nj = self.num_joints();
        let nv = self.num_vertices();
        if let Some(&v) = vertices.iter().find(|&&v| v >= nv) {
            return Err(BodyError::Params(format!("vertex {v} out of range for {nv} vertices")));
        }
        let (kin, rate) = self.pose_frames(shaped, full_pose)?;
        let features = self.pose_features(&kin);
        let t = DVec3::from(transl);
        // dR_j/d theta_j, row-major, for the correctives.
        let dvec: Vec<[[f64; 9]; 3]> = (0..nj)
            .map(|j| {
                let aa = DVec3::new(full_pose[3 * j], full_pose[3 * j + 1], full_pose[3 * j + 2]);
                matrix_derivatives(aa).map(row_major)
            })
            .collect();
        let mut jac = Array2::zeros((3 * vertices.len(), 3 * nj + 3));
        let mut points = Vec::with_capacity(vertices.len());
        let mut moment = vec![DVec3::ZERO; nj];
        let mut mass = vec![0.0f64; nj];
        let mut rest_rate = vec![[DVec3::ZERO; 3]; nj];
        for (row, &v) in vertices.iter().enumerate() {
            let coeffs = self.vertex_pose_coeffs(v);
            let mut vp = DVec3::new(shaped.v_shaped[3 * v], shaped.v_shaped[3 * v + 1], shaped.v_shaped[3 * v + 2]);
            for (k, c) in &coeffs {
                vp += *c * features[*k];
            }
            moment.iter_mut().for_each(|m| *m = DVec3::ZERO);
            mass.iter_mut().for_each(|m| *m = 0.0);
            let mut blended = DMat3::ZERO;
            let mut p = DVec3::ZERO;
            for i in self.skin_offsets[v] as usize..self.skin_offsets[v + 1] as usize {
                let k = self.skin_joints[i] as usize;
                let w = self.skin_weights[i];
                let pk = kin.world_rot[k] * (vp - shaped.joints_rest[k]) + kin.world_pos[k];
                p += w * pk;
                blended += w * kin.world_rot[k];
                let mut a = Some(k);
                while let Some(j) = a {
                    moment[j] += w * pk;
                    mass[j] += w;
                    a = self.parents[j];
                }
            }
            points.push(p + t);
            let r0 = 3 * row;
            put_block(&mut jac, r0, 3 * nj, DMat3::IDENTITY);
            for j in 0..nj {
                if mass[j] != 0.0 {
                    put_block(&mut jac, r0, 3 * j, -skew(moment[j] - mass[j] * kin.world_pos[j]) * rate[j]);
                }
            }
            // Correctives: v_posed moves by posedirs . d vec(R_j - I), then is skinned by
            // `blended`; summed per joint first, so that the 3x3 product runs once per column.
            rest_rate.iter_mut().for_each(|r| *r = [DVec3::ZERO; 3]);
            for (k, c) in &coeffs {
                let j = k / 9 + 1;
                let m = k % 9;
                for i in 0..3 {
                    rest_rate[j][i] += *c * dvec[j][i][m];
                }
            }
            for (j, rates) in rest_rate.iter().enumerate().skip(1) {
                for (i, r) in rates.iter().enumerate() {
                    if *r != DVec3::ZERO {
                        let d = blended * *r;
                        for row in 0..3 {
                            jac[[r0 + row, 3 * j + i]] += d[row];
                        }
                    }
                }
            }
        }
        Ok(PoseJacobian { points, jacobian: jac })
    }
}
