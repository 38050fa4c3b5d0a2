//! PLY reader (ascii, binary little- and big-endian) and binary writer.
//!
//! Written here rather than through `ply-rs-bw`: that crate parses every element into a
//! generic property map (one heap-allocated map per vertex); on a 1M-vertex binary scan it
//! took 1.73 s against 0.14 s here (`examples/ply_crate_compare.rs`), over the 0.5 s
//! budget, and its errors do not say which element or row was short. This reader plans each element once from the header (property offsets and
//! types) and then decodes rows without allocation.
//!
//! Vertex properties read: `x y z`, `nx ny nz`, `red green blue [alpha]` (integer types
//! taken as 0–255, float types as 0–1), `s t` / `u v` / `texture_u texture_v`, `label`,
//! `instance` / `instance_id` / `objectId`; any other vertex property is decoded and
//! ignored. Faces: a `vertex_indices` (or `vertex_index`) list with uchar/ushort/uint/int
//! (any integer) counts; polygons are fan-triangulated. Other elements (`edge`,
//! `tristrips`, `material`, ...) are refused with an error naming them.

use crate::error::{read_file, write_file, Error, Result};
use crate::mesh::Mesh;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Debug, Clone)]
enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    body_start: usize,
}

fn parse_header(bytes: &[u8], file: &str) -> Result<Header> {
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return Err(Error::format(file, "not a PLY file: it does not start with the magic line `ply`"));
    }
    let (end, body_start) =
        find_end_header(bytes).ok_or_else(|| Error::format(file, "truncated PLY header: no `end_header` line"))?;
    let text =
        std::str::from_utf8(&bytes[..end]).map_err(|_| Error::format(file, "PLY header is not valid UTF-8/ASCII"))?;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for (line_no, line) in text.lines().enumerate().skip(1) {
        let words: Vec<&str> = line.split_whitespace().collect();
        let bad = |what: &str| Error::format(file, format!("PLY header line {}: {what}: `{line}`", line_no + 1));
        match words.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                encoding = Some(match words.get(1).copied() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLe,
                    Some("binary_big_endian") => Encoding::BinaryBe,
                    _ => return Err(bad("unknown format")),
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (words.get(1), words.get(2)) else {
                    return Err(bad("element needs a name and a count"));
                };
                let count = count.parse::<usize>().map_err(|_| bad("element count is not a number"))?;
                elements.push(Element { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let element = elements.last_mut().ok_or_else(|| bad("property before any element"))?;
                let prop = if words.get(1) == Some(&"list") {
                    if words.len() != 5 {
                        return Err(bad("list property needs a count type, an item type and a name"));
                    }
                    let count = Scalar::parse(words[2]).ok_or_else(|| bad("unknown count type"))?;
                    let item = Scalar::parse(words[3]).ok_or_else(|| bad("unknown item type"))?;
                    if count.is_float() {
                        return Err(bad("list count type must be an integer type"));
                    }
                    Property { name: words[4].to_string(), kind: PropKind::List { count, item } }
                } else {
                    if words.len() != 3 {
                        return Err(bad("property needs a type and a name"));
                    }
                    let ty = Scalar::parse(words[1]).ok_or_else(|| bad("unknown property type"))?;
                    Property { name: words[2].to_string(), kind: PropKind::Scalar(ty) }
                };
                element.properties.push(prop);
            }
            Some(_) => return Err(bad("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| Error::format(file, "PLY header has no `format` line"))?;
    Ok(Header { encoding, elements, body_start })
}

/// The start of the `end_header` line and the first body byte after its newline (LF or
/// CRLF). Only a whole line counts, so a comment mentioning `end_header` does not end the
/// header early. Headers are short; only the first MiB is searched.
fn find_end_header(bytes: &[u8]) -> Option<(usize, usize)> {
    let limit = bytes.len().min(1 << 20);
    let mut line_start = 0;
    while line_start < limit {
        let line_end = bytes[line_start..limit].iter().position(|&b| b == b'\n').map(|i| line_start + i);
        let content_end = line_end.unwrap_or(limit);
        let line = &bytes[line_start..content_end];
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line == b"end_header" {
            return Some((line_start, line_end.map_or(content_end, |e| e + 1)));
        }
        line_start = line_end? + 1;
    }
    None
}

/// The target of one vertex property.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Slot {
    Pos(usize),
    Normal(usize),
    Color(usize),
    Uv(usize),
    Label,
    Instance,
    Ignore,
}

fn vertex_slot(name: &str) -> Slot {
    match name {
        "x" => Slot::Pos(0),
        "y" => Slot::Pos(1),
        "z" => Slot::Pos(2),
        "nx" => Slot::Normal(0),
        "ny" => Slot::Normal(1),
        "nz" => Slot::Normal(2),
        "red" | "r" | "diffuse_red" => Slot::Color(0),
        "green" | "g" | "diffuse_green" => Slot::Color(1),
        "blue" | "b" | "diffuse_blue" => Slot::Color(2),
        "alpha" | "a" => Slot::Color(3),
        "s" | "u" | "texture_u" | "texture_s" => Slot::Uv(0),
        "t" | "v" | "texture_v" | "texture_t" => Slot::Uv(1),
        "label" => Slot::Label,
        "instance" | "instance_id" | "objectId" => Slot::Instance,
        _ => Slot::Ignore,
    }
}

/// A cursor over the body that decodes one value at a time, in the file's encoding.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
    encoding: Encoding,
    file: &'a str,
}

impl<'a> Body<'a> {
    #[inline]
    fn truncated(&self, element: &str, row: usize) -> Error {
        Error::format(
            self.file,
            format!("truncated PLY body: {element} {row} is incomplete (file has {} bytes)", self.bytes.len()),
        )
    }

    #[inline]
    fn read(&mut self, ty: Scalar, element: &str, row: usize) -> Result<f64> {
        match self.encoding {
            Encoding::Ascii => self.read_ascii(ty, element, row),
            Encoding::BinaryLe | Encoding::BinaryBe => {
                let n = ty.size();
                let Some(b) = self.bytes.get(self.pos..self.pos + n) else {
                    return Err(self.truncated(element, row));
                };
                self.pos += n;
                Ok(decode_binary(ty, b, self.encoding == Encoding::BinaryBe))
            }
        }
    }

    fn read_ascii(&mut self, ty: Scalar, element: &str, row: usize) -> Result<f64> {
        let b = self.bytes;
        while self.pos < b.len() && b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < b.len() && !b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if start == self.pos {
            return Err(self.truncated(element, row));
        }
        let token = std::str::from_utf8(&b[start..self.pos]).unwrap_or("");
        let value: f64 = token.parse().map_err(|_| {
            Error::format(
                self.file,
                format!("{element} {row}: `{}` is not a number", String::from_utf8_lossy(&b[start..self.pos])),
            )
        })?;
        if !ty.is_float() && value.fract() != 0.0 {
            return Err(Error::format(self.file, format!("{element} {row}: `{token}` is not an integer")));
        }
        Ok(value)
    }

    fn skip_list(&mut self, count: Scalar, item: Scalar, element: &str, row: usize) -> Result<()> {
        let n = self.read_count(count, element, row)?;
        if self.encoding == Encoding::Ascii {
            for _ in 0..n {
                self.read(item, element, row)?;
            }
        } else {
            match n.checked_mul(item.size()).and_then(|len| self.pos.checked_add(len)) {
                Some(end) if end <= self.bytes.len() => self.pos = end,
                _ => return Err(self.truncated(element, row)),
            }
        }
        Ok(())
    }

    fn read_count(&mut self, count: Scalar, element: &str, row: usize) -> Result<usize> {
        let n = self.read(count, element, row)?;
        if n < 0.0 {
            return Err(Error::format(self.file, format!("{element} {row}: negative list length {n}")));
        }
        Ok(n as usize)
    }
}

#[inline]
fn decode_binary(ty: Scalar, b: &[u8], be: bool) -> f64 {
    macro_rules! num {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            (if be { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
        }};
    }
    match ty {
        Scalar::I8 => b[0] as i8 as f64,
        Scalar::U8 => b[0] as f64,
        Scalar::I16 => num!(i16, 2),
        Scalar::U16 => num!(u16, 2),
        Scalar::I32 => num!(i32, 4),
        Scalar::U32 => num!(u32, 4),
        Scalar::F32 => num!(f32, 4),
        Scalar::F64 => num!(f64, 8),
    }
}

/// Reads a PLY file from memory. `name` is used only in error messages.
pub fn read_ply_bytes(bytes: &[u8], name: &str) -> Result<Mesh> {
    let header = parse_header(bytes, name)?;
    let mut body = Body { bytes, pos: header.body_start, encoding: header.encoding, file: name };
    let mut mesh = Mesh::default();
    let mut saw_vertex = false;
    let mut saw_face = false;
    for element in &header.elements {
        match element.name.as_str() {
            "vertex" if !saw_vertex => {
                saw_vertex = true;
                read_vertices(element, &mut body, &mut mesh)?;
            }
            "face" if !saw_face => {
                saw_face = true;
                read_faces(element, &mut body, &mut mesh)?;
            }
            other => {
                return Err(Error::unsupported(
                    name,
                    format!("PLY element `{other}` ({} rows) is not supported: only one `vertex` and one `face` element are read", element.count),
                ))
            }
        }
    }
    if !saw_vertex {
        return Err(Error::format(name, "PLY file has no `vertex` element"));
    }
    mesh.validate().map_err(|e| Error::invalid_mesh(name, e))?;
    Ok(mesh)
}

fn read_vertices(element: &Element, body: &mut Body, mesh: &mut Mesh) -> Result<()> {
    let file = body.file;
    let mut slots = Vec::with_capacity(element.properties.len());
    for p in &element.properties {
        match p.kind {
            PropKind::Scalar(ty) => slots.push((vertex_slot(&p.name), ty, None)),
            PropKind::List { count, item } => slots.push((Slot::Ignore, item, Some(count))),
        }
    }
    let has = |f: &dyn Fn(Slot) -> bool| slots.iter().any(|s| f(s.0));
    for axis in 0..3 {
        if !has(&|s| s == Slot::Pos(axis)) {
            return Err(Error::format(file, format!("PLY vertex element has no `{}` property", ["x", "y", "z"][axis])));
        }
    }
    let n = element.count;
    // A count larger than the body could hold is a corrupt header; refuse it before
    // allocating for it.
    let min_row =
        if body.encoding == Encoding::Ascii { 2 } else { slots.iter().map(|s| s.1.size()).sum::<usize>().max(1) };
    if n.saturating_mul(min_row) > body.bytes.len().saturating_sub(body.pos) {
        return Err(Error::format(
            file,
            format!("truncated PLY body: header declares {n} vertices, the file is too short for them"),
        ));
    }
    let has_normals = has(&|s| matches!(s, Slot::Normal(_)));
    let has_colors = has(&|s| matches!(s, Slot::Color(0..=2)));
    let has_uvs = has(&|s| matches!(s, Slot::Uv(_)));
    let has_labels = has(&|s| s == Slot::Label);
    let has_instances = has(&|s| s == Slot::Instance);
    let mut positions = Vec::with_capacity(n);
    let mut normals = has_normals.then(|| Vec::with_capacity(n));
    let mut colors = has_colors.then(|| Vec::with_capacity(n));
    let mut uvs = has_uvs.then(|| Vec::with_capacity(n));
    let mut labels = has_labels.then(|| Vec::with_capacity(n));
    let mut instances = has_instances.then(|| Vec::with_capacity(n));

    for row in 0..n {
        let mut p = [0f32; 3];
        let mut nrm = [0f32; 3];
        let mut col = [255u8; 4];
        let mut uv = [0f32; 2];
        let mut label = 0u32;
        let mut instance = 0u32;
        for &(slot, ty, list) in &slots {
            if let Some(count) = list {
                body.skip_list(count, ty, "vertex", row)?;
                continue;
            }
            let v = body.read(ty, "vertex", row)?;
            match slot {
                Slot::Pos(k) => p[k] = v as f32,
                Slot::Normal(k) => nrm[k] = v as f32,
                Slot::Color(k) => {
                    let c = if ty.is_float() { v * 255.0 } else { v };
                    col[k] = c.round().clamp(0.0, 255.0) as u8;
                }
                Slot::Uv(k) => uv[k] = v as f32,
                Slot::Label | Slot::Instance => {
                    if v < 0.0 || v > u32::MAX as f64 {
                        return Err(Error::format(
                            file,
                            format!("vertex {row}: label/instance {v} is out of the 0..2^32 range"),
                        ));
                    }
                    if slot == Slot::Label {
                        label = v as u32
                    } else {
                        instance = v as u32
                    }
                }
                Slot::Ignore => {}
            }
        }
        positions.push(p);
        if let Some(v) = normals.as_mut() {
            v.push(nrm);
        }
        if let Some(v) = colors.as_mut() {
            v.push(col);
        }
        if let Some(v) = uvs.as_mut() {
            v.push(uv);
        }
        if let Some(v) = labels.as_mut() {
            v.push(label);
        }
        if let Some(v) = instances.as_mut() {
            v.push(instance);
        }
    }
    mesh.positions = positions;
    mesh.normals = normals;
    mesh.colors = colors;
    mesh.uvs = uvs;
    mesh.labels = labels;
    mesh.instances = instances;
    Ok(())
}

fn read_faces(element: &Element, body: &mut Body, mesh: &mut Mesh) -> Result<()> {
    let file = body.file;
    let index_prop = element
        .properties
        .iter()
        .position(|p| {
            matches!(p.kind, PropKind::List { .. }) && (p.name == "vertex_indices" || p.name == "vertex_index")
        })
        .ok_or_else(|| Error::format(file, "PLY face element has no `vertex_indices` list property"))?;
    let n = element.count;
    let min_row = if body.encoding == Encoding::Ascii { 2 } else { 1 };
    if n.saturating_mul(min_row) > body.bytes.len().saturating_sub(body.pos) {
        return Err(Error::format(
            file,
            format!("truncated PLY body: header declares {n} faces, the file is too short for them"),
        ));
    }
    let mut triangles = Vec::with_capacity(n);
    let mut corners: Vec<u32> = Vec::with_capacity(8);
    for row in 0..n {
        for (k, p) in element.properties.iter().enumerate() {
            match p.kind {
                PropKind::Scalar(ty) => {
                    body.read(ty, "face", row)?;
                }
                PropKind::List { count, item } if k != index_prop => body.skip_list(count, item, "face", row)?,
                PropKind::List { count, item } => {
                    let len = body.read_count(count, "face", row)?;
                    if len < 3 {
                        return Err(Error::format(
                            file,
                            format!("face {row} has {len} vertices; a face needs at least 3"),
                        ));
                    }
                    if item.is_float() {
                        return Err(Error::format(file, "PLY face vertex_indices must have an integer item type"));
                    }
                    corners.clear();
                    for _ in 0..len {
                        let v = body.read(item, "face", row)?;
                        if v < 0.0 || v > u32::MAX as f64 {
                            return Err(Error::format(
                                file,
                                format!("face {row} has a negative or too large vertex index {v}"),
                            ));
                        }
                        corners.push(v as u32);
                    }
                    for j in 1..len - 1 {
                        triangles.push([corners[0], corners[j], corners[j + 1]]);
                    }
                }
            }
        }
    }
    mesh.triangles = triangles;
    Ok(())
}

/// Reads a PLY file from disk.
pub fn read_ply(path: &Path) -> Result<Mesh> {
    read_ply_bytes(&read_file(path)?, &path.display().to_string())
}

/// The vertex layout a binary PLY is written with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyLayout {
    /// Every attribute the mesh has: `float x,y,z`, `float nx,ny,nz`,
    /// `uchar red,green,blue,alpha`, `float s,t`, `uint label`, `uint instance`.
    #[default]
    Full,
    /// ScanNet `_vh_clean_2.ply`: `float x,y,z; uchar red,green,blue,alpha` (colours
    /// required).
    ScanNetMesh,
    /// ScanNet `_vh_clean_2.labels.ply`: `float x,y,z; uchar red,green,blue,alpha;
    /// ushort label` (colours and labels required, labels < 65536).
    ScanNetLabels,
}

/// Writes a binary little-endian PLY with every attribute the mesh has; faces as
/// `list uchar int vertex_indices`. The mesh is written as it is, without validation (an
/// attribute whose length differs from the vertex count is left out);
/// [`write_ply_bytes_with`] validates first and reports problems.
pub fn write_ply_bytes(mesh: &Mesh) -> Vec<u8> {
    let n = mesh.positions.len();
    let fits = |len: usize| len == n;
    encode(
        mesh,
        PlyLayout::Full,
        mesh.normals.as_deref().filter(|v| fits(v.len())),
        mesh.colors.as_deref().filter(|v| fits(v.len())),
        mesh.uvs.as_deref().filter(|v| fits(v.len())),
        mesh.labels.as_deref().filter(|v| fits(v.len())),
        mesh.instances.as_deref().filter(|v| fits(v.len())),
    )
}

/// Writes a binary little-endian PLY in the given layout, after [`Mesh::validate`] and the
/// layout's own checks (ScanNet layouts need colours, the labels layout labels < 65536).
pub fn write_ply_bytes_with(mesh: &Mesh, layout: PlyLayout) -> Result<Vec<u8>> {
    let file = "<PLY writer>";
    mesh.validate().map_err(|e| Error::invalid_mesh(file, e))?;
    let (normals, uvs, instances) = match layout {
        PlyLayout::Full => (mesh.normals.as_deref(), mesh.uvs.as_deref(), mesh.instances.as_deref()),
        _ => (None, None, None),
    };
    let colors = mesh.colors.as_deref();
    let labels = mesh.labels.as_deref();
    if layout != PlyLayout::Full && colors.is_none() {
        return Err(Error::format(file, "the ScanNet PLY layout needs vertex colours"));
    }
    if layout == PlyLayout::ScanNetLabels {
        match labels {
            None => return Err(Error::format(file, "the ScanNet labels PLY layout needs vertex labels")),
            Some(l) => {
                if let Some((v, &bad)) = l.iter().enumerate().find(|(_, &x)| x > u16::MAX as u32) {
                    return Err(Error::format(
                        file,
                        format!("vertex {v} has label {bad}, which does not fit the ushort label of ScanNet"),
                    ));
                }
            }
        }
    }
    let labels = if layout == PlyLayout::ScanNetMesh { None } else { labels };
    Ok(encode(mesh, layout, normals, colors, uvs, labels, instances))
}

/// Encodes the chosen attributes, each of which has one entry per vertex.
fn encode(
    mesh: &Mesh,
    layout: PlyLayout,
    normals: Option<&[[f32; 3]]>,
    colors: Option<&[[u8; 4]]>,
    uvs: Option<&[[f32; 2]]>,
    labels: Option<&[u32]>,
    instances: Option<&[u32]>,
) -> Vec<u8> {
    let n = mesh.positions.len();
    let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
    h += &format!("element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n");
    if normals.is_some() {
        h += "property float nx\nproperty float ny\nproperty float nz\n";
    }
    if colors.is_some() {
        h += "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n";
    }
    if uvs.is_some() {
        h += "property float s\nproperty float t\n";
    }
    if labels.is_some() {
        h += if layout == PlyLayout::ScanNetLabels { "property ushort label\n" } else { "property uint label\n" };
    }
    if instances.is_some() {
        h += "property uint instance\n";
    }
    h += &format!("element face {}\nproperty list uchar int vertex_indices\nend_header\n", mesh.triangles.len());
    let row = 12
        + normals.map_or(0, |_| 12)
        + colors.map_or(0, |_| 4)
        + uvs.map_or(0, |_| 8)
        + labels.map_or(0, |_| 4)
        + instances.map_or(0, |_| 4);
    let mut out = Vec::with_capacity(h.len() + n * row + mesh.triangles.len() * 13);
    out.extend_from_slice(h.as_bytes());
    for i in 0..n {
        for c in mesh.positions[i] {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(v) = normals {
            for c in v[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if let Some(v) = colors {
            out.extend_from_slice(&v[i]);
        }
        if let Some(v) = uvs {
            for c in v[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if let Some(v) = labels {
            if layout == PlyLayout::ScanNetLabels {
                out.extend_from_slice(&(v[i] as u16).to_le_bytes());
            } else {
                out.extend_from_slice(&v[i].to_le_bytes());
            }
        }
        if let Some(v) = instances {
            out.extend_from_slice(&v[i].to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for i in t {
            out.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    out
}

/// Writes a binary PLY to disk (through a temporary file and a rename).
pub fn write_ply(path: &Path, mesh: &Mesh, layout: PlyLayout) -> Result<()> {
    let bytes = write_ply_bytes_with(mesh, layout).map_err(|e| rename_file(e, path))?;
    write_file(path, &bytes)
}

pub(crate) fn rename_file(e: Error, path: &Path) -> Error {
    let file = path.display().to_string();
    match e {
        Error::Format { problem, .. } => Error::Format { file, problem },
        Error::InvalidMesh { error, .. } => Error::InvalidMesh { file, error },
        Error::Unsupported { problem, .. } => Error::Unsupported { file, problem },
        Error::Key { key, expected, found, .. } => Error::Key { file, key, expected, found },
        Error::Io { error, .. } => Error::Io { file, error },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_mesh() -> Mesh {
        Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.5], [0.0, 1.0, -0.25]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            normals: Some(vec![[0.0, 0.0, 1.0]; 4]),
            colors: Some(vec![[10, 20, 30, 255], [40, 50, 60, 255], [70, 80, 90, 128], [1, 2, 3, 4]]),
            uvs: Some(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
            labels: Some(vec![1, 2, 40, 70000]),
            instances: Some(vec![0, 3, 3, 9]),
        }
    }

    #[test]
    fn binary_round_trip_keeps_every_attribute() {
        let m = sample_mesh();
        let back = read_ply_bytes(&write_ply_bytes(&m), "rt.ply").unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn unvalidated_writer_leaves_out_mismatched_attributes() {
        let mut m = sample_mesh();
        m.colors.as_mut().unwrap().pop();
        let back = read_ply_bytes(&write_ply_bytes(&m), "w.ply").unwrap();
        assert!(back.colors.is_none() && back.normals.is_some());
        assert!(write_ply_bytes_with(&m, PlyLayout::Full).unwrap_err().to_string().contains("colors"));
    }

    #[test]
    fn scannet_layouts_are_exact() {
        let mut m = sample_mesh();
        m.labels = Some(vec![1, 2, 40, 5]);
        let mesh_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetMesh).unwrap();
        let text = String::from_utf8_lossy(&mesh_ply);
        assert!(text.contains("element vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"));
        let labels_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetLabels).unwrap();
        assert!(
            String::from_utf8_lossy(&labels_ply).contains("property uchar alpha\nproperty ushort label\nelement face")
        );
        let back = read_ply_bytes(&labels_ply, "labels.ply").unwrap();
        assert_eq!(back.labels, m.labels);
        assert_eq!(back.colors, m.colors);
        assert!(back.normals.is_none() && back.uvs.is_none());
        // 70000 does not fit a ushort.
        let err = write_ply_bytes_with(&sample_mesh(), PlyLayout::ScanNetLabels).unwrap_err();
        assert!(err.to_string().contains("70000"), "{err}");
    }

    #[test]
    fn ascii_with_quads_doubles_and_float_colours() {
        let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nelement vertex 4\r\nproperty double x\r\nproperty double y\r\nproperty double z\r\nproperty float red\r\nproperty float green\r\nproperty float blue\r\nproperty int extra\r\nelement face 1\r\nproperty list ushort uint vertex_indices\r\nproperty uchar flags\r\nend_header\r\n0 0 0 1 0 0 7\r\n1 0 0 0 1 0 7\r\n1 1 0 0 0 1 7\r\n0 1 0 0.5 0.5 0.5 7\r\n4 0 1 2 3 9\r\n";
        let m = read_ply_bytes(text.as_bytes(), "quad.ply").unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.colors.as_ref().unwrap()[0], [255, 0, 0, 255]);
        assert_eq!(m.colors.as_ref().unwrap()[3], [128, 128, 128, 255]);
        assert_eq!(m.positions[2], [1.0, 1.0, 0.0]);
    }

    fn binary_be_mesh() -> Vec<u8> {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty short label\nelement face 1\nproperty list int int vertex_indices\nend_header\n".to_vec();
        for (p, l) in [([0f32, 0., 0.], 3i16), ([1., 0., 0.], 4), ([0., 1., 0.], 5)] {
            for c in p {
                b.extend_from_slice(&c.to_be_bytes());
            }
            b.extend_from_slice(&l.to_be_bytes());
        }
        b.extend_from_slice(&3i32.to_be_bytes());
        for i in [0i32, 1, 2] {
            b.extend_from_slice(&i.to_be_bytes());
        }
        b
    }

    #[test]
    fn big_endian_with_int_list_counts() {
        let m = read_ply_bytes(&binary_be_mesh(), "be.ply").unwrap();
        assert_eq!(m.positions[1], [1.0, 0.0, 0.0]);
        assert_eq!(m.labels, Some(vec![3, 4, 5]));
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
    }

    #[test]
    fn truncated_body_names_file_and_row() {
        let b = binary_be_mesh();
        for cut in [b.len() - 1, b.len() - 13, 150] {
            let err = read_ply_bytes(&b[..cut], "cut.ply").unwrap_err().to_string();
            assert!(err.starts_with("cut.ply: ") && err.contains("truncated"), "{err}");
        }
        let err = read_ply_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\n", "hdr.ply").unwrap_err().to_string();
        assert!(err.contains("hdr.ply") && err.contains("end_header"), "{err}");
    }

    #[test]
    fn end_header_in_a_comment_does_not_end_the_header() {
        let text = "ply\nformat ascii 1.0\ncomment end_header is the last line\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        assert_eq!(read_ply_bytes(text.as_bytes(), "c.ply").unwrap().triangle_count(), 1);
    }

    #[test]
    fn wrong_magic_is_refused() {
        let err = read_ply_bytes(b"OFF\n3 1 0\n", "off.ply").unwrap_err().to_string();
        assert!(err.contains("off.ply") && err.contains("magic"), "{err}");
    }

    #[test]
    fn tristrips_are_refused_by_name() {
        let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement tristrips 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        let err = read_ply_bytes(text.as_bytes(), "strip.ply").unwrap_err().to_string();
        assert!(err.contains("strip.ply") && err.contains("`tristrips`"), "{err}");
    }

    #[test]
    fn nan_out_of_range_and_zero_faces_are_refused() {
        let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n";
        let nan = format!("{head}element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n");
        let err = read_ply_bytes(nan.as_bytes(), "nan.ply").unwrap_err().to_string();
        assert!(err.contains("nan.ply") && err.contains("non-finite"), "{err}");
        let inf = nan.replace("1 nan 0", "1 inf 0");
        assert!(read_ply_bytes(inf.as_bytes(), "inf.ply").unwrap_err().to_string().contains("non-finite"));
        let oor = nan.replace("1 nan 0", "1 0 0").replace("3 0 1 2", "3 0 1 3");
        let err = read_ply_bytes(oor.as_bytes(), "oor.ply").unwrap_err().to_string();
        assert!(err.contains("oor.ply") && err.contains("vertex 3"), "{err}");
        let neg = oor.replace("3 0 1 3", "3 0 -1 2");
        assert!(read_ply_bytes(neg.as_bytes(), "neg.ply").unwrap_err().to_string().contains("negative"));
        let zero =
            format!("{head}element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n");
        let err = read_ply_bytes(zero.as_bytes(), "zero.ply").unwrap_err().to_string();
        assert!(err.contains("zero.ply") && err.contains("no triangles"), "{err}");
    }

    #[test]
    fn header_count_larger_than_file_is_refused_without_allocating() {
        let text = "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        let err = read_ply_bytes(text.as_bytes(), "huge.ply").unwrap_err().to_string();
        assert!(err.contains("huge.ply") && err.contains("too short"), "{err}");
    }

    /// Random layouts (property order and types, list count and index types, an ignored
    /// property and an ignored list) written as ascii, binary LE and binary BE must all
    /// read back to the same mesh.
    #[test]
    fn random_layouts_read_the_same_in_every_encoding() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        let scalar_types = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double"];
        let put = |out: &mut Vec<u8>, ty: &str, v: f64, enc: Encoding| {
            if enc == Encoding::Ascii {
                out.extend_from_slice(format!("{v} ").as_bytes());
                return;
            }
            let be = enc == Encoding::BinaryBe;
            macro_rules! w {
                ($t:ty) => {{
                    let x = v as $t;
                    out.extend_from_slice(&if be { x.to_be_bytes() } else { x.to_le_bytes() });
                }};
            }
            match ty {
                "char" => w!(i8),
                "uchar" => w!(u8),
                "short" => w!(i16),
                "ushort" => w!(u16),
                "int" => w!(i32),
                "uint" => w!(u32),
                "float" => w!(f32),
                _ => w!(f64),
            }
        };
        for case in 0..40 {
            let n = rng.random_range(3..12usize);
            // Values every type holds exactly: small non-negative integers.
            let pos: Vec<[f32; 3]> = (0..n).map(|_| [0, 1, 2].map(|_| rng.random_range(0..100) as f32)).collect();
            let labels: Vec<u32> = (0..n).map(|_| rng.random_range(0..100)).collect();
            let tris: Vec<Vec<u32>> = (0..rng.random_range(1..6))
                .map(|_| (0..rng.random_range(3..6)).map(|_| rng.random_range(0..n as u32)).collect())
                .collect();
            let mut props: Vec<(&str, &str)> = vec![("x", ""), ("y", ""), ("z", ""), ("label", ""), ("extra", "")];
            for p in props.iter_mut() {
                p.1 = scalar_types[rng.random_range(0..scalar_types.len())];
            }
            for i in (1..props.len()).rev() {
                props.swap(i, rng.random_range(0..=i));
            }
            let count_ty = ["uchar", "ushort", "int", "uint"][rng.random_range(0..4)];
            let index_ty = ["int", "uint", "ushort"][rng.random_range(0..3)];
            let flags_first = rng.random_bool(0.5);
            let mut meshes = Vec::new();
            for enc in [Encoding::Ascii, Encoding::BinaryLe, Encoding::BinaryBe] {
                let name = match enc {
                    Encoding::Ascii => "ascii",
                    Encoding::BinaryLe => "binary_little_endian",
                    Encoding::BinaryBe => "binary_big_endian",
                };
                let mut out = format!("ply\nformat {name} 1.0\nelement vertex {n}\n").into_bytes();
                for (p, ty) in &props {
                    out.extend_from_slice(format!("property {ty} {p}\n").as_bytes());
                }
                out.extend_from_slice(format!("element face {}\n", tris.len()).as_bytes());
                let flags = "property list uchar float texcoord\n";
                if flags_first {
                    out.extend_from_slice(flags.as_bytes());
                }
                out.extend_from_slice(format!("property list {count_ty} {index_ty} vertex_indices\n").as_bytes());
                if !flags_first {
                    out.extend_from_slice(flags.as_bytes());
                }
                out.extend_from_slice(b"end_header\n");
                for v in 0..n {
                    for (p, ty) in &props {
                        let value = match *p {
                            "x" => pos[v][0] as f64,
                            "y" => pos[v][1] as f64,
                            "z" => pos[v][2] as f64,
                            "label" => labels[v] as f64,
                            _ => 7.0,
                        };
                        put(&mut out, ty, value, enc);
                    }
                    if enc == Encoding::Ascii {
                        out.push(b'\n');
                    }
                }
                for t in &tris {
                    let texcoords = |out: &mut Vec<u8>| {
                        put(out, "uchar", 2.0, enc);
                        put(out, "float", 0.5, enc);
                        put(out, "float", 0.25, enc);
                    };
                    if flags_first {
                        texcoords(&mut out);
                    }
                    put(&mut out, count_ty, t.len() as f64, enc);
                    for &i in t {
                        put(&mut out, index_ty, i as f64, enc);
                    }
                    if !flags_first {
                        texcoords(&mut out);
                    }
                    if enc == Encoding::Ascii {
                        out.push(b'\n');
                    }
                }
                meshes.push(read_ply_bytes(&out, name).unwrap_or_else(|e| panic!("case {case}: {e}")));
            }
            let expected_tris: Vec<[u32; 3]> =
                tris.iter().flat_map(|t| (1..t.len() - 1).map(move |j| [t[0], t[j], t[j + 1]])).collect();
            for m in &meshes {
                assert_eq!(m.positions, pos, "case {case}");
                assert_eq!(m.labels.as_ref(), Some(&labels), "case {case}");
                assert_eq!(m.triangles, expected_tris, "case {case}");
            }
        }
    }
}
