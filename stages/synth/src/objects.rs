//! GRAB-like graspable objects: closed, outward-oriented triangle meshes in metres, centred
//! at the origin (z up). Built from surfaces of revolution (profiles from pole to pole),
//! swept tubes capped by poles, and boxes, each part closed on its own; parts of one object
//! may overlap (a mug's handle enters its wall), as in meshes made by union of parts.
use geom::Mesh;
use glam::DVec3;
use std::f64::consts::{PI, TAU};

const SEGMENTS: usize = 48;

#[derive(Default)]
struct Parts {
    pos: Vec<DVec3>,
    tris: Vec<[u32; 3]>,
}

impl Parts {
    /// Rings of points joined into a closed tube, each end closed by a pole.
    fn tube(&mut self, rings: &[Vec<DVec3>], start_pole: DVec3, end_pole: DVec3) {
        let base = self.pos.len() as u32;
        let k = rings[0].len() as u32;
        self.pos.push(start_pole);
        for r in rings {
            self.pos.extend_from_slice(r);
        }
        self.pos.push(end_pole);
        let first = base + 1;
        let end = base + 1 + k * rings.len() as u32;
        let mut tris = Vec::new();
        for i in 0..k {
            tris.push([base, first + (i + 1) % k, first + i]);
        }
        for r in 0..rings.len() as u32 - 1 {
            for i in 0..k {
                let a = first + r * k + i;
                let b = first + r * k + (i + 1) % k;
                let c = a + k;
                let d = b + k;
                tris.push([a, b, d]);
                tris.push([a, d, c]);
            }
        }
        let last = first + (rings.len() as u32 - 1) * k;
        for i in 0..k {
            tris.push([end, last + i, last + (i + 1) % k]);
        }
        // orient outward: the part's signed volume must be positive
        let vol: f64 = tris
            .iter()
            .map(|t| self.pos[t[0] as usize].dot(self.pos[t[1] as usize].cross(self.pos[t[2] as usize])))
            .sum();
        if vol < 0.0 {
            tris.iter_mut().for_each(|t| t.swap(1, 2));
        }
        self.tris.extend(tris);
    }

    /// Revolves a profile (r, z) about the z axis; its first and last points lie on the axis.
    fn revolve(&mut self, profile: &[(f64, f64)], center: DVec3) {
        let inner = &profile[1..profile.len() - 1];
        let rings: Vec<Vec<DVec3>> = inner
            .iter()
            .map(|&(r, z)| {
                (0..SEGMENTS)
                    .map(|i| {
                        center
                            + DVec3::new(
                                r * (TAU * i as f64 / SEGMENTS as f64).cos(),
                                r * (TAU * i as f64 / SEGMENTS as f64).sin(),
                                z,
                            )
                    })
                    .collect()
            })
            .collect();
        let (r0, z0) = profile[0];
        let (r1, z1) = profile[profile.len() - 1];
        debug_assert!(r0 == 0.0 && r1 == 0.0);
        self.tube(&rings, center + DVec3::Z * z0, center + DVec3::Z * z1);
    }

    /// A tube of varying elliptic section along a polyline path.
    fn sweep(&mut self, path: &[DVec3], radius: &dyn Fn(f64) -> (f64, f64), up: DVec3) {
        let n = path.len();
        let rings: Vec<Vec<DVec3>> = (1..n - 1)
            .map(|i| {
                let t = (path[i + 1] - path[i - 1]).normalize();
                let a = (up - up.dot(t) * t).normalize();
                let b = t.cross(a);
                let (ra, rb) = radius(i as f64 / (n - 1) as f64);
                (0..24)
                    .map(|k| {
                        let ang = TAU * k as f64 / 24.0;
                        path[i] + a * ra * ang.cos() + b * rb * ang.sin()
                    })
                    .collect()
            })
            .collect();
        self.tube(&rings, path[0], path[n - 1]);
    }

