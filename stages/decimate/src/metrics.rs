//! Quality of a decimated mesh against its input (DECIMATION.md "How to measure"):
//! symmetric Hausdorff and Chamfer distances from area-uniform surface samples plus the
//! vertices, each to the exact closest point on the other surface, normalised by the
//! bounding-box diagonal of `a`; normal consistency; colour and UV error. Closest points come
//! from `geom`'s triangle BVH, in f64 ([`TriangleBvh::closest_f64`]): the f32 query's rounding
//! at coordinates far from the origin reported errors of 10⁻⁶ of the diagonal between meshes
//! that agree exactly (a planar scan at 1000 units), which hid which of two exact results
//! was better. Figures at or below [`MeshMetrics::resolution`] are f32 rounding.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::quadric::{cross, norm, sub};
use crate::MeshView;
use geom::spatial::{Closest64, TriangleBvh};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MetricsSettings {
    /// Area-uniform samples drawn on each mesh (the vertices are added to them).
    pub samples: usize,
    pub seed: u64,
}

impl Default for MetricsSettings {
    fn default() -> Self {
        MetricsSettings { samples: 200_000, seed: 0 }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshMetrics {
    /// max(h(a→b), h(b→a)) / diagonal(a).
    pub hausdorff: f64,
    /// (mean d(a→b) + mean d(b→a)) / 2 / diagonal(a); distances, not squared.
    pub chamfer: f64,
    pub hausdorff_ab: f64,
    pub hausdorff_ba: f64,
    pub chamfer_ab: f64,
    pub chamfer_ba: f64,
    /// Mean |cos| between each sample's face normal and the normal of the face of its closest
    /// point on the other mesh, over both directions.
    pub normal_consistency: f64,
    /// Mean Euclidean RGBA distance between a sample's colour and the colour interpolated at its
    /// closest point on the other mesh, both directions; `None` unless both have colours.
    pub color_error: Option<f64>,
    /// The same for UVs.
    pub uv_error: Option<f64>,
    /// Bounding-box diagonal of `a`, the normaliser.
    pub diagonal: f64,
    /// The f32 spacing of `a`'s coordinates over the diagonal: `f32::EPSILON · max |x| /
    /// diagonal`. Vertices stored as f32 can be off by up to half of it, so a Hausdorff or
    /// Chamfer figure at or below it says the meshes agree as far as f32 can tell, and the
    /// ratio of two such figures measures rounding, not the method.
    pub resolution: f64,
    /// Points measured in each direction (samples + vertices of the source mesh).
    pub points_ab: usize,
    pub points_ba: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    #[error("mesh {which} has no triangles of positive area")]
    Empty { which: &'static str },
    #[error("mesh {which}: {source}")]
    Invalid { which: &'static str, source: crate::DecimateError },
}

struct Sample {
    p: [f64; 3],
    face: u32,
    bary: [f64; 3],
}

struct Side<'a> {
    mesh: &'a MeshView<'a>,
    bvh: TriangleBvh,
    normals: Vec<[f64; 3]>,
}

impl<'a> Side<'a> {
    fn new(mesh: &'a MeshView<'a>) -> Self {
        let bvh = TriangleBvh::new(mesh.positions, mesh.triangles);
        let normals = mesh
            .triangles
            .iter()
            .map(|t| {
                let p = t.map(|i| to64(mesh.positions[i as usize]));
                let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
                let l = norm(n);
                if l > 0.0 {
                    [n[0] / l, n[1] / l, n[2] / l]
                } else {
                    [0.0; 3]
                }
            })
            .collect();
        Side { mesh, bvh, normals }
    }
}

fn to64(p: [f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// Area-uniform samples (a fixed-seed stream) followed by the vertices used by a triangle.
fn sample_surface(mesh: &MeshView, count: usize, seed: u64) -> Vec<Sample> {
    let mut cdf = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for t in mesh.triangles {
        let p = t.map(|i| to64(mesh.positions[i as usize]));
        total += 0.5 * norm(cross(sub(p[1], p[0]), sub(p[2], p[0])));
        cdf.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(count + mesh.positions.len());
    if total > 0.0 {
        for _ in 0..count {
            let r = rng.random::<f64>() * total;
            let f = cdf.partition_point(|&c| c <= r).min(cdf.len() - 1);
            let (r1, r2): (f64, f64) = (rng.random(), rng.random());
            let s = r1.sqrt();
            let bary = [1.0 - s, s * (1.0 - r2), s * r2];
            let t = mesh.triangles[f];
            let p = t.map(|i| to64(mesh.positions[i as usize]));
            let x = std::array::from_fn(|k| bary[0] * p[0][k] + bary[1] * p[1][k] + bary[2] * p[2][k]);
            out.push(Sample { p: x, face: f as u32, bary });
        }
    }
    let mut seen = vec![false; mesh.positions.len()];
    for (f, t) in mesh.triangles.iter().enumerate() {
        for (k, &i) in t.iter().enumerate() {
            if !std::mem::replace(&mut seen[i as usize], true) {
                let mut bary = [0.0; 3];
                bary[k] = 1.0;
                out.push(Sample { p: to64(mesh.positions[i as usize]), face: f as u32, bary });
            }
        }
    }
    out
}

fn interpolate<const N: usize>(values: &[[f32; N]], t: [u32; 3], bary: [f64; 3]) -> [f64; N] {
    std::array::from_fn(|k| (0..3).map(|c| bary[c] * values[t[c] as usize][k] as f64).sum())
}

fn dist<const N: usize>(a: [f64; N], b: [f64; N]) -> f64 {
    a.iter().zip(b.iter()).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

#[derive(Default, Clone, Copy)]
struct OneSided {
    max: f64,
    sum: f64,
    normal: f64,
    color: f64,
    uv: f64,
    n: usize,
}

fn one_sided(from: &Side, to: &Side, samples: &[Sample]) -> OneSided {
    let colors = from.mesh.colors.zip(to.mesh.colors);
    let uvs = from.mesh.uvs.zip(to.mesh.uvs);
    // Fixed chunks summed in order: the same figures whatever the threads' work stealing (a
    // rayon fold/reduce splits where the scheduler does, and float sums follow the split).
    let per_chunk: Vec<OneSided> = samples
        .par_chunks(4096)
        .map(|chunk| {
            chunk.iter().fold(OneSided::default(), |mut acc, s| {
                let Some(Closest64 { dist_sq, triangle, bary, .. }) = to.bvh.closest_f64(s.p) else { return acc };
                let d = dist_sq.sqrt();
                acc.max = acc.max.max(d);
                acc.sum += d;
                let (n0, n1) = (from.normals[s.face as usize], to.normals[triangle as usize]);
                acc.normal += (n0[0] * n1[0] + n0[1] * n1[1] + n0[2] * n1[2]).abs();
                let (tf, tt) = (from.mesh.triangles[s.face as usize], to.mesh.triangles[triangle as usize]);
                if let Some((cf, ct)) = colors {
                    acc.color += dist(interpolate(cf, tf, s.bary), interpolate(ct, tt, bary));
                }
                if let Some((uf, ut)) = uvs {
                    acc.uv += dist(interpolate(uf, tf, s.bary), interpolate(ut, tt, bary));
                }
                acc.n += 1;
                acc
            })
        })
        .collect();
    per_chunk.into_iter().fold(OneSided::default(), |a, b| OneSided {
        max: a.max.max(b.max),
        sum: a.sum + b.sum,
        normal: a.normal + b.normal,
        color: a.color + b.color,
        uv: a.uv + b.uv,
        n: a.n + b.n,
    })
}

/// Compares `b` (typically the decimated mesh) with `a` (the reference).
pub fn mesh_metrics(a: &MeshView, b: &MeshView, settings: &MetricsSettings) -> Result<MeshMetrics, MetricsError> {
    let check = crate::simplify::validate;
    let s = crate::Settings::new(crate::Target::Ratio(1.0));
    check(a, &s).map_err(|source| MetricsError::Invalid { which: "a", source })?;
    check(b, &s).map_err(|source| MetricsError::Invalid { which: "b", source })?;
    let (sa, sb) = (Side::new(a), Side::new(b));
    if sa.bvh.triangle_count() == 0 {
        return Err(MetricsError::Empty { which: "a" });
    }
    if sb.bvh.triangle_count() == 0 {
        return Err(MetricsError::Empty { which: "b" });
    }
    let samples_a = sample_surface(a, settings.samples, settings.seed);
    let samples_b = sample_surface(b, settings.samples, settings.seed.wrapping_add(1));
    let ab = one_sided(&sa, &sb, &samples_a);
    let ba = one_sided(&sb, &sa, &samples_b);
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in a.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    let diagonal = norm(sub(hi, lo)).max(f64::MIN_POSITIVE);
    let extent = lo.iter().chain(&hi).fold(0.0f64, |m, x| m.max(x.abs()));
    let n = (ab.n + ba.n).max(1) as f64;
    let mean = |x: &OneSided| if x.n > 0 { x.sum / x.n as f64 } else { 0.0 };
    let (cab, cba) = (mean(&ab) / diagonal, mean(&ba) / diagonal);
    Ok(MeshMetrics {
        hausdorff: ab.max.max(ba.max) / diagonal,
        chamfer: 0.5 * (cab + cba),
        hausdorff_ab: ab.max / diagonal,
        hausdorff_ba: ba.max / diagonal,
        chamfer_ab: cab,
        chamfer_ba: cba,
        normal_consistency: (ab.normal + ba.normal) / n,
        color_error: (a.colors.is_some() && b.colors.is_some()).then(|| (ab.color + ba.color) / n),
        uv_error: (a.uvs.is_some() && b.uvs.is_some()).then(|| (ab.uv + ba.uv) / n),
        diagonal,
        resolution: f32::EPSILON as f64 * extent / diagonal,
        points_ab: ab.n,
        points_ba: ba.n,
    })
}

/// Total length of the open-border edges and of the sharp edges (dihedral angle above
/// `sharp_deg`), and the count of each: the feature-preservation measures of the benchmark.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FeatureLengths {
    pub boundary_length: f64,
    pub boundary_edges: usize,
    pub sharp_length: f64,
    pub sharp_edges: usize,
}

pub fn feature_lengths(mesh: &MeshView, sharp_deg: f64) -> FeatureLengths {
    use std::collections::HashMap;
    // Welded by position so that UV seams do not count as borders.
    let mut ids: HashMap<[u32; 3], u32> = HashMap::with_capacity(mesh.positions.len());
    let weld: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let n = ids.len() as u32;
            *ids.entry(p.map(|x| (x + 0.0).to_bits())).or_insert(n)
        })
        .collect();
    let mut edges: HashMap<(u32, u32), (u32, [u32; 2])> = HashMap::with_capacity(mesh.triangles.len() * 2);
    for (f, t) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (weld[t[k] as usize], weld[t[(k + 1) % 3] as usize]);
            if a == b {
                continue;
            }
            let e = edges.entry((a.min(b), a.max(b))).or_insert((0, [0; 2]));
            if e.0 < 2 {
                e.1[e.0 as usize] = f as u32;
            }
            e.0 += 1;
        }
    }
    let normal = |f: u32| {
        let t = mesh.triangles[f as usize];
        let p = t.map(|i| to64(mesh.positions[i as usize]));
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let l = norm(n);
        if l > 0.0 {
            [n[0] / l, n[1] / l, n[2] / l]
        } else {
            [0.0; 3]
        }
    };
    let mut pos = vec![[0.0f64; 3]; ids.len()];
    for (i, p) in mesh.positions.iter().enumerate() {
        pos[weld[i] as usize] = to64(*p);
    }
    let cos_sharp = sharp_deg.to_radians().cos();
    let mut out = FeatureLengths::default();
    for (&(a, b), &(count, f)) in &edges {
        let len = norm(sub(pos[a as usize], pos[b as usize]));
        if count == 1 {
            out.boundary_length += len;
            out.boundary_edges += 1;
        } else if count == 2 {
            let (n0, n1) = (normal(f[0]), normal(f[1]));
            if n0[0] * n1[0] + n0[1] * n1[1] + n0[2] * n1[2] < cos_sharp {
                out.sharp_length += len;
                out.sharp_edges += 1;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, z: impl Fn(f32, f32) -> f32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        let mut t = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f32 / n as f32, j as f32 / n as f32);
                p.push([x, y, z(x, y)]);
            }
        }
        let row = n as u32 + 1;
        for j in 0..n as u32 {
            for i in 0..n as u32 {
                let a = j * row + i;
                t.push([a, a + 1, a + row + 1]);
                t.push([a, a + row + 1, a + row]);
            }
        }
        (p, t)
    }

    #[test]
    fn identical_meshes_have_zero_distance() {
        let (p, t) = grid(8, |_, _| 0.0);
        let m = MeshView::new(&p, &t);
        let r = mesh_metrics(&m, &m, &MetricsSettings { samples: 2000, seed: 1 }).expect("metrics");
        assert!(r.hausdorff < 1e-6 && r.chamfer < 1e-7);
        assert!((r.normal_consistency - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_same_seed_gives_the_same_bits_on_any_number_of_threads() {
        let (p, t) = grid(24, |x, y| (6.0 * x).sin() * (5.0 * y).cos() * 0.1);
        let (q, u) = grid(7, |x, y| (6.0 * x).sin() * (5.0 * y).cos() * 0.1);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
            pool.install(|| {
                let (a, b) = (MeshView::new(&p, &t), MeshView::new(&q, &u));
                mesh_metrics(&a, &b, &MetricsSettings { samples: 50_000, seed: 5 }).expect("metrics")
            })
        };
        let one = run(1);
        for threads in [2, 3, 4] {
            let r = run(threads);
            assert_eq!(r.chamfer.to_bits(), one.chamfer.to_bits(), "{threads} threads");
            assert_eq!(r.hausdorff.to_bits(), one.hausdorff.to_bits());
            assert_eq!(r.normal_consistency.to_bits(), one.normal_consistency.to_bits());
        }
    }

    /// A 1000 × 1 strip 1000 units from the origin, as a fine grid and as two long slivers:
    /// the same surface. Returns (grid, slivers) with the slivers' far corner raised by `lift`.
    fn far_strip(lift: f32) -> ((Vec<[f32; 3]>, Vec<[u32; 3]>), (Vec<[f32; 3]>, Vec<[u32; 3]>)) {
        let (mut p, t) = grid(40, |_, _| 0.0);
        for q in &mut p {
            *q = [1000.0 + 1000.0 * q[0], 1000.0 + q[1], 0.0];
        }
        let corners = vec![[1000.0, 1000.0, 0.0], [2000.0, 1000.0, 0.0], [2000.0, 1001.0, lift], [1000.0, 1001.0, 0.0]];
        ((p, t), (corners, vec![[0, 1, 2], [0, 2, 3]]))
    }

    #[test]
    fn the_same_surface_far_from_the_origin_measures_zero_and_a_lift_is_seen() {
        let ((p, t), (q, u)) = far_strip(0.0);
        let (a, b) = (MeshView::new(&p, &t), MeshView::new(&q, &u));
        let settings = MetricsSettings { samples: 20_000, seed: 3 };
        let r = mesh_metrics(&a, &b, &settings).expect("metrics");
        assert!(r.resolution > 1e-7 && r.resolution < 3e-7, "{}", r.resolution);
        assert!(r.hausdorff <= r.resolution && r.chamfer <= r.resolution, "{r:?}");
        // The f32 query on the same samples is far off: the reason the metric asks in f64.
        let bvh = TriangleBvh::new(&q, &u);
        let f32_worst = sample_surface(&a, 20_000, 3)
            .iter()
            .map(|s| bvh.closest(s.p.map(|x| x as f32)).expect("closest").dist_sq.sqrt() as f64)
            .fold(0.0, f64::max);
        assert!(f32_worst / r.diagonal > 10.0 * r.resolution, "f32 worst {f32_worst}");
        // A real difference, 0.01 units at one corner (7 × 10⁻⁶ of the diagonal), is measured.
        let ((p, t), (q, u)) = far_strip(0.01);
        let r = mesh_metrics(&MeshView::new(&p, &t), &MeshView::new(&q, &u), &settings).expect("metrics");
        let h = 0.01 / r.diagonal;
        assert!((r.hausdorff - h).abs() < 0.05 * h, "{} vs {h}", r.hausdorff);
        assert!(r.chamfer > 10.0 * r.resolution, "{r:?}");
    }

    #[test]
    fn offset_plane_is_at_its_offset() {
        let (p, t) = grid(8, |_, _| 0.0);
        let (q, u) = grid(3, |_, _| 0.1);
        let r =
            mesh_metrics(&MeshView::new(&p, &t), &MeshView::new(&q, &u), &MetricsSettings { samples: 5000, seed: 2 })
                .expect("metrics");
        let d = 0.1 / 2f64.sqrt();
        assert!((r.hausdorff - d).abs() < 1e-6, "{}", r.hausdorff);
        assert!((r.chamfer - d).abs() < 1e-6, "{}", r.chamfer);
    }

    #[test]
    fn open_grid_has_its_perimeter_as_boundary() {
        let (p, t) = grid(4, |_, _| 0.0);
        let f = feature_lengths(&MeshView::new(&p, &t), 30.0);
        assert!((f.boundary_length - 4.0).abs() < 1e-6);
        assert_eq!(f.boundary_edges, 16);
        assert_eq!(f.sharp_edges, 0);
    }
}
