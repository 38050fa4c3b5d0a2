//! Tiled FA-QEM: spatial tiles with locked borders, then one finishing pass.
//!
//! The greedy loop of [`decimate_greedy`] visits collapses in cost order, which jumps across
//! the mesh: once the working state (about 170 bytes per face) outgrows the L2 cache, nearly
//! every vertex and face it touches is a cache miss, and a 600k-triangle scene runs at a third
//! of the speed per collapse of a 6k-triangle model. Large meshes are therefore cut into tiles
//! of about [`TILE_FACES`] faces, compact boxes from a k-d split of the face centroids; every
//! vertex used by two tiles is locked, so the tiles can be decimated independently (one after
//! the other in [`crate::decimate`], on rayon's pool in [`decimate_parallel`]) with the same
//! terms and constraints, each to 1.25 times its share of the target plus the faces along its
//! locked border (so it does not decimate its interior harder to make up for them). The
//! stitched result then goes through one greedy pass over the whole mesh to the exact target,
//! which removes the full-resolution strips the locks left along the tile borders where they
//! are cheapest.

use rayon::prelude::*;

use crate::simplify::{decimate_greedy, decimate_validated, validate, weld_ids};
use crate::{DecimateError, Decimated, MeshView, Report, Settings, Stop, Target};

/// Faces per tile: a tile's working state then stays within a few MB (the L2 cache of the
/// machines this runs on), while the locked border strips stay a small share of its faces.
const TILE_FACES: usize = 16_384;

/// Below this many faces the whole mesh fits the cache well enough that tiling saves less than
/// the finishing pass costs; [`crate::decimate`] then runs the greedy loop alone.
const MIN_TILED_FACES: usize = 8 * TILE_FACES;

/// Each tile stops at this multiple of its proportional share of the target (plus its border
/// faces). A tile cannot know that its neighbour is flatter or more detailed than itself, and
/// the finishing pass, which sees the whole mesh, can only remove faces, never give back detail
/// a tile already spent: the slack leaves it the choice of where the last collapses go. Without
/// it the rooms' Hausdorff distance at 1 % came out 0.0008 to 0.0014 of the diagonal depending on
/// the tile size (12k–20k faces); with 1.25 or 1.5 it stayed at 0.0007–0.0008.
const TILE_SHARE: f64 = 1.25;

/// Below this many faces per block a split across threads costs more than it saves.
const MIN_FACES_PER_BLOCK: usize = 20_000;

const NONE: u32 = u32::MAX;

/// Decimates `mesh` in at least `blocks` spatial tiles on rayon's pool (more on meshes far
/// larger than the cache), then finishes serially. Falls back to one greedy pass when the
/// mesh is too small to split.
pub fn decimate_parallel(mesh: &MeshView, settings: &Settings, blocks: usize) -> Result<Decimated, DecimateError> {
    decimate_tiled(mesh, settings, blocks.max(1), true)
}

/// The tile count for `nf` faces: cache-sized tiles on large meshes when the target is well
/// below the input (else the finishing pass would do most of the work again), and at least
/// `min_tiles` blocks of [`MIN_FACES_PER_BLOCK`] when running in parallel.
fn tile_count(nf: usize, target_faces: usize, target: Target, min_tiles: usize, parallel: bool) -> usize {
    let reduces = matches!(target, Target::MaxError(_)) || target_faces * 2 <= nf;
    let by_cache = if nf >= MIN_TILED_FACES && reduces { nf.div_ceil(TILE_FACES) } else { 1 };
    let by_threads = if parallel { min_tiles.min(nf / MIN_FACES_PER_BLOCK) } else { 1 };
    by_cache.max(by_threads)
}

