//! A polygon control cage built by box modelling (extrusions, strip splits) and smoothed by
//! Catmull-Clark subdivision. Every operation keeps the surface a closed 2-manifold, so the
//! subdivided humanoid is closed by construction. Each vertex carries skinning weights, which
//! subdivision averages exactly like positions: that is what makes them blend smoothly.
//! (Written here because the crates that subdivide meshes do not carry per-vertex weight
//! vectors through the scheme.)
use glam::{DQuat, DVec3};
use std::collections::HashMap;

pub const NJ: usize = 55;
pub type Weights = [f64; NJ];

pub fn one_hot(j: usize) -> Weights {
    let mut w = [0.0; NJ];
    w[j] = 1.0;
    w
}

pub fn blend(a: usize, b: usize, t: f64) -> Weights {
    let mut w = [0.0; NJ];
    w[a] += 1.0 - t;
    w[b] += t;
    w
}

fn lerp_w(a: &Weights, b: &Weights, t: f64) -> Weights {
    let mut w = [0.0; NJ];
    for j in 0..NJ {
        w[j] = a[j] * (1.0 - t) + b[j] * t;
    }
    w
}

#[derive(Clone, Debug, Default)]
pub struct Cage {
    pub pos: Vec<DVec3>,
    pub weights: Vec<Weights>,
    pub faces: Vec<Vec<u32>>,
}

impl Cage {
    pub fn add_vertex(&mut self, p: DVec3, w: Weights) -> u32 {
        self.pos.push(p);
        self.weights.push(w);
        (self.pos.len() - 1) as u32
    }

    pub fn center(&self, f: usize) -> DVec3 {
        let face = &self.faces[f];
        face.iter().map(|&i| self.pos[i as usize]).sum::<DVec3>() / face.len() as f64
    }

    /// Newell's normal, outward for counter-clockwise faces.
    pub fn normal(&self, f: usize) -> DVec3 {
        let face = &self.faces[f];
        let mut n = DVec3::ZERO;
        for i in 0..face.len() {
            let a = self.pos[face[i] as usize];
            let b = self.pos[face[(i + 1) % face.len()] as usize];
            n += DVec3::new((a.y - b.y) * (a.z + b.z), (a.z - b.z) * (a.x + b.x), (a.x - b.x) * (a.y + b.y));
        }
        n.normalize_or_zero()
    }

    /// Of `faces`, the one whose normal points most along `dir`.
    pub fn facing(&self, faces: &[usize], dir: DVec3) -> usize {
        let mut best = faces[0];
        for &f in faces {
            if self.normal(f).dot(dir) > self.normal(best).dot(dir) {
                best = f;
            }
        }
        best
    }

    /// Extrudes face `f` to a rectangle centred at `center`, perpendicular to `dir`, with
    /// half-sizes `hw` along `width_hint` (made perpendicular to `dir`) and `hd` across.
    /// Returns the side faces; `f` becomes the new end face.
    pub fn extrude(
        &mut self,
        f: usize,
        center: DVec3,
        dir: DVec3,
        width_hint: DVec3,
        hw: f64,
        hd: f64,
        w: Weights,
    ) -> Vec<usize> {
        let old = self.faces[f].clone();
        let c0 = self.center(f);
        let dir = dir.normalize();
        let rot = DQuat::from_rotation_arc(self.normal(f), dir);
        let wv = (width_hint - width_hint.dot(dir) * dir).normalize();
        let dv = dir.cross(wv);
        let new: Vec<u32> = old
            .iter()
            .map(|&i| {
                let r = rot * (self.pos[i as usize] - c0);
                let p = center + r.dot(wv).signum() * hw * wv + r.dot(dv).signum() * hd * dv;
                self.add_vertex(p, w)
            })
            .collect();
        let k = old.len();
        let mut sides = Vec::with_capacity(k);
        for i in 0..k {
            let j = (i + 1) % k;
            self.faces.push(vec![old[i], old[j], new[j], new[i]]);
            sides.push(self.faces.len() - 1);
        }
        self.faces[f] = new;
        sides
    }

