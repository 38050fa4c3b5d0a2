//! The synthetic SMPL-X body model: a 1.7 m humanoid in the official file layout with the
//! real 55-joint order and kintree. The surface is a box-modelled cage (torso, neck, head,
//! arms, legs, feet with soles, hands with five three-segment fingers and an opposable thumb)
//! smoothed by two Catmull-Clark steps; skinning weights ride along and blend smoothly.
//! Rest pose as SMPL-X: T-pose, y up, facing +z, the body's left at +x.
use crate::cage::{blend, one_hot, Cage, Weights, NJ};
use body::{joint_index, HandArrays, ModelArrays, SMPLX_PARENTS};
use glam::{DMat4, DVec3, DVec4};
use ndarray::{Array1, Array2, Array3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Height of the rest model from sole to crown, metres.
pub const BODY_HEIGHT: f64 = 1.70;
/// The sole plane of the rest template (y up), as in SMPL-X where the pelvis is near the origin.
pub const FLOOR_Y: f64 = -1.2;

fn j(name: &str) -> usize {
    joint_index(name).expect("SMPL-X joint name")
}

fn side_name(side: f64, part: &str) -> String {
    format!("{}_{part}", if side > 0.0 { "left" } else { "right" })
}

/// Fingers in SMPL-X order with (z offset from the wrist, knuckle x from the wrist, segment lengths, radius).
const FINGERS: [(&str, f64, f64, [f64; 3], f64); 4] = [
    ("index", 0.027, 0.092, [0.038, 0.024, 0.020], 0.0095),
    ("middle", 0.009, 0.095, [0.043, 0.028, 0.021], 0.0098),
    ("pinky", -0.027, 0.085, [0.032, 0.019, 0.018], 0.0082),
    ("ring", -0.009, 0.092, [0.040, 0.026, 0.020], 0.0092),
];
const WRIST_X: f64 = 0.68;
const ARM_Y: f64 = 1.40;
const WRIST_Z: f64 = -0.03;

fn thumb_dir(side: f64) -> DVec3 {
    DVec3::new(0.55 * side, -0.3, 0.78).normalize()
}

/// Joint positions of the design, heights above the floor (before the final scale).
pub fn design_joints() -> Vec<DVec3> {
    let mut p = vec![DVec3::ZERO; NJ];
    p[j("pelvis")] = DVec3::new(0.0, 0.93, 0.0);
    p[j("spine1")] = DVec3::new(0.0, 1.04, -0.01);
    p[j("spine2")] = DVec3::new(0.0, 1.17, -0.01);
    p[j("spine3")] = DVec3::new(0.0, 1.30, -0.01);
    p[j("neck")] = DVec3::new(0.0, 1.49, -0.02);
    p[j("head")] = DVec3::new(0.0, 1.58, 0.0);
    p[j("jaw")] = DVec3::new(0.0, 1.56, 0.03);
    for s in [1.0, -1.0] {
        let n = |part: &str| j(&side_name(s, part));
        p[n("hip")] = DVec3::new(0.09 * s, 0.88, 0.0);
        p[n("knee")] = DVec3::new(0.095 * s, 0.49, 0.015);
        p[n("ankle")] = DVec3::new(0.10 * s, 0.085, -0.03);
        p[n("foot")] = DVec3::new(0.10 * s, 0.025, 0.10);
        p[n("collar")] = DVec3::new(0.035 * s, 1.42, -0.02);
        p[n("shoulder")] = DVec3::new(0.18 * s, ARM_Y, -0.02);
        p[n("elbow")] = DVec3::new(0.44 * s, ARM_Y, -0.03);
        p[n("wrist")] = DVec3::new(WRIST_X * s, ARM_Y, WRIST_Z);
        p[j(if s > 0.0 { "left_eye_smplhf" } else { "right_eye_smplhf" })] = DVec3::new(0.032 * s, 1.645, 0.075);
        for (name, dz, kx, len, _) in FINGERS {
            let mut q = DVec3::new((WRIST_X + kx) * s, ARM_Y, WRIST_Z + dz);
            for k in 0..3 {
                p[n(&format!("{name}{}", k + 1))] = q;
                q += DVec3::new(len[k] * s, 0.0, 0.0);
            }
        }
        let mut q = DVec3::new((WRIST_X + 0.025) * s, ARM_Y - 0.012, WRIST_Z + 0.025);
        for (k, len) in [0.038, 0.030].iter().enumerate() {
            p[n(&format!("thumb{}", k + 1))] = q;
            q += thumb_dir(s) * *len;
        }
        p[n("thumb3")] = q;
    }
    p
}

fn build_cage() -> Cage {
    let pelvis = j("pelvis");
    let mut c =
        Cage::grid_box(DVec3::new(-0.17, 0.80, -0.12), DVec3::new(0.17, 1.46, 0.12), [3, 4, 1], one_hot(pelvis));
    // torso rows: height, half width, inner column x, half depth, z centre
    let rows = [
        (0.80, 0.16, 0.03, 0.11, 0.0),
        (0.93, 0.18, 0.05, 0.12, 0.0),
        (1.10, 0.155, 0.05, 0.11, -0.005),
        (1.30, 0.18, 0.055, 0.13, -0.01),
        (1.46, 0.17, 0.06, 0.10, -0.02),
    ];
    for (i, p) in c.pos.iter_mut().enumerate() {
        let row = ((p.y - 0.80) / 0.165).round() as usize;
        let col = ((p.x + 0.17) / (0.34 / 3.0)).round() as i64;
        let (y, hw, inner, hd, zc) = rows[row];
        let x = match col {
            0 => -hw,
            1 => -inner,
            2 => inner,
            _ => hw,
        };
        let z = if p.z > 0.0 { zc + hd } else { zc - hd };
        *p = DVec3::new(x, y, z);
        let side = x.signum();
        c.weights[i] = match row {
            0 if x.abs() > 0.02 => blend(pelvis, j(&side_name(side, "hip")), 0.5),
            0 | 1 => one_hot(pelvis),
            2 => blend(j("spine1"), j("spine2"), 0.4),
            3 => blend(j("spine2"), j("spine3"), 0.5),
            _ if x.abs() > 0.1 => blend(j("spine3"), j(&side_name(side, "collar")), 0.6),
            _ => one_hot(j("spine3")),
        };
    }
    let all = |c: &Cage| (0..c.faces.len()).collect::<Vec<_>>();
    // neck and head from the top centre face
    let top: Vec<usize> = all(&c).into_iter().filter(|&f| c.normal(f).y > 0.9 && c.center(f).x.abs() < 0.02).collect();
    let neck = top[0];
    let head = j("head");
    for (y, hw, hd, z, w) in [
        (1.50, 0.05, 0.05, -0.02, blend(j("spine3"), j("neck"), 0.5)),
        (1.54, 0.075, 0.095, 0.0, blend(j("neck"), head, 0.5)),
        (1.66, 0.085, 0.105, 0.0, one_hot(head)),
        (1.745, 0.06, 0.075, -0.005, one_hot(head)),
    ] {
        c.extrude(neck, DVec3::new(0.0, y, z), DVec3::Y, DVec3::X, hw, hd, w);
        if y == 1.54 {
            // the front of the chin ring carries the jaw, so that jaw_pose opens the lower face
            for &v in &c.faces[neck].clone() {
                if c.pos[v as usize].z > 0.0 {
                    c.weights[v as usize] = one_hot(j("jaw"));
                }
            }
        }
    }
    for s in [1.0, -1.0] {
        let n = |part: &str| j(&side_name(s, part));
        // leg from the bottom face on this side
        let leg = all(&c)
            .into_iter()
            .find(|&f| c.normal(f).y < -0.9 && c.center(f).x * s > 0.02)
            .expect("torso has bottom faces on both sides");
        for (y, x, z, hw, hd, w) in [
            (0.70, 0.095, 0.0, 0.085, 0.085, one_hot(n("hip"))),
            (0.49, 0.095, 0.015, 0.062, 0.065, blend(n("hip"), n("knee"), 0.5)),
            (0.30, 0.097, -0.005, 0.055, 0.06, one_hot(n("knee"))),
            (0.10, 0.10, -0.03, 0.04, 0.045, blend(n("knee"), n("ankle"), 0.5)),
        ] {
            c.extrude(leg, DVec3::new(x * s, y, z), -DVec3::Y, DVec3::X, hw, hd, w);
        }
        let heel_sides =
            c.extrude(leg, DVec3::new(0.10 * s, 0.02, -0.035), -DVec3::Y, DVec3::X, 0.045, 0.05, one_hot(n("ankle")));
        let foot = c.facing(&heel_sides, DVec3::Z);
        for (z, y, hw, hh, w) in [
            (0.04, 0.045, 0.045, 0.03, one_hot(n("ankle"))),
            (0.10, 0.035, 0.048, 0.025, blend(n("ankle"), n("foot"), 0.5)),
            (0.17, 0.03, 0.042, 0.02, one_hot(n("foot"))),
            (0.20, 0.028, 0.032, 0.014, one_hot(n("foot"))),
        ] {
            c.extrude(foot, DVec3::new(0.10 * s, y, z), DVec3::Z, DVec3::X, hw, hh, w);
        }
        // arm from the upper side face
        let arm = all(&c)
            .into_iter()
            .find(|&f| c.normal(f).x * s > 0.9 && c.center(f).y > 1.3)
            .expect("torso has upper side faces");
        for (x, z, hw, hh, w) in [
            (0.22, -0.02, 0.06, 0.06, blend(n("collar"), n("shoulder"), 0.7)),
            (0.32, -0.025, 0.055, 0.055, one_hot(n("shoulder"))),
            (0.44, -0.03, 0.045, 0.045, blend(n("shoulder"), n("elbow"), 0.5)),
            (0.56, -0.03, 0.042, 0.04, one_hot(n("elbow"))),
            (WRIST_X, WRIST_Z, 0.035, 0.025, blend(n("elbow"), n("wrist"), 0.5)),
        ] {
            c.extrude(arm, DVec3::new(x * s, ARM_Y, z), DVec3::X * s, DVec3::Z, hw, hh, w);
        }
        let palm_sides = c.extrude(
            arm,
            DVec3::new((WRIST_X + 0.03) * s, ARM_Y, WRIST_Z),
            DVec3::X * s,
            DVec3::Z,
            0.045,
            0.02,
            one_hot(n("wrist")),
        );
        let thumb_face = c.facing(&palm_sides, DVec3::Z);
        c.extrude(
            arm,
            DVec3::new((WRIST_X + 0.085) * s, ARM_Y, WRIST_Z),
            DVec3::X * s,
            DVec3::Z,
            0.048,
            0.017,
            one_hot(n("wrist")),
        );
        // fingers: the knuckle face cut into four strips, pinky to index along +z
        let strips = c.split_strips(arm, DVec3::Z, 4);
        let order = ["pinky", "ring", "middle", "index"];
        for (strip, name) in strips.into_iter().zip(order) {
            let (_, dz, kx, len, r) = FINGERS.iter().copied().find(|f| f.0 == name).expect("finger");
            let f1 = n(&format!("{name}1"));
            let f2 = n(&format!("{name}2"));
            let f3 = n(&format!("{name}3"));
            let x0 = WRIST_X + kx;
            let z = WRIST_Z + dz;
            let x2 = x0 + len[0];
            let x3 = x2 + len[1];
            let tip = x3 + len[2];
            for (x, rr, w) in [
                (x0 + 0.004, r, blend(n("wrist"), f1, 0.5)),
                (x0 + len[0] * 0.5, r, one_hot(f1)),
                (x2, r * 0.95, blend(f1, f2, 0.5)),
                (x2 + len[1] * 0.5, r * 0.92, one_hot(f2)),
                (x3, r * 0.9, blend(f2, f3, 0.5)),
                (tip - 0.004, r * 0.85, one_hot(f3)),
                (tip + 0.002, r * 0.5, one_hot(f3)),
            ] {
                c.extrude(strip, DVec3::new(x * s, ARM_Y, z), DVec3::X * s, DVec3::Z, rr, rr, w);
            }
        }
        // thumb from the palm's front face, pointing forward and out: it can oppose the fingers
        let d = thumb_dir(s);
        let t1 = DVec3::new((WRIST_X + 0.025) * s, ARM_Y - 0.012, WRIST_Z + 0.025);
        let (tb1, tb2, tb3) = (n("thumb1"), n("thumb2"), n("thumb3"));
        for (t, r, w) in [
            (0.012, 0.013, blend(n("wrist"), tb1, 0.5)),
            (0.038, 0.012, blend(tb1, tb2, 0.5)),
            (0.053, 0.011, one_hot(tb2)),
            (0.068, 0.0105, blend(tb2, tb3, 0.5)),
            (0.088, 0.009, one_hot(tb3)),
            (0.095, 0.005, one_hot(tb3)),
        ] {
            c.extrude(thumb_face, t1 + d * t, d, DVec3::Y, r, r, w);
        }
    }
    c
}

/// The finished rest mesh: vertices, triangles, weights (V x 55), joints (rest, scaled).
pub struct Humanoid {
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
    pub weights: Vec<Weights>,
    pub joints: Vec<DVec3>,
}

pub fn build_humanoid() -> Humanoid {
    let cage = build_cage();
    let mut s = cage.subdivide().subdivide();
    // Sparse, normalised weights keep skinning cheap.
    for w in &mut s.weights {
        for x in w.iter_mut() {
            if *x < 2e-3 {
                *x = 0.0;
            }
        }
        let sum: f64 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= sum);
    }
    let dominant = |w: &Weights| (0..NJ).fold(0, |b, k| if w[k] > w[b] { k } else { b });
    let feet: Vec<usize> = ["left_ankle", "left_foot", "right_ankle", "right_foot"].iter().map(|n| j(n)).collect();
    // flat soles: the lowest centimetre of each foot is pressed onto the sole plane
    let min_y = s.pos.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    for (p, w) in s.pos.iter_mut().zip(&s.weights) {
        if feet.contains(&dominant(w)) && p.y < min_y + 0.012 {
            p.y = min_y;
        }
    }
    let max_y = s.pos.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
    let scale = BODY_HEIGHT / (max_y - min_y);
    let place = |p: DVec3| DVec3::new(p.x * scale, (p.y - min_y) * scale + FLOOR_Y, p.z * scale);
    let vertices = s.pos.iter().map(|p| place(*p)).collect();
    let joints = design_joints().into_iter().map(place).collect();
    Humanoid { vertices, triangles: s.triangles(), weights: s.weights, joints }
}

