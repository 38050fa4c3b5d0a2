//! ScanNet scene loader over the bytes of each file of a scene folder: geometry and
//! colours (`_vh_clean_2.ply`), NYU40 labels (`_vh_clean_2.labels.ply`), instances
//! (`.aggregation.json` + `_vh_clean_2.0.010000.segs.json`, or connected components of
//! each label when those are absent), `axisAlignment` (scene `.txt`) and the raw-label →
//! NYU40 mapping (`scannetv2-labels.combined.tsv`).

use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::ply::read_ply_bytes;
use serde::Deserialize;
use std::collections::HashMap;

/// The bytes of a scene's files; only the mesh is required.
#[derive(Debug, Clone, Copy, Default)]
pub struct ScanNetFiles<'a> {
    /// `sceneXXXX_YY`, used to name the files in errors.
    pub scene_id: &'a str,
    pub mesh_ply: &'a [u8],
    pub labels_ply: Option<&'a [u8]>,
    pub segs_json: Option<&'a [u8]>,
    pub aggregation_json: Option<&'a [u8]>,
    pub scene_txt: Option<&'a [u8]>,
    pub label_map_tsv: Option<&'a [u8]>,
}

/// One object instance of a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanNetInstance {
    /// The id stored in `Mesh::instances` (1-based; 0 means no instance).
    pub id: u32,
    /// `objectId` of the aggregation file, when instances came from it.
    pub object_id: Option<u32>,
    /// Raw ScanNet label (aggregation) or empty for connected components.
    pub raw_label: String,
    /// NYU40 id (0 when unknown).
    pub nyu40: u32,
    pub vertex_count: usize,
}

/// A loaded scene, z up, in the scan's frame (see [`ScanNetScene::apply_axis_alignment`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ScanNetScene {
    pub scene_id: String,
    /// Geometry with colours, NYU40 `labels` and `instances` where known.
    pub mesh: Mesh,
    /// Row-major `axisAlignment`, applied as p' = M·p.
    pub axis_alignment: Option<[[f32; 4]; 4]>,
    pub instances: Vec<ScanNetInstance>,
}

impl ScanNetScene {
    /// Applies `axisAlignment` to the mesh (once; later calls do nothing).
    pub fn apply_axis_alignment(&mut self) {
        if let Some(m) = self.axis_alignment.take() {
            self.mesh.transform(&m);
        }
    }
}

#[derive(Deserialize)]
struct Segs {
    #[serde(rename = "segIndices")]
    seg_indices: Vec<i64>,
}

#[derive(Deserialize)]
struct Aggregation {
    #[serde(rename = "segGroups")]
    seg_groups: Vec<SegGroup>,
}

#[derive(Deserialize)]
struct SegGroup {
    #[serde(rename = "objectId")]
    object_id: Option<u32>,
    id: Option<u32>,
    segments: Vec<i64>,
    #[serde(default)]
    label: String,
}

fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8], file: &str) -> Result<T> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::format(file, format!("not valid UTF-8 (at byte {})", e.valid_up_to())))?;
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de)
        .map_err(|e| Error::format(file, format!("malformed JSON at `{}`: {}", e.path(), e.inner())))
}

/// Parses the `axisAlignment = m00 ... m33` line of a scene `.txt`; `None` when absent.
pub fn parse_axis_alignment(bytes: &[u8], file: &str) -> Result<Option<[[f32; 4]; 4]>> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::format(file, format!("not valid UTF-8 (at byte {})", e.valid_up_to())))?;
    for line in text.lines() {
        let Some((key, value)) = line.split_once('=') else { continue };
        if key.trim() != "axisAlignment" {
            continue;
        }
        let numbers: Vec<f32> = value
            .split_whitespace()
            .map(|t| t.parse::<f32>().map_err(|_| Error::format(file, format!("axisAlignment: `{t}` is not a number"))))
            .collect::<Result<_>>()?;
        if numbers.len() != 16 || numbers.iter().any(|v| !v.is_finite()) {
            return Err(Error::format(file, format!("axisAlignment needs 16 finite numbers, found {}", numbers.len())));
        }
        let mut m = [[0f32; 4]; 4];
        for (i, v) in numbers.into_iter().enumerate() {
            m[i / 4][i % 4] = v;
        }
        return Ok(Some(m));
    }
    Ok(None)
}

