//! Parallel FA-QEM: spatial blocks with locked borders. The faces are split into slabs of equal
//! face count along the longest axis; every vertex used by two slabs is locked, so the blocks
//! can be decimated independently (rayon) with the same terms and constraints; the stitched
//! result then goes through one serial pass that reaches the exact target and removes the
//! full-resolution strips the locks left along the block borders.

use rayon::prelude::*;

use crate::simplify::{validate, weld_ids};
use crate::{decimate, DecimateError, Decimated, MeshView, Report, Settings, Stop, Target};

/// Below this many faces a block split costs more than it saves.
const MIN_FACES_PER_BLOCK: usize = 20_000;

/// Decimates `mesh` in `blocks` spatial blocks on rayon's pool, then finishes serially.
/// Falls back to [`decimate`] when the mesh is too small to split.
pub fn decimate_parallel(mesh: &MeshView, settings: &Settings, blocks: usize) -> Result<Decimated, DecimateError> {
    validate(mesh, settings)?;
    let nf = mesh.triangles.len();
    let blocks = blocks.min(nf / MIN_FACES_PER_BLOCK);
    if blocks <= 1 {
        return decimate(mesh, settings);
    }
    let target_faces = match settings.target {
        Target::Ratio(r) => (r * nf as f64).round() as usize,
        Target::Faces(n) => n,
        Target::MaxError(_) => 0,
    };
    let block_of_face = split_slabs(mesh, blocks);
    let (geo, _) = weld_ids(mesh);
    let ng = geo.iter().map(|&g| g as usize + 1).max().unwrap_or(0);
    // The block of each geometric vertex, or `SHARED` when two blocks use it.
    const UNSEEN: u32 = u32::MAX;
    const SHARED: u32 = u32::MAX - 1;
    let mut owner = vec![UNSEEN; ng];
    for (f, t) in mesh.triangles.iter().enumerate() {
        let b = block_of_face[f];
        for &i in t {
            let o = &mut owner[geo[i as usize] as usize];
            if *o == UNSEEN {
                *o = b;
            } else if *o != b {
                *o = SHARED;
            }
        }
    }
    let block_results: Vec<Result<(Decimated, Vec<u32>), DecimateError>> = (0..blocks as u32)
        .into_par_iter()
        .map(|b| {
            let sub = extract_block(mesh, &block_of_face, b, |i| owner[geo[i] as usize] == SHARED);
            let view = sub.view();
            // The faces touching the locked border cannot be decimated here; they are added
            // to the block's share so that the block does not make up for them by decimating
            // its interior harder, and the finishing pass removes them where they are cheapest.
            let strip = sub.triangles.iter().filter(|t| t.iter().any(|&i| sub.locked[i as usize])).count();
            let block_target = match settings.target {
                Target::MaxError(e) => Target::MaxError(e),
                _ => Target::Faces(((sub.triangles.len() as f64) * target_faces as f64 / nf as f64).round() as usize + strip),
            };
            let out = decimate(&view, &Settings { target: block_target, ..*settings })?;
            Ok((out, sub.source))
        })
        .collect();
    let mut parts = Vec::with_capacity(blocks);
    for r in block_results {
        parts.push(r?);
    }
    let stitched = Stitched::from_parts(mesh, &parts);
    let collapses: usize = parts.iter().map(|(d, _)| d.report.collapses).sum();
    let dropped: usize = parts.iter().map(|(d, _)| d.report.degenerate_faces_dropped).sum();
    let block_error = parts.iter().map(|(d, _)| d.report.max_error).fold(0.0, f64::max);
    drop(parts);
    let view = stitched.view();
    let final_target = match settings.target {
        Target::MaxError(e) => Target::MaxError(e),
        _ => Target::Faces(target_faces),
    };
    let mut out = decimate(&view, &Settings { target: final_target, ..*settings })?;
    out.source_vertex = out.source_vertex.iter().map(|&s| stitched.source[s as usize]).collect();
    out.report = Report {
        input_faces: nf,
        target_faces,
        output_faces: out.report.output_faces,
        collapses: collapses + out.report.collapses,
        degenerate_faces_dropped: dropped + out.report.degenerate_faces_dropped,
        max_error: block_error.max(out.report.max_error),
        stop: if out.report.output_faces <= target_faces { Stop::Target } else { out.report.stop },
    };
    Ok(out)
}

