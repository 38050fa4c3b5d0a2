// A random SMPL-X-layout model (55 joints, real kintree) of any vertex count, for tests and
// the benchmark: geometry is meaningless, but every array has the official shape and the
// sparsity of a real model (a few skinning joints per vertex).
#![allow(dead_code)]
use body::{HandArrays, ModelArrays, SMPLX_PARENTS};
use ndarray::{Array1, Array2, Array3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct RandomModelOptions {
    pub num_vertices: usize,
    /// Pose correctives on every vertex for every joint (the official model's layout) instead
    /// of only the vertex's own joint.
    pub dense_posedirs: bool,
    pub seed: u64,
}

pub fn random_model_arrays(o: &RandomModelOptions) -> ModelArrays {
    let nj = SMPLX_PARENTS.len();
    let nv = o.num_vertices;
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let mut joints = vec![[0.0f64; 3]; nj];
    for j in 1..nj {
        let p = joints[SMPLX_PARENTS[j] as usize];
        joints[j] = [
            p[0] + rng.random_range(-0.15..0.15),
            p[1] + rng.random_range(-0.2..0.2),
            p[2] + rng.random_range(-0.05..0.05),
        ];
    }
    let mut v_template = Array2::zeros((nv, 3));
    let mut weights = Array2::zeros((nv, nj));
    let mut dominant = vec![0usize; nv];
    for v in 0..nv {
        let j = v % nj;
        dominant[v] = j;
        for c in 0..3 {
            v_template[[v, c]] = joints[j][c] + rng.random_range(-0.08..0.08);
        }
        let own: f64 = rng.random_range(0.5..1.0);
        weights[[v, j]] = own;
        let rest = 1.0 - own;
        match SMPLX_PARENTS[j] {
            p if p >= 0 => {
                let split: f64 = rng.random_range(0.0..1.0);
                weights[[v, p as usize]] += rest * split;
                // a child or, for leaves, the grandparent takes the remainder
                let other = (0..nj).find(|&c| SMPLX_PARENTS[c] == j as i64).unwrap_or(0);
                weights[[v, other]] += rest * (1.0 - split);
            }
            _ => weights[[v, 3]] += rest,
        }
    }
    let f = Array2::from_shape_fn((nv.saturating_sub(2), 3), |(i, c)| (i + c) as u32);
    let shapedirs = Array3::from_shape_fn((nv, 3, 20), |_| rng.random_range(-0.01..0.01));
    let nf = 9 * (nj - 1);
    let mut posedirs = Array3::zeros((nv, 3, nf));
    for v in 0..nv {
        for k in 0..nf {
            let joint = k / 9 + 1;
            if o.dense_posedirs || joint == dominant[v] {
                for c in 0..3 {
                    posedirs[[v, c, k]] = rng.random_range(-0.01..0.01);
                }
            }
        }
    }
    let mut j_regressor = Array2::zeros((nj, nv));
    for j in 0..nj {
        let members: Vec<usize> = (0..nv).filter(|v| dominant[*v] == j).take(12).collect();
        for &v in &members {
            j_regressor[[j, v]] = 1.0 / members.len() as f64;
        }
    }
    let kintree_table = Array2::from_shape_fn((2, nj), |(r, j)| {
        if r == 0 {
            if j == 0 {
                u32::MAX as i64
            } else {
                SMPLX_PARENTS[j]
            }
        } else {
            j as i64
        }
    });
    let hands = HandArrays {
        hands_componentsl: Array2::from_shape_fn((45, 45), |_| rng.random_range(-0.3..0.3)),
        hands_componentsr: Array2::from_shape_fn((45, 45), |_| rng.random_range(-0.3..0.3)),
        hands_meanl: Array1::from_shape_fn(45, |_| rng.random_range(-0.2..0.2)),
        hands_meanr: Array1::from_shape_fn(45, |_| rng.random_range(-0.2..0.2)),
    };
    ModelArrays { v_template, f, shapedirs, posedirs, j_regressor, kintree_table, weights, hands: Some(hands) }
}

/// Random full poses (N x 165) of moderate angles, and translations.
pub fn random_poses(n: usize, scale: f64, seed: u64) -> (Array2<f64>, Array2<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let poses = Array2::from_shape_fn((n, 165), |_| rng.random_range(-scale..scale));
    let transl = Array2::from_shape_fn((n, 3), |_| rng.random_range(-1.0..1.0));
    (poses, transl)
}
