//! The Ferrari–Canny ε of `grasp::quality`: zero without force closure (two antipodal point
//! contacts cannot resist a twist about their axis; contacts on one side cannot resist a
//! pull), positive for a grasp that surrounds the object, never lower with more contacts or
//! a wider cone; and checked against qhull's exact facets (scipy.spatial.ConvexHull) on
//! random grasps by a second path in Python (skipped without `MOGRAS_PYTHON`).

#[path = "../../../tests/support/mod.rs"]
mod support;

use glam::DVec3;
use grasp::quality::{epsilon, epsilon_of, wrenches, Contact, QualitySettings};

fn c(p: [f64; 3], n: [f64; 3]) -> Contact {
    Contact { point: DVec3::from(p), normal: DVec3::from(n) }
}

/// Contacts at the centres of the six faces of a cube of half size 0.05.
fn six_faces() -> Vec<Contact> {
    let mut out = Vec::new();
    for k in 0..3 {
        for s in [1.0, -1.0] {
            let mut n = [0.0; 3];
            n[k] = s;
            out.push(c([0.05 * n[0], 0.05 * n[1], 0.05 * n[2]], n));
        }
    }
    out
}

#[test]
fn no_force_closure_gives_zero() {
    let s = QualitySettings::default();
    // Two antipodal fingertips: friction cannot resist a twist about the line between them.
    let pair = [c([0.05, 0.0, 0.0], [1.0, 0.0, 0.0]), c([-0.05, 0.0, 0.0], [-1.0, 0.0, 0.0])];
    assert_eq!(epsilon(&pair, DVec3::ZERO, 0.05, &s), 0.0);
    // Four contacts on the top face only: nothing resists a pull upward.
    let top: Vec<Contact> = [[0.02, 0.02], [-0.02, 0.02], [0.02, -0.02], [-0.02, -0.02]]
        .iter()
        .map(|xy| c([xy[0], xy[1], 0.05], [0.0, 0.0, 1.0]))
        .collect();
    assert_eq!(epsilon(&top, DVec3::ZERO, 0.05, &s), 0.0);
    // Frictionless contacts at the six face centres: every force passes through the centre, so
    // no torque at all can be resisted.
    let frictionless = QualitySettings { mu: 0.0, ..s };
    assert_eq!(epsilon(&six_faces(), DVec3::ZERO, 0.05, &frictionless), 0.0);
}

#[test]
fn a_surrounding_grasp_is_positive_and_more_contacts_or_friction_never_lower_it() {
    let s = QualitySettings::default();
    let faces = six_faces();
    let e6 = epsilon(&faces, DVec3::ZERO, 0.05, &s);
    assert!(e6 > 0.05, "six faces with friction 0.5: epsilon {e6}");
    // Three fingers and a thumb round a can (power-like), off the centre line.
    let mut ring = Vec::new();
    for k in 0..4 {
        let a = std::f64::consts::TAU * k as f64 / 4.0 + 0.3;
        for z in [-0.03, 0.03] {
            ring.push(c([0.04 * a.cos(), 0.04 * a.sin(), z], [a.cos(), a.sin(), 0.0]));
        }
    }
    let er = epsilon(&ring, DVec3::ZERO, 0.06, &s);
    assert!(er > 0.0, "eight contacts round a can: epsilon {er}");
    // A superset of contacts spans a larger hull.
    let mut more = ring.clone();
    more.push(c([0.0, 0.0, 0.06], [0.0, 0.0, 1.0]));
    let em = epsilon(&more, DVec3::ZERO, 0.06, &s);
    assert!(em >= er - 1e-9, "adding a contact lowered epsilon: {er} -> {em}");
    // A cone whose edges contain the narrower cone's (mu 0.3 <= 0.6 cos 22.5 deg).
    let lo = epsilon(&ring, DVec3::ZERO, 0.06, &QualitySettings { mu: 0.3, ..s });
    let hi = epsilon(&ring, DVec3::ZERO, 0.06, &QualitySettings { mu: 0.6, ..s });
    assert!(hi >= lo - 1e-9, "a wider friction cone lowered epsilon: {lo} -> {hi}");
    assert!(lo < hi, "friction changes nothing: {lo} {hi}");
}