/// Slabs of (nearly) equal face count along the longest axis of the face centroids, found from
/// a histogram rather than a sort so that the split stays a small serial part.
fn split_slabs(mesh: &MeshView, blocks: usize) -> Vec<u32> {
    let centroid = |t: &[u32; 3], k: usize| {
        (mesh.positions[t[0] as usize][k] + mesh.positions[t[1] as usize][k] + mesh.positions[t[2] as usize][k]) / 3.0
    };
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] { 0 } else if ext[1] >= ext[2] { 1 } else { 2 };
    const BINS: usize = 4096;
    let scale = if ext[axis] > 0.0 { BINS as f32 / ext[axis] } else { 0.0 };
    let bin_of = |t: &[u32; 3]| (((centroid(t, axis) - lo[axis]) * scale) as usize).min(BINS - 1);
    let mut hist = vec![0usize; BINS];
    for t in mesh.triangles {
        hist[bin_of(t)] += 1;
    }
    let mut block_of_bin = vec![0u32; BINS];
    let per_block = mesh.triangles.len().div_ceil(blocks);
    let mut acc = 0usize;
    for (i, h) in hist.iter().enumerate() {
        block_of_bin[i] = ((acc / per_block.max(1)) as u32).min(blocks as u32 - 1);
        acc += h;
    }
    mesh.triangles.iter().map(|t| block_of_bin[bin_of(t)]).collect()
}

/// One block as its own mesh, with the vertices it shares with other blocks locked.
struct Block {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colors: Option<Vec<[f32; 4]>>,
    uvs: Option<Vec<[f32; 2]>>,
    labels: Option<Vec<u32>>,
    importance: Option<Vec<f32>>,
    locked: Vec<bool>,
    /// Input vertex of each block vertex.
    source: Vec<u32>,
}

impl Block {
    fn view(&self) -> MeshView<'_> {
        MeshView {
            positions: &self.positions,
            triangles: &self.triangles,
            colors: self.colors.as_deref(),
            uvs: self.uvs.as_deref(),
            labels: self.labels.as_deref(),
            importance: self.importance.as_deref(),
            locked: Some(&self.locked),
        }
    }
}

fn extract_block(mesh: &MeshView, block_of_face: &[u32], b: u32, shared: impl Fn(usize) -> bool) -> Block {
    let mut local = vec![u32::MAX; mesh.positions.len()];
    let mut source = Vec::new();
    let mut triangles = Vec::new();
    for (f, t) in mesh.triangles.iter().enumerate() {
        if block_of_face[f] != b {
            continue;
        }
        triangles.push(t.map(|i| {
            let l = &mut local[i as usize];
            if *l == u32::MAX {
                *l = source.len() as u32;
                source.push(i);
            }
            *l
        }));
    }
    Block {
        positions: source.iter().map(|&i| mesh.positions[i as usize]).collect(),
        triangles,
        colors: mesh.colors.map(|c| source.iter().map(|&i| c[i as usize]).collect()),
        uvs: mesh.uvs.map(|c| source.iter().map(|&i| c[i as usize]).collect()),
        labels: mesh.labels.map(|c| source.iter().map(|&i| c[i as usize]).collect()),
        importance: mesh.importance.map(|c| source.iter().map(|&i| c[i as usize]).collect()),
        locked: source.iter().map(|&i| shared(i as usize) || mesh.locked.is_some_and(|l| l[i as usize])).collect(),
        source,
    }
}

