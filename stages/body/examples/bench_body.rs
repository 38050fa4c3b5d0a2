//! Forward-pass speed: `cargo run --profile fast -p mogras-body --example bench_body [V] [FRAMES] [REPEATS] [MODEL.npz]`.
//! Random models of V vertices in the sparse (local correctives) and dense (official) layouts,
//! and the model file when one is given (e.g. the synthetic or the official SMPLX_NEUTRAL.npz).
//! Runs on a one-thread rayon pool (the one-core figure) and on the default pool.
#[path = "../tests/support/random_model.rs"]
mod random_model;
use body::BodyModel;
use random_model::{random_model_arrays, random_poses, RandomModelOptions};
use std::time::Instant;

/// Process CPU time in ms: on a shared machine the wall time also counts waiting for a core.
fn cpu_ms() -> f64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given and nothing else.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

fn time_batch(m: &BodyModel, frames: usize, repeats: usize, pool: &rayon::ThreadPool) -> (f64, f64, f64) {
    let shaped = m.shape(&[0.5, -0.3, 0.2], &[]).expect("valid betas");
    let (poses, transl) = random_poses(frames, 0.6, 1);
    let mut times = Vec::with_capacity(repeats);
    let mut cpu = Vec::with_capacity(repeats);
    // Output buffers are reused across batches, as a pipeline does; their first-touch page
    // faults would otherwise be timed too.
    let mut vertices = vec![0.0; frames * m.num_vertices() * 3];
    let mut joints = vec![0.0; frames * m.num_joints() * 3];
    pool.install(|| {
        m.forward_batch_into(&shaped, poses.view(), transl.view(), &mut vertices, &mut joints).expect("warm-up");
        for _ in 0..repeats {
            let t = Instant::now();
            let c = cpu_ms();
            m.forward_batch_into(&shaped, poses.view(), transl.view(), &mut vertices, &mut joints).expect("forward");
            cpu.push(cpu_ms() - c);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(&vertices);
        }
    });
    times.sort_by(|a, b| a.total_cmp(b));
    cpu.sort_by(|a, b| a.total_cmp(b));
    (times[times.len() / 2], times[0], cpu[cpu.len() / 2])
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let model_file = std::env::args().skip(1).find(|a| a.ends_with(".npz"));
    let nv = args.first().copied().unwrap_or(10_000);
    let frames = args.get(1).copied().unwrap_or(100);
    let repeats = args.get(2).copied().unwrap_or(20);
    let threads = rayon::current_num_threads();
    // With one thread the work runs on this thread, so the process CPU time is its time.
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).use_current_thread().build().expect("one-thread pool");
    let all = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    println!("bench_body: V = {nv}, {} cores available", std::thread::available_parallelism().map_or(1, |n| n.get()));
    println!("  settings: V = {nv}, J = 55, frames = {frames}, repeats = {repeats}, float64, skinning joints per vertex <= 3");
    let mut models: Vec<(String, BodyModel)> = [false, true]
        .iter()
        .map(|&dense| {
            let m = BodyModel::from_arrays(random_model_arrays(&RandomModelOptions {
                num_vertices: nv,
                dense_posedirs: dense,
                seed: 2,
            }))
            .expect("model");
            let what = if dense {
                "dense posedirs (official layout, every vertex x 486 features)"
            } else {
                "local posedirs (each vertex corrected by its own joint)"
            };
            (what.to_string(), m)
        })
        .collect();
    if let Some(path) = &model_file {
        let m = BodyModel::load(std::path::Path::new(path)).expect("model file");
        let w = m.weights();
        let nnz = w.iter().filter(|&&x| x != 0.0).count() as f64 / m.num_vertices() as f64;
        models.push((format!("{path}: V = {}, {nnz:.2} skinning joints per vertex", m.num_vertices()), m));
    }
    for (what, m) in &models {
        // the solver's use: Jacobians of a subsample of vertices (FLEX uses ~625) per iteration
        let shaped = m.shape(&[0.5, -0.3, 0.2], &[]).expect("valid betas");
        let (poses, transl) = random_poses(1, 0.6, 3);
        let pose = poses.row(0).to_vec();
        let ids: Vec<usize> = (0..m.num_vertices()).step_by((m.num_vertices() / 625).max(1)).take(625).collect();
        let mut t = Vec::new();
        one.install(|| {
            for _ in 0..repeats {
                let c = cpu_ms();
                std::hint::black_box(m.vertex_jacobian(&shaped, &pose, [0.0; 3], &ids).expect("jacobian"));
                std::hint::black_box(m.joint_jacobian(&shaped, &pose, [transl[[0, 0]], 0.0, 0.0]).expect("jacobian"));
                t.push(cpu_ms() - c);
            }
        });
        t.sort_by(|a, b| a.total_cmp(b));
        println!(
            "  {what}: vertex Jacobian of {} vertices + joint Jacobian (168 columns): CPU median {:.2} ms",
            ids.len(),
            t[t.len() / 2]
        );
    }
    for (what, m) in models {
        println!(
            "  {what}: density {:.3}, {} layout",
            m.pose_dirs_density(),
            if m.pose_dirs_are_sparse() { "sparse" } else { "dense" }
        );
        let (med, min, cpu) = time_batch(&m, frames, repeats, &one);
        println!("    1 thread : wall median {med:.2} ms, min {min:.2} ms, CPU median {cpu:.2} ms per {frames} frames ({:.3} ms/frame)", cpu / frames as f64);
        if threads > 1 {
            let (med, min, cpu) = time_batch(&m, frames, repeats, &all);
            println!("    {threads} threads: wall median {med:.2} ms, min {min:.2} ms, CPU (all threads) median {cpu:.2} ms per {frames} frames");
        }
    }
}
