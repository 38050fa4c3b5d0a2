//! Forward-pass speed: `cargo run --profile fast -p mogras-body --example bench_body [V] [FRAMES] [REPEATS]`.
//! Runs on a one-thread rayon pool (the one-core figure) and on the default pool.
#[path = "../tests/support/random_model.rs"]
mod random_model;
use body::BodyModel;
use random_model::{random_model_arrays, random_poses, RandomModelOptions};
use std::time::Instant;

fn time_batch(m: &BodyModel, frames: usize, repeats: usize, threads: usize) -> (f64, f64) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("thread pool");
    let shaped = m.shape(&[0.5, -0.3, 0.2], &[]).expect("valid betas");
    let (poses, transl) = random_poses(frames, 0.6, 1);
    let mut times = Vec::with_capacity(repeats);
    // Output buffers are reused across batches, as a pipeline does; their first-touch page
    // faults would otherwise be timed too.
    let mut vertices = vec![0.0; frames * m.num_vertices() * 3];
    let mut joints = vec![0.0; frames * m.num_joints() * 3];
    pool.install(|| {
        m.forward_batch_into(&shaped, poses.view(), transl.view(), &mut vertices, &mut joints).expect("warm-up");
        for _ in 0..repeats {
            let t = Instant::now();
            m.forward_batch_into(&shaped, poses.view(), transl.view(), &mut vertices, &mut joints).expect("forward");
            times.push(t.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(&vertices);
        }
    });
    times.sort_by(|a, b| a.total_cmp(b));
    (times[times.len() / 2], times[0])
}

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let nv = args.first().copied().unwrap_or(10_000);
    let frames = args.get(1).copied().unwrap_or(100);
    let repeats = args.get(2).copied().unwrap_or(20);
    let threads = rayon::current_num_threads();
    println!("bench_body: V = {nv}, J = 55, frames = {frames}, repeats = {repeats}, float64, skinning joints per vertex <= 3");
    for dense in [false, true] {
        let m = BodyModel::from_arrays(random_model_arrays(&RandomModelOptions { num_vertices: nv, dense_posedirs: dense, seed: 2 })).expect("model");
        let what = if dense { "dense posedirs (official layout, every vertex x 486 features)" } else { "local posedirs (each vertex corrected by its own joint)" };
        println!("  {what}: density {:.3}, {} layout", m.pose_dirs_density(), if m.pose_dirs_are_sparse() { "sparse" } else { "dense" });
        let (med, min) = time_batch(&m, frames, repeats, 1);
        println!("    1 thread : median {med:.2} ms, min {min:.2} ms per {frames} frames ({:.3} ms/frame)", med / frames as f64);
        if threads > 1 {
            let (med, min) = time_batch(&m, frames, repeats, threads);
            println!("    {threads} threads: median {med:.2} ms, min {min:.2} ms per {frames} frames");
        }
    }
}
