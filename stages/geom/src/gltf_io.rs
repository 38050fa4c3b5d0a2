//! glTF 2.0: reading meshes through the `gltf` crate, and writing binary glTF (GLB) with
//! meshes (colours, UVs, labels), a node hierarchy and skinned, animated bodies.
//!
//! The writer builds the JSON with `serde_json` rather than `gltf-json`'s typed structs:
//! the document is a handful of arrays whose spec field names map one to one onto JSON
//! keys, and the Khronos glTF-Validator checks every file the tests write.
//!
//! UV convention: [`Mesh`] keeps OBJ/PLY texture coordinates (v up); glTF's origin is the
//! top-left corner, so v is flipped on the way in and out. Labels and instance ids travel
//! as the application-specific attributes `_LABEL` and `_INSTANCE` (float scalars, exact up
//! to 2^24, because glTF forbids 32-bit integer vertex attributes).

use crate::error::{read_file, write_file, Error, Result};
use crate::mesh::Mesh;
use glam::{Mat4, Quat, Vec3};
use serde_json::{json, Value};
use std::path::Path;

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// Reads every triangle primitive of the default scene (or of all scenes' nodes if none is
/// marked default), with node transforms applied, merged into one mesh. Skinned meshes are
/// read in their bind pose. Only GLB files and `.gltf` files with embedded (data URI)
/// buffers can be read from bytes.
pub fn read_gltf_bytes(bytes: &[u8], name: &str) -> Result<Mesh> {
    // The `gltf` crate subtracts the header size from the declared length unchecked (an
    // overflow panic in debug builds), so the GLB header is checked here first.
    if bytes.starts_with(b"glTF") {
        let declared = bytes.get(8..12).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
        match declared {
            None => return Err(Error::format(name, "truncated GLB header")),
            Some(d) if d < 12 || d > bytes.len() => {
                return Err(Error::format(
                    name,
                    format!("GLB header declares {d} bytes but the file has {}", bytes.len()),
                ))
            }
            Some(_) => {}
        }
    }
    check_position_accessors(bytes, name)?;
    // The checks above cover the panics of `gltf` that fuzzing found; any other panic
    // inside the crate on hostile input still becomes an error here.
    // Buffers only: images are not needed for geometry, and decoding them is where the
    // crate's importer unwraps on broken image data (found by fuzzing).
    let imported = std::panic::catch_unwind(|| -> std::result::Result<_, gltf::Error> {
        let gltf = gltf::Gltf::from_slice(bytes)?;
        let buffers = gltf::import_buffers(&gltf.document, None, gltf.blob.clone())?;
        Ok((gltf.document, buffers))
    })
    .map_err(|_| Error::format(name, "malformed glTF (the glTF parser gave up on it)"))?;
    let (doc, buffers) = imported.map_err(|e| Error::format(name, format!("glTF: {e}")))?;
    let mut out = Mesh::default();
    let scenes: Vec<gltf::Scene> = match doc.default_scene() {
        Some(s) => vec![s],
        None => doc.scenes().collect(),
    };
    let mut stack: Vec<(gltf::Node, Mat4)> = Vec::new();
    for scene in scenes {
        for node in scene.nodes() {
            stack.push((node, Mat4::IDENTITY));
        }
    }
    // glTF nodes form trees: a node seen twice has two parents or closes a cycle, which
    // would otherwise repeat its mesh without end.
    let mut visited = vec![false; doc.nodes().len()];
    while let Some((node, parent)) = stack.pop() {
        match visited.get_mut(node.index()) {
            Some(seen) if !*seen => *seen = true,
            _ => {
                return Err(Error::format(
                    name,
                    format!("glTF node {} has more than one parent or is part of a cycle", node.index()),
                ))
            }
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(mesh) = node.mesh() {
            // A skinned mesh's vertices are already in the skeleton's frame.
            let m = if node.skin().is_some() { Mat4::IDENTITY } else { world };
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    return Err(Error::unsupported(
                        name,
                        format!(
                            "glTF mesh `{}` has a {:?} primitive; only triangles are read",
                            mesh.name().unwrap_or(""),
                            prim.mode()
                        ),
                    ));
                }
                let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    read_primitive(&prim, &buffers, &m, name)
                }))
                .map_err(|_| Error::format(name, "malformed glTF primitive (the glTF reader gave up on it)"))?;
                out.append(&read?);
            }
        }
        for child in node.children() {
            stack.push((child, world));
        }
    }
    out.validate().map_err(|e| Error::invalid_mesh(name, e))?;
    Ok(out)
}