/// The blocks' outputs as one mesh; vertices that came from the same input vertex (the locked
/// borders) are merged, the rest are concatenated.
struct Stitched {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    colors: Option<Vec<[f32; 4]>>,
    uvs: Option<Vec<[f32; 2]>>,
    labels: Option<Vec<u32>>,
    importance: Option<Vec<f32>>,
    locked: Option<Vec<bool>>,
    source: Vec<u32>,
}

impl Stitched {
    fn from_parts(mesh: &MeshView, parts: &[(Decimated, Vec<u32>)]) -> Stitched {
        let mut index_of_source = vec![u32::MAX; mesh.positions.len()];
        let mut s = Stitched {
            positions: Vec::new(),
            triangles: Vec::new(),
            colors: parts.first().and_then(|p| p.0.colors.as_ref()).map(|_| Vec::new()),
            uvs: parts.first().and_then(|p| p.0.uvs.as_ref()).map(|_| Vec::new()),
            labels: mesh.labels.map(|_| Vec::new()),
            importance: mesh.importance.map(|_| Vec::new()),
            locked: mesh.locked.map(|_| Vec::new()),
            source: Vec::new(),
        };
        for (d, block_source) in parts {
            let mut local = Vec::with_capacity(d.positions.len());
            for (i, &bs) in d.source_vertex.iter().enumerate() {
                let src = block_source[bs as usize];
                let slot = &mut index_of_source[src as usize];
                if *slot != u32::MAX && s.positions[*slot as usize] == d.positions[i] {
                    local.push(*slot);
                    continue;
                }
                *slot = s.positions.len() as u32;
                local.push(*slot);
                s.positions.push(d.positions[i]);
                s.source.push(src);
                if let (Some(out), Some(c)) = (s.colors.as_mut(), d.colors.as_ref()) {
                    out.push(c[i]);
                }
                if let (Some(out), Some(c)) = (s.uvs.as_mut(), d.uvs.as_ref()) {
                    out.push(c[i]);
                }
                if let (Some(out), Some(c)) = (s.labels.as_mut(), mesh.labels) {
                    out.push(c[src as usize]);
                }
                if let (Some(out), Some(c)) = (s.importance.as_mut(), mesh.importance) {
                    out.push(c[src as usize]);
                }
                if let (Some(out), Some(c)) = (s.locked.as_mut(), mesh.locked) {
                    out.push(c[src as usize]);
                }
            }
            s.triangles.extend(d.triangles.iter().map(|t| t.map(|i| local[i as usize])));
        }
        s
    }

    fn view(&self) -> MeshView<'_> {
        MeshView {
            positions: &self.positions,
            triangles: &self.triangles,
            colors: self.colors.as_deref(),
            uvs: self.uvs.as_deref(),
            labels: self.labels.as_deref(),
            importance: self.importance.as_deref(),
            locked: self.locked.as_deref(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simplify::tests::{check_manifold, noisy_sphere};

    #[test]
    fn blocks_reach_the_target_and_stay_manifold() {
        let (p, t) = noisy_sphere(7, 0.02, 3);
        let labels: Vec<u32> = p.iter().map(|q| (q[2] > 0.5) as u32).collect();
        let mesh = MeshView { labels: Some(&labels), ..MeshView::new(&p, &t) };
        for ratio in [0.1, 0.01] {
            let settings = Settings::new(Target::Ratio(ratio));
            let par = decimate_parallel(&mesh, &settings, 2).expect("parallel");
            let target = (ratio * t.len() as f64).round() as usize;
            assert_eq!(par.report.stop, Stop::Target, "{:?}", par.report);
            assert!(par.triangles.len() <= target && par.triangles.len() + target / 100 + 2 >= target);
            check_manifold(&par.positions, &par.triangles).expect("manifold");
            let mut set = par.labels.clone().expect("labels");
            set.sort();
            set.dedup();
            assert_eq!(set, vec![0, 1]);
            assert!(par.source_vertex.iter().all(|&s| (s as usize) < p.len()));
        }
    }
}