/// Affine weights over nearby vertices that reproduce `target` exactly, closest to uniform:
/// w = u + A^T (A A^T)^-1 (b - A u) with A the homogeneous vertex columns.
fn regress_joint(vertices: &[DVec3], candidates: &[usize], target: DVec3, k: usize) -> Vec<(usize, f64)> {
    let mut near: Vec<usize> = candidates.to_vec();
    near.sort_by(|&a, &b| vertices[a].distance_squared(target).total_cmp(&vertices[b].distance_squared(target)));
    near.truncate(k);
    let u = 1.0 / near.len() as f64;
    let cols: Vec<DVec4> = near.iter().map(|&v| vertices[v].extend(1.0)).collect();
    let mut aat = DMat4::ZERO;
    let mut au = DVec4::ZERO;
    for c in &cols {
        aat += DMat4::from_cols(*c * c.x, *c * c.y, *c * c.z, *c * c.w);
        au += *c * u;
    }
    let lambda = aat.inverse() * (target.extend(1.0) - au);
    near.iter().zip(&cols).map(|(&v, c)| (v, u + c.dot(lambda))).collect()
}

fn mirror_hand_pose(v: &[f64]) -> Vec<f64> {
    // Mirroring x -> -x maps an axis-angle (a, b, c) to (a, -b, -c).
    v.chunks(3).flat_map(|c| [c[0], -c[1], -c[2]]).collect()
}