/// Parses `scannetv2-labels.combined.tsv` into raw_category → nyu40id.
pub fn parse_label_map(bytes: &[u8], file: &str) -> Result<HashMap<String, u32>> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::format(file, format!("not valid UTF-8 (at byte {})", e.valid_up_to())))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or_else(|| Error::format(file, "empty label map"))?.split('\t').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| Error::format(file, format!("label map has no `{name}` column")))
    };
    let (raw, nyu) = (col("raw_category")?, col("nyu40id")?);
    let mut map = HashMap::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split('\t').collect();
        let (Some(r), Some(n)) = (cols.get(raw), cols.get(nyu)) else {
            return Err(Error::format(file, format!("line {}: fewer columns than the header", i + 2)));
        };
        if n.trim().is_empty() {
            continue;
        }
        let id = n
            .trim()
            .parse::<u32>()
            .map_err(|_| Error::format(file, format!("line {}: nyu40id `{n}` is not a number", i + 2)))?;
        map.insert(r.trim().to_string(), id);
    }
    Ok(map)
}

/// Loads a scene.
pub fn load_scannet_scene(files: &ScanNetFiles) -> Result<ScanNetScene> {
    let id = files.scene_id;
    let mesh_name = format!("{id}_vh_clean_2.ply");
    let mut mesh = read_ply_bytes(files.mesh_ply, &mesh_name)?;
    mesh.labels = None;
    mesh.instances = None;
    let n = mesh.vertex_count();
    if let Some(bytes) = files.labels_ply {
        let name = format!("{id}_vh_clean_2.labels.ply");
        let labelled = read_ply_bytes(bytes, &name)?;
        if labelled.vertex_count() != n {
            return Err(Error::format(
                &name,
                format!("has {} vertices but {mesh_name} has {n}", labelled.vertex_count()),
            ));
        }
        mesh.labels = Some(labelled.labels.ok_or_else(|| Error::format(&name, "no `label` vertex property"))?);
    }
    let label_map = match files.label_map_tsv {
        Some(b) => Some(parse_label_map(b, "scannetv2-labels.combined.tsv")?),
        None => None,
    };
    let axis_alignment = match files.scene_txt {
        Some(b) => parse_axis_alignment(b, &format!("{id}.txt"))?,
        None => None,
    };
    let instances = match (files.aggregation_json, files.segs_json) {
        (Some(agg), Some(segs)) => aggregation_instances(&mut mesh, agg, segs, label_map.as_ref(), id)?,
        _ => component_instances(&mut mesh),
    };
    mesh.validate().map_err(|e| Error::invalid_mesh(&mesh_name, e))?;
    Ok(ScanNetScene { scene_id: id.to_string(), mesh, axis_alignment, instances })
}

