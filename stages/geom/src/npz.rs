//! NPZ archives in the layouts of the SMPL-X model files and the AMASS SMPL-X ("stageii")
//! motions (FORMATS.md), read from bytes.
//!
//! Each `.npy` member's header is parsed here (dtype and shape) so that a wrong shape or
//! dtype is reported with the key, the expected and the found layout; the data itself is
//! decoded by `ndarray-npy` once the dtype is known. Archives are opened with `zip`, the
//! same crate `ndarray-npy` uses, so that a member can be inspected before it is decoded.

use crate::error::{read_file, Error, Result};
use ndarray::{Array1, Array2, Array3, ArrayD};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use std::io::{Cursor, Read, Write};
use std::path::Path;

/// The dtype and shape of one `.npy` member.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyHeader {
    /// numpy type string, e.g. `<f8`, `<i4`, `|u1`, `<U6`.
    pub descr: String,
    pub fortran_order: bool,
    pub shape: Vec<usize>,
}

impl NpyHeader {
    fn describe(&self) -> String {
        format!("shape {} dtype {}", shape_text(&self.shape), self.descr)
    }
    fn kind(&self) -> char {
        self.descr.chars().nth(1).unwrap_or('?')
    }
    fn item_size(&self) -> usize {
        self.descr.get(2..).and_then(|s| s.parse().ok()).unwrap_or(0)
    }
}

fn shape_text(shape: &[usize]) -> String {
    if shape.is_empty() {
        "() (scalar)".to_string()
    } else {
        format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", "))
    }
}

/// An open npz archive over borrowed bytes.
pub struct NpzArchive<'a> {
    zip: zip::ZipArchive<Cursor<&'a [u8]>>,
    name: String,
}

/// A dimension in an expected shape: a fixed size or a size named for the message and
/// fixed by its first use (`V`, `N`, ...).
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    Is(usize),
    Any(&'static str),
}