    /// Inserts `points` between consecutive `a`, `b` of whichever face holds the edge a -> b.
    fn insert_on_edge(&mut self, a: u32, b: u32, points: &[u32]) {
        for face in &mut self.faces {
            let k = face.len();
            if let Some(i) = (0..k).find(|&i| face[i] == a && face[(i + 1) % k] == b) {
                let at = i + 1;
                for (n, &p) in points.iter().enumerate() {
                    face.insert(at + n, p);
                }
                return;
            }
        }
    }

    /// Splits quad `f` into `n` strips side by side along `along`; the neighbours across the
    /// split edges gain the new vertices, so no T-junction appears. Returns the strips in
    /// order along `along`.
    pub fn split_strips(&mut self, f: usize, along: DVec3, n: usize) -> Vec<usize> {
        let q = self.faces[f].clone();
        assert_eq!(q.len(), 4, "strips are cut from quads");
        // rotate so that edge 0 -> 1 runs along `along`
        let pos = self.pos.clone();
        let p = |i: u32| pos[i as usize];
        let e01 = (p(q[1]) - p(q[0])).normalize().dot(along).abs();
        let e12 = (p(q[2]) - p(q[1])).normalize().dot(along).abs();
        let q: Vec<u32> = if e01 >= e12 { q } else { vec![q[1], q[2], q[3], q[0]] };
        let (a, b, c, d) = (q[0], q[1], q[2], q[3]);
        let mut top = Vec::new();
        let mut bottom = Vec::new();
        for s in 1..n {
            let t = s as f64 / n as f64;
            let pt = p(a).lerp(p(b), t);
            let wt = lerp_w(&self.weights[a as usize], &self.weights[b as usize], t);
            top.push(self.add_vertex(pt, wt));
            let pb = p(d).lerp(p(c), t);
            let wb = lerp_w(&self.weights[d as usize], &self.weights[c as usize], t);
            bottom.push(self.add_vertex(pb, wb));
        }
        let rev_top: Vec<u32> = top.iter().rev().copied().collect();
        self.insert_on_edge(b, a, &rev_top);
        self.insert_on_edge(d, c, &bottom);
        let mut ta = vec![a];
        ta.extend(&top);
        ta.push(b);
        let mut tb = vec![d];
        tb.extend(&bottom);
        tb.push(c);
        let mut out = Vec::new();
        for s in 0..n {
            let face = vec![ta[s], ta[s + 1], tb[s + 1], tb[s]];
            if s == 0 {
                self.faces[f] = face;
                out.push(f);
            } else {
                self.faces.push(face);
                out.push(self.faces.len() - 1);
            }
        }
        // strips ordered along `along`
        if (p(b) - p(a)).dot(along) < 0.0 {
            out.reverse();
        }
        out
    }