fn aggregation_instances(
    mesh: &mut Mesh,
    agg: &[u8],
    segs: &[u8],
    label_map: Option<&HashMap<String, u32>>,
    id: &str,
) -> Result<Vec<ScanNetInstance>> {
    let n = mesh.vertex_count();
    let agg_name = format!("{id}.aggregation.json");
    let segs_name = format!("{id}_vh_clean_2.0.010000.segs.json");
    let agg: Aggregation = parse_json(agg, &agg_name)?;
    let segs: Segs = parse_json(segs, &segs_name)?;
    if segs.seg_indices.len() != n {
        return Err(Error::format(
            &segs_name,
            format!("segIndices has {} entries for {n} vertices", segs.seg_indices.len()),
        ));
    }
    let mut seg_to_instance: HashMap<i64, u32> = HashMap::new();
    let mut instances = Vec::with_capacity(agg.seg_groups.len());
    for (k, g) in agg.seg_groups.iter().enumerate() {
        let inst = k as u32 + 1;
        for s in &g.segments {
            if seg_to_instance.insert(*s, inst).is_some() {
                return Err(Error::format(&agg_name, format!("segment {s} belongs to more than one segGroup")));
            }
        }
        let nyu40 = label_map.and_then(|m| m.get(&g.label).copied()).unwrap_or(0);
        instances.push(ScanNetInstance {
            id: inst,
            object_id: g.object_id.or(g.id),
            raw_label: g.label.clone(),
            nyu40,
            vertex_count: 0,
        });
    }
    let per_vertex: Vec<u32> = segs.seg_indices.iter().map(|s| seg_to_instance.get(s).copied().unwrap_or(0)).collect();
    for &i in &per_vertex {
        if i > 0 {
            instances[i as usize - 1].vertex_count += 1;
        }
    }
    // Without a label map the NYU40 id of an instance is its vertices' majority label.
    if let Some(labels) = &mesh.labels {
        for inst in instances.iter_mut().filter(|i| i.nyu40 == 0) {
            let mut votes: HashMap<u32, usize> = HashMap::new();
            for (v, &i) in per_vertex.iter().enumerate() {
                if i == inst.id {
                    *votes.entry(labels[v]).or_default() += 1;
                }
            }
            inst.nyu40 = votes.into_iter().max_by_key(|&(l, c)| (c, std::cmp::Reverse(l))).map_or(0, |(l, _)| l);
        }
    }
    // Without a labels PLY, vertex labels come from their instance's mapped label.
    if mesh.labels.is_none() && label_map.is_some() {
        mesh.labels =
            Some(per_vertex.iter().map(|&i| if i == 0 { 0 } else { instances[i as usize - 1].nyu40 }).collect());
    }
    mesh.instances = Some(per_vertex);
    Ok(instances)
}

