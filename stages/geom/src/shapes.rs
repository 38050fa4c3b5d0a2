//! Small procedural meshes for tests and benchmarks across the workspace.

use crate::mesh::Mesh;

/// A closed, outward-oriented UV sphere centred at the origin with
/// `2 * segments * (rings - 1)` triangles (`rings >= 2`, `segments >= 3`).
pub fn uv_sphere(radius: f32, rings: usize, segments: usize) -> Mesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let mut pos = vec![[0.0, 0.0, radius]];
    for r in 1..rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..segments {
            let phi = 2.0 * std::f32::consts::PI * s as f32 / segments as f32;
            pos.push([radius * theta.sin() * phi.cos(), radius * theta.sin() * phi.sin(), radius * theta.cos()]);
        }
    }
    pos.push([0.0, 0.0, -radius]);
    let last = pos.len() as u32 - 1;
    let ring = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
    let mut tris = Vec::with_capacity(2 * segments * (rings - 1));
    for s in 0..segments {
        tris.push([0, ring(1, s), ring(1, s + 1)]);
        tris.push([last, ring(rings - 1, s + 1), ring(rings - 1, s)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            let (a, b, c, d) = (ring(r, s), ring(r, s + 1), ring(r + 1, s), ring(r + 1, s + 1));
            tris.push([a, c, d]);
            tris.push([a, d, b]);
        }
    }
    Mesh::new(pos, tris)
}

/// A `width × depth` plane at height `z` (normal +z) split into `nx × ny` quads, with UVs
/// over [0, 1]², so `(nx + 1)(ny + 1)` vertices and `2 nx ny` triangles.
pub fn grid(width: f32, depth: f32, z: f32, nx: usize, ny: usize) -> Mesh {
    let (nx, ny) = (nx.max(1), ny.max(1));
    let mut pos = Vec::with_capacity((nx + 1) * (ny + 1));
    let mut uvs = Vec::with_capacity((nx + 1) * (ny + 1));
    for j in 0..=ny {
        for i in 0..=nx {
            let (u, v) = (i as f32 / nx as f32, j as f32 / ny as f32);
            pos.push([u * width, v * depth, z]);
            uvs.push([u, v]);
        }
    }
    let at = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut tris = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            tris.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            tris.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    let mut m = Mesh::new(pos, tris);
    m.uvs = Some(uvs);
    m
}

/// An axis-aligned closed box `[min, max]` with outward faces (8 vertices, 12 triangles).
pub fn cuboid(min: [f32; 3], max: [f32; 3]) -> Mesh {
    let p = |x: usize, y: usize, z: usize| [[min[0], max[0]][x], [min[1], max[1]][y], [min[2], max[2]][z]];
    let pos = vec![p(0, 0, 0), p(1, 0, 0), p(1, 1, 0), p(0, 1, 0), p(0, 0, 1), p(1, 0, 1), p(1, 1, 1), p(0, 1, 1)];
    let tris = vec![
        [0, 2, 1],
        [0, 3, 2], // bottom (−z)
        [4, 5, 6],
        [4, 6, 7], // top (+z)
        [0, 1, 5],
        [0, 5, 4], // −y
        [2, 3, 7],
        [2, 7, 6], // +y
        [1, 2, 6],
        [1, 6, 5], // +x
        [3, 0, 4],
        [3, 4, 7], // −x
    ];
    Mesh::new(pos, tris)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spatial::SignedDistance;

    #[test]
    fn shapes_are_valid_and_outward() {
        for m in [uv_sphere(1.0, 8, 12), cuboid([0.0; 3], [1.0, 2.0, 3.0])] {
            m.validate().unwrap();
            let sdf = SignedDistance::new(&m.positions, &m.triangles);
            let (lo, hi) = m.bounds().unwrap();
            let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
            assert!(sdf.distance(centre) < 0.0);
            assert!(sdf.distance([hi[0] + 1.0, centre[1], centre[2]]) > 0.0);
        }
        let g = grid(2.0, 1.0, 0.5, 4, 3);
        g.validate().unwrap();
        assert_eq!((g.vertex_count(), g.triangle_count()), (20, 24));
        assert_eq!(uv_sphere(1.0, 8, 12).triangle_count(), 2 * 12 * 7);
    }
}