    /// One Catmull-Clark step; positions and weights alike. The cage must be closed.
    pub fn subdivide(&self) -> Cage {
        let nv = self.pos.len();
        let mut out = Cage { pos: Vec::new(), weights: Vec::new(), faces: Vec::new() };
        let face_pts: Vec<(DVec3, Weights)> = self
            .faces
            .iter()
            .map(|f| {
                let k = f.len() as f64;
                let p = f.iter().map(|&i| self.pos[i as usize]).sum::<DVec3>() / k;
                let mut w = [0.0; NJ];
                for &i in f {
                    for j in 0..NJ {
                        w[j] += self.weights[i as usize][j] / k;
                    }
                }
                (p, w)
            })
            .collect();
        // edges: (min, max) -> (faces, index)
        let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
        let mut edge_order = Vec::new();
        for (fi, f) in self.faces.iter().enumerate() {
            for i in 0..f.len() {
                let (a, b) = (f[i], f[(i + 1) % f.len()]);
                let key = (a.min(b), a.max(b));
                let e = edges.entry(key).or_default();
                if e.is_empty() {
                    edge_order.push(key);
                }
                e.push(fi);
            }
        }
        let mut vert_faces: Vec<Vec<usize>> = vec![Vec::new(); nv];
        for (fi, f) in self.faces.iter().enumerate() {
            for &i in f {
                vert_faces[i as usize].push(fi);
            }
        }
        let mut vert_edges: Vec<Vec<(u32, u32)>> = vec![Vec::new(); nv];
        for &(a, b) in &edge_order {
            vert_edges[a as usize].push((a, b));
            vert_edges[b as usize].push((a, b));
        }
        // new vertex points
        for v in 0..nv {
            let n = vert_edges[v].len() as f64;
            let fs = &vert_faces[v];
            let fp = fs.iter().map(|&f| face_pts[f].0).sum::<DVec3>() / fs.len() as f64;
            let ep =
                vert_edges[v].iter().map(|&(a, b)| (self.pos[a as usize] + self.pos[b as usize]) * 0.5).sum::<DVec3>()
                    / n;
            out.pos.push((fp + 2.0 * ep + (n - 3.0) * self.pos[v]) / n);
            let mut w = [0.0; NJ];
            for j in 0..NJ {
                let fw = fs.iter().map(|&f| face_pts[f].1[j]).sum::<f64>() / fs.len() as f64;
                let ew = vert_edges[v]
                    .iter()
                    .map(|&(a, b)| (self.weights[a as usize][j] + self.weights[b as usize][j]) * 0.5)
                    .sum::<f64>()
                    / n;
                w[j] = (fw + 2.0 * ew + (n - 3.0) * self.weights[v][j]) / n;
            }
            out.weights.push(w);
        }
        let mut edge_index = HashMap::new();
        for &(a, b) in &edge_order {
            let fs = &edges[&(a, b)];
            assert_eq!(fs.len(), 2, "edge {a}-{b} has {} faces: the cage is not a closed manifold", fs.len());
            let p = (self.pos[a as usize] + self.pos[b as usize] + face_pts[fs[0]].0 + face_pts[fs[1]].0) * 0.25;
            let mut w = [0.0; NJ];
            for j in 0..NJ {
                w[j] = (self.weights[a as usize][j]
                    + self.weights[b as usize][j]
                    + face_pts[fs[0]].1[j]
                    + face_pts[fs[1]].1[j])
                    * 0.25;
            }
            edge_index.insert((a, b), out.add_vertex(p, w));
        }
        let face_index: Vec<u32> = face_pts.iter().map(|(p, w)| out.add_vertex(*p, *w)).collect();
        for (fi, f) in self.faces.iter().enumerate() {
            let k = f.len();
            let e = |a: u32, b: u32| edge_index[&(a.min(b), a.max(b))];
            for i in 0..k {
                let prev = f[(i + k - 1) % k];
                let cur = f[i];
                let next = f[(i + 1) % k];
                out.faces.push(vec![cur, e(cur, next), face_index[fi], e(prev, cur)]);
            }
        }
        out
    }

    /// Triangles of the (all-quad) cage, each quad cut along its shorter diagonal.
    pub fn triangles(&self) -> Vec<[u32; 3]> {
        let mut t = Vec::with_capacity(self.faces.len() * 2);
        for f in &self.faces {
            if f.len() == 4 {
                let p = |i: usize| self.pos[f[i] as usize];
                if p(0).distance(p(2)) <= p(1).distance(p(3)) {
                    t.push([f[0], f[1], f[2]]);
                    t.push([f[0], f[2], f[3]]);
                } else {
                    t.push([f[0], f[1], f[3]]);
                    t.push([f[1], f[2], f[3]]);
                }
            } else {
                for i in 1..f.len() - 1 {
                    t.push([f[0], f[i], f[i + 1]]);
                }
            }
        }
        t
    }

