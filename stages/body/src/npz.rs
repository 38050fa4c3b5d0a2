//! Loading a model file in the official npz layout. The file is read by `geom::npz` (the
//! project's one npz reader); this module turns its arrays into [`ModelArrays`].
use crate::error::BodyError;
use crate::model::{BodyModel, HandArrays, ModelArrays};
use geom::npz::SmplxModel;
use ndarray::Array2;
use std::path::Path;

impl From<&SmplxModel> for ModelArrays {
    fn from(m: &SmplxModel) -> Self {
        let nj = m.parents.len();
        let kintree_table =
            Array2::from_shape_fn(
                (2, nj),
                |(r, k)| if r == 1 { k as i64 } else { m.parents[k].map_or(-1, |p| p as i64) },
            );
        let f = Array2::from_shape_fn((m.faces.len(), 3), |(t, c)| m.faces[t][c]);
        let hands = match (&m.hands_components_l, &m.hands_components_r, &m.hands_mean_l, &m.hands_mean_r) {
            (Some(cl), Some(cr), Some(ml), Some(mr)) => Some(HandArrays {
                hands_componentsl: cl.mapv(f64::from),
                hands_componentsr: cr.mapv(f64::from),
                hands_meanl: ml.mapv(f64::from),
                hands_meanr: mr.mapv(f64::from),
            }),
            _ => None,
        };
        ModelArrays {
            v_template: m.v_template.mapv(f64::from),
            f,
            shapedirs: m.shapedirs.mapv(f64::from),
            posedirs: m.posedirs.mapv(f64::from),
            j_regressor: m.j_regressor.mapv(f64::from),
            kintree_table,
            weights: m.weights.mapv(f64::from),
            hands,
        }
    }
}

/// Reads the arrays of an SMPL-X model file from its bytes; `name` appears in errors.
pub fn read_model_arrays_bytes(bytes: &[u8], name: &str) -> Result<ModelArrays, BodyError> {
    let m = geom::npz::read_smplx_model_bytes(bytes, name).map_err(|e| BodyError::File {
        path: name.into(),
        key: String::new(),
        problem: e.to_string(),
    })?;
    Ok(ModelArrays::from(&m))
}

/// Reads the arrays of an SMPL-X model file.
pub fn read_model_arrays(path: &Path) -> Result<ModelArrays, BodyError> {
    let bytes = std::fs::read(path).map_err(|source| BodyError::Io { path: path.to_path_buf(), source })?;
    read_model_arrays_bytes(&bytes, &path.display().to_string())
}

impl BodyModel {
    /// Loads an SMPL-X model file (`SMPLX_NEUTRAL.npz` or a synthetic one in its layout).
    pub fn load(path: &Path) -> Result<Self, BodyError> {
        let arrays = read_model_arrays(path)?;
        Self::from_arrays_named(arrays, path)
    }

    /// [`BodyModel::load`] from the bytes of the file.
    pub fn load_bytes(bytes: &[u8], name: &str) -> Result<Self, BodyError> {
        let arrays = read_model_arrays_bytes(bytes, name)?;
        Self::from_arrays_named(arrays, Path::new(name))
    }

    fn from_arrays_named(arrays: ModelArrays, path: &Path) -> Result<Self, BodyError> {
        BodyModel::from_arrays(arrays).map_err(|e| match e {
            BodyError::BadArray { key, problem } => {
                BodyError::File { path: path.to_path_buf(), key: key.to_string(), problem }
            }
            other => other,
        })
    }
}
