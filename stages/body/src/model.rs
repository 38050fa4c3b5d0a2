//! The body model's arrays, checked and laid out for the forward pass.
use crate::error::BodyError;
use ndarray::{Array1, Array2, Array3, Axis};

/// The arrays of an SMPL-X model file, named as in the file (FORMATS.md). Independent of how
/// they were read, so that a model can also be built in memory.
#[derive(Clone, Debug)]
pub struct ModelArrays {
    /// V x 3, rest template, metres, y up.
    pub v_template: Array2<f64>,
    /// F x 3 triangle indices.
    pub f: Array2<u32>,
    /// V x 3 x (shape + expression) blend shapes.
    pub shapedirs: Array3<f64>,
    /// V x 3 x 9(J-1) pose correctives.
    pub posedirs: Array3<f64>,
    /// J x V.
    pub j_regressor: Array2<f64>,
    /// 2 x J; row 0 holds the parents, the root's is any value outside 0..J.
    pub kintree_table: Array2<i64>,
    /// V x J skinning weights.
    pub weights: Array2<f64>,
    /// MANO hand PCA (45 x 45 components, 45 mean), both hands or neither.
    pub hands: Option<HandArrays>,
}

#[derive(Clone, Debug)]
pub struct HandArrays {
    pub hands_componentsl: Array2<f64>,
    pub hands_componentsr: Array2<f64>,
    pub hands_meanl: Array1<f64>,
    pub hands_meanr: Array1<f64>,
}

/// Pose correctives are dropped to a sparse layout when most entries are exactly zero; the
/// official model's are dense and go through one matrix product per batch instead.
const SPARSE_POSEDIRS_MAX_DENSITY: f64 = 0.2;

#[derive(Clone, Debug)]
pub(crate) enum PoseDirs {
    /// 3V x 9(J-1), the file's layout: a vertex's coefficients are contiguous (for the
    /// Jacobians), and features (N x 9(J-1)) times its transpose gives all frames' offsets.
    Dense(Array2<f64>),
    /// Per vertex, the non-root joints whose rotation moves it (block b = joint b + 1) with
    /// the 3 x 9 coefficients of that joint's features: contiguous, so that a block is a
    /// small matrix-vector product rather than a gather per feature.
    Sparse { offsets: Vec<u32>, blocks: Vec<u16>, coeffs: Vec<[[f64; 9]; 3]> },
}

/// An SMPL-family body model ready for the forward pass. Nothing here assumes a vertex
/// count; the joint count comes from `kintree_table`.
#[derive(Clone, Debug)]
pub struct BodyModel {
    pub(crate) v_template: Vec<f64>,
    pub(crate) faces: Array2<u32>,
    /// 3V x num_betas, row 3v + c.
    pub(crate) shape_dirs: Array2<f64>,
    pub(crate) expr_dirs: Array2<f64>,
    pub(crate) pose_dirs: PoseDirs,
    pub(crate) pose_dirs_density: f64,
    /// Per joint, (vertex, weight) of the regressor's nonzero entries.
    pub(crate) j_regressor: Vec<Vec<(u32, f64)>>,
    pub(crate) parents: Vec<Option<usize>>,
    /// Per vertex, the nonzero skinning weights (CSR over vertices).
    pub(crate) skin_offsets: Vec<u32>,
    pub(crate) skin_joints: Vec<u16>,
    pub(crate) skin_weights: Vec<f64>,
    pub(crate) weights: Array2<f64>,
    pub(crate) hands: Option<HandArrays>,
}

fn bad(key: &'static str, problem: impl Into<String>) -> BodyError {
    BodyError::BadArray { key, problem: problem.into() }
}

fn check_finite(key: &'static str, values: impl IntoIterator<Item = f64>) -> Result<(), BodyError> {
    if values.into_iter().any(|x| !x.is_finite()) {
        return Err(bad(key, "contains NaN or infinite values"));
    }
    Ok(())
}

/// Splits the blend shapes into shape and expression parts as the reference implementation
/// does: 300 + 100 in current files, 10 + 10 (half and half) in older ones.
fn split_shapedirs(total: usize) -> Result<(usize, usize), BodyError> {
    if total >= 400 {
        Ok((300, 100))
    } else if total.is_multiple_of(2) {
        Ok((total / 2, total / 2))
    } else {
        Err(bad("shapedirs", format!("{total} blend shapes: expected 300 + 100 or an even split such as 10 + 10")))
    }
}