    /// A box subdivided into nx x ny x nz cells, surface only, faces outward.
    pub fn grid_box(min: DVec3, max: DVec3, n: [usize; 3], w: Weights) -> Cage {
        let mut c = Cage::default();
        let mut index = HashMap::new();
        let mut vid = |c: &mut Cage, i: usize, j: usize, k: usize| -> u32 {
            *index.entry((i, j, k)).or_insert_with(|| {
                let t = DVec3::new(i as f64 / n[0] as f64, j as f64 / n[1] as f64, k as f64 / n[2] as f64);
                c.add_vertex(min + (max - min) * t, w)
            })
        };
        let [nx, ny, nz] = n;
        for j in 0..ny {
            for i in 0..nx {
                // z = min (back, normal -z) and z = max (front, +z)
                let f = [
                    vid(&mut c, i, j, 0),
                    vid(&mut c, i, j + 1, 0),
                    vid(&mut c, i + 1, j + 1, 0),
                    vid(&mut c, i + 1, j, 0),
                ];
                c.faces.push(f.to_vec());
                let f = [
                    vid(&mut c, i, j, nz),
                    vid(&mut c, i + 1, j, nz),
                    vid(&mut c, i + 1, j + 1, nz),
                    vid(&mut c, i, j + 1, nz),
                ];
                c.faces.push(f.to_vec());
            }
        }
        for k in 0..nz {
            for i in 0..nx {
                let f = [
                    vid(&mut c, i, 0, k),
                    vid(&mut c, i + 1, 0, k),
                    vid(&mut c, i + 1, 0, k + 1),
                    vid(&mut c, i, 0, k + 1),
                ];
                c.faces.push(f.to_vec());
                let f = [
                    vid(&mut c, i, ny, k),
                    vid(&mut c, i, ny, k + 1),
                    vid(&mut c, i + 1, ny, k + 1),
                    vid(&mut c, i + 1, ny, k),
                ];
                c.faces.push(f.to_vec());
            }
            for j in 0..ny {
                let f = [
                    vid(&mut c, 0, j, k),
                    vid(&mut c, 0, j, k + 1),
                    vid(&mut c, 0, j + 1, k + 1),
                    vid(&mut c, 0, j + 1, k),
                ];
                c.faces.push(f.to_vec());
                let f = [
                    vid(&mut c, nx, j, k),
                    vid(&mut c, nx, j + 1, k),
                    vid(&mut c, nx, j + 1, k + 1),
                    vid(&mut c, nx, j, k + 1),
                ];
                c.faces.push(f.to_vec());
            }
        }
        c
    }

    /// Edges used by other than exactly two faces, and the Euler characteristic V - E + F.
    pub fn topology(faces: &[Vec<u32>], nv: usize) -> (usize, i64) {
        let mut count: HashMap<(u32, u32), usize> = HashMap::new();
        for f in faces {
            for i in 0..f.len() {
                let (a, b) = (f[i], f[(i + 1) % f.len()]);
                *count.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let bad = count.values().filter(|&&c| c != 2).count();
        (bad, nv as i64 - count.len() as i64 + faces.len() as i64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_extrusions_and_strips_stay_closed_and_subdivide() {
        let mut c = Cage::grid_box(DVec3::ZERO, DVec3::ONE, [2, 1, 1], one_hot(0));
        assert_eq!(Cage::topology(&c.faces, c.pos.len()), (0, 2));
        let top = c.facing(&(0..c.faces.len()).collect::<Vec<_>>(), DVec3::Y);
        c.extrude(top, DVec3::new(0.25, 2.0, 0.5), DVec3::Y, DVec3::X, 0.2, 0.2, one_hot(1));
        let strips = c.split_strips(top, DVec3::X, 3);
        assert_eq!(strips.len(), 3);
        for s in strips {
            let ctr = c.center(s);
            c.extrude(s, ctr + DVec3::Y * 0.5, DVec3::Y, DVec3::X, 0.03, 0.05, one_hot(2));
        }
        assert_eq!(Cage::topology(&c.faces, c.pos.len()), (0, 2));
        let s = c.subdivide().subdivide();
        assert_eq!(Cage::topology(&s.faces, s.pos.len()), (0, 2));
        for w in &s.weights {
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }
}