/// Instances as connected components (over mesh edges) of equally labelled vertices;
/// unlabelled (0) vertices belong to none.
fn component_instances(mesh: &mut Mesh) -> Vec<ScanNetInstance> {
    let Some(labels) = mesh.labels.clone() else { return Vec::new() };
    let n = mesh.vertex_count();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if labels[a as usize] != 0 && labels[a as usize] == labels[b as usize] {
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
            }
        }
    }
    let mut ids: HashMap<u32, u32> = HashMap::new();
    let mut instances: Vec<ScanNetInstance> = Vec::new();
    let mut per_vertex = vec![0u32; n];
    for v in 0..n {
        if labels[v] == 0 {
            continue;
        }
        let root = find(&mut parent, v as u32);
        let next = ids.len() as u32 + 1;
        let id = *ids.entry(root).or_insert(next);
        if id as usize > instances.len() {
            instances.push(ScanNetInstance {
                id,
                object_id: None,
                raw_label: String::new(),
                nyu40: labels[v],
                vertex_count: 0,
            });
        }
        instances[id as usize - 1].vertex_count += 1;
        per_vertex[v] = id;
    }
    mesh.instances = Some(per_vertex);
    instances
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ply::{write_ply_bytes_with, PlyLayout};

    /// Two separate quads (a "table" and a "chair") plus a floor quad.
    fn scene_mesh() -> Mesh {
        let mut m = Mesh::default();
        for (x, z) in [(0.0, 0.7), (2.0, 0.4), (5.0, 0.0)] {
            let mut q = crate::shapes::grid(1.0, 1.0, z, 1, 1);
            q.uvs = None;
            for p in &mut q.positions {
                p[0] += x;
            }
            m.append(&q);
        }
        m.colors = Some(vec![[100, 110, 120, 255]; m.vertex_count()]);
        m.labels = Some(vec![7, 7, 7, 7, 5, 5, 5, 5, 2, 2, 2, 2]);
        m
    }

    fn files<'a>(mesh: &'a [u8], labels: &'a [u8]) -> ScanNetFiles<'a> {
        ScanNetFiles { scene_id: "scene0000_00", mesh_ply: mesh, labels_ply: Some(labels), ..Default::default() }
    }

    #[test]
    fn loads_labels_and_component_instances() {
        let m = scene_mesh();
        let mesh_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetMesh).unwrap();
        let labels_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetLabels).unwrap();
        let mut s = load_scannet_scene(&files(&mesh_ply, &labels_ply)).unwrap();
        assert_eq!(s.mesh.labels, m.labels);
        assert_eq!(s.mesh.colors, m.colors);
        assert_eq!(s.mesh.instances, Some(vec![1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3]));
        assert_eq!(
            s.instances.iter().map(|i| (i.nyu40, i.vertex_count)).collect::<Vec<_>>(),
            vec![(7, 4), (5, 4), (2, 4)]
        );
        assert!(s.axis_alignment.is_none());
        s.apply_axis_alignment();
        assert_eq!(s.mesh.positions, m.positions);
    }

    #[test]
    fn aggregation_segments_label_map_and_axis_alignment() {
        let m = scene_mesh();
        let mesh_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetMesh).unwrap();
        let segs =
            br#"{"params": {}, "sceneId": "scene0000_00", "segIndices": [10,10,10,10, 20,20,20,20, 30,30,30,30]}"#;
        let agg = br#"{"sceneId": "scene0000_00", "appId": "x", "segGroups": [
            {"id": 0, "objectId": 0, "segments": [20], "label": "office chair"},
            {"id": 1, "objectId": 1, "segments": [10], "label": "coffee table"}], "segmentsFile": "x"}"#;
        let tsv = b"id\traw_category\tcategory\tcount\tnyu40id\tnyu40class\n1\toffice chair\tchair\t9\t5\tchair\n2\tcoffee table\ttable\t3\t7\ttable\n3\tfloor\tfloor\t5\t\t\n";
        let txt = b"colorHeight = 968\naxisAlignment = 0 -1 0 1 1 0 0 2 0 0 1 3 0 0 0 1\nsceneType = Office\n";
        let f = ScanNetFiles {
            scene_id: "scene0000_00",
            mesh_ply: &mesh_ply,
            labels_ply: None,
            segs_json: Some(segs),
            aggregation_json: Some(agg),
            scene_txt: Some(txt),
            label_map_tsv: Some(tsv),
        };
        let mut s = load_scannet_scene(&f).unwrap();
        assert_eq!(s.mesh.instances, Some(vec![2, 2, 2, 2, 1, 1, 1, 1, 0, 0, 0, 0]));
        assert_eq!(s.mesh.labels, Some(vec![7, 7, 7, 7, 5, 5, 5, 5, 0, 0, 0, 0]));
        assert_eq!(
            (s.instances[0].raw_label.as_str(), s.instances[0].nyu40, s.instances[0].object_id),
            ("office chair", 5, Some(0))
        );
        s.apply_axis_alignment();
        // p' = M p with M = rot90(z) + t(1, 2, 3): (1, 0, 0.7) -> (1, 3, 3.7).
        assert_eq!(s.mesh.positions[1], [1.0, 3.0, 3.7]);
    }

    #[test]
    fn bad_scene_files_name_the_file() {
        let m = scene_mesh();
        let mesh_ply = write_ply_bytes_with(&m, PlyLayout::ScanNetMesh).unwrap();
        let base = ScanNetFiles { scene_id: "scene0001_00", mesh_ply: &mesh_ply, ..Default::default() };
        let e = load_scannet_scene(&ScanNetFiles {
            segs_json: Some(b"{\"segIndices\": [1, 2]}"),
            aggregation_json: Some(b"{\"segGroups\": []}"),
            ..base
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("scene0001_00_vh_clean_2.0.010000.segs.json") && e.contains("2 entries"), "{e}");
        let e = load_scannet_scene(&ScanNetFiles {
            segs_json: Some(b"{}"),
            aggregation_json: Some(b"{\"segGroups\": [}"),
            ..base
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("scene0001_00.aggregation.json") && e.contains("malformed JSON"), "{e}");
        let e = load_scannet_scene(&ScanNetFiles { scene_txt: Some(b"axisAlignment = 1 0 0"), ..base })
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene0001_00.txt") && e.contains("16"), "{e}");
        let e = load_scannet_scene(&ScanNetFiles { mesh_ply: &mesh_ply[..mesh_ply.len() - 5], ..base })
            .unwrap_err()
            .to_string();
        assert!(e.contains("scene0001_00_vh_clean_2.ply") && e.contains("truncated"), "{e}");
        let e = load_scannet_scene(&ScanNetFiles { label_map_tsv: Some(b"id\tcategory\n"), ..base })
            .unwrap_err()
            .to_string();
        assert!(e.contains("scannetv2-labels.combined.tsv") && e.contains("raw_category"), "{e}");
    }
}