impl PoseDirs {
    /// Corrective offset of vertex `v` in the sparse layout for the given pose features.
    #[inline(always)]
    pub(crate) fn sparse_offset(
        offsets: &[u32],
        blocks: &[u16],
        coeffs: &[[[f64; 9]; 3]],
        v: usize,
        features: &[f64],
    ) -> [f64; 3] {
        let mut d = [0.0f64; 3];
        let (s, e) = (offsets[v] as usize, offsets[v + 1] as usize);
        for (&b, c) in blocks[s..e].iter().zip(&coeffs[s..e]) {
            let b = b as usize;
            let f = &features[9 * b..9 * b + 9];
            for (axis, row) in c.iter().enumerate() {
                let mut acc = 0.0;
                for m in 0..9 {
                    acc += row[m] * f[m];
                }
                d[axis] += acc;
            }
        }
        d
    }
}

impl BodyModel {
    pub fn from_arrays(a: ModelArrays) -> Result<Self, BodyError> {
        let nv = a.v_template.nrows();
        if a.v_template.ncols() != 3 || nv == 0 {
            return Err(bad("v_template", format!("shape {:?}, expected V x 3", a.v_template.shape())));
        }
        check_finite("v_template", a.v_template.iter().copied())?;
        if a.kintree_table.nrows() != 2 || a.kintree_table.ncols() == 0 {
            return Err(bad("kintree_table", format!("shape {:?}, expected 2 x J", a.kintree_table.shape())));
        }
        let nj = a.kintree_table.ncols();
        let mut parents = Vec::with_capacity(nj);
        for (j, &p) in a.kintree_table.row(0).iter().enumerate() {
            if j == 0 {
                if (0..nj as i64).contains(&p) {
                    return Err(bad(
                        "kintree_table",
                        format!("root's parent is {p}, expected a sentinel outside 0..{nj}"),
                    ));
                }
                parents.push(None);
            } else if p < 0 || p as usize >= j {
                return Err(bad(
                    "kintree_table",
                    format!("joint {j} has parent {p}: parents must precede their children"),
                ));
            } else {
                parents.push(Some(p as usize));
            }
        }
        if a.f.ncols() != 3 {
            return Err(bad("f", format!("shape {:?}, expected F x 3", a.f.shape())));
        }
        if let Some(&i) = a.f.iter().find(|&&i| i as usize >= nv) {
            return Err(bad("f", format!("vertex index {i} out of range for {nv} vertices")));
        }
        let sd = a.shapedirs.shape();
        if sd[0] != nv || sd[1] != 3 {
            return Err(bad("shapedirs", format!("shape {sd:?}, expected {nv} x 3 x S")));
        }
        check_finite("shapedirs", a.shapedirs.iter().copied())?;
        let (n_shape, n_expr) = split_shapedirs(sd[2])?;
        let flat = |dirs: ndarray::ArrayView3<f64>| -> Array2<f64> {
            let s = dirs.shape()[2];
            let mut out = Array2::zeros((3 * nv, s));
            for v in 0..nv {
                for c in 0..3 {
                    out.row_mut(3 * v + c).assign(&dirs.slice(ndarray::s![v, c, ..]));
                }
            }
            out
        };
        let shape_dirs = flat(a.shapedirs.slice(ndarray::s![.., .., 0..n_shape]));
        let expr_dirs = flat(a.shapedirs.slice(ndarray::s![.., .., n_shape..n_shape + n_expr]));

        let pd = a.posedirs.shape();
        let nf = 9 * (nj - 1);
        if pd[0] != nv || pd[1] != 3 || pd[2] != nf {
            return Err(bad("posedirs", format!("shape {pd:?}, expected {nv} x 3 x {nf}")));
        }
        check_finite("posedirs", a.posedirs.iter().copied())?;
        let nonzero = a.posedirs.iter().filter(|&&x| x != 0.0).count();
        let density = nonzero as f64 / (a.posedirs.len().max(1)) as f64;
        let pose_dirs = if density <= SPARSE_POSEDIRS_MAX_DENSITY {
            let mut offsets = vec![0u32];
            let mut blocks = Vec::new();
            let mut coeffs = Vec::new();
            for v in 0..nv {
                for b in 0..nj - 1 {
                    let mut c = [[0.0; 9]; 3];
                    for (axis, row) in c.iter_mut().enumerate() {
                        for (m, x) in row.iter_mut().enumerate() {
                            *x = a.posedirs[[v, axis, 9 * b + m]];
                        }
                    }
                    if c.iter().flatten().any(|&x| x != 0.0) {
                        blocks.push(b as u16);
                        coeffs.push(c);
                    }
                }
                offsets.push(blocks.len() as u32);
            }
            PoseDirs::Sparse { offsets, blocks, coeffs }
        } else {
            let m = a
                .posedirs
                .to_shape((3 * nv, nf))
                .map(|v| v.to_owned())
                .unwrap_or_else(|_| Array2::from_shape_fn((3 * nv, nf), |(r, k)| a.posedirs[[r / 3, r % 3, k]]));
            PoseDirs::Dense(m)
        };

        if a.j_regressor.shape() != [nj, nv] {
            return Err(bad("J_regressor", format!("shape {:?}, expected {nj} x {nv}", a.j_regressor.shape())));
        }
        check_finite("J_regressor", a.j_regressor.iter().copied())?;
        let j_regressor = a
            .j_regressor
            .axis_iter(Axis(0))
            .map(|row| row.iter().enumerate().filter(|(_, &w)| w != 0.0).map(|(v, &w)| (v as u32, w)).collect())
            .collect();

        if a.weights.shape() != [nv, nj] {
            return Err(bad("weights", format!("shape {:?}, expected {nv} x {nj}", a.weights.shape())));
        }
        check_finite("weights", a.weights.iter().copied())?;
        let mut skin_offsets = vec![0u32];
        let mut skin_joints = Vec::new();
        let mut skin_weights = Vec::new();
        for (v, row) in a.weights.axis_iter(Axis(0)).enumerate() {
            let sum: f64 = row.sum();
            if (sum - 1.0).abs() > 1e-3 {
                return Err(bad("weights", format!("vertex {v}: weights sum to {sum}, expected 1")));
            }
            for (j, &w) in row.iter().enumerate() {
                if w != 0.0 {
                    skin_joints.push(j as u16);
                    skin_weights.push(w);
                }
            }
            skin_offsets.push(skin_joints.len() as u32);
        }
        if let Some(h) = &a.hands {
            for (key, m) in [("hands_componentsl", &h.hands_componentsl), ("hands_componentsr", &h.hands_componentsr)] {
                if m.shape() != [45, 45] {
                    return Err(bad(key, format!("shape {:?}, expected 45 x 45", m.shape())));
                }
            }
            for (key, m) in [("hands_meanl", &h.hands_meanl), ("hands_meanr", &h.hands_meanr)] {
                if m.len() != 45 {
                    return Err(bad(key, format!("length {}, expected 45", m.len())));
                }
            }
        }
        Ok(BodyModel {
            v_template: a.v_template.iter().copied().collect(),
            faces: a.f,
            shape_dirs,
            expr_dirs,
            pose_dirs,
            pose_dirs_density: density,
            j_regressor,
            parents,
            skin_offsets,
            skin_joints,
            skin_weights,
            weights: a.weights,
            hands: a.hands,
        })
    }