/// Random grasps: 3 to 6 contacts on a sphere of radius 5 cm, and the same contacts all on
/// one hemisphere's cap (often without force closure).
fn random_grasps() -> Vec<Vec<Contact>> {
    let mut state = 12345u64;
    let mut u = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / (1u64 << 53) as f64
    };
    let mut out = Vec::new();
    for g in 0..60 {
        let n = if g % 5 == 4 { 16 } else { 3 + g % 4 };
        let cap = g % 3 == 2;
        let mut contacts = Vec::new();
        for _ in 0..n {
            let z: f64 = if cap { 0.3 + 0.7 * u() } else { 2.0 * u() - 1.0 };
            let a = std::f64::consts::TAU * u();
            let r = (1.0 - z * z).sqrt();
            let d = [r * a.cos(), r * a.sin(), z];
            contacts.push(c([0.05 * d[0], 0.05 * d[1], 0.05 * d[2]], d));
        }
        out.push(contacts);
    }
    out
}

#[test]
fn epsilon_matches_qhull_facets() {
    let Some(python) = support::tool("MOGRAS_PYTHON", "the qhull check of the grasp-quality metric") else { return };
    let s = QualitySettings::default();
    let grasps = random_grasps();
    let sets: Vec<Vec<[f64; 6]>> = grasps.iter().map(|g| wrenches(g, DVec3::ZERO, 0.05, &s)).collect();
    let t0 = std::time::Instant::now();
    let ours: Vec<f64> = sets.iter().map(|w| epsilon_of(w)).collect();
    let per = t0.elapsed().as_secs_f64() * 1e3 / sets.len() as f64;
    let big: Vec<&Vec<[f64; 6]>> = sets.iter().filter(|w| w.len() == 128).collect();
    let t1 = std::time::Instant::now();
    big.iter().for_each(|w| {
        epsilon_of(w);
    });
    println!(
        "16 contacts: {:.2} ms per grasp over {}",
        t1.elapsed().as_secs_f64() * 1e3 / big.len().max(1) as f64,
        big.len()
    );
    let dir = std::env::temp_dir().join(format!("mogras-quality-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let input = dir.join("wrenches.json");
    std::fs::write(&input, serde_json::to_string(&sets).unwrap()).unwrap();
    let script = r#"
import json, sys
import numpy as np
from scipy.spatial import ConvexHull
out = []
for w in json.load(open(sys.argv[1])):
    w = np.asarray(w)
    hull = ConvexHull(w)
    # Facets: normal . x + offset <= 0 inside; the origin's distance to a facet is -offset.
    d = -hull.equations[:, -1]
    out.append(float(d.min()))
print(json.dumps(out))
"#;
    let run = std::process::Command::new(python).arg("-c").arg(script).arg(&input).output().unwrap();
    assert!(run.status.success(), "qhull check failed: {}", String::from_utf8_lossy(&run.stderr));
    let exact: Vec<f64> = serde_json::from_slice(&run.stdout).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let (mut closed, mut worst) = (0, 0.0f64);
    for (k, (&a, &b)) in ours.iter().zip(&exact).enumerate() {
        // Sampling bounds the minimum from above: never below qhull's value.
        assert!(a >= b - 1e-9, "grasp {k}: epsilon {a} below the exact {b}");
        if b > 0.0 {
            closed += 1;
            worst = worst.max((a - b) / b);
        } else {
            assert!(a <= 1e-3, "grasp {k}: epsilon {a} for a grasp without force closure (qhull: {b})");
        }
    }
    println!("epsilon against qhull: {closed} of {} grasps in force closure, worst relative excess {worst:.2e}, {per:.2} ms per grasp", ours.len());
    assert!(closed >= 6, "too few force-closure grasps to compare ({closed})");
    assert!(worst <= 0.01, "epsilon exceeds qhull's by {:.1} %", 100.0 * worst);
}
