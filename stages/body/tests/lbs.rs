mod support;
use body::{replace_rigidly, BodyModel, Hand, ShapedBody};
use glam::{DMat3, DVec3};
use ndarray::{Array2, Axis};
use support::random_model::{random_model_arrays, random_poses, RandomModelOptions};

fn model(nv: usize, dense: bool) -> BodyModel {
    BodyModel::from_arrays(random_model_arrays(&RandomModelOptions {
        num_vertices: nv,
        dense_posedirs: dense,
        seed: 7,
    }))
    .expect("valid model")
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn layouts_are_chosen_by_density() {
    assert!(model(300, false).pose_dirs_are_sparse());
    assert!(!model(300, true).pose_dirs_are_sparse());
}

/// The subset pass gives the full pass's vertices and joints bit for bit, with sparse and
/// dense correctives, and refuses a vertex out of range.
#[test]
fn the_subset_pass_has_the_full_pass_bits() {
    for dense in [false, true] {
        let m = model(700, dense);
        let shaped = m.shape(&[0.3, -0.2, 0.1], &[]).unwrap();
        let (poses, transl) = random_poses(3, 0.6, 12);
        for (pose, t) in poses.outer_iter().zip(transl.outer_iter()) {
            let pose: Vec<f64> = pose.to_vec();
            let t = [t[0], t[1], t[2]];
            let (all, joints) = m.forward(&shaped, &pose, t).unwrap();
            let pick: Vec<usize> = (0..m.num_vertices()).rev().step_by(7).collect();
            let (some, sub_joints) = m.forward_subset(&shaped, &pose, t, &pick).unwrap();
            for (p, &v) in some.iter().zip(&pick) {
                let bits = |x: f64| x.to_bits();
                assert_eq!(
                    [p.x, p.y, p.z].map(bits),
                    [all[3 * v], all[3 * v + 1], all[3 * v + 2]].map(bits),
                    "dense {dense}, vertex {v}"
                );
            }
            assert!(joints
                .iter()
                .zip(&sub_joints)
                .all(|(a, b)| a.to_array().map(f64::to_bits) == b.to_array().map(f64::to_bits)));
            assert_eq!(m.forward_vertices(&shaped, &pose, t, &pick).unwrap(), some);
        }
        assert!(m.forward_subset(&shaped, &[0.0; 165], [0.0; 3], &[m.num_vertices()]).is_err());
    }
}

/// With sparse correctives the subset pass also has the batch's bits; with dense ones the
/// batch's matrix product sums in another order, so only closeness holds. The batch subset
/// pass (which the stages that pose a clip's subsample use) has the batch's bits with both.
#[test]
fn the_subset_pass_has_the_batch_bits_with_sparse_correctives() {
    for dense in [false, true] {
        let m = model(600, dense);
        let shaped = m.shape(&[-0.4, 0.2], &[]).unwrap();
        let (poses, transl) = random_poses(4, 0.5, 31);
        let batch = m.forward_batch(&shaped, poses.view(), transl.view()).unwrap();
        let pick: Vec<usize> = (0..m.num_vertices()).step_by(5).collect();
        for f in 0..4 {
            let pose: Vec<f64> = poses.row(f).to_vec();
            let t = [transl[[f, 0]], transl[[f, 1]], transl[[f, 2]]];
            let (some, joints) = m.forward_subset(&shaped, &pose, t, &pick).unwrap();
            for (p, &v) in some.iter().zip(&pick) {
                let b = [batch.vertices[[f, v, 0]], batch.vertices[[f, v, 1]], batch.vertices[[f, v, 2]]];
                if dense {
                    assert!((*p - DVec3::from(b)).length() < 1e-12, "frame {f}, vertex {v}");
                } else {
                    assert_eq!(p.to_array().map(f64::to_bits), b.map(f64::to_bits), "frame {f}, vertex {v}");
                }
            }
            for (j, q) in joints.iter().enumerate() {
                let b = [batch.joints[[f, j, 0]], batch.joints[[f, j, 1]], batch.joints[[f, j, 2]]];
                assert_eq!(q.to_array().map(f64::to_bits), b.map(f64::to_bits), "frame {f}, joint {j}");
            }
        }
        let subset = m.forward_batch_subset(&shaped, poses.view(), transl.view(), &pick).unwrap();
        assert_eq!(subset.len(), 4);
        for (f, (verts, joints)) in subset.iter().enumerate() {
            for (p, &v) in verts.iter().zip(&pick) {
                let b = [batch.vertices[[f, v, 0]], batch.vertices[[f, v, 1]], batch.vertices[[f, v, 2]]];
                assert_eq!(p.to_array().map(f64::to_bits), b.map(f64::to_bits), "dense {dense}, frame {f}, vertex {v}");
            }
            for (j, q) in joints.iter().enumerate() {
                let b = [batch.joints[[f, j, 0]], batch.joints[[f, j, 1]], batch.joints[[f, j, 2]]];
                assert_eq!(q.to_array().map(f64::to_bits), b.map(f64::to_bits), "dense {dense}, frame {f}, joint {j}");
            }
        }
        let mut bad = transl.clone();
        bad[[1, 2]] = f64::NAN;
        assert!(m.forward_batch_subset(&shaped, poses.view(), bad.view(), &pick).is_err());
        assert!(m.forward_batch_subset(&shaped, poses.view(), transl.view(), &[m.num_vertices()]).is_err());
    }
}

#[test]
fn zero_pose_and_betas_give_the_template() {
    for dense in [false, true] {
        let m = model(500, dense);
        let shaped = m.shape(&[0.0; 16], &[]).unwrap();
        let (v, _) = m.forward(&shaped, &[0.0; 165], [0.0; 3]).unwrap();
        let template: Vec<f64> = m.v_template().iter().copied().collect();
        assert!(max_abs_diff(&v, &template) < 1e-12);
    }
}

#[test]
fn rotating_one_joint_moves_only_the_vertices_it_skins() {
    let m = model(2000, false);
    let shaped = m.shape(&[], &[]).unwrap();
    let (rest, _) = m.forward(&shaped, &[0.0; 165], [0.0; 3]).unwrap();
    for joint in [4usize, 18, 20, 26] {
        let mut pose = vec![0.0; 165];
        pose[3 * joint..3 * joint + 3].copy_from_slice(&[0.4, -0.3, 0.5]);
        let (moved, _) = m.forward(&shaped, &pose, [0.0; 3]).unwrap();
        let w = m.weights();
        let dom = m.dominant_joints();
        let mut moved_count = 0;
        for v in 0..m.num_vertices() {
            let influence: f64 =
                (0..m.num_joints()).filter(|&k| m.is_ancestor_or_self(joint, k)).map(|k| w[[v, k]]).sum();
            // the random model's correctives act on the dominant joint's vertices only
            let corrected = dom[v] == joint;
            let d = max_abs_diff(&moved[3 * v..3 * v + 3], &rest[3 * v..3 * v + 3]);
            if influence == 0.0 && !corrected {
                assert!(d == 0.0, "joint {joint}: vertex {v} has no weight below it but moved {d}");
            } else if influence > 1e-3 {
                assert!(d > 1e-6, "joint {joint}: vertex {v} (weight {influence}) did not move");
                moved_count += 1;
            }
        }
        assert!(moved_count > 0);
    }
}

#[test]
fn pelvis_pivot_replacement_equals_moving_the_posed_mesh() {
    let m = model(1500, false);
    let betas = [0.5, -1.0, 0.3, 0.0, 0.2, 0.1, -0.4, 0.7, 0.0, 0.1];
    let shaped = m.shape(&betas, &[]).unwrap();
    let (poses, transl) = random_poses(4, 0.6, 3);
    for i in 0..4 {
        let pose: Vec<f64> = poses.row(i).to_vec();
        let t0 = [transl[[i, 0]], transl[[i, 1]], transl[[i, 2]]];
        let (v, _) = m.forward(&shaped, &pose, t0).unwrap();
        let r = DMat3::from_axis_angle(DVec3::new(0.2, 0.9, -0.4).normalize(), 1.1 + i as f64);
        let t = DVec3::new(1.5, -0.3, 2.0);
        let (orient, new_transl) =
            replace_rigidly(shaped.pelvis(), DVec3::new(pose[0], pose[1], pose[2]), DVec3::from(t0), r, t);
        let mut pose2 = pose.clone();
        pose2[0..3].copy_from_slice(&orient.to_array());
        let (v2, _) = m.forward(&shaped, &pose2, new_transl.to_array()).unwrap();
        for k in 0..m.num_vertices() {
            let expect = r * DVec3::new(v[3 * k], v[3 * k + 1], v[3 * k + 2]) + t;
            let got = DVec3::new(v2[3 * k], v2[3 * k + 1], v2[3 * k + 2]);
            assert!((expect - got).length() < 1e-9, "vertex {k}: {expect} vs {got}");
        }
    }
}

#[test]
fn batch_equals_frame_by_frame() {
    for dense in [false, true] {
        let m = model(800, dense);
        let shaped = m.shape(&[0.3, 0.1], &[0.2]).unwrap();
        let (poses, transl) = random_poses(6, 0.8, 11);
        let batch = m.forward_batch(&shaped, poses.view(), transl.view()).unwrap();
        for i in 0..6 {
            let (v, j) =
                m.forward(&shaped, &poses.row(i).to_vec(), [transl[[i, 0]], transl[[i, 1]], transl[[i, 2]]]).unwrap();
            let bv: Vec<f64> = batch.vertices.index_axis(Axis(0), i).iter().copied().collect();
            assert!(max_abs_diff(&v, &bv) < 1e-10);
            let bj: Vec<f64> = batch.joints.index_axis(Axis(0), i).iter().copied().collect();
            let jv: Vec<f64> = j.iter().flat_map(|p| p.to_array()).collect();
            assert!(max_abs_diff(&jv, &bj) < 1e-12);
        }
    }
}

fn fd_check(m: &BodyModel, shaped: &ShapedBody, pose: &[f64], transl: [f64; 3], verts: &[usize]) {
    let eval = |p: &[f64], t: [f64; 3]| -> (Vec<f64>, Vec<f64>) {
        let (v, j) = m.forward(shaped, p, t).unwrap();
        let vs: Vec<f64> = verts.iter().flat_map(|&k| [v[3 * k], v[3 * k + 1], v[3 * k + 2]]).collect();
        (vs, j.iter().flat_map(|x| x.to_array()).collect())
    };
    let jj = m.joint_jacobian(shaped, pose, transl).unwrap();
    let vj = m.vertex_jacobian(shaped, pose, transl, verts).unwrap();
    let (v0, j0) = eval(pose, transl);
    assert!(max_abs_diff(&v0, &vj.points.iter().flat_map(|p| p.to_array()).collect::<Vec<_>>()) < 1e-10);
    assert!(max_abs_diff(&j0, &jj.points.iter().flat_map(|p| p.to_array()).collect::<Vec<_>>()) < 1e-10);
    let h = 1e-6;
    let ncols = pose.len() + 3;
    let mut worst: f64 = 0.0;
    for c in 0..ncols {
        let (mut pp, mut pm) = (pose.to_vec(), pose.to_vec());
        let (mut tp, mut tm) = (transl, transl);
        if c < pose.len() {
            pp[c] += h;
            pm[c] -= h;
        } else {
            tp[c - pose.len()] += h;
            tm[c - pose.len()] -= h;
        }
        let (vp, jp) = eval(&pp, tp);
        let (vm, jm) = eval(&pm, tm);
        for r in 0..vp.len() {
            let fd = (vp[r] - vm[r]) / (2.0 * h);
            worst = worst.max((fd - vj.jacobian[[r, c]]).abs());
        }
        for r in 0..jp.len() {
            let fd = (jp[r] - jm[r]) / (2.0 * h);
            worst = worst.max((fd - jj.jacobian[[r, c]]).abs());
        }
    }
    assert!(worst < 1e-6, "largest Jacobian error against central differences: {worst}");
}

#[test]
fn jacobians_match_finite_differences() {
    for dense in [false, true] {
        let m = model(600, dense);
        let shaped = m.shape(&[0.4, -0.2], &[0.1]).unwrap();
        let (poses, transl) = random_poses(2, 0.7, 5);
        let verts: Vec<usize> = (0..m.num_vertices()).step_by(37).collect();
        for i in 0..2 {
            fd_check(&m, &shaped, &poses.row(i).to_vec(), [transl[[i, 0]], transl[[i, 1]], transl[[i, 2]]], &verts);
        }
        // the zero pose is where the small-angle branches run
        fd_check(&m, &shaped, &[0.0; 165], [0.0; 3], &verts);
    }
}

#[test]
fn shape_coefficients_past_the_model_must_be_zero() {
    let m = model(300, false);
    assert_eq!(m.num_betas(), 10);
    assert!(m.shape(&[0.1; 10].iter().copied().chain([0.0; 6]).collect::<Vec<_>>(), &[]).is_ok());
    let err = m.shape(&[0.1; 11], &[]).unwrap_err().to_string();
    assert!(err.contains("betas[10]"), "{err}");
}

#[test]
fn hand_pca_adds_the_mean_unless_flat() {
    let m = model(300, false);
    let h = m.hands().unwrap().clone();
    let p = m.hand_pose_from_pca(Hand::Left, &[], false).unwrap();
    assert_eq!(p, h.hands_meanl.to_vec());
    let p = m.hand_pose_from_pca(Hand::Right, &[2.0], true).unwrap();
    let expect: Vec<f64> = h.hands_componentsr.row(0).iter().map(|x| 2.0 * x).collect();
    assert!(max_abs_diff(&p, &expect) < 1e-15);
}

#[test]
fn npz_round_trip_with_float32_arrays() {
    let a = random_model_arrays(&RandomModelOptions { num_vertices: 400, dense_posedirs: false, seed: 9 });
    let dir = std::env::temp_dir().join(format!("mogras-body-npz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.npz");
    {
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(&path).unwrap());
        w.add_array("v_template", &a.v_template.mapv(|x| x as f32)).unwrap();
        w.add_array("f", &a.f).unwrap();
        w.add_array("shapedirs", &a.shapedirs).unwrap();
        w.add_array("posedirs", &a.posedirs.mapv(|x| x as f32)).unwrap();
        w.add_array("J_regressor", &a.j_regressor).unwrap();
        w.add_array("kintree_table", &a.kintree_table.mapv(|x| x as u32)).unwrap();
        w.add_array("weights", &a.weights).unwrap();
        w.finish().unwrap();
    }
    let m = BodyModel::load(&path).unwrap();
    assert_eq!(m.num_vertices(), 400);
    assert!(m.hands().is_none());
    assert_eq!(m.parents()[0], None);
    let mem = BodyModel::from_arrays(a).unwrap();
    let pose: Vec<f64> = (0..165).map(|i| ((i * 7) % 11) as f64 * 0.05 - 0.25).collect();
    let s1 = m.shape(&[0.5], &[]).unwrap();
    let s2 = mem.shape(&[0.5], &[]).unwrap();
    let (v1, _) = m.forward(&s1, &pose, [0.1, 0.2, 0.3]).unwrap();
    let (v2, _) = mem.forward(&s2, &pose, [0.1, 0.2, 0.3]).unwrap();
    assert!(max_abs_diff(&v1, &v2) < 1e-5, "float32 storage changes results by at most rounding");
    let missing = dir.join("missing.npz");
    let err = BodyModel::load(&missing).unwrap_err().to_string();
    assert!(err.contains("missing.npz"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn malformed_arrays_are_refused_with_the_key() {
    let mut a = random_model_arrays(&RandomModelOptions { num_vertices: 100, dense_posedirs: false, seed: 1 });
    a.weights = Array2::zeros((100, 55));
    let err = BodyModel::from_arrays(a).unwrap_err().to_string();
    assert!(err.contains("weights"), "{err}");
    let mut a = random_model_arrays(&RandomModelOptions { num_vertices: 100, dense_posedirs: false, seed: 1 });
    a.kintree_table[[0, 5]] = 9;
    let err = BodyModel::from_arrays(a).unwrap_err().to_string();
    assert!(err.contains("kintree_table"), "{err}");
}

#[test]
fn official_blend_shape_split_is_300_plus_100() {
    let mut a = random_model_arrays(&RandomModelOptions { num_vertices: 120, dense_posedirs: false, seed: 4 });
    a.shapedirs = ndarray::Array3::from_shape_fn((120, 3, 400), |(v, c, k)| ((v * 3 + c + k) % 7) as f64 * 1e-3);
    let m = BodyModel::from_arrays(a.clone()).unwrap();
    assert_eq!((m.num_betas(), m.num_expression()), (300, 100));
    // expression coefficient 0 uses blend shape 300
    let s = m.shape(&[], &[1.0]).unwrap();
    let t = m.v_template();
    for v in 0..120 {
        for c in 0..3 {
            assert!((s.v_shaped[3 * v + c] - t[[v, c]] - a.shapedirs[[v, c, 300]]).abs() < 1e-12);
        }
    }
    a.shapedirs = ndarray::Array3::zeros((120, 3, 21));
    let err = BodyModel::from_arrays(a).unwrap_err().to_string();
    assert!(err.contains("shapedirs"), "{err}");
}