    /// A closed box with rounded look from a fine grid (shared vertices), outward faces.
    fn cuboid(&mut self, min: DVec3, max: DVec3, cells: usize) {
        let base = self.pos.len() as u32;
        let mut index = std::collections::HashMap::new();
        let n = cells;
        let mut vid = |parts: &mut Parts, i: usize, j: usize, k: usize| -> u32 {
            *index.entry((i, j, k)).or_insert_with(|| {
                let t = DVec3::new(i as f64, j as f64, k as f64) / n as f64;
                parts.pos.push(min + (max - min) * t);
                parts.pos.len() as u32 - 1
            })
        };
        let mut quads = Vec::new();
        for a in 0..n {
            for b in 0..n {
                quads.push([
                    vid(self, a, b, 0),
                    vid(self, a, b + 1, 0),
                    vid(self, a + 1, b + 1, 0),
                    vid(self, a + 1, b, 0),
                ]);
                quads.push([
                    vid(self, a, b, n),
                    vid(self, a + 1, b, n),
                    vid(self, a + 1, b + 1, n),
                    vid(self, a, b + 1, n),
                ]);
                quads.push([
                    vid(self, a, 0, b),
                    vid(self, a + 1, 0, b),
                    vid(self, a + 1, 0, b + 1),
                    vid(self, a, 0, b + 1),
                ]);
                quads.push([
                    vid(self, a, n, b),
                    vid(self, a, n, b + 1),
                    vid(self, a + 1, n, b + 1),
                    vid(self, a + 1, n, b),
                ]);
                quads.push([
                    vid(self, 0, a, b),
                    vid(self, 0, a, b + 1),
                    vid(self, 0, a + 1, b + 1),
                    vid(self, 0, a + 1, b),
                ]);
                quads.push([
                    vid(self, n, a, b),
                    vid(self, n, a + 1, b),
                    vid(self, n, a + 1, b + 1),
                    vid(self, n, a, b + 1),
                ]);
            }
        }
        let _ = base;
        for q in quads {
            self.tris.push([q[0], q[1], q[2]]);
            self.tris.push([q[0], q[2], q[3]]);
        }
    }

