//! Reading a model file in the official npz layout into [`ModelArrays`].
//! Floats may be stored as float32 or float64 and indices as any integer width, as the
//! official files and re-exports differ.
use crate::error::BodyError;
use crate::model::{BodyModel, HandArrays, ModelArrays};
use ndarray::{ArrayD, Ix1, Ix2, Ix3};
use ndarray_npy::NpzReader;
use std::fs::File;
use std::path::Path;

struct Reader<'a> {
    path: &'a Path,
    npz: NpzReader<File>,
    names: Vec<String>,
}

impl Reader<'_> {
    fn err(&self, key: &str, problem: impl Into<String>) -> BodyError {
        BodyError::File { path: self.path.to_path_buf(), key: key.to_string(), problem: problem.into() }
    }

    fn has(&self, key: &str) -> bool {
        self.names.iter().any(|n| n == key)
    }

    fn floats(&mut self, key: &str) -> Result<ArrayD<f64>, BodyError> {
        if !self.has(key) {
            return Err(self.err(key, "missing"));
        }
        if let Ok(a) = self.npz.by_name::<ndarray::OwnedRepr<f64>, ndarray::IxDyn>(key) {
            return Ok(a);
        }
        match self.npz.by_name::<ndarray::OwnedRepr<f32>, ndarray::IxDyn>(key) {
            Ok(a) => Ok(a.mapv(f64::from)),
            Err(e) => Err(self.err(key, format!("not a float32/float64 array: {e}"))),
        }
    }

    fn ints(&mut self, key: &str) -> Result<ArrayD<i64>, BodyError> {
        if !self.has(key) {
            return Err(self.err(key, "missing"));
        }
        macro_rules! try_int {
            ($t:ty) => {
                if let Ok(a) = self.npz.by_name::<ndarray::OwnedRepr<$t>, ndarray::IxDyn>(key) {
                    return Ok(a.mapv(|x| x as i64));
                }
            };
        }
        try_int!(i64);
        try_int!(u32);
        try_int!(i32);
        try_int!(u64);
        try_int!(u16);
        try_int!(i16);
        try_int!(u8);
        Err(self.err(key, "not an integer array"))
    }

    fn dim<D: ndarray::Dimension, T>(&self, key: &str, a: ArrayD<T>) -> Result<ndarray::Array<T, D>, BodyError> {
        let shape = a.shape().to_vec();
        a.into_dimensionality::<D>()
            .map_err(|_| self.err(key, format!("has shape {shape:?}, expected {} dimensions", D::NDIM.unwrap_or(0))))
    }
}

/// Reads the arrays of an SMPL-X model file.
pub fn read_model_arrays(path: &Path) -> Result<ModelArrays, BodyError> {
    let file = File::open(path).map_err(|source| BodyError::Io { path: path.to_path_buf(), source })?;
    let mut npz = NpzReader::new(file).map_err(|e| BodyError::File { path: path.to_path_buf(), key: String::new(), problem: format!("not an npz archive: {e}") })?;
    let names = npz.names().map_err(|e| BodyError::File { path: path.to_path_buf(), key: String::new(), problem: e.to_string() })?;
    let mut r = Reader { path, npz, names };
    let v_template = r.floats("v_template")?;
    let v_template = r.dim::<Ix2, _>("v_template", v_template)?;
    let f = r.ints("f")?;
    let f = r.dim::<Ix2, _>("f", f)?;
    if let Some(x) = f.iter().find(|&&x| x < 0 || x > u32::MAX as i64) {
        return Err(r.err("f", format!("vertex index {x} out of range")));
    }
    let f = f.mapv(|x| x as u32);
    let shapedirs = r.floats("shapedirs")?;
    let shapedirs = r.dim::<Ix3, _>("shapedirs", shapedirs)?;
    let posedirs = r.floats("posedirs")?;
    let posedirs = r.dim::<Ix3, _>("posedirs", posedirs)?;
    let j_regressor = r.floats("J_regressor")?;
    let j_regressor = r.dim::<Ix2, _>("J_regressor", j_regressor)?;
    let kintree = r.ints("kintree_table")?;
    let kintree_table = r.dim::<Ix2, _>("kintree_table", kintree)?;
    let weights = r.floats("weights")?;
    let weights = r.dim::<Ix2, _>("weights", weights)?;
    let hand_keys = ["hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr"];
    let hands = if hand_keys.iter().all(|k| r.has(k)) {
        let cl = r.floats("hands_componentsl")?;
        let cr = r.floats("hands_componentsr")?;
        let ml = r.floats("hands_meanl")?;
        let mr = r.floats("hands_meanr")?;
        Some(HandArrays {
            hands_componentsl: r.dim::<Ix2, _>("hands_componentsl", cl)?,
            hands_componentsr: r.dim::<Ix2, _>("hands_componentsr", cr)?,
            hands_meanl: r.dim::<Ix1, _>("hands_meanl", ml)?,
            hands_meanr: r.dim::<Ix1, _>("hands_meanr", mr)?,
        })
    } else {
        None
    };
    Ok(ModelArrays { v_template, f, shapedirs, posedirs, j_regressor, kintree_table, weights, hands })
}

impl BodyModel {
    /// Loads an SMPL-X model file (`SMPLX_NEUTRAL.npz` or a synthetic one in its layout).
    pub fn load(path: &Path) -> Result<Self, BodyError> {
        let arrays = read_model_arrays(path)?;
        BodyModel::from_arrays(arrays).map_err(|e| match e {
            BodyError::BadArray { key, problem } => BodyError::File { path: path.to_path_buf(), key: key.to_string(), problem },
            other => other,
        })
    }
}