/// `gltf-json` validates a primitive's POSITION accessor by indexing the accessor list
/// without a bounds check, so a dangling index panics inside the crate; refuse it first.
fn check_position_accessors(bytes: &[u8], name: &str) -> Result<()> {
    let json = if bytes.starts_with(b"glTF") {
        let len = bytes.get(12..16).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize).unwrap_or(0);
        bytes.get(20..20usize.saturating_add(len)).unwrap_or(&[])
    } else {
        bytes
    };
    // The spec requires UTF-8 JSON. The glTF parser skips unknown keys without checking
    // them, so a file this check could not read would reach its unchecked indexing.
    let doc = serde_json::from_slice::<Value>(json)
        .map_err(|e| Error::format(name, format!("glTF JSON is not valid UTF-8 JSON: {e}")))?;
    let accessors = doc.get("accessors").and_then(Value::as_array).map_or(0, Vec::len);
    let meshes = doc.get("meshes").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
    for (m, mesh) in meshes.iter().enumerate() {
        let prims = mesh.get("primitives").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
        for (p, prim) in prims.iter().enumerate() {
            if let Some(i) = prim.get("attributes").and_then(|a| a.get("POSITION")).and_then(Value::as_u64) {
                if i as usize >= accessors {
                    return Err(Error::format(
                        name,
                        format!(
                            "glTF mesh {m} primitive {p}: POSITION refers to accessor {i}, but there are {accessors}"
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The `gltf` readers trust the spec's accessor types and hit `unreachable!` otherwise, so
/// each attribute's type is checked before it is read.
fn check_accessor_types(prim: &gltf::Primitive, name: &str) -> Result<()> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    use gltf::Semantic as S;
    let bad = |what: &str, a: &gltf::Accessor| {
        Err(Error::format(
            name,
            format!(
                "glTF {what} accessor {} has type {:?} {:?}, which the spec does not allow",
                a.index(),
                a.data_type(),
                a.dimensions()
            ),
        ))
    };
    for (semantic, a) in prim.attributes() {
        let ok = match semantic {
            S::Positions | S::Normals => (a.data_type(), a.dimensions()) == (T::F32, D::Vec3),
            S::Colors(_) => {
                matches!(a.data_type(), T::U8 | T::U16 | T::F32) && matches!(a.dimensions(), D::Vec3 | D::Vec4)
            }
            S::TexCoords(_) => matches!(a.data_type(), T::U8 | T::U16 | T::F32) && a.dimensions() == D::Vec2,
            _ => true,
        };
        if !ok {
            return bad(&format!("{semantic:?}"), &a);
        }
    }
    if let Some(a) = prim.indices() {
        if !matches!(a.data_type(), T::U8 | T::U16 | T::U32) || a.dimensions() != D::Scalar {
            return bad("index", &a);
        }
    }
    for a in prim.attributes().map(|(_, a)| a).chain(prim.indices()) {
        check_accessor_range(&a, name)?;
    }
    Ok(())
}

/// The `gltf` accessor iterators compute `offset + stride·(count − 1) + size` unchecked
/// (an empty accessor underflows) and assume the stride holds an element, so the range of
/// every accessor to be read is checked here, with checked arithmetic.
fn check_accessor_range(a: &gltf::Accessor, name: &str) -> Result<()> {
    let fail = |problem: String| Err(Error::format(name, format!("glTF accessor {}: {problem}", a.index())));
    if a.sparse().is_some() {
        return fail("sparse accessors are not read".into());
    }
    let Some(view) = a.view() else { return fail("has no bufferView".into()) };
    let size = a.size();
    if a.count() == 0 {
        return fail("has no elements".into());
    }
    let stride = view.stride().unwrap_or(size);
    if stride < size {
        return fail(format!("byteStride {stride} is smaller than its element size {size}"));
    }
    let end =
        stride.checked_mul(a.count() - 1).and_then(|x| x.checked_add(size)).and_then(|x| x.checked_add(a.offset()));
    match end {
        Some(end) if end <= view.length() => {}
        _ => {
            return fail(format!(
                "{} elements at offset {} with stride {stride} do not fit its bufferView of {} bytes",
                a.count(),
                a.offset(),
                view.length()
            ))
        }
    }
    match view.offset().checked_add(view.length()) {
        Some(end) if end <= view.buffer().length() => Ok(()),
        _ => fail(format!("bufferView {} does not fit its buffer", view.index())),
    }
}

fn read_primitive(prim: &gltf::Primitive, buffers: &[gltf::buffer::Data], world: &Mat4, name: &str) -> Result<Mesh> {
    check_accessor_types(prim, name)?;
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    let reader = prim.reader(get);
    let positions: Vec<[f32; 3]> = reader
        .read_positions()
        .ok_or_else(|| Error::format(name, "glTF primitive has no POSITION attribute"))?
        .map(|p| world.transform_point3(Vec3::from(p)).to_array())
        .collect();
    let n = positions.len();
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..n as u32).collect(),
    };
    if indices.len() % 3 != 0 {
        return Err(Error::format(
            name,
            format!("glTF triangle primitive has {} indices, not a multiple of 3", indices.len()),
        ));
    }
    let mut mesh = Mesh::new(positions, indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect());
    let normal_matrix = glam::Mat3::from_mat4(*world).inverse().transpose();
    mesh.normals = reader
        .read_normals()
        .map(|it| it.map(|v| (normal_matrix * Vec3::from(v)).normalize_or_zero().to_array()).collect());
    mesh.colors = reader.read_colors(0).map(|c| c.into_rgba_u8().collect());
    mesh.uvs = reader.read_tex_coords(0).map(|t| t.into_f32().map(|[u, v]| [u, 1.0 - v]).collect());
    mesh.labels = read_custom_u32(prim, "LABEL", buffers, name)?;
    mesh.instances = read_custom_u32(prim, "INSTANCE", buffers, name)?;
    // Attributes of another length would be caught by validate(); say which file.
    mesh.validate().map_err(|e| Error::invalid_mesh(name, e))?;
    Ok(mesh)
}

fn read_custom_u32(
    prim: &gltf::Primitive,
    semantic: &str,
    buffers: &[gltf::buffer::Data],
    name: &str,
) -> Result<Option<Vec<u32>>> {
    let Some(acc) = prim.get(&gltf::Semantic::Extras(semantic.to_string())) else { return Ok(None) };
    if acc.dimensions() != gltf::accessor::Dimensions::Scalar {
        return Err(Error::format(name, format!("glTF attribute _{semantic} must be a scalar")));
    }
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    use gltf::accessor::{util::Iter, DataType};
    let bad = || Error::format(name, format!("glTF attribute _{semantic} points outside its buffer"));
    let values: Vec<u32> = match acc.data_type() {
        DataType::U8 => Iter::<u8>::new(acc, get).ok_or_else(bad)?.map(u32::from).collect(),
        DataType::U16 => Iter::<u16>::new(acc, get).ok_or_else(bad)?.map(u32::from).collect(),
        DataType::U32 => Iter::<u32>::new(acc, get).ok_or_else(bad)?.collect(),
        DataType::F32 => Iter::<f32>::new(acc, get)
            .ok_or_else(bad)?
            .map(|v| if v.is_finite() { v.max(0.0).round() as u32 } else { 0 })
            .collect(),
        other => {
            return Err(Error::format(
                name,
                format!("glTF attribute _{semantic} has component type {other:?}; expected an unsigned integer"),
            ))
        }
    };
    Ok(Some(values))
}

/// Reads a glTF/GLB file from disk.
pub fn read_gltf(path: &Path) -> Result<Mesh> {
    read_gltf_bytes(&read_file(path)?, &path.display().to_string())
}

/// Index of a mesh added to a [`GlbWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MeshId(usize);

/// Index of a node added to a [`GlbWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeId(usize);

/// A node of the scene hierarchy. Rotation is a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone)]
pub struct NodeDesc {
    pub name: String,
    pub parent: Option<NodeId>,
    pub translation: [f32; 3],
    pub rotation: [f32; 4],
    pub scale: [f32; 3],
    pub mesh: Option<MeshId>,
}

impl NodeDesc {
    /// A node with the identity transform.
    pub fn named(name: &str) -> NodeDesc {
        NodeDesc {
            name: name.to_string(),
            parent: None,
            translation: [0.0; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
            scale: [1.0; 3],
            mesh: None,
        }
    }
}

/// A linear-blend-skinned body in its rest pose, with an optional animation.
///
/// The joint nodes are placed at `joint_positions` with identity rest rotations, so the
/// inverse bind matrix of joint j is a translation by −J_j. Animated local rotations are
/// therefore the SMPL-X per-joint rotations (axis-angle → quaternion) unchanged.
#[derive(Debug, Clone)]
pub struct SkinnedBody<'a> {
    pub name: &'a str,
    /// Rest-pose (shaped, unposed) vertices and triangles, in the frame of the joints.
    pub mesh: &'a Mesh,
    pub joint_names: &'a [String],
    /// Parent of each joint; a parent comes before its children (kintree order).
    pub parents: &'a [Option<usize>],
    /// Rest-pose joint positions in the body frame.
    pub joint_positions: &'a [[f32; 3]],
    /// Up to 4 influencing joints per vertex (see [`top4_skin`]).
    pub skin_joints: &'a [[u16; 4]],
    /// Their weights; each row is normalised to sum to 1 on writing.
    pub skin_weights: &'a [[f32; 4]],
    pub animation: Option<BodyAnimation<'a>>,
}

/// Per-frame local joint rotations and root translations.
#[derive(Debug, Clone)]
pub struct BodyAnimation<'a> {
    pub name: &'a str,
    /// Strictly increasing frame times in seconds.
    pub times: &'a [f32],
    /// `times.len() × joints` local rotations `[x, y, z, w]`, frame-major.
    pub rotations: &'a [[f32; 4]],
    /// Per frame, the local translation of the root joint node (for SMPL-X: the pelvis
    /// rest position plus `transl`).
    pub root_translations: &'a [[f32; 3]],
}

/// Reduces dense skinning weights (`vertices × joints`, row-major) to the 4 largest per
/// vertex, renormalised, as glTF's `JOINTS_0`/`WEIGHTS_0` hold them.
pub fn top4_skin(weights: &[f32], joints: usize) -> (Vec<[u16; 4]>, Vec<[f32; 4]>) {
    let joints = joints.max(1);
    let mut js = Vec::with_capacity(weights.len() / joints);
    let mut ws = Vec::with_capacity(weights.len() / joints);
    for row in weights.chunks_exact(joints) {
        let mut order: Vec<usize> = (0..joints).collect();
        order.sort_by(|&a, &b| row[b].total_cmp(&row[a]));
        let mut j = [0u16; 4];
        let mut w = [0f32; 4];
        for k in 0..4.min(joints) {
            j[k] = order[k] as u16;
            w[k] = row[order[k]].max(0.0);
        }
        let sum: f32 = w.iter().sum();
        if sum > 0.0 {
            w.iter_mut().for_each(|x| *x /= sum);
        } else {
            w = [1.0, 0.0, 0.0, 0.0];
        }
        js.push(j);
        ws.push(w);
    }
    (js, ws)
}

/// Accumulates meshes, nodes, skins and animations, then writes one GLB.
#[derive(Debug, Default)]
pub struct GlbWriter {
    images: Vec<Value>,
    textures: Vec<Value>,
    samplers: Vec<Value>,
    bin: Vec<u8>,
    buffer_views: Vec<Value>,
    accessors: Vec<Value>,
    meshes: Vec<Value>,
    nodes: Vec<Value>,
    parents: Vec<Option<usize>>,
    skins: Vec<Value>,
    animations: Vec<Value>,
    materials: Vec<Value>,
}

fn gltf_err(problem: impl Into<String>) -> Error {
    Error::format("<GLB writer>", problem)
}

impl GlbWriter {
    pub fn new() -> GlbWriter {
        GlbWriter::default()
    }

    fn view(&mut self, data: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(data);
        let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": data.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.buffer_views.push(v);
        self.buffer_views.len() - 1
    }

    fn accessor(
        &mut self,
        data: &[u8],
        target: Option<u32>,
        component: u32,
        ty: &str,
        count: usize,
        extra: Value,
    ) -> usize {
        let view = self.view(data, target);
        let mut a = json!({"bufferView": view, "componentType": component, "count": count, "type": ty});
        if let (Value::Object(a), Value::Object(e)) = (&mut a, extra) {
            a.extend(e);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    fn f32_accessor(
        &mut self,
        values: &[f32],
        width: usize,
        ty: &str,
        target: Option<u32>,
        with_bounds: bool,
    ) -> usize {
        let count = values.len() / width;
        let mut extra = json!({});
        if with_bounds {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for row in values.chunks_exact(width) {
                for k in 0..width {
                    lo[k] = lo[k].min(row[k]);
                    hi[k] = hi[k].max(row[k]);
                }
            }
            extra = json!({"min": lo, "max": hi});
        }
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.accessor(&bytes, target, FLOAT, ty, count, extra)
    }

    fn primitive_attributes(&mut self, mesh: &Mesh) -> Result<serde_json::Map<String, Value>> {
        mesh.validate().map_err(|e| Error::invalid_mesh("<GLB writer>", e))?;
        let mut attrs = serde_json::Map::new();
        let flat: Vec<f32> = mesh.positions.iter().flatten().copied().collect();
        attrs.insert("POSITION".into(), json!(self.f32_accessor(&flat, 3, "VEC3", Some(ARRAY_BUFFER), true)));
        if let Some(normals) = &mesh.normals {
            // The validator requires unit normals; zero ones get a fallback.
            let flat: Vec<f32> = normals.iter().flat_map(|n| Vec3::from(*n).normalize_or(Vec3::Z).to_array()).collect();
            attrs.insert("NORMAL".into(), json!(self.f32_accessor(&flat, 3, "VEC3", Some(ARRAY_BUFFER), false)));
        }
        if let Some(colors) = &mesh.colors {
            let bytes: Vec<u8> = colors.iter().flatten().copied().collect();
            let a = self.accessor(
                &bytes,
                Some(ARRAY_BUFFER),
                UNSIGNED_BYTE,
                "VEC4",
                colors.len(),
                json!({"normalized": true}),
            );
            attrs.insert("COLOR_0".into(), json!(a));
        }
        if let Some(uvs) = &mesh.uvs {
            let flat: Vec<f32> = uvs.iter().flat_map(|t| [t[0], 1.0 - t[1]]).collect();
            attrs.insert("TEXCOORD_0".into(), json!(self.f32_accessor(&flat, 2, "VEC2", Some(ARRAY_BUFFER), false)));
        }
        // glTF forbids 32-bit integer vertex attributes; floats hold ids exactly up to 2^24.
        for (key, values) in [("_LABEL", &mesh.labels), ("_INSTANCE", &mesh.instances)] {
            if let Some(v) = values {
                if let Some(big) = v.iter().find(|&&x| x > 1 << 24) {
                    return Err(gltf_err(format!(
                        "{key} value {big} is above 2^24 and cannot be stored exactly in glTF"
                    )));
                }
                let flat: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                attrs.insert(key.into(), json!(self.f32_accessor(&flat, 1, "SCALAR", Some(ARRAY_BUFFER), false)));
            }
        }
        Ok(attrs)
    }

    fn material(&mut self, mesh: &Mesh) -> Option<usize> {
        // Vertex colours multiply the base colour; a plain white, rough, non-metal material
        // shows them as they are.
        mesh.colors.as_ref()?;
        if let Some(i) = self.materials.iter().position(|m| m["name"] == "vertex_colors") {
            return Some(i);
        }
        self.materials.push(json!({"name": "vertex_colors", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}, "doubleSided": true}));
        Some(self.materials.len() - 1)
    }

    fn push_mesh(&mut self, name: &str, mesh: &Mesh, extra_attrs: serde_json::Map<String, Value>) -> Result<MeshId> {
        let material = self.material(mesh);
        self.push_mesh_with_material(name, mesh, extra_attrs, material)
    }

    fn push_mesh_with_material(
        &mut self,
        name: &str,
        mesh: &Mesh,
        extra_attrs: serde_json::Map<String, Value>,
        material: Option<usize>,
    ) -> Result<MeshId> {
        let mut attrs = self.primitive_attributes(mesh)?;
        attrs.extend(extra_attrs);
        let idx: Vec<u8> = mesh.triangles.iter().flatten().flat_map(|i| i.to_le_bytes()).collect();
        let indices = self.accessor(
            &idx,
            Some(ELEMENT_ARRAY_BUFFER),
            UNSIGNED_INT,
            "SCALAR",
            mesh.triangles.len() * 3,
            json!({}),
        );
        let mut prim = json!({"attributes": attrs, "indices": indices, "mode": 4});
        if let Some(m) = material {
            prim["material"] = json!(m);
        }
        self.meshes.push(json!({"name": name, "primitives": [prim]}));
        Ok(MeshId(self.meshes.len() - 1))
    }

    /// Adds a mesh (one triangle primitive with every attribute the mesh has).
    pub fn add_mesh(&mut self, name: &str, mesh: &Mesh) -> Result<MeshId> {
        self.push_mesh(name, mesh, serde_json::Map::new())
    }

    /// Adds a mesh textured with a PNG image through its UVs (the image is embedded in the
    /// GLB's binary chunk). The mesh must have UVs.
    pub fn add_textured_mesh(&mut self, name: &str, mesh: &Mesh, png: &[u8]) -> Result<MeshId> {
        if mesh.uvs.is_none() {
            return Err(gltf_err(format!("textured mesh `{name}` has no UVs")));
        }
        if !png.starts_with(b"\x89PNG\r\n\x1a\n") {
            return Err(gltf_err(format!("texture of mesh `{name}` is not a PNG image")));
        }
        let view = self.view(png, None);
        self.images.push(json!({"bufferView": view, "mimeType": "image/png"}));
        if self.samplers.is_empty() {
            // Linear filtering with mipmaps, repeat wrapping: the glTF defaults made explicit.
            self.samplers.push(json!({"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}));
        }
        self.textures.push(json!({"sampler": 0, "source": self.images.len() - 1}));
        self.materials.push(json!({
            "name": format!("{name}_texture"),
            "pbrMetallicRoughness": {"baseColorTexture": {"index": self.textures.len() - 1, "texCoord": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0},
            "doubleSided": true,
        }));
        let material = self.materials.len() - 1;
        self.push_mesh_with_material(name, mesh, serde_json::Map::new(), Some(material))
    }

    /// Adds a node; nodes without a parent are roots of the scene.
    pub fn add_node(&mut self, node: NodeDesc) -> Result<NodeId> {
        if let Some(NodeId(p)) = node.parent {
            if p >= self.nodes.len() {
                return Err(gltf_err(format!("node `{}` has parent {p}, which does not exist yet", node.name)));
            }
        }
        if let Some(MeshId(m)) = node.mesh {
            if m >= self.meshes.len() {
                return Err(gltf_err(format!("node `{}` refers to mesh {m}, which does not exist", node.name)));
            }
        }
        let q = Quat::from_array(node.rotation);
        if !q.is_finite() || q.length() < 1e-6 || node.translation.iter().chain(&node.scale).any(|v| !v.is_finite()) {
            return Err(gltf_err(format!("node `{}` has a non-finite or zero transform", node.name)));
        }
        let mut v = json!({"name": node.name});
        if node.translation != [0.0; 3] {
            v["translation"] = json!(node.translation);
        }
        if node.rotation != [0.0, 0.0, 0.0, 1.0] {
            v["rotation"] = json!(q.normalize().to_array());
        }
        if node.scale != [1.0; 3] {
            v["scale"] = json!(node.scale);
        }
        if let Some(MeshId(m)) = node.mesh {
            v["mesh"] = json!(m);
        }
        self.nodes.push(v);
        self.parents.push(node.parent.map(|p| p.0));
        Ok(NodeId(self.nodes.len() - 1))
    }

    /// Adds a skinned body: its mesh, one node per joint, the skin and, when given, an
    /// animation with a rotation channel per joint and a translation channel on the root.
    /// Returns the node holding the skinned mesh.
    pub fn add_skinned_body(&mut self, body: &SkinnedBody) -> Result<NodeId> {
        let j = body.joint_names.len();
        let n = body.mesh.vertex_count();
        if j == 0 || body.parents.len() != j || body.joint_positions.len() != j {
            return Err(gltf_err(format!(
                "body `{}`: {} joint names, {} parents, {} joint positions",
                body.name,
                j,
                body.parents.len(),
                body.joint_positions.len()
            )));
        }
        for (k, p) in body.parents.iter().enumerate() {
            if let Some(p) = *p {
                if p >= k {
                    return Err(gltf_err(format!(
                        "body `{}`: joint {k} has parent {p}; parents must come first",
                        body.name
                    )));
                }
            }
        }
        if body.skin_joints.len() != n || body.skin_weights.len() != n {
            return Err(gltf_err(format!(
                "body `{}`: {n} vertices but {} joint and {} weight rows",
                body.name,
                body.skin_joints.len(),
                body.skin_weights.len()
            )));
        }
        if let Some((v, _)) = body.skin_joints.iter().enumerate().find(|(_, r)| r.iter().any(|&x| x as usize >= j)) {
            return Err(gltf_err(format!("body `{}`: vertex {v} is bound to a joint >= {j}", body.name)));
        }
        // JOINTS_0 as unsigned short, WEIGHTS_0 as float normalised to sum 1; zero-weight
        // slots point at the first joint of the row so no joint index repeats with weight.
        let mut joints_bytes = Vec::with_capacity(n * 8);
        let mut weights = Vec::with_capacity(n * 4);
        for (row_j, row_w) in body.skin_joints.iter().zip(body.skin_weights) {
            let mut w = row_w.map(|x| if x.is_finite() { x.max(0.0) } else { 0.0 });
            let sum: f32 = w.iter().sum();
            if sum > 0.0 {
                w.iter_mut().for_each(|x| *x /= sum);
            } else {
                w = [1.0, 0.0, 0.0, 0.0];
            }
            let mut jj = *row_j;
            for k in 0..4 {
                if w[k] == 0.0 {
                    jj[k] = 0;
                }
            }
            for x in jj {
                joints_bytes.extend_from_slice(&x.to_le_bytes());
            }
            weights.extend_from_slice(&w);
        }
        let mut extra = serde_json::Map::new();
        let ja = self.accessor(&joints_bytes, Some(ARRAY_BUFFER), UNSIGNED_SHORT, "VEC4", n, json!({}));
        extra.insert("JOINTS_0".into(), json!(ja));
        let wa = self.f32_accessor(&weights, 4, "VEC4", Some(ARRAY_BUFFER), false);
        extra.insert("WEIGHTS_0".into(), json!(wa));
        let mesh = self.push_mesh(body.name, body.mesh, extra)?;

        let mut joint_nodes = Vec::with_capacity(j);
        for k in 0..j {
            let local = match body.parents[k] {
                Some(p) => (Vec3::from(body.joint_positions[k]) - Vec3::from(body.joint_positions[p])).to_array(),
                None => body.joint_positions[k],
            };
            let mut node = NodeDesc::named(&body.joint_names[k]);
            node.parent = body.parents[k].map(|p| joint_nodes[p]);
            node.translation = local;
            joint_nodes.push(self.add_node(node)?);
        }
        let ibm: Vec<f32> =
            body.joint_positions.iter().flat_map(|p| Mat4::from_translation(-Vec3::from(*p)).to_cols_array()).collect();
        let ibm_acc = self.f32_accessor(&ibm, 16, "MAT4", None, false);
        let root = body.parents.iter().position(Option::is_none).unwrap_or(0);
        self.skins.push(json!({
            "name": body.name,
            "inverseBindMatrices": ibm_acc,
            "joints": joint_nodes.iter().map(|n| n.0).collect::<Vec<_>>(),
            "skeleton": joint_nodes[root].0,
        }));
        let skin = self.skins.len() - 1;
        let mut mesh_node = NodeDesc::named(&format!("{}_mesh", body.name));
        mesh_node.mesh = Some(mesh);
        let mesh_node = self.add_node(mesh_node)?;
        self.nodes[mesh_node.0]["skin"] = json!(skin);

        if let Some(anim) = &body.animation {
            self.add_animation(body, anim, &joint_nodes, root)?;
        }
        Ok(mesh_node)
    }

    fn add_animation(
        &mut self,
        body: &SkinnedBody,
        anim: &BodyAnimation,
        joint_nodes: &[NodeId],
        root: usize,
    ) -> Result<()> {
        let f = anim.times.len();
        let j = joint_nodes.len();
        if f == 0 || anim.rotations.len() != f * j || anim.root_translations.len() != f {
            return Err(gltf_err(format!(
                "animation `{}`: {f} times, {} rotations (expected {}), {} root translations",
                anim.name,
                anim.rotations.len(),
                f * j,
                anim.root_translations.len()
            )));
        }
        if anim.times.windows(2).any(|w| !(w[1] > w[0])) || anim.times.iter().any(|t| !t.is_finite() || *t < 0.0) {
            return Err(gltf_err(format!(
                "animation `{}`: times must be finite, non-negative and strictly increasing",
                anim.name
            )));
        }
        let input = self.f32_accessor(anim.times, 1, "SCALAR", None, true);
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        for k in 0..j {
            let mut rot = Vec::with_capacity(f * 4);
            for frame in 0..f {
                let q = Quat::from_array(anim.rotations[frame * j + k]);
                if !q.is_finite() || q.length() < 1e-6 {
                    return Err(gltf_err(format!(
                        "animation `{}`: frame {frame} joint {k} has an invalid quaternion",
                        anim.name
                    )));
                }
                rot.extend_from_slice(&q.normalize().to_array());
            }
            let out = self.f32_accessor(&rot, 4, "VEC4", None, false);
            samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
            channels
                .push(json!({"sampler": samplers.len() - 1, "target": {"node": joint_nodes[k].0, "path": "rotation"}}));
        }
        let tr: Vec<f32> = anim.root_translations.iter().flatten().copied().collect();
        if tr.iter().any(|v| !v.is_finite()) {
            return Err(gltf_err(format!("animation `{}`: non-finite root translation", anim.name)));
        }
        let out = self.f32_accessor(&tr, 3, "VEC3", None, false);
        samplers.push(json!({"input": input, "output": out, "interpolation": "LINEAR"}));
        channels.push(
            json!({"sampler": samplers.len() - 1, "target": {"node": joint_nodes[root].0, "path": "translation"}}),
        );
        self.animations.push(json!({"name": anim.name, "samplers": samplers, "channels": channels}));
        let _ = body;
        Ok(())
    }

    /// Serialises the GLB.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut nodes = self.nodes.clone();
        let mut roots = Vec::new();
        for (k, p) in self.parents.iter().enumerate() {
            match p {
                Some(p) => {
                    let children = nodes[*p].as_object_mut().map(|o| o.entry("children").or_insert_with(|| json!([])));
                    if let Some(Value::Array(c)) = children {
                        c.push(json!(k));
                    }
                }
                None => roots.push(k),
            }
        }
        let mut doc = json!({
            "asset": {"version": "2.0", "generator": "mogras-geom"},
            "scene": 0,
            "scenes": [{"nodes": roots}],
            "nodes": nodes,
        });
        let mut put = |key: &str, v: &Vec<Value>| {
            if !v.is_empty() {
                doc[key] = json!(v);
            }
        };
        put("meshes", &self.meshes);
        put("accessors", &self.accessors);
        put("bufferViews", &self.buffer_views);
        put("skins", &self.skins);
        put("animations", &self.animations);
        put("materials", &self.materials);
        put("images", &self.images);
        put("textures", &self.textures);
        put("samplers", &self.samplers);
        let mut bin = self.bin.clone();
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        if !bin.is_empty() {
            doc["buffers"] = json!([{"byteLength": bin.len()}]);
        }
        let mut text = serde_json::to_vec(&doc).unwrap_or_default();
        while text.len() % 4 != 0 {
            text.push(b' ');
        }
        let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&text);
        if !bin.is_empty() {
            out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
            out.extend_from_slice(b"BIN\0");
            out.extend_from_slice(&bin);
        }
        out
    }
}

/// A GLB holding one mesh on one node.
pub fn write_glb_bytes(mesh: &Mesh) -> Result<Vec<u8>> {
    let mut w = GlbWriter::new();
    let m = w.add_mesh("mesh", mesh)?;
    let mut node = NodeDesc::named("mesh");
    node.mesh = Some(m);
    w.add_node(node)?;
    Ok(w.to_bytes())
}

/// Writes a one-mesh GLB to disk (through a temporary file and a rename).
pub fn write_glb(path: &Path, mesh: &Mesh) -> Result<()> {
    let bytes = write_glb_bytes(mesh).map_err(|e| crate::ply::rename_file(e, path))?;
    write_file(path, &bytes)
}

/// The workspace's test helpers (the tools `make test` provides).
#[cfg(test)]
#[path = "../../../tests/support/mod.rs"]
mod test_support;

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) use super::test_support::khronos_validate;

    fn attributed_mesh() -> Mesh {
        let mut m = crate::shapes::grid(2.0, 1.0, 0.0, 4, 2);
        let n = m.vertex_count();
        m.normals = Some(vec![[0.0, 0.0, 1.0]; n]);
        m.colors = Some((0..n).map(|i| [(i * 17) as u8, 100, 200, 255]).collect());
        m.labels = Some((0..n as u32).map(|i| i % 5).collect());
        m.instances = Some((0..n as u32).map(|i| i / 4).collect());
        m
    }

    #[test]
    fn glb_round_trip_keeps_every_attribute() {
        let m = attributed_mesh();
        let bytes = write_glb_bytes(&m).unwrap();
        khronos_validate(&bytes, "round_trip");
        let back = read_gltf_bytes(&bytes, "rt.glb").unwrap();
        assert_eq!(back.positions, m.positions);
        assert_eq!(back.triangles, m.triangles);
        assert_eq!(back.normals, m.normals);
        assert_eq!(back.colors, m.colors);
        assert_eq!(back.labels, m.labels);
        assert_eq!(back.instances, m.instances);
        let uv_err = back
            .uvs
            .unwrap()
            .iter()
            .zip(m.uvs.unwrap())
            .map(|(a, b)| (a[0] - b[0]).abs().max((a[1] - b[1]).abs()))
            .fold(0.0, f32::max);
        assert!(uv_err < 1e-6);
    }

    #[test]
    fn node_hierarchy_transforms_are_applied_on_read() {
        let mut w = GlbWriter::new();
        let tri = Mesh::new(vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2]]);
        let mesh = w.add_mesh("tri", &tri).unwrap();
        let mut parent = NodeDesc::named("room");
        parent.translation = [10.0, 0.0, 0.0];
        let parent = w.add_node(parent).unwrap();
        let mut child = NodeDesc::named("table");
        child.parent = Some(parent);
        child.rotation = Quat::from_rotation_z(std::f32::consts::FRAC_PI_2).to_array();
        child.mesh = Some(mesh);
        w.add_node(child).unwrap();
        let bytes = w.to_bytes();
        khronos_validate(&bytes, "hierarchy");
        let back = read_gltf_bytes(&bytes, "h.glb").unwrap();
        let p = back.positions[1];
        assert!((p[0] - 10.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6, "{p:?}");
    }

    /// A three-joint chain skinning a strip, animated over 10 frames.
    pub(crate) fn skinned_glb() -> Vec<u8> {
        let mesh = crate::shapes::grid(0.2, 1.0, 0.0, 2, 6);
        let joint_positions = [[0.1, 0.0, 0.0], [0.1, 0.4, 0.0], [0.1, 0.8, 0.0]];
        let dense: Vec<f32> = mesh
            .positions
            .iter()
            .flat_map(|p| {
                let w: Vec<f32> = joint_positions.iter().map(|j| 1.0 / (0.05 + (p[1] - j[1]).abs())).collect();
                let s: f32 = w.iter().sum();
                w.into_iter().map(move |x| x / s)
            })
            .collect();
        let (skin_joints, skin_weights) = top4_skin(&dense, 3);
        let names = vec!["pelvis".to_string(), "spine1".to_string(), "spine2".to_string()];
        let times: Vec<f32> = (0..10).map(|i| i as f32 / 30.0).collect();
        let rotations: Vec<[f32; 4]> = (0..10)
            .flat_map(|i| (0..3).map(move |k| Quat::from_rotation_x(0.05 * i as f32 * k as f32).to_array()))
            .collect();
        let root_translations: Vec<[f32; 3]> = (0..10).map(|i| [0.1, 0.0, 0.01 * i as f32]).collect();
        let body = SkinnedBody {
            name: "body",
            mesh: &mesh,
            joint_names: &names,
            parents: &[None, Some(0), Some(1)],
            joint_positions: &joint_positions,
            skin_joints: &skin_joints,
            skin_weights: &skin_weights,
            animation: Some(BodyAnimation {
                name: "walk",
                times: &times,
                rotations: &rotations,
                root_translations: &root_translations,
            }),
        };
        let mut w = GlbWriter::new();
        w.add_skinned_body(&body).unwrap();
        w.to_bytes()
    }

    #[test]
    fn skinned_animated_body_is_a_valid_gltf() {
        let bytes = skinned_glb();
        khronos_validate(&bytes, "skinned_body");
        let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
        let skin = doc.skins().next().expect("a skin");
        assert_eq!(skin.joints().count(), 3);
        let anim = doc.animations().next().expect("an animation");
        assert_eq!(anim.channels().count(), 4);
        let rotation_channels =
            anim.channels().filter(|c| c.target().property() == gltf::animation::Property::Rotation).count();
        assert_eq!(rotation_channels, 3);
        let ch = anim.channels().find(|c| c.target().property() == gltf::animation::Property::Translation).unwrap();
        let reader = ch.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        assert_eq!(times.len(), 10);
        let mesh = read_gltf_bytes(&bytes, "body.glb").unwrap();
        assert_eq!(mesh.vertex_count(), 21);
    }

    #[test]
    fn textured_mesh_embeds_its_png() {
        let mut png = Vec::new();
        let img = image::RgbImage::from_fn(8, 8, |x, y| image::Rgb([(x * 30) as u8, (y * 30) as u8, 128]));
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let m = crate::shapes::grid(1.0, 1.0, 0.0, 2, 2);
        let mut w = GlbWriter::new();
        let id = w.add_textured_mesh("floor", &m, &png).unwrap();
        let mut node = NodeDesc::named("floor");
        node.mesh = Some(id);
        w.add_node(node).unwrap();
        let bytes = w.to_bytes();
        khronos_validate(&bytes, "textured");
        let (doc, _, images) = gltf::import_slice(&bytes).unwrap();
        assert_eq!((doc.textures().count(), images.len(), images[0].width), (1, 1, 8));
        assert!(w.add_textured_mesh("bad", &m, b"GIF89a").is_err());
    }

    #[test]
    fn cyclic_node_hierarchy_is_refused() {
        let mut w = GlbWriter::new();
        let tri = Mesh::new(vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![[0, 1, 2]]);
        let mesh = w.add_mesh("tri", &tri).unwrap();
        let mut a = NodeDesc::named("a");
        a.mesh = Some(mesh);
        let a = w.add_node(a).unwrap();
        let mut b = NodeDesc::named("b");
        b.parent = Some(a);
        w.add_node(b).unwrap();
        // Make `b` the parent of `a` as well: a → b → a.
        w.nodes[1]["children"] = json!([0]);
        let e = read_gltf_bytes(&w.to_bytes(), "cycle.glb").unwrap_err().to_string();
        assert!(e.contains("cycle.glb") && e.contains("cycle"), "{e}");
    }

    #[test]
    fn bad_gltf_input_names_the_file() {
        let bytes = write_glb_bytes(&attributed_mesh()).unwrap();
        // The last case was found by fuzzing: a declared length below the header size.
        for (cut, what) in [
            (&bytes[..bytes.len() / 2], "truncated"),
            (&b"glTF\x02\0\0\0"[..], "short header"),
            (&b"not a gltf"[..], "garbage"),
            (&b"glTF\x02\0\0\0\x04\0\0\0JSON"[..], "length below the header"),
            (
                &include_bytes!("../testdata/gltf_missing_accessors.glb")[..],
                "POSITION without accessors (found by fuzzing)",
            ),
            (
                &include_bytes!("../testdata/gltf_color_wrong_type.glb")[..],
                "COLOR_0 of a type the spec forbids (found by fuzzing)",
            ),
            (
                &include_bytes!("../testdata/gltf_zero_count_accessor.glb")[..],
                "an accessor without elements (found by fuzzing)",
            ),
            (
                &include_bytes!("../testdata/gltf_invalid_utf8_key.glb")[..],
                "a key that is not UTF-8 (found by fuzzing)",
            ),
        ] {
            let err = read_gltf_bytes(cut, "bad.glb").unwrap_err().to_string();
            assert!(err.starts_with("bad.glb: "), "{what}: {err}");
        }
        // Broken embedded image data (found by fuzzing) is never decoded: no panic.
        let _ = read_gltf_bytes(include_bytes!("../testdata/gltf_bad_image.glb"), "image.glb");
        let mut w = GlbWriter::new();
        let mut node = NodeDesc::named("n");
        node.parent = Some(NodeId(3));
        assert!(w.add_node(node).is_err());
    }
}