/// Tiled decimation; `parallel` runs the tiles on rayon's pool, else one after the other on
/// the calling thread.
pub(crate) fn decimate_tiled(
    mesh: &MeshView,
    settings: &Settings,
    min_tiles: usize,
    parallel: bool,
) -> Result<Decimated, DecimateError> {
    validate(mesh, settings)?;
    let nf = mesh.triangles.len();
    let target_faces = match settings.target {
        Target::Ratio(r) => (r * nf as f64).round() as usize,
        Target::Faces(n) => n,
        Target::MaxError(_) => 0,
    };
    let tiles = tile_count(nf, target_faces, settings.target, min_tiles, parallel);
    if tiles <= 1 {
        // Validated above.
        return Ok(decimate_validated(mesh, settings, false));
    }
    let (order, starts) = kd_tiles(mesh, tiles);
    let bounds = |t: usize| (starts[t], starts[t + 1]);
    let (geo, _) = weld_ids(mesh);
    let ng = geo.iter().map(|&g| g as usize + 1).max().unwrap_or(0);
    // The tile of each geometric vertex, or `SHARED` when two tiles use it.
    const SHARED: u32 = u32::MAX - 1;
    let mut owner = vec![NONE; ng];
    for t in 0..tiles {
        let (s, e) = bounds(t);
        for &f in &order[s..e] {
            for &i in &mesh.triangles[f as usize] {
                let o = &mut owner[geo[i as usize] as usize];
                if *o == NONE {
                    *o = t as u32;
                } else if *o != t as u32 {
                    *o = SHARED;
                }
            }
        }
    }
    let nv = mesh.positions.len();
    let run = |local: &mut Vec<u32>, t: usize| -> (Decimated, Vec<u32>) {
        let (s, e) = bounds(t);
        let sub = extract_block(mesh, &order[s..e], |i| owner[geo[i] as usize] == SHARED, local);
        let view = sub.view();
        // The faces touching the locked border cannot be decimated here; they are added
        // to the tile's share so that the tile does not make up for them by decimating
        // its interior harder, and the finishing pass removes them where they are cheapest
        // (with the share's slack, see `TILE_SHARE`).
        let strip = sub.triangles.iter().filter(|t| t.iter().any(|&i| sub.locked[i as usize])).count();
        let tile_target = match settings.target {
            Target::MaxError(e) => Target::MaxError(e),
            _ => Target::Faces(
                ((sub.triangles.len() as f64) * TILE_SHARE * target_faces as f64 / nf as f64).round() as usize + strip,
            ),
        };
        // A tile is part of the validated input (same values, indices remapped into it).
        let out = decimate_validated(&view, &Settings { target: tile_target, ..*settings }, true);
        (out, sub.source)
    };
    let parts: Vec<(Decimated, Vec<u32>)> = if parallel {
        (0..tiles).into_par_iter().map_init(|| vec![NONE; nv], run).collect()
    } else {
        let mut local = vec![NONE; nv];
        (0..tiles).map(|t| run(&mut local, t)).collect()
    };
    drop((order, owner, geo));
    let stitched = Stitched::from_parts(mesh, &parts);
    let collapses: usize = parts.iter().map(|(d, _)| d.report.collapses).sum();
    let dropped: usize = parts.iter().map(|(d, _)| d.report.degenerate_faces_dropped).sum();
    let tile_error = parts.iter().map(|(d, _)| d.report.max_error).fold(0.0, f64::max);
    drop(parts);
    let view = stitched.view();
    let final_target = match settings.target {
        Target::MaxError(e) => Target::MaxError(e),
        _ => Target::Faces(target_faces),
    };
    let mut out = decimate_greedy(&view, &Settings { target: final_target, ..*settings })?;
    out.source_vertex = out.source_vertex.iter().map(|&s| stitched.source[s as usize]).collect();
    out.report = Report {
        input_faces: nf,
        target_faces,
        output_faces: out.report.output_faces,
        collapses: collapses + out.report.collapses,
        degenerate_faces_dropped: dropped + out.report.degenerate_faces_dropped,
        max_error: tile_error.max(out.report.max_error),
        stop: if out.report.output_faces <= target_faces { Stop::Target } else { out.report.stop },
    };
    Ok(out)
}

