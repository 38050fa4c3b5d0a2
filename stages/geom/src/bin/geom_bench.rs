//! Benchmarks of the speed claims of `geom`, printed with their settings:
//! PLY load of a 1M-vertex binary file, triangle-BVH exact distance queries per core,
//! occupancy voxelisation and lookups. Run by `make bench-geom` (or
//! `cargo run --profile fast -p mogras-geom --bin geom-bench`).

use geom::ply::{read_ply_bytes, write_ply_bytes_with, PlyLayout};
use geom::shapes::{grid, uv_sphere};
use geom::spatial::{occupancy, OccupancySettings, SdfGrid, SignedDistance, TriangleBvh};
use geom::Mesh;
use std::hint::black_box;
use std::time::Instant;

/// A deterministic generator, so every run times the same queries.
struct SplitMix(u64);
impl SplitMix {
    fn next_f32(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }
    fn point_in(&mut self, lo: [f32; 3], hi: [f32; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| lo[k] + (hi[k] - lo[k]) * self.next_f32())
    }
}

/// A closed sphere with a bumpy radius, so that the tree sees a curved non-trivial surface.
fn bumpy_sphere(radius: f32, triangles: usize) -> Mesh {
    // 2 * s * (r - 1) triangles with s = 2 r.
    let rings = ((triangles as f32 / 4.0).sqrt().round() as usize).max(3);
    let mut m = uv_sphere(radius, rings, 2 * rings);
    for p in &mut m.positions {
        let [x, y, z] = *p;
        let bump = 1.0 + 0.05 * (7.0 * x).sin() * (5.0 * y).cos() + 0.03 * (11.0 * z).sin();
        *p = [x * bump, y * bump, z * bump];
    }
    m
}

/// CPU time of the calling thread, so that per-core figures do not count the time the
/// thread waited for a core on a shared machine.
fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec for the duration of the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn bench_ply() {
    let side = 1000;
    let mut m = grid(10.0, 10.0, 0.0, side, side);
    m.uvs = None;
    m.colors = Some((0..m.positions.len()).map(|i| [(i % 251) as u8, (i % 13) as u8, 7, 255]).collect());
    let bytes = write_ply_bytes_with(&m, PlyLayout::ScanNetMesh).expect("valid mesh");
    let path = std::env::temp_dir().join(format!("geom-bench-{}.ply", std::process::id()));
    std::fs::write(&path, &bytes).expect("temp dir is writable");
    let mut from_memory = Vec::new();
    let mut from_file = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let back = read_ply_bytes(&bytes, "bench.ply").expect("own output reads back");
        from_memory.push(t.elapsed().as_secs_f64());
        black_box(back);
        let t = Instant::now();
        let back = geom::ply::read_ply(&path).expect("own output reads back");
        from_file.push(t.elapsed().as_secs_f64());
        black_box(back);
    }
    let _ = std::fs::remove_file(&path);
    println!(
        "ply_read: {} vertices, {} triangles, binary_little_endian ScanNet layout (float x,y,z; uchar rgba; list uchar int), {:.1} MB; median of 5: {:.3} s from memory, {:.3} s from file (limit 0.5 s)",
        m.vertex_count(),
        m.triangle_count(),
        bytes.len() as f64 / 1e6,
        median(from_memory),
        median(from_file)
    );
}

fn bench_distance() {
    let m = bumpy_sphere(1.0, 100_000);
    let t = Instant::now();
    let bvh = TriangleBvh::new(&m.positions, &m.triangles);
    let build = t.elapsed().as_secs_f64();
    let (lo, hi) = m.bounds().expect("non-empty");
    let pad = |lo: [f32; 3], hi: [f32; 3], f: f32| {
        let d = [0, 1, 2].map(|k| (hi[k] - lo[k]) * f);
        ([0, 1, 2].map(|k| lo[k] - d[k]), [0, 1, 2].map(|k| hi[k] + d[k]))
    };
    let (qlo, qhi) = pad(lo, hi, 0.1);
    let mut rng = SplitMix(42);
    let n = 400_000;
    let uniform: Vec<[f32; 3]> = (0..n).map(|_| rng.point_in(qlo, qhi)).collect();
    // Points within ±2 cm of the surface, the Hausdorff/Chamfer and contact workload, once
    // in surface order (as a sampler walking the triangles produces them) and once shuffled.
    let near: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let v = m.positions[(i * m.positions.len()) / n];
            let s = 1.0 + 0.02 * (2.0 * rng.next_f32() - 1.0);
            [v[0] * s + 0.01 * rng.next_f32(), v[1] * s, v[2] * s]
        })
        .collect();
    let near_shuffled: Vec<[f32; 3]> = (0..n).map(|i| near[(i * 7919) % n]).collect();
    for (name, queries) in [
        ("uniform in bbox+10%, random order", &uniform),
        ("within 2 cm of the surface, surface order", &near),
        ("within 2 cm of the surface, random order", &near_shuffled),
    ] {
        let t = Instant::now();
        let cpu = thread_cpu_seconds();
        let mut acc = 0.0f32;
        for &q in queries.iter() {
            acc += bvh.closest(q).map_or(0.0, |c| c.dist_sq);
        }
        let s = t.elapsed().as_secs_f64();
        let cpu = thread_cpu_seconds() - cpu;
        black_box(acc);
        println!(
            "bvh_closest: {} triangles (bumpy sphere r=1 m), build {:.3} s, {} queries {name}, 1 thread: {:.2} M queries/s per CPU-second ({:.2} M/s wall) (target >= 1 M/s)",
            m.triangle_count(),
            build,
            queries.len(),
            queries.len() as f64 / cpu / 1e6,
            queries.len() as f64 / s / 1e6
        );
    }
    let t = Instant::now();
    let sdf = SignedDistance::new(&m.positions, &m.triangles);
    let sdf_build = t.elapsed().as_secs_f64();
    let cpu = thread_cpu_seconds();
    let mut acc = 0.0f32;
    for &q in near.iter() {
        acc += sdf.distance(q);
    }
    let cpu = thread_cpu_seconds() - cpu;
    black_box(acc);
    println!(
        "signed_distance: pseudo-normals, {} triangles, build {:.3} s, {} queries within 2 cm of the surface, surface order, 1 thread: {:.2} M queries/s per CPU-second",
        m.triangle_count(),
        sdf_build,
        near.len(),
        near.len() as f64 / cpu / 1e6
    );
    let t = Instant::now();
    let g = SdfGrid::new(&sdf, qlo, qhi, 0.02);
    let grid_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut acc = 0.0f32;
    for _ in 0..5 {
        for &q in uniform.iter() {
            acc += g.sample(q);
        }
    }
    let s = t.elapsed().as_secs_f64();
    black_box(acc);
    println!(
        "sdf_grid: {:?} nodes at 2 cm, build {:.2} s on {} threads, trilinear lookups 1 thread: {:.1} M/s",
        g.dims,
        grid_build,
        rayon::current_num_threads(),
        5.0 * uniform.len() as f64 / s / 1e6
    );
}