    pub fn num_vertices(&self) -> usize {
        self.v_template.len() / 3
    }
    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }
    pub fn num_betas(&self) -> usize {
        self.shape_dirs.ncols()
    }
    pub fn num_expression(&self) -> usize {
        self.expr_dirs.ncols()
    }
    pub fn faces(&self) -> &Array2<u32> {
        &self.faces
    }
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parents
    }
    /// V x J skinning weights as in the file.
    pub fn weights(&self) -> &Array2<f64> {
        &self.weights
    }
    pub fn v_template(&self) -> ndarray::ArrayView2<'_, f64> {
        ndarray::ArrayView2::from_shape((self.num_vertices(), 3), &self.v_template)
            .expect("length is 3V by construction")
    }
    /// Fraction of nonzero pose-corrective coefficients; decides the sparse or dense layout.
    pub fn pose_dirs_density(&self) -> f64 {
        self.pose_dirs_density
    }
    pub fn pose_dirs_are_sparse(&self) -> bool {
        matches!(self.pose_dirs, PoseDirs::Sparse { .. })
    }
    pub fn hands(&self) -> Option<&HandArrays> {
        self.hands.as_ref()
    }
    /// Joints that `j` is an ancestor of, itself included.
    pub fn is_ancestor_or_self(&self, ancestor: usize, mut j: usize) -> bool {
        loop {
            if j == ancestor {
                return true;
            }
            match self.parents[j] {
                Some(p) => j = p,
                None => return false,
            }
        }
    }
}