/// The faces in `tiles` compact groups of (nearly) equal count: the face order, and where each
/// group starts in it (plus the end). A k-d split of the face centroids: each node is cut across
/// the longest side of its centroids' box at the count that gives each side its share of the
/// tiles, found from a histogram so that a level costs a few linear passes. Boxes keep the tile
/// borders short, and every face along a border is a face the tile pass cannot remove.
fn kd_tiles(mesh: &MeshView, tiles: usize) -> (Vec<u32>, Vec<usize>) {
    let mut items: Vec<([f32; 3], u32)> = mesh
        .triangles
        .iter()
        .enumerate()
        .map(|(f, t)| {
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            (std::array::from_fn(|k| (a[k] + b[k] + c[k]) * (1.0 / 3.0)), f as u32)
        })
        .collect();
    let mut starts = vec![0];
    let mut scratch = items.clone();
    split_node(&mut items, &mut scratch, tiles, 0, &mut starts);
    (items.into_iter().map(|(_, f)| f).collect(), starts)
}

fn split_node(
    items: &mut [([f32; 3], u32)],
    scratch: &mut [([f32; 3], u32)],
    tiles: usize,
    offset: usize,
    starts: &mut Vec<usize>,
) {
    let n = items.len();
    if tiles <= 1 || n < 2 {
        starts.push(offset + n);
        return;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for (c, _) in items.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(c[k]);
            hi[k] = hi[k].max(c[k]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
        0
    } else if ext[1] >= ext[2] {
        1
    } else {
        2
    };
    const BINS: usize = 1024;
    let scale = if ext[axis] > 0.0 { BINS as f32 / ext[axis] } else { 0.0 };
    let (lo_axis, last_bin) = (lo[axis], BINS - 1);
    let bin_of = move |c: &[f32; 3]| (((c[axis] - lo_axis) * scale) as usize).min(last_bin);
    let mut hist = [0usize; BINS];
    for (c, _) in items.iter() {
        hist[bin_of(c)] += 1;
    }
    let left_tiles = tiles / 2;
    let n_left = n * left_tiles / tiles;
    // The bin holding the split: everything below it goes left, then enough of its own faces.
    let (mut split_bin, mut below) = (0, 0);
    while split_bin < BINS && below + hist[split_bin] <= n_left {
        below += hist[split_bin];
        split_bin += 1;
    }
    // One pass into the scratch buffer: left items from the front, right items from the back.
    let (mut l, mut r, mut from_split) = (0, n, n_left - below);
    let scratch = &mut scratch[..n];
    for item in items.iter() {
        let b = bin_of(&item.0);
        let left = b < split_bin || (b == split_bin && from_split > 0);
        if left {
            if b == split_bin {
                from_split -= 1;
            }
            scratch[l] = *item;
            l += 1;
        } else {
            r -= 1;
            scratch[r] = *item;
        }
    }
    debug_assert_eq!(l, n_left);
    items.copy_from_slice(scratch);
    let (left, right) = items.split_at_mut(n_left);
    let (scratch_left, scratch_right) = scratch.split_at_mut(n_left);
    split_node(left, scratch_left, left_tiles, offset, starts);
    split_node(right, scratch_right, tiles - left_tiles, offset + n_left, starts);
}

/// One tile as its own mesh, with the vertices it shares with other tiles locked.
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

/// The tile made of `faces` as its own mesh, with the vertices it shares with other tiles
/// locked. `local` maps input vertices to tile vertices; it is all `NONE` on entry and is left
/// so again (only this tile's entries are touched, so its reset costs the tile, not the mesh).
fn extract_block(mesh: &MeshView, faces: &[u32], shared: impl Fn(usize) -> bool, local: &mut [u32]) -> Block {
    let mut source = Vec::new();
    let mut triangles = Vec::with_capacity(faces.len());
    for &f in faces {
        triangles.push(mesh.triangles[f as usize].map(|i| {
            let l = &mut local[i as usize];
            if *l == NONE {
                *l = source.len() as u32;
                source.push(i);
            }
            *l
        }));
    }
    for &i in &source {
        local[i as usize] = NONE;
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

/// The tiles' outputs as one mesh; vertices that came from the same input vertex (the locked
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
    use crate::simplify::tests::{border_loops, check_manifold, grid, noisy_sphere};

    #[test]
    fn blocks_reach_the_target_and_stay_manifold() {
        let (p, t) = noisy_sphere(7, 0.02, 3);
        let labels: Vec<u32> = p.iter().map(|q| (q[2] > 0.5) as u32).collect();
        let mesh = MeshView { labels: Some(&labels), ..MeshView::new(&p, &t) };
        assert!(tile_count(t.len(), t.len() / 10, Target::Ratio(0.1), 1, false) > 1, "the serial call is tiled too");
        for (ratio, parallel) in [(0.1, true), (0.01, true), (0.1, false), (0.01, false)] {
            let settings = Settings::new(Target::Ratio(ratio));
            let par = if parallel { decimate_parallel(&mesh, &settings, 2) } else { crate::decimate(&mesh, &settings) }
                .expect("tiled");
            let target = (ratio * t.len() as f64).round() as usize;
            assert_eq!(par.report.stop, Stop::Target, "{:?}", par.report);
            assert!(par.triangles.len() <= target && par.triangles.len() + target / 100 + 2 >= target);
            check_manifold(&par.positions, &par.triangles).expect("manifold");
            let mut set = par.labels.clone().expect("labels");
            set.sort();
            set.dedup();
            assert_eq!(set, vec![0, 1]);
            // Each output vertex continues an input vertex of its own label.
            let out_labels = par.labels.as_ref().expect("labels");
            for (i, &s) in par.source_vertex.iter().enumerate() {
                assert_eq!(out_labels[i], labels[s as usize], "vertex {i} from input {s}");
            }
        }
    }

    #[test]
    fn tiles_keep_open_borders_and_holes() {
        // A wavy 300×300 sheet (180k faces, so it is tiled) with three square holes.
        let (p, t) = grid(300, |x, y| 0.05 * (9.0 * x).sin() * (7.0 * y).cos());
        let holes = [(0.2, 0.3), (0.5, 0.5), (0.75, 0.2)];
        let t: Vec<[u32; 3]> = t
            .into_iter()
            .filter(|tri| {
                let c = tri
                    .iter()
                    .fold([0.0f32; 2], |acc, &i| [acc[0] + p[i as usize][0] / 3.0, acc[1] + p[i as usize][1] / 3.0]);
                !holes.iter().any(|&(x, y)| (c[0] - x).abs() < 0.05 && (c[1] - y).abs() < 0.05)
            })
            .collect();
        assert_eq!(border_loops(&p, &t), 4);
        assert!(tile_count(t.len(), t.len() / 100, Target::Ratio(0.01), 1, false) > 1);
        for ratio in [0.1, 0.01] {
            let out = crate::decimate(&MeshView::new(&p, &t), &Settings::new(Target::Ratio(ratio))).expect("decimate");
            check_manifold(&out.positions, &out.triangles).expect("manifold");
            assert_eq!(border_loops(&out.positions, &out.triangles), 4, "{:?}", out.report);
            assert_eq!(out.report.stop, Stop::Target);
        }
    }

    #[test]
    fn tiles_respect_the_error_bound() {
        let (p, t) = noisy_sphere(7, 0.0, 5);
        assert!(tile_count(t.len(), 0, Target::MaxError(1e-3), 1, false) > 1);
        let out = crate::decimate(&MeshView::new(&p, &t), &Settings::new(Target::MaxError(1e-3))).expect("decimate");
        assert_eq!(out.report.stop, Stop::MaxError, "{:?}", out.report);
        assert!(out.report.max_error <= 1e-3, "{:?}", out.report);
        assert!(out.triangles.len() < t.len() / 4, "{:?}", out.report);
        check_manifold(&out.positions, &out.triangles).expect("manifold");
    }
}
