//! Writes `.npy` and `.npz` files byte-for-byte deterministically (fixed zip timestamps), with
//! the dtypes the real files use, unicode strings included (AMASS stores `gender` and
//! `surface_model_type` as numpy `<U` arrays, which ndarray-npy cannot write).
use std::io::{Cursor, Write};

/// One array: shape and data. An empty shape is a numpy scalar.
pub enum NpyArray {
    F64(Vec<usize>, Vec<f64>),
    F32(Vec<usize>, Vec<f32>),
    I64(Vec<usize>, Vec<i64>),
    U32(Vec<usize>, Vec<u32>),
    /// A 0-d unicode string array, as `np.array('male')`.
    Str(String),
}

impl NpyArray {
    pub fn from_array<D: ndarray::Dimension>(a: &ndarray::Array<f64, D>) -> Self {
        NpyArray::F64(a.shape().to_vec(), a.iter().copied().collect())
    }
    pub fn from_array_f32<D: ndarray::Dimension>(a: &ndarray::Array<f64, D>) -> Self {
        NpyArray::F32(a.shape().to_vec(), a.iter().map(|&x| x as f32).collect())
    }
}

fn shape_literal(shape: &[usize]) -> String {
    match shape.len() {
        0 => "()".into(),
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// The bytes of a version 1.0 `.npy` file, C order, little endian.
pub fn npy_bytes(a: &NpyArray) -> Vec<u8> {
    let (descr, shape, data): (String, Vec<usize>, Vec<u8>) = match a {
        NpyArray::F64(s, d) => ("<f8".into(), s.clone(), d.iter().flat_map(|x| x.to_le_bytes()).collect()),
        NpyArray::F32(s, d) => ("<f4".into(), s.clone(), d.iter().flat_map(|x| x.to_le_bytes()).collect()),
        NpyArray::I64(s, d) => ("<i8".into(), s.clone(), d.iter().flat_map(|x| x.to_le_bytes()).collect()),
        NpyArray::U32(s, d) => ("<u4".into(), s.clone(), d.iter().flat_map(|x| x.to_le_bytes()).collect()),
        NpyArray::Str(s) => {
            let chars: Vec<char> = s.chars().collect();
            (format!("<U{}", chars.len().max(1)), vec![], if chars.is_empty() { vec![0; 4] } else { chars.iter().flat_map(|c| (*c as u32).to_le_bytes()).collect() })
        }
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}", shape_literal(&shape));
    // numpy pads the header so that the data starts on a 64-byte boundary
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

/// The bytes of an `.npz` archive (deflate-compressed when `compressed`, as `np.savez_compressed`).
pub fn npz_bytes(arrays: &[(&str, NpyArray)], compressed: bool) -> Result<Vec<u8>, zip::result::ZipError> {
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let method = if compressed { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(method)
        .last_modified_time(zip::DateTime::default())
        .large_file(false);
    for (name, a) in arrays {
        w.start_file(format!("{name}.npy"), opts)?;
        w.write_all(&npy_bytes(a)).map_err(zip::result::ZipError::Io)?;
    }
    Ok(w.finish()?.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ndarray_npy_reads_what_is_written() {
        let bytes = npz_bytes(
            &[
                ("a", NpyArray::F64(vec![2, 3], (0..6).map(|x| x as f64).collect())),
                ("s", NpyArray::Str("neutral".into())),
                ("k", NpyArray::I64(vec![2], vec![-1, 4])),
                ("r", NpyArray::F64(vec![], vec![120.0])),
            ],
            true,
        )
        .unwrap();
        let mut r = ndarray_npy::NpzReader::new(Cursor::new(bytes.clone())).unwrap();
        let a: ndarray::Array2<f64> = r.by_name("a").unwrap();
        assert_eq!(a[[1, 2]], 5.0);
        let k: ndarray::Array1<i64> = r.by_name("k").unwrap();
        assert_eq!(k.to_vec(), vec![-1, 4]);
        let s: ndarray::Array0<f64> = r.by_name("r").unwrap();
        assert_eq!(s.into_scalar(), 120.0);
        assert_eq!(bytes, npz_bytes(&[("a", NpyArray::F64(vec![2, 3], (0..6).map(|x| x as f64).collect())), ("s", NpyArray::Str("neutral".into())), ("k", NpyArray::I64(vec![2], vec![-1, 4])), ("r", NpyArray::F64(vec![], vec![120.0]))], true).unwrap());
        let npy = npy_bytes(&NpyArray::Str("male".into()));
        assert_eq!((npy[8] as usize + 10) % 64, 0);
        assert!(String::from_utf8_lossy(&npy).contains("'descr': '<U4'"));
    }
}
