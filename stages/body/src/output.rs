//! `.npy` output of posed vertices and joints (float32, C order), as numpy reads them.
use ndarray_npy::WriteNpyExt;

/// `rows x 3` float32 `.npy` bytes from vertex-major coordinates.
pub fn npy_points_f32(coords: &[f64]) -> Vec<u8> {
    let rows = coords.len() / 3;
    let a = ndarray::Array2::from_shape_fn((rows, 3), |(r, c)| coords[3 * r + c] as f32);
    let mut out = Vec::new();
    a.write_npy(&mut out).expect("writing to memory does not fail");
    out
}