    fn into_mesh(self) -> Mesh {
        let (lo, hi) =
            self.pos.iter().fold((DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(lo, hi), p| {
                (lo.min(*p), hi.max(*p))
            });
        let c = (lo + hi) * 0.5;
        let positions = self.pos.iter().map(|p| (*p - c).as_vec3().to_array()).collect();
        Mesh::new(positions, self.tris)
    }
}

fn circle_profile(r: f64, z0: f64, steps: usize) -> Vec<(f64, f64)> {
    (0..=steps)
        .map(|i| {
            let a = PI * i as f64 / steps as f64;
            (r * a.sin(), z0 + r - r * a.cos())
        })
        .collect()
}

/// Names of the objects, GRAB-like.
pub const OBJECT_NAMES: [&str; 16] = [
    "mug",
    "cup",
    "wineglass",
    "bottle",
    "bowl",
    "box",
    "phone",
    "ball",
    "banana",
    "camera",
    "binoculars",
    "apple",
    "toothpaste",
    "flute",
    "can",
    "hammer",
];

/// Builds the named object; `None` for an unknown name.
pub fn object_mesh(name: &str) -> Option<Mesh> {
    let mut p = Parts::default();
    match name {
        "mug" => {
            let (r, h, t) = (0.04, 0.095, 0.005);
            p.revolve(
                &[(0.0, 0.0), (r - 0.004, 0.0), (r, 0.004), (r, h), (r - t, h), (r - t, 0.008), (0.0, 0.008)],
                DVec3::ZERO,
            );
            let path: Vec<DVec3> = (0..=24)
                .map(|i| {
                    let a = -PI * 0.5 + PI * i as f64 / 24.0;
                    DVec3::new(r - 0.003 + 0.03 * a.cos(), 0.0, h * 0.5 + 0.032 * a.sin())
                })
                .collect();
            p.sweep(&path, &|_| (0.006, 0.008), DVec3::Y);
        }
        "cup" => p.revolve(
            &[(0.0, 0.0), (0.027, 0.0), (0.036, 0.085), (0.033, 0.085), (0.024, 0.004), (0.0, 0.004)],
            DVec3::ZERO,
        ),
        "wineglass" => p.revolve(
            &[
                (0.0, 0.0),
                (0.035, 0.0),
                (0.035, 0.003),
                (0.005, 0.008),
                (0.004, 0.09),
                (0.03, 0.12),
                (0.04, 0.16),
                (0.036, 0.2),
                (0.034, 0.2),
                (0.037, 0.16),
                (0.027, 0.122),
                (0.0, 0.1),
            ],
            DVec3::ZERO,
        ),
        "bottle" => p.revolve(
            &[(0.0, 0.0), (0.033, 0.0), (0.035, 0.005), (0.035, 0.16), (0.014, 0.21), (0.013, 0.245), (0.0, 0.25)],
            DVec3::ZERO,
        ),
        "bowl" => p.revolve(
            &[
                (0.0, 0.0),
                (0.04, 0.0),
                (0.075, 0.03),
                (0.085, 0.06),
                (0.081, 0.06),
                (0.07, 0.033),
                (0.035, 0.006),
                (0.0, 0.006),
            ],
            DVec3::ZERO,
        ),
        "box" => p.cuboid(DVec3::ZERO, DVec3::new(0.12, 0.08, 0.06), 12),
        "phone" => p.cuboid(DVec3::ZERO, DVec3::new(0.072, 0.148, 0.008), 16),
        "ball" => p.revolve(&circle_profile(0.034, 0.0, 24), DVec3::ZERO),
        "apple" => p.revolve(
            &circle_profile(0.04, 0.0, 24)
                .into_iter()
                .map(|(r, z)| (r * (1.0 + 0.1 * (z / 0.08 * PI).sin()), z - 0.006 * (-(r / 0.01).powi(2)).exp()))
                .collect::<Vec<_>>(),
            DVec3::ZERO,
        ),
        "banana" => {
            let path: Vec<DVec3> = (0..=30)
                .map(|i| {
                    let a = -0.6 + 1.2 * i as f64 / 30.0;
                    DVec3::new(0.1 * a.sin(), 0.0, 0.1 * (1.0 - a.cos()))
                })
                .collect();
            p.sweep(
                &path,
                &|t| {
                    let r = 0.018 * (PI * t).sin().powf(0.6).max(0.15);
                    (r, r * 0.9)
                },
                DVec3::Y,
            );
        }
        "camera" => {
            p.cuboid(DVec3::new(-0.06, -0.03, 0.0), DVec3::new(0.06, 0.03, 0.07), 10);
            let lens: Vec<DVec3> = (0..=8).map(|i| DVec3::new(0.0, 0.02 - 0.07 * i as f64 / 8.0, 0.035)).collect();
            p.sweep(&lens, &|_| (0.026, 0.026), DVec3::Z);
        }
        "binoculars" => {
            for x in [-0.035, 0.035] {
                let tube: Vec<DVec3> = (0..=10).map(|i| DVec3::new(x, -0.06 + 0.12 * i as f64 / 10.0, 0.0)).collect();
                p.sweep(&tube, &|t| (0.022 + 0.006 * t, 0.022 + 0.006 * t), DVec3::Z);
            }
            p.cuboid(DVec3::new(-0.02, -0.02, -0.01), DVec3::new(0.02, 0.03, 0.012), 6);
        }
        "toothpaste" => {
            let path: Vec<DVec3> = (0..=20).map(|i| DVec3::new(0.0, 0.0, 0.17 * i as f64 / 20.0)).collect();
            p.sweep(&path, &|t| (0.02, 0.02 * (1.0 - 0.8 * t).max(0.15)), DVec3::X);
        }
        "flute" => p.revolve(&[(0.0, 0.0), (0.011, 0.0), (0.011, 0.6), (0.0, 0.6)], DVec3::ZERO),
        "can" => p.revolve(
            &[(0.0, 0.0), (0.03, 0.0), (0.033, 0.008), (0.033, 0.112), (0.03, 0.12), (0.0, 0.12)],
            DVec3::ZERO,
        ),
        "hammer" => {
            p.revolve(&[(0.0, 0.0), (0.014, 0.0), (0.012, 0.27), (0.0, 0.27)], DVec3::ZERO);
            p.cuboid(DVec3::new(-0.06, -0.015, 0.255), DVec3::new(0.06, 0.015, 0.29), 8);
        }
        _ => return None,
    }
    Some(p.into_mesh())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn objects_are_closed_outward_and_hand_sized() {
        for name in OBJECT_NAMES {
            let m = object_mesh(name).unwrap();
            m.validate().unwrap();
            let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
            for t in &m.triangles {
                for k in 0..3 {
                    // directed edges cancel in a closed, consistently oriented surface
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    *edges.entry((a.min(b), a.max(b))).or_default() += if a < b { 1 } else { -1 };
                }
            }
            assert!(edges.values().all(|&c| c == 0), "{name} is not closed and consistently oriented");
            let vol: f64 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| glam::Vec3::from(m.positions[i as usize]).as_dvec3());
                    a.dot(b.cross(c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "{name} faces outward");
            let (lo, hi) = m.bounds().unwrap();
            let size = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
            assert!((0.05..0.7).contains(&size), "{name}: {size} m");
        }
    }
}