impl<'a> NpzArchive<'a> {
    /// Opens the archive; `name` is used in error messages.
    pub fn new(bytes: &'a [u8], name: &str) -> Result<Self> {
        let zip = zip::ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| Error::format(name, format!("not a readable npz (zip) archive: {e}")))?;
        Ok(NpzArchive { zip, name: name.to_string() })
    }

    /// Keys (member names without `.npy`).
    pub fn keys(&self) -> Vec<String> {
        self.zip.file_names().map(|n| n.strip_suffix(".npy").unwrap_or(n).to_string()).collect()
    }

    pub fn has(&self, key: &str) -> bool {
        self.zip.index_for_name(&format!("{key}.npy")).is_some() || self.zip.index_for_name(key).is_some()
    }

    /// The raw `.npy` bytes of a member and its parsed header; `None` if absent.
    pub fn member(&mut self, key: &str) -> Result<Option<(NpyHeader, Vec<u8>)>> {
        let member = format!("{key}.npy");
        let idx = match self.zip.index_for_name(&member).or_else(|| self.zip.index_for_name(key)) {
            Some(i) => i,
            None => return Ok(None),
        };
        let name = self.name.clone();
        let mut file = self
            .zip
            .by_index(idx)
            .map_err(|e| Error::format(&name, format!("key `{key}`: cannot open member: {e}")))?;
        // The declared size only sizes the first allocation (capped, since the header may
        // lie); the buffer grows with what actually decompresses.
        let mut bytes = Vec::with_capacity((file.size() as usize).min(64 << 20));
        file.read_to_end(&mut bytes)
            .map_err(|e| Error::format(&name, format!("key `{key}`: cannot decompress member: {e}")))?;
        let header = parse_npy_header(&bytes).map_err(|p| Error::format(&name, format!("key `{key}`: {p}")))?;
        Ok(Some((header, bytes)))
    }

    fn required(&mut self, key: &str, expected: &str) -> Result<(NpyHeader, Vec<u8>)> {
        let name = self.name.clone();
        self.member(key)?.ok_or_else(|| Error::key(&name, key, expected, "no such key"))
    }

    /// A floating-point (f4/f8) or integer array as `f32`, with its shape checked against
    /// `expected` (named sizes are bound in `dims`).
    pub fn f32_array(
        &mut self,
        key: &str,
        expected: &[Dim],
        dims: &mut Vec<(&'static str, usize)>,
    ) -> Result<ArrayD<f32>> {
        let want = expected_text(expected, dims, "float");
        let (h, bytes) = self.required(key, &want)?;
        check_shape(&self.name, key, &h, expected, dims, "float")?;
        decode_f32(&self.name, key, &h, &bytes, &want)
    }

    /// An integer array as `i64` (any signed or unsigned integer dtype).
    pub fn i64_array(
        &mut self,
        key: &str,
        expected: &[Dim],
        dims: &mut Vec<(&'static str, usize)>,
    ) -> Result<ArrayD<i64>> {
        let want = expected_text(expected, dims, "integer");
        let (h, bytes) = self.required(key, &want)?;
        check_shape(&self.name, key, &h, expected, dims, "integer")?;
        decode_i64(&self.name, key, &h, &bytes, &want)
    }

    /// A numpy string scalar or 1-element array (`<U..` or `|S..`), if the key exists.
    pub fn string(&mut self, key: &str) -> Result<Option<String>> {
        let Some((h, bytes)) = self.member(key)? else { return Ok(None) };
        let count: usize = h.shape.iter().product();
        let size = h.item_size();
        let data = npy_data(&bytes);
        let text = match h.kind() {
            'U' if count >= 1 && data.len() >= 4 * size => {
                let le = !h.descr.starts_with('>');
                let chars: String = data[..4 * size]
                    .chunks_exact(4)
                    .map(|c| {
                        let a = [c[0], c[1], c[2], c[3]];
                        if le {
                            u32::from_le_bytes(a)
                        } else {
                            u32::from_be_bytes(a)
                        }
                    })
                    .take_while(|&c| c != 0)
                    .map(|c| char::from_u32(c).unwrap_or('\u{fffd}'))
                    .collect();
                chars
            }
            'S' if count >= 1 && data.len() >= size => {
                String::from_utf8_lossy(&data[..size]).trim_end_matches('\0').to_string()
            }
            _ => return Err(Error::key(&self.name, key, "a string (dtype <U or |S)", h.describe())),
        };
        Ok(Some(text))
    }

    /// A numeric scalar (shape `()` or `(1,)`), if the key exists.
    pub fn scalar(&mut self, key: &str) -> Result<Option<f64>> {
        let Some((h, bytes)) = self.member(key)? else { return Ok(None) };
        if h.shape.iter().product::<usize>() != 1 {
            return Err(Error::key(&self.name, key, "a scalar", h.describe()));
        }
        let a = decode_f32(&self.name, key, &h, &bytes, "a numeric scalar")?;
        // Re-read doubles at full precision: frame rates such as 119.99 matter.
        if h.descr.ends_with("f8") {
            if let Ok(d) = ArrayD::<f64>::read_npy(&bytes[..]) {
                return Ok(d.iter().next().copied());
            }
        }
        Ok(a.iter().next().map(|&v| v as f64))
    }
}

fn expected_text(expected: &[Dim], dims: &[(&'static str, usize)], kind: &str) -> String {
    let parts: Vec<String> = expected
        .iter()
        .map(|d| match d {
            Dim::Is(n) => n.to_string(),
            Dim::Any(name) => match dims.iter().find(|(n, _)| n == name) {
                Some((n, v)) => format!("{n}={v}"),
                None => name.to_string(),
            },
        })
        .collect();
    format!("{kind} array of shape ({})", parts.join(", "))
}

fn check_shape(
    file: &str,
    key: &str,
    h: &NpyHeader,
    expected: &[Dim],
    dims: &mut Vec<(&'static str, usize)>,
    kind: &str,
) -> Result<()> {
    let want = expected_text(expected, dims, kind);
    let fail = || Error::key(file, key, want.clone(), h.describe());
    if h.shape.len() != expected.len() {
        return Err(fail());
    }
    let mut bound = Vec::new();
    for (d, &n) in expected.iter().zip(&h.shape) {
        match d {
            Dim::Is(m) if *m != n => return Err(fail()),
            Dim::Is(_) => {}
            Dim::Any(name) => match dims.iter().chain(bound.iter()).find(|(k, _)| k == name) {
                Some((_, v)) if *v != n => return Err(fail()),
                Some(_) => {}
                None => bound.push((*name, n)),
            },
        }
    }
    dims.extend(bound);
    Ok(())
}

fn npy_data(bytes: &[u8]) -> &[u8] {
    let header_len = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => 10 + u16::from_le_bytes([bytes[8], bytes[9]]) as usize,
        Some(_) if bytes.len() >= 12 => 12 + u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
        _ => bytes.len(),
    };
    bytes.get(header_len..).unwrap_or(&[])
}

/// Parses the header of a `.npy` file (format versions 1–3).
pub fn parse_npy_header(bytes: &[u8]) -> std::result::Result<NpyHeader, String> {
    if !bytes.starts_with(b"\x93NUMPY") {
        return Err("not an .npy member (wrong magic)".into());
    }
    let (len, start) = match bytes.get(6) {
        Some(1) if bytes.len() >= 10 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        Some(2 | 3) if bytes.len() >= 12 => {
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        _ => return Err("truncated or unknown .npy header version".into()),
    };
    let text = bytes.get(start..start + len).ok_or("truncated .npy header")?;
    let text = std::str::from_utf8(text).map_err(|_| ".npy header is not text")?;
    let field = |name: &str| -> Option<&str> {
        let at = text.find(&format!("'{name}'"))? + name.len() + 2;
        let rest = text[at..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| {
            let q = r.chars().next()?;
            let r = &r[1..];
            Some(r[..r.find(q)?].to_string())
        })
        .ok_or(".npy header has no descr")?;
    let fortran_order = field("fortran_order").map(|r| r.starts_with("True")).unwrap_or(false);
    let shape_text = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or(".npy header has no shape")?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>().map_err(|_| format!(".npy shape has a bad dimension `{s}`")))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    Ok(NpyHeader { descr, fortran_order, shape })
}

fn decode_f32(file: &str, key: &str, h: &NpyHeader, bytes: &[u8], want: &str) -> Result<ArrayD<f32>> {
    let bad =
        |e: ndarray_npy::ReadNpyError| Error::format(file, format!("key `{key}`: cannot decode {}: {e}", h.describe()));
    macro_rules! conv {
        ($t:ty) => {
            ArrayD::<$t>::read_npy(bytes).map_err(bad)?.mapv(|v| v as f32)
        };
    }
    let a = match (h.kind(), h.item_size()) {
        ('f', 4) => ArrayD::<f32>::read_npy(bytes).map_err(bad)?,
        ('f', 8) => conv!(f64),
        ('i', 1) => conv!(i8),
        ('i', 2) => conv!(i16),
        ('i', 4) => conv!(i32),
        ('i', 8) => conv!(i64),
        ('u', 1) => conv!(u8),
        ('u', 2) => conv!(u16),
        ('u', 4) => conv!(u32),
        ('u', 8) => conv!(u64),
        _ => return Err(Error::key(file, key, want, h.describe())),
    };
    if let Some(i) = a.iter().position(|v| !v.is_finite()) {
        return Err(Error::format(file, format!("key `{key}`: element {i} is not finite (NaN or inf)")));
    }
    Ok(a)
}

fn decode_i64(file: &str, key: &str, h: &NpyHeader, bytes: &[u8], want: &str) -> Result<ArrayD<i64>> {
    let bad =
        |e: ndarray_npy::ReadNpyError| Error::format(file, format!("key `{key}`: cannot decode {}: {e}", h.describe()));
    macro_rules! conv {
        ($t:ty) => {
            ArrayD::<$t>::read_npy(bytes).map_err(bad)?.mapv(|v| v as i64)
        };
    }
    Ok(match (h.kind(), h.item_size()) {
        ('i', 1) => conv!(i8),
        ('i', 2) => conv!(i16),
        ('i', 4) => conv!(i32),
        ('i', 8) => ArrayD::<i64>::read_npy(bytes).map_err(bad)?,
        ('u', 1) => conv!(u8),
        ('u', 2) => conv!(u16),
        ('u', 4) => conv!(u32),
        ('u', 8) => {
            // uint64 sentinels (2^64 − 1) wrap to −1, which callers treat as "none".
            ArrayD::<u64>::read_npy(bytes).map_err(bad)?.mapv(|v| v as i64)
        }
        _ => return Err(Error::key(file, key, want, h.describe())),
    })
}

fn into_2d<T: Clone>(a: ArrayD<T>, file: &str, key: &str) -> Result<Array2<T>> {
    a.into_dimensionality().map_err(|e| Error::format(file, format!("key `{key}`: {e}")))
}
fn into_3d<T: Clone>(a: ArrayD<T>, file: &str, key: &str) -> Result<Array3<T>> {
    a.into_dimensionality().map_err(|e| Error::format(file, format!("key `{key}`: {e}")))
}

/// The arrays of an SMPL-X body model file (`SMPLX_NEUTRAL.npz`, ...), as `f32`.
#[derive(Debug, Clone, PartialEq)]
pub struct SmplxModel {
    /// V×3 rest template, metres, y up.
    pub v_template: Array2<f32>,
    /// F×3 triangles (key `f`).
    pub faces: Vec<[u32; 3]>,
    /// V×3×S shape (first) and expression (last) blend shapes, S = 400 officially, 20 in
    /// older files.
    pub shapedirs: Array3<f32>,
    /// V×3×P pose correctives, P = 9·(J − 1) = 486.
    pub posedirs: Array3<f32>,
    /// J×V joint regressor (J = 55).
    pub j_regressor: Array2<f32>,
    /// Parent of each joint (from `kintree_table` row 0); `None` for the root.
    pub parents: Vec<Option<usize>>,
    /// V×J skinning weights.
    pub weights: Array2<f32>,
    /// MANO hand PCA (45×45) and means (45), when present.
    pub hands_components_l: Option<Array2<f32>>,
    pub hands_components_r: Option<Array2<f32>>,
    pub hands_mean_l: Option<Array1<f32>>,
    pub hands_mean_r: Option<Array1<f32>>,
}

/// Reads an SMPL-X model file from bytes.
pub fn read_smplx_model_bytes(bytes: &[u8], name: &str) -> Result<SmplxModel> {
    let mut z = NpzArchive::new(bytes, name)?;
    let mut dims = Vec::new();
    let v_template = into_2d(z.f32_array("v_template", &[Dim::Any("V"), Dim::Is(3)], &mut dims)?, name, "v_template")?;
    let v = v_template.nrows();
    let f = into_2d(z.i64_array("f", &[Dim::Any("F"), Dim::Is(3)], &mut dims)?, name, "f")?;
    let mut faces = Vec::with_capacity(f.nrows());
    for (t, row) in f.rows().into_iter().enumerate() {
        let mut tri = [0u32; 3];
        for k in 0..3 {
            let i = row[k];
            if i < 0 || i as usize >= v {
                return Err(Error::format(
                    name,
                    format!("key `f`: triangle {t} refers to vertex {i}, but v_template has {v} vertices"),
                ));
            }
            tri[k] = i as u32;
        }
        faces.push(tri);
    }
    let kintree =
        into_2d(z.i64_array("kintree_table", &[Dim::Is(2), Dim::Any("J")], &mut dims)?, name, "kintree_table")?;
    let j = kintree.ncols();
    let mut parents = Vec::with_capacity(j);
    for (k, &p) in kintree.row(0).iter().enumerate() {
        // Roots carry a sentinel: −1, 2^32 − 1 or anything out of range.
        let parent = if p < 0 || p as usize >= j || p as usize == k { None } else { Some(p as usize) };
        parents.push(parent);
    }
    if parents.iter().filter(|p| p.is_none()).count() != 1 {
        return Err(Error::format(name, "key `kintree_table`: expected exactly one root joint"));
    }
    let shapedirs =
        into_3d(z.f32_array("shapedirs", &[Dim::Is(v), Dim::Is(3), Dim::Any("S")], &mut dims)?, name, "shapedirs")?;
    let posedirs_p = 9 * (j - 1);
    let posedirs =
        into_3d(z.f32_array("posedirs", &[Dim::Is(v), Dim::Is(3), Dim::Is(posedirs_p)], &mut dims)?, name, "posedirs")?;
    let j_regressor = into_2d(z.f32_array("J_regressor", &[Dim::Is(j), Dim::Is(v)], &mut dims)?, name, "J_regressor")?;
    let weights = into_2d(z.f32_array("weights", &[Dim::Is(v), Dim::Is(j)], &mut dims)?, name, "weights")?;
    let optional_2d = |z: &mut NpzArchive, key: &str| -> Result<Option<Array2<f32>>> {
        if !z.has(key) {
            return Ok(None);
        }
        let a = z.f32_array(key, &[Dim::Is(45), Dim::Is(45)], &mut Vec::new())?;
        Ok(Some(into_2d(a, name, key)?))
    };
    let hands_components_l = optional_2d(&mut z, "hands_componentsl")?;
    let hands_components_r = optional_2d(&mut z, "hands_componentsr")?;
    let optional_1d = |z: &mut NpzArchive, key: &str| -> Result<Option<Array1<f32>>> {
        if !z.has(key) {
            return Ok(None);
        }
        let a = z.f32_array(key, &[Dim::Is(45)], &mut Vec::new())?;
        a.into_dimensionality().map(Some).map_err(|e| Error::format(name, format!("key `{key}`: {e}")))
    };
    let hands_mean_l = optional_1d(&mut z, "hands_meanl")?;
    let hands_mean_r = optional_1d(&mut z, "hands_meanr")?;
    Ok(SmplxModel {
        v_template,
        faces,
        shapedirs,
        posedirs,
        j_regressor,
        parents,
        weights,
        hands_components_l,
        hands_components_r,
        hands_mean_l,
        hands_mean_r,
    })
}

/// Reads an SMPL-X model file from disk.
pub fn read_smplx_model(path: &Path) -> Result<SmplxModel> {
    read_smplx_model_bytes(&read_file(path)?, &path.display().to_string())
}

/// An AMASS SMPL-X ("stageii") motion. AMASS is z-up.
#[derive(Debug, Clone, PartialEq)]
pub struct AmassMotion {
    /// N×165 full pose (axis-angle), layout of FORMATS.md.
    pub poses: Array2<f32>,
    /// N×3 root translation (`trans`), metres.
    pub trans: Array2<f32>,
    pub betas: Vec<f32>,
    pub mocap_frame_rate: f64,
    pub gender: Option<String>,
    pub surface_model_type: Option<String>,
}

impl AmassMotion {
    pub fn frame_count(&self) -> usize {
        self.poses.nrows()
    }
    fn slice(&self, frame: usize, from: usize, to: usize) -> Vec<f32> {
        self.poses.row(frame).iter().skip(from).take(to - from).copied().collect()
    }
    /// `global_orient` (poses[0:3]).
    pub fn global_orient(&self, frame: usize) -> Vec<f32> {
        self.slice(frame, 0, 3)
    }
    /// `body_pose` (poses[3:66], 21 joints).
    pub fn body_pose(&self, frame: usize) -> Vec<f32> {
        self.slice(frame, 3, 66)
    }
    /// `jaw_pose` (poses[66:69]).
    pub fn jaw_pose(&self, frame: usize) -> Vec<f32> {
        self.slice(frame, 66, 69)
    }
    /// `leye_pose`, `reye_pose` (poses[69:72], poses[72:75]).
    pub fn eye_poses(&self, frame: usize) -> (Vec<f32>, Vec<f32>) {
        (self.slice(frame, 69, 72), self.slice(frame, 72, 75))
    }
    /// `left_hand_pose`, `right_hand_pose` (poses[75:120], poses[120:165]).
    pub fn hand_poses(&self, frame: usize) -> (Vec<f32>, Vec<f32>) {
        (self.slice(frame, 75, 120), self.slice(frame, 120, 165))
    }
}

/// Reads an AMASS SMPL-X stageii motion from bytes. Older SMPL-H files (`poses` N×156,
/// `mocap_framerate`, `dmpls`) are refused with an error saying so.
pub fn read_amass_bytes(bytes: &[u8], name: &str) -> Result<AmassMotion> {
    let mut z = NpzArchive::new(bytes, name)?;
    let smplh_pose = match z.member("poses")? {
        Some((h, _)) => h.shape.len() == 2 && h.shape[1] == 156,
        None => false,
    };
    if smplh_pose || z.has("dmpls") || (z.has("mocap_framerate") && !z.has("mocap_frame_rate")) {
        return Err(Error::unsupported(
            name,
            "this is an SMPL-H AMASS motion (poses N×156, mocap_framerate, dmpls); the pipeline reads the SMPL-X \"stageii\" release of AMASS (poses N×165, mocap_frame_rate)",
        ));
    }
    let mut dims = Vec::new();
    let poses = into_2d(z.f32_array("poses", &[Dim::Any("N"), Dim::Is(165)], &mut dims)?, name, "poses")?;
    let trans = into_2d(z.f32_array("trans", &[Dim::Any("N"), Dim::Is(3)], &mut dims)?, name, "trans")?;
    let betas: Vec<f32> = z.f32_array("betas", &[Dim::Any("B")], &mut dims)?.iter().copied().collect();
    let mocap_frame_rate = z
        .scalar("mocap_frame_rate")?
        .ok_or_else(|| Error::key(name, "mocap_frame_rate", "a scalar frame rate", "no such key"))?;
    if !(mocap_frame_rate > 0.0) || !mocap_frame_rate.is_finite() {
        return Err(Error::key(name, "mocap_frame_rate", "a positive frame rate", mocap_frame_rate.to_string()));
    }
    if poses.nrows() == 0 {
        return Err(Error::key(name, "poses", "at least one frame", "0 frames"));
    }
    let gender = z.string("gender")?;
    let surface_model_type = z.string("surface_model_type")?;
    Ok(AmassMotion { poses, trans, betas, mocap_frame_rate, gender, surface_model_type })
}

/// Reads an AMASS motion from disk.
pub fn read_amass(path: &Path) -> Result<AmassMotion> {
    read_amass_bytes(&read_file(path)?, &path.display().to_string())
}

/// Builds npz archives deterministically (stored members, fixed 1980 timestamps), so that
/// the same arrays always give the same bytes.
pub struct NpzBuilder {
    zip: zip::ZipWriter<Cursor<Vec<u8>>>,
}

impl Default for NpzBuilder {
    fn default() -> Self {
        NpzBuilder { zip: zip::ZipWriter::new(Cursor::new(Vec::new())) }
    }
}

impl NpzBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    fn member(&mut self, key: &str, npy: &[u8]) -> Result<()> {
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .last_modified_time(zip::DateTime::default());
        let err = |e: String| Error::format("<npz writer>", format!("key `{key}`: {e}"));
        self.zip.start_file(format!("{key}.npy"), opts).map_err(|e| err(e.to_string()))?;
        self.zip.write_all(npy).map_err(|e| err(e.to_string()))
    }

    /// Adds any array `ndarray-npy` can write (f32, f64, integer types).
    pub fn array<A, D>(&mut self, key: &str, a: &ndarray::ArrayRef<A, D>) -> Result<&mut Self>
    where
        A: ndarray_npy::WritableElement,
        D: ndarray::Dimension,
    {
        let mut buf = Vec::new();
        a.write_npy(&mut buf).map_err(|e| Error::format("<npz writer>", format!("key `{key}`: {e}")))?;
        self.member(key, &buf)?;
        Ok(self)
    }

    /// Adds a numpy unicode string scalar (`<U{n}`, shape `()`), as numpy saves `str`.
    pub fn string(&mut self, key: &str, s: &str) -> Result<&mut Self> {
        let n = s.chars().count().max(1);
        let mut header = format!("{{'descr': '<U{n}', 'fortran_order': False, 'shape': (), }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut buf = b"\x93NUMPY\x01\x00".to_vec();
        buf.extend_from_slice(&(header.len() as u16).to_le_bytes());
        buf.extend_from_slice(header.as_bytes());
        let mut chars: Vec<u32> = s.chars().map(|c| c as u32).collect();
        chars.resize(n, 0);
        for c in chars {
            buf.extend_from_slice(&c.to_le_bytes());
        }
        self.member(key, &buf)?;
        Ok(self)
    }

    pub fn finish(self) -> Result<Vec<u8>> {
        self.zip.finish().map(Cursor::into_inner).map_err(|e| Error::format("<npz writer>", e.to_string()))
    }
}

/// Writes an SMPL-X model in the official layout (`f` as uint32, `kintree_table` as
/// int64 with −1 for the root's parent).
pub fn write_smplx_model_bytes(m: &SmplxModel) -> Result<Vec<u8>> {
    let mut b = NpzBuilder::new();
    let f = Array2::from_shape_vec((m.faces.len(), 3), m.faces.iter().flatten().copied().collect())
        .map_err(|e| Error::format("<npz writer>", e.to_string()))?;
    let j = m.parents.len();
    let mut kintree = Array2::<i64>::zeros((2, j));
    for (k, p) in m.parents.iter().enumerate() {
        kintree[[0, k]] = p.map_or(-1, |p| p as i64);
        kintree[[1, k]] = k as i64;
    }
    b.array("v_template", &m.v_template)?
        .array("f", &f)?
        .array("shapedirs", &m.shapedirs)?
        .array("posedirs", &m.posedirs)?
        .array("J_regressor", &m.j_regressor)?
        .array("kintree_table", &kintree)?
        .array("weights", &m.weights)?;
    if let Some(a) = &m.hands_components_l {
        b.array("hands_componentsl", a)?;
    }
    if let Some(a) = &m.hands_components_r {
        b.array("hands_componentsr", a)?;
    }
    if let Some(a) = &m.hands_mean_l {
        b.array("hands_meanl", a)?;
    }
    if let Some(a) = &m.hands_mean_r {
        b.array("hands_meanr", a)?;
    }
    b.finish()
}

/// Writes an AMASS SMPL-X stageii motion (`mocap_frame_rate` as a float64 scalar, strings
/// as numpy unicode scalars).
pub fn write_amass_bytes(m: &AmassMotion) -> Result<Vec<u8>> {
    let mut b = NpzBuilder::new();
    let rate = ndarray::arr0(m.mocap_frame_rate);
    let betas = Array1::from(m.betas.clone());
    let length = ndarray::arr0(m.poses.nrows() as f64 / m.mocap_frame_rate);
    b.array("poses", &m.poses)?
        .array("trans", &m.trans)?
        .array("betas", &betas)?
        .array("mocap_frame_rate", &rate)?
        .array("mocap_time_length", &length)?;
    if let Some(g) = &m.gender {
        b.string("gender", g)?;
    }
    if let Some(s) = &m.surface_model_type {
        b.string("surface_model_type", s)?;
    }
    b.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array;

    /// A small model in the official layout: V = 6, J = 3, S = 4.
    fn small_model() -> SmplxModel {
        let v = 6;
        let j = 3;
        SmplxModel {
            v_template: Array::from_shape_fn((v, 3), |(i, k)| (i * 3 + k) as f32 * 0.1),
            faces: vec![[0, 1, 2], [3, 4, 5], [0, 2, 4]],
            shapedirs: Array::from_shape_fn((v, 3, 4), |(i, k, s)| (i + k + s) as f32 * 0.01),
            posedirs: Array::from_shape_fn((v, 3, 9 * (j - 1)), |(i, k, p)| (i * k + p) as f32 * 0.001),
            j_regressor: Array::from_shape_fn((j, v), |(a, b)| if b / 2 == a { 0.5 } else { 0.0 }),
            parents: vec![None, Some(0), Some(1)],
            weights: Array::from_shape_fn((v, j), |(i, a)| if i / 2 == a { 1.0 } else { 0.0 }),
            hands_components_l: None,
            hands_components_r: None,
            hands_mean_l: Some(Array1::zeros(45)),
            hands_mean_r: None,
        }
    }

    /// Rewrites one member of an archive with another array.
    fn replace(bytes: &[u8], key: &str, f: impl FnOnce(&mut NpzBuilder) -> Result<()>) -> Vec<u8> {
        let mut z = NpzArchive::new(bytes, "in").unwrap();
        let mut b = NpzBuilder::new();
        let mut f = Some(f);
        for k in z.keys() {
            if k == key {
                (f.take().unwrap())(&mut b).unwrap();
            } else if let Some((_, raw)) = z.member(&k).unwrap() {
                b.member(&k, &raw).unwrap();
            }
        }
        if let Some(f) = f {
            f(&mut b).unwrap();
        }
        b.finish().unwrap()
    }

    fn remove(bytes: &[u8], key: &str) -> Vec<u8> {
        let mut z = NpzArchive::new(bytes, "in").unwrap();
        let mut b = NpzBuilder::new();
        for k in z.keys() {
            if k != key {
                let (_, raw) = z.member(&k).unwrap().unwrap();
                b.member(&k, &raw).unwrap();
            }
        }
        b.finish().unwrap()
    }

    #[test]
    fn smplx_model_round_trip_and_deterministic_bytes() {
        let m = small_model();
        let bytes = write_smplx_model_bytes(&m).unwrap();
        assert_eq!(bytes, write_smplx_model_bytes(&m).unwrap());
        assert_eq!(read_smplx_model_bytes(&bytes, "m.npz").unwrap(), m);
    }

    #[test]
    fn face_and_kintree_dtypes_and_sentinels() {
        let bytes = write_smplx_model_bytes(&small_model()).unwrap();
        let f32_faces = Array2::from_shape_vec((3, 3), vec![0i32, 1, 2, 3, 4, 5, 0, 2, 4]).unwrap();
        let b = replace(&bytes, "f", |b| b.array("f", &f32_faces).map(|_| ()));
        assert_eq!(read_smplx_model_bytes(&b, "m.npz").unwrap().faces[2], [0, 2, 4]);
        let u32_faces = f32_faces.mapv(|v| v as u32);
        let b = replace(&bytes, "f", |b| b.array("f", &u32_faces).map(|_| ()));
        assert!(read_smplx_model_bytes(&b, "m.npz").is_ok());
        let kintree = Array2::from_shape_vec((2, 3), vec![u32::MAX, 0, 1, 0, 1, 2]).unwrap();
        let b = replace(&bytes, "kintree_table", |b| b.array("kintree_table", &kintree).map(|_| ()));
        assert_eq!(read_smplx_model_bytes(&b, "m.npz").unwrap().parents, vec![None, Some(0), Some(1)]);
        // float64 template instead of float32.
        let v64 = small_model().v_template.mapv(|v| v as f64);
        let b = replace(&bytes, "v_template", |b| b.array("v_template", &v64).map(|_| ()));
        assert!(read_smplx_model_bytes(&b, "m.npz").is_ok());
    }

    #[test]
    fn wrong_shape_dtype_and_missing_keys_name_key_expected_and_found() {
        let bytes = write_smplx_model_bytes(&small_model()).unwrap();
        let wrong = Array2::<f32>::zeros((6, 4));
        let b = replace(&bytes, "v_template", |b| b.array("v_template", &wrong).map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(
            e.contains("model.npz") && e.contains("`v_template`") && e.contains("(V, 3)") && e.contains("(6, 4)"),
            "{e}"
        );
        let wrong = Array3::<f32>::zeros((5, 3, 4));
        let b = replace(&bytes, "shapedirs", |b| b.array("shapedirs", &wrong).map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(e.contains("`shapedirs`") && e.contains("(6, 3, S)") && e.contains("(5, 3, 4)"), "{e}");
        let b = replace(&bytes, "f", |b| b.string("f", "abc").map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(e.contains("`f`") && e.contains("integer array") && e.contains("<U3"), "{e}");
        let floats = Array2::<f32>::zeros((3, 3));
        let b = replace(&bytes, "f", |b| b.array("f", &floats).map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(e.contains("`f`") && e.contains("<f4"), "{e}");
        let e = read_smplx_model_bytes(&remove(&bytes, "weights"), "model.npz").unwrap_err().to_string();
        assert!(e.contains("`weights`") && e.contains("no such key") && e.contains("(6, 3)"), "{e}");
        let bad_faces = Array2::from_shape_vec((1, 3), vec![0i64, 1, 6]).unwrap();
        let b = replace(&bytes, "f", |b| b.array("f", &bad_faces).map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(e.contains("`f`") && e.contains("vertex 6"), "{e}");
        let mut nan = small_model().v_template;
        nan[[2, 1]] = f32::NAN;
        let b = replace(&bytes, "v_template", |b| b.array("v_template", &nan).map(|_| ()));
        let e = read_smplx_model_bytes(&b, "model.npz").unwrap_err().to_string();
        assert!(e.contains("`v_template`") && e.contains("not finite"), "{e}");
    }

    #[test]
    fn truncated_and_non_zip_input() {
        let bytes = write_smplx_model_bytes(&small_model()).unwrap();
        for cut in [&bytes[..bytes.len() - 30], &bytes[..100], &b"PK\x03\x04"[..], &b"hello"[..]] {
            let e = read_smplx_model_bytes(cut, "cut.npz").unwrap_err().to_string();
            assert!(e.starts_with("cut.npz: "), "{e}");
        }
    }

    fn motion(n: usize) -> AmassMotion {
        AmassMotion {
            poses: Array::from_shape_fn((n, 165), |(f, k)| (f * 165 + k) as f32 * 1e-3),
            trans: Array::from_shape_fn((n, 3), |(f, k)| (f + k) as f32 * 0.01),
            betas: vec![0.1; 16],
            mocap_frame_rate: 120.0,
            gender: Some("neutral".into()),
            surface_model_type: Some("smplx".into()),
        }
    }

    #[test]
    fn amass_round_trip_and_slices() {
        let m = motion(5);
        let back = read_amass_bytes(&write_amass_bytes(&m).unwrap(), "a_stageii.npz").unwrap();
        assert_eq!(back, m);
        assert_eq!(back.global_orient(1), m.poses.row(1).iter().take(3).copied().collect::<Vec<_>>());
        assert_eq!(back.body_pose(0).len(), 63);
        assert_eq!(back.hand_poses(0).1.len(), 45);
        assert_eq!(back.hand_poses(0).1[44], m.poses[[0, 164]]);
    }

    #[test]
    fn smplh_amass_is_refused_naming_the_file() {
        let mut b = NpzBuilder::new();
        b.array("poses", &Array2::<f64>::zeros((4, 156))).unwrap();
        b.array("trans", &Array2::<f64>::zeros((4, 3))).unwrap();
        b.array("mocap_framerate", &ndarray::arr0(120.0f64)).unwrap();
        b.array("dmpls", &Array2::<f64>::zeros((4, 8))).unwrap();
        let e = read_amass_bytes(&b.finish().unwrap(), "CMU/01/01_01_poses.npz").unwrap_err().to_string();
        assert!(e.contains("CMU/01/01_01_poses.npz") && e.contains("SMPL-H"), "{e}");
    }

    #[test]
    fn amass_wrong_dtype_and_missing_rate() {
        let bytes = write_amass_bytes(&motion(3)).unwrap();
        let b = replace(&bytes, "trans", |b| b.string("trans", "x").map(|_| ()));
        let e = read_amass_bytes(&b, "m.npz").unwrap_err().to_string();
        assert!(e.contains("`trans`") && e.contains("(N=3, 3)"), "{e}");
        let e = read_amass_bytes(&remove(&bytes, "mocap_frame_rate"), "m.npz").unwrap_err().to_string();
        assert!(e.contains("`mocap_frame_rate`") && e.contains("no such key"), "{e}");
    }

    /// Archives written by numpy itself (`np.savez`, `np.savez_compressed`), kept as the
    /// fuzzing seeds: uint32 root sentinel, int64/int32 faces, float64 arrays, unicode
    /// string scalars, a 0-d frame rate.
    #[test]
    fn reads_archives_written_by_numpy() {
        let seeds = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/seeds/npz");
        let read = |f: &str| std::fs::read(seeds.join(f)).unwrap();
        let m = read_smplx_model_bytes(&read("model_i64.npz"), "model_i64.npz").unwrap();
        assert_eq!((m.v_template.nrows(), m.faces.len(), m.parents.clone()), (6, 2, vec![None, Some(0), Some(1)]));
        assert_eq!(m.shapedirs.dim(), (6, 3, 4));
        assert!(m.hands_mean_l.is_some() && m.hands_components_l.is_none());
        let m = read_smplx_model_bytes(&read("model_compressed.npz"), "model_compressed.npz").unwrap();
        assert_eq!(m.parents, vec![None]);
        let a = read_amass_bytes(&read("amass_stageii.npz"), "amass_stageii.npz").unwrap();
        assert_eq!(
            (a.frame_count(), a.mocap_frame_rate, a.gender.as_deref(), a.surface_model_type.as_deref()),
            (4, 120.0, Some("neutral"), Some("smplx"))
        );
        let e = read_amass_bytes(&read("amass_smplh.npz"), "amass_smplh.npz").unwrap_err().to_string();
        assert!(e.contains("amass_smplh.npz") && e.contains("SMPL-H"), "{e}");
    }
}