fn hand_pca() -> HandArrays {
    // Left-hand joints in file order: index, middle, pinky, ring (3 each), thumb (3).
    let mut curl = vec![0.0; 45];
    let mut spread = vec![0.0; 45];
    let mut oppose = vec![0.0; 45];
    for f in 0..4 {
        for s in 0..3 {
            curl[(3 * f + s) * 3 + 2] = -1.0; // flexion toward the palm (-y) is -z for the left hand
        }
        spread[(3 * f) * 3 + 1] = [0.5, 0.0, -0.8, -0.35][f];
    }
    oppose[36] = 0.4;
    oppose[37] = 0.6;
    oppose[38] = -0.5;
    for s in 1..3 {
        oppose[(12 + s) * 3 + 1] = 0.6;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(45);
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let mut candidates: Vec<Vec<f64>> = vec![curl.clone(), spread, oppose];
    while basis.len() < 45 {
        let mut v = if candidates.is_empty() {
            (0..45).map(|_| rng.random_range(-1.0..1.0)).collect()
        } else {
            candidates.remove(0)
        };
        for b in &basis {
            let d: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
            v.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
        }
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 1e-6 {
            basis.push(v.into_iter().map(|x| x / n).collect());
        }
    }
    let left = Array2::from_shape_fn((45, 45), |(r, c)| basis[r][c]);
    let right = Array2::from_shape_fn((45, 45), |(r, c)| mirror_hand_pose(&basis[r])[c]);
    let mean_l: Vec<f64> = curl.iter().map(|x| 0.15 * x).collect();
    HandArrays {
        hands_componentsl: left,
        hands_componentsr: right,
        hands_meanr: Array1::from(mirror_hand_pose(&mean_l)),
        hands_meanl: Array1::from(mean_l),
    }
}

/// The model's arrays in the official layout (10 + 10 blend shapes, as older SMPL-X files).
pub fn synthetic_model_arrays() -> ModelArrays {
    let h = build_humanoid();
    let nv = h.vertices.len();
    let dominant: Vec<usize> =
        h.weights.iter().map(|w| (0..NJ).fold(0, |b, k| if w[k] > w[b] { k } else { b })).collect();
    let children = |p: usize| (0..NJ).filter(move |&c| SMPLX_PARENTS[c] == p as i64);
    let mut j_regressor = Array2::zeros((NJ, nv));
    for jj in 0..NJ {
        let mut hood: Vec<usize> = vec![jj];
        if SMPLX_PARENTS[jj] >= 0 {
            hood.push(SMPLX_PARENTS[jj] as usize);
        }
        hood.extend(children(jj));
        if jj == j("left_eye_smplhf") || jj == j("right_eye_smplhf") || jj == j("jaw") {
            hood.push(j("head"));
        }
        let cand: Vec<usize> = (0..nv).filter(|&v| hood.contains(&dominant[v])).collect();
        for (v, w) in regress_joint(&h.vertices, &cand, h.joints[jj], 24) {
            j_regressor[[jj, v]] = w;
        }
    }
    let weights = Array2::from_shape_fn((nv, NJ), |(v, k)| h.weights[v][k]);
    let wsum = |v: usize, names: &[&str]| names.iter().map(|n| h.weights[v][j(n)]).sum::<f64>();
    let chain_weight = |v: usize, side: &str, parts: &[&str]| -> f64 {
        parts.iter().map(|p| h.weights[v][j(&format!("{side}_{p}"))]).sum()
    };
    let floor = DVec3::new(0.0, FLOOR_Y, 0.0);
    let mut shapedirs = Array3::zeros((nv, 3, 20));
    let hand_parts: Vec<String> = ["wrist"]
        .iter()
        .map(|s| s.to_string())
        .chain(
            ["index", "middle", "pinky", "ring", "thumb"].iter().flat_map(|f| (1..4).map(move |k| format!("{f}{k}"))),
        )
        .collect();
    let hand_refs: Vec<&str> = hand_parts.iter().map(|s| s.as_str()).collect();
    for v in 0..nv {
        let p = h.vertices[v];
        let mut dirs = [DVec3::ZERO; 20];
        // 0 height: uniform scale about the floor point
        dirs[0] = 0.05 * (p - floor);
        // 1 girth: away from the bone axis of the dominant joint
        let d = dominant[v];
        let axis = children(d).next().map(|c| (h.joints[c] - h.joints[d]).normalize_or_zero()).unwrap_or(DVec3::Y);
        let axis = if d <= 9 { DVec3::Y } else { axis };
        let r = p - h.joints[d];
        let radial = r - r.dot(axis) * axis;
        let hands_or_head =
            wsum(v, &["head", "jaw"]) + chain_weight(v, "left", &hand_refs) + chain_weight(v, "right", &hand_refs);
        dirs[1] = 0.15 * (1.0 - hands_or_head) * radial;
        // 2 leg length: shins and thighs 6% longer, the body above lifted so the soles stay down
        // 3 arm length: upper and lower arms 6% longer
        for side in ["left", "right"] {
            let hip = h.joints[j(&format!("{side}_hip"))];
            let knee = h.joints[j(&format!("{side}_knee"))];
            let ankle = h.joints[j(&format!("{side}_ankle"))];
            let dk = 0.06 * (knee - hip);
            let da = dk + 0.06 * (ankle - knee);
            let lift = -da.y;
            dirs[2] += chain_weight(v, side, &["knee"]) * (dk + DVec3::Y * lift)
                + chain_weight(v, side, &["ankle", "foot"]) * (da + DVec3::Y * lift);
            let sh = h.joints[j(&format!("{side}_shoulder"))];
            let el = h.joints[j(&format!("{side}_elbow"))];
            let wr = h.joints[j(&format!("{side}_wrist"))];
            let de = 0.06 * (el - sh);
            let dw = de + 0.06 * (wr - el);
            dirs[3] += chain_weight(v, side, &["elbow"]) * de + chain_weight(v, side, &hand_refs) * dw;
            // 4 shoulder width
            let sx = if side == "left" { 1.0 } else { -1.0 };
            dirs[4] += chain_weight(v, side, &["collar", "shoulder", "elbow"]).min(1.0) * DVec3::X * 0.025 * sx
                + chain_weight(v, side, &hand_refs) * DVec3::X * 0.025 * sx;
            // 7 hand size, 8 foot size
            dirs[7] += chain_weight(v, side, &hand_refs) * 0.08 * (p - wr);
            dirs[8] += chain_weight(v, side, &["ankle", "foot"]) * 0.08 * (p - DVec3::new(ankle.x, FLOOR_Y, ankle.z));
            // 9 hip width
            dirs[9] += chain_weight(v, side, &["hip", "knee", "ankle", "foot"]) * DVec3::X * 0.02 * sx;
        }
        dirs[2] += (1.0
            - wsum(v, &["left_knee", "left_ankle", "left_foot", "right_knee", "right_ankle", "right_foot"]))
            * DVec3::Y
            * {
                let hip = h.joints[j("left_hip")];
                let ankle = h.joints[j("left_ankle")];
                let knee = h.joints[j("left_knee")];
                -(0.06 * (knee - hip) + 0.06 * (ankle - knee)).y
            };
        // 5 belly: the front of the waist forward
        let belly = wsum(v, &["spine1", "spine2", "pelvis"])
            * (-(p - h.joints[j("spine1")]).length_squared() / (2.0 * 0.12f64.powi(2))).exp();
        if p.z > 0.0 {
            dirs[5] = DVec3::Z * 0.04 * belly;
        }
        // 6 head size
        dirs[6] = wsum(v, &["head", "jaw", "left_eye_smplhf", "right_eye_smplhf"]) * 0.08 * (p - h.joints[j("head")]);
        // expression: small bumps on the face front
        let head_w = wsum(v, &["head", "jaw"]);
        if head_w > 0.0 && p.z > h.joints[j("head")].z {
            let hj = h.joints[j("head")];
            for e in 0..10 {
                let angle = e as f64 / 10.0 * std::f64::consts::TAU;
                let c = hj + DVec3::new(0.04 * angle.cos(), 0.03 * angle.sin() - 0.01, 0.09);
                let g = (-(p - c).length_squared() / (2.0 * 0.02f64.powi(2))).exp();
                dirs[10 + e] = DVec3::Z * 0.004 * g * head_w;
            }
        }
        for (k, d) in dirs.iter().enumerate() {
            for c in 0..3 {
                shapedirs[[v, c, k]] = d[c];
            }
        }
    }
    // Pose correctives: at a joint's crease (weight near 1/2) a vertex is carried a little
    // further around the joint, offsetting the volume loss of linear blend skinning.
    let mut posedirs = Array3::zeros((nv, 3, 9 * (NJ - 1)));
    for v in 0..nv {
        for jj in 1..NJ {
            let w = h.weights[v][jj];
            let b = 4.0 * w * (1.0 - w);
            if b < 0.15 {
                continue;
            }
            let u = h.vertices[v] - h.joints[jj];
            for c in 0..3 {
                for k in 0..3 {
                    posedirs[[v, c, 9 * (jj - 1) + 3 * c + k]] = 0.1 * b * u[k];
                }
            }
        }
    }
    let kintree_table = Array2::from_shape_fn((2, NJ), |(r, k)| {
        if r == 1 {
            k as i64
        } else if k == 0 {
            u32::MAX as i64
        } else {
            SMPLX_PARENTS[k]
        }
    });
    ModelArrays {
        v_template: Array2::from_shape_fn((nv, 3), |(v, c)| h.vertices[v][c]),
        f: Array2::from_shape_fn((h.triangles.len(), 3), |(t, c)| h.triangles[t][c]),
        shapedirs,
        posedirs,
        j_regressor,
        kintree_table,
        weights,
        hands: Some(hand_pca()),
    }
}

/// The model's arrays as geom's model-file type (float32, as the file stores them).
pub fn to_smplx_file(a: &ModelArrays) -> geom::npz::SmplxModel {
    let f32s = |x: &f64| *x as f32;
    let hands = a.hands.as_ref();
    geom::npz::SmplxModel {
        v_template: a.v_template.map(f32s),
        faces: a.f.outer_iter().map(|r| [r[0], r[1], r[2]]).collect(),
        shapedirs: a.shapedirs.map(f32s),
        posedirs: a.posedirs.map(f32s),
        j_regressor: a.j_regressor.map(f32s),
        parents: (0..a.kintree_table.ncols())
            .map(|k| if k == 0 { None } else { Some(a.kintree_table[[0, k]] as usize) })
            .collect(),
        weights: a.weights.map(f32s),
        hands_components_l: hands.map(|h| h.hands_componentsl.map(f32s)),
        hands_components_r: hands.map(|h| h.hands_componentsr.map(f32s)),
        hands_mean_l: hands.map(|h| h.hands_meanl.map(f32s)),
        hands_mean_r: hands.map(|h| h.hands_meanr.map(f32s)),
    }
}

/// `SMPLX_NEUTRAL.npz` bytes in the official key layout.
pub fn model_npz_bytes(a: &ModelArrays) -> geom::Result<Vec<u8>> {
    geom::npz::write_smplx_model_bytes(&to_smplx_file(a))
}