fn bench_occupancy() {
    let m = bumpy_sphere(1.5, 200_000);
    let (lo, hi) = m.bounds().expect("non-empty");
    let settings = OccupancySettings { min: lo, max: hi, voxel: 0.02, fill_below: true };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a thread pool");
    let t = Instant::now();
    let g1 = pool.install(|| occupancy(&m.positions, &m.triangles, &settings));
    let one = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let g = occupancy(&m.positions, &m.triangles, &settings);
    let all = t.elapsed().as_secs_f64();
    assert_eq!(g, g1, "the parallel and the serial grid agree");
    println!(
        "occupancy: {} triangles (bumpy sphere r=1.5 m), voxel 2 cm, fill_below, grid {:?} ({} voxels, {} occupied): {:.3} s on 1 thread, {:.3} s on {} threads",
        m.triangle_count(),
        g.dims,
        g.dims.iter().product::<usize>(),
        g.count(),
        one,
        all,
        rayon::current_num_threads()
    );
    // Lookups on the 100k-triangle mesh the issue names.
    let m = bumpy_sphere(1.0, 100_000);
    let (lo, hi) = m.bounds().expect("non-empty");
    let g =
        occupancy(&m.positions, &m.triangles, &OccupancySettings { min: lo, max: hi, voxel: 0.02, fill_below: false });
    let mut rng = SplitMix(7);
    let queries: Vec<[f32; 3]> = (0..1_000_000).map(|_| rng.point_in(lo, hi)).collect();
    let t = Instant::now();
    let mut hits = 0usize;
    for _ in 0..10 {
        for &q in &queries {
            hits += g.is_occupied(q) as usize;
        }
    }
    let s = t.elapsed().as_secs_f64();
    black_box(hits);
    println!(
        "occupancy_lookup: {} triangles, voxel 2 cm, grid {:?}, 10 M random points in the box, 1 thread: {:.1} M lookups/s (target >= 5 M/s)",
        m.triangle_count(),
        g.dims,
        10.0 * queries.len() as f64 / s / 1e6
    );
}

/// The same queries on the Stanford bunny from the public test meshes, when present.
fn bench_public_mesh() {
    let dir = match std::env::var_os("MOGRAS_SHARED_MESHES") {
        Some(p) => std::path::PathBuf::from(p),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/meshes"),
    };
    let path = dir.join("stanford-bunny.obj");
    let m = match geom::obj::read_obj(&path) {
        Ok(m) => m,
        Err(e) => {
            println!("bvh_closest on the bunny: skipped ({e})");
            return;
        }
    };
    let bvh = TriangleBvh::new(&m.positions, &m.triangles);
    let (lo, hi) = m.bounds().expect("non-empty");
    let diag = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt();
    let mut rng = SplitMix(11);
    let n = 300_000;
    // Vertices in file order, jittered by up to 1 % of the diagonal.
    let near: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let v = m.positions[(i * m.positions.len()) / n];
            [0, 1, 2].map(|k| v[k] + 0.01 * diag * (2.0 * rng.next_f32() - 1.0))
        })
        .collect();
    let uniform: Vec<[f32; 3]> = (0..n).map(|_| rng.point_in(lo, hi)).collect();
    for (name, queries) in
        [("within 1 % of the diagonal of a vertex, file order", &near), ("uniform in the bbox", &uniform)]
    {
        let cpu = thread_cpu_seconds();
        let mut acc = 0.0f32;
        for &q in queries.iter() {
            acc += bvh.closest(q).map_or(0.0, |c| c.dist_sq);
        }
        let cpu = thread_cpu_seconds() - cpu;
        black_box(acc);
        println!(
            "bvh_closest: stanford-bunny.obj ({} triangles), {} queries {name}, 1 thread: {:.2} M queries/s per CPU-second",
            m.triangle_count(),
            queries.len(),
            queries.len() as f64 / cpu / 1e6
        );
    }
}

fn main() {
    println!("geom-bench: {} rayon threads available", rayon::current_num_threads());
    bench_ply();
    bench_distance();
    bench_public_mesh();
    bench_occupancy();
}
