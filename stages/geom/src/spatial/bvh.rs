//! A bounding-volume hierarchy over triangles for exact closest-point queries.
//!
//! Hand-written rather than taken from parry3d: parry's `TriMesh` projection gives the
//! point and the feature but not barycentrics directly, pulls nalgebra into every stage,
//! and a flat binned-SAH tree over `f32` arrays is small enough to own and to tune for the
//! one query the project needs millions of times (Hausdorff sampling, contact tests).

use glam::{DVec3, Vec3A, Vec4};

/// The closest point on a mesh to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// Squared Euclidean distance from the query to `point`.
    pub dist_sq: f32,
    /// Index of the triangle that holds `point`, into the slice given to the BVH.
    pub triangle: u32,
    /// The closest point.
    pub point: [f32; 3],
    /// Barycentric coordinates of `point` in the triangle, w.r.t. its corners in order.
    pub bary: [f32; 3],
}

/// [`Closest`] in f64, from [`TriangleBvh::closest_f64`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest64 {
    pub dist_sq: f64,
    pub triangle: u32,
    pub point: [f64; 3],
    pub bary: [f64; 3],
}

#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f32; 3],
    max: [f32; 3],
    /// Leaf: first triangle in `order`; inner: index of the left child (right = left + 1).
    start: u32,
    /// Triangles in a leaf; 0 for an inner node.
    count: u32,
}

/// A node of the 4-wide tree the queries walk: the boxes of its four children in
/// structure-of-arrays form, so that one SIMD pass measures the query's distance to all
/// four.
#[derive(Debug, Clone, Copy)]
struct Node4 {
    min_x: Vec4,
    min_y: Vec4,
    min_z: Vec4,
    max_x: Vec4,
    max_y: Vec4,
    max_z: Vec4,
    /// Inner child: index into `nodes4`; leaf child: first entry in `corners`.
    child: [u32; 4],
    /// 0 for an inner child, the triangle count for a leaf, `EMPTY` for an unused slot
    /// (whose box is inverted, so that its distance is infinite).
    count: [u32; 4],
}

const EMPTY: u32 = u32::MAX;

/// The scalar of a squared distance in [`TriangleBvh::walk`].
trait Dist: Copy + PartialOrd {
    const ZERO: Self;
    fn total_cmp(&self, other: &Self) -> std::cmp::Ordering;
}

impl Dist for f32 {
    const ZERO: f32 = 0.0;
    fn total_cmp(&self, other: &f32) -> std::cmp::Ordering {
        f32::total_cmp(self, other)
    }
}

impl Dist for f64 {
    const ZERO: f64 = 0.0;
    fn total_cmp(&self, other: &f64) -> std::cmp::Ordering {
        f64::total_cmp(self, other)
    }
}

/// A triangle BVH (binned surface-area heuristic, up to 4 triangles a leaf), built as a
/// binary tree and collapsed into a 4-wide one for queries.
#[derive(Debug, Clone)]
pub struct TriangleBvh {
    nodes4: Vec<Node4>,
    /// Triangle corners in leaf order, so that a leaf's triangles are contiguous in memory.
    corners: Vec<[Vec3A; 3]>,
    /// The original triangle index of each entry of `corners`.
    order: Vec<u32>,
    /// Depth of the 4-wide tree, which bounds the traversal stack (3 entries a level).
    depth: usize,
}

const LEAF_SIZE: usize = 4;
const BINS: usize = 12;

impl TriangleBvh {
    /// Builds the tree. Triangles whose indices are out of range are skipped (callers
    /// validate meshes first; skipping keeps this function total).
    pub fn new(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> TriangleBvh {
        let n = positions.len();
        let mut ids: Vec<u32> =
            (0..triangles.len() as u32).filter(|&t| triangles[t as usize].iter().all(|&i| (i as usize) < n)).collect();
        let tri = |t: u32| triangles[t as usize].map(|i| Vec3A::from(positions[i as usize]));
        let mut centroids = vec![Vec3A::ZERO; triangles.len()];
        let mut boxes = vec![(Vec3A::ZERO, Vec3A::ZERO); triangles.len()];
        for &t in &ids {
            let [a, b, c] = tri(t);
            centroids[t as usize] = (a + b + c) / 3.0;
            boxes[t as usize] = (a.min(b).min(c), a.max(b).max(c));
        }
        let mut nodes = Vec::with_capacity(2 * ids.len() / LEAF_SIZE + 1);
        nodes.push(Node { min: [0.0; 3], max: [0.0; 3], start: 0, count: ids.len() as u32 });
        // (node index, start, end) ranges of `ids` still to split.
        let mut todo = vec![(0usize, 0usize, ids.len())];
        while let Some((node, start, end)) = todo.pop() {
            let (lo, hi) = ids[start..end]
                .iter()
                .fold((Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY)), |(lo, hi), &t| {
                    (lo.min(boxes[t as usize].0), hi.max(boxes[t as usize].1))
                });
            nodes[node].min = lo.to_array();
            nodes[node].max = hi.to_array();
            let count = end - start;
            if count <= LEAF_SIZE {
                nodes[node].start = start as u32;
                nodes[node].count = count as u32;
                continue;
            }
            let mid = match sah_split(&mut ids[start..end], &centroids, &boxes) {
                Some(m) => start + m,
                None => {
                    // All centroids coincide: split the range in half.
                    start + count / 2
                }
            };
            let left = nodes.len();
            nodes.push(Node { min: [0.0; 3], max: [0.0; 3], start: 0, count: 0 });
            nodes.push(Node { min: [0.0; 3], max: [0.0; 3], start: 0, count: 0 });
            nodes[node].start = left as u32;
            nodes[node].count = 0;
            todo.push((left, start, mid));
            todo.push((left + 1, mid, end));
        }
        let corners = ids.iter().map(|&t| tri(t)).collect();
        let (nodes4, depth) = collapse_to_4_wide(&nodes);
        TriangleBvh { nodes4, corners, order: ids, depth }
    }

    /// Number of triangles in the tree.
    pub fn triangle_count(&self) -> usize {
        self.order.len()
    }

    /// The exact closest point on the mesh; `None` for a mesh without triangles.
    pub fn closest(&self, p: [f32; 3]) -> Option<Closest> {
        self.closest_within(p, f32::INFINITY)
    }

    /// The closest point if it is nearer than `sqrt(max_dist_sq)`; pruning by the bound
    /// makes far-away queries cheap (for example contact tests).
    pub fn closest_within(&self, p: [f32; 3], max_dist_sq: f32) -> Option<Closest> {
        let q = Vec3A::from(p);
        let (qx, qy, qz) = (Vec4::splat(q.x), Vec4::splat(q.y), Vec4::splat(q.z));
        let mut best_point = Vec3A::ZERO;
        let mut best_bary = [0.0f32; 3];
        let boxes = |node: &Node4| {
            let dx = (node.min_x - qx).max(qx - node.max_x).max(Vec4::ZERO);
            let dy = (node.min_y - qy).max(qy - node.max_y).max(Vec4::ZERO);
            let dz = (node.min_z - qz).max(qz - node.max_z).max(Vec4::ZERO);
            (dx * dx + dy * dy + dz * dz).to_array()
        };
        let leaf = |[a, b, c]: [Vec3A; 3], best: f32, first: bool| {
            // A triangle whose box is already farther than the best cannot win; this cheap
            // test skips most exact tests near the surface.
            let lo = a.min(b).min(c);
            let hi = a.max(b).max(c);
            let gap = (lo - q).max(q - hi).max(Vec3A::ZERO);
            if gap.length_squared() > best {
                return None;
            }
            let (cp, bary) = closest_on_triangle(q, a, b, c);
            let dist = (cp - q).length_squared();
            (dist < best || (dist == best && first)).then(|| {
                best_point = cp;
                best_bary = bary;
                dist
            })
        };
        let (dist_sq, entry) = self.walk(max_dist_sq, boxes, leaf)?;
        Some(Closest { dist_sq, triangle: self.order[entry], point: best_point.to_array(), bary: best_bary })
    }

    /// The closest point computed in f64 throughout: the same tree, with each triangle's
    /// test done on its corners widened to f64 and the box distances in f64. The f32 query
    /// loses about 10⁻⁷ of the coordinates' magnitude in its dot products, which on long
    /// thin triangles far from the origin can misplace the point by far more (a point inside
    /// a triangle reported at a distance from it); measures of near-exact geometry (the
    /// decimation metrics) need this one.
    pub fn closest_f64(&self, p: [f64; 3]) -> Option<Closest64> {
        let q = DVec3::from(p);
        let mut best_point = DVec3::ZERO;
        let mut best_bary = [0.0f64; 3];
        let boxes = |node: &Node4| {
            let lanes = |v: Vec4| v.to_array().map(|x| x as f64);
            let (lx, ly, lz) = (lanes(node.min_x), lanes(node.min_y), lanes(node.min_z));
            let (hx, hy, hz) = (lanes(node.max_x), lanes(node.max_y), lanes(node.max_z));
            std::array::from_fn(|k| {
                let dx = (lx[k] - q.x).max(q.x - hx[k]).max(0.0);
                let dy = (ly[k] - q.y).max(q.y - hy[k]).max(0.0);
                let dz = (lz[k] - q.z).max(q.z - hz[k]).max(0.0);
                dx * dx + dy * dy + dz * dz
            })
        };
        let leaf = |t: [Vec3A; 3], best: f64, first: bool| {
            let [a, b, c] = t.map(|x| x.as_dvec3());
            let (cp, bary) = closest_on_triangle_f64(q, a, b, c);
            let dist = (cp - q).length_squared();
            (dist < best || (dist == best && first)).then(|| {
                best_point = cp;
                best_bary = bary;
                dist
            })
        };
        let (dist_sq, entry) = self.walk(f64::INFINITY, boxes, leaf)?;
        Some(Closest64 { dist_sq, triangle: self.order[entry], point: best_point.to_array(), bary: best_bary })
    }

    /// The nearest-first walk of both queries: `boxes` gives the squared distances of the
    /// query to a node's four child boxes, `leaf(corners, best, first)` tests one triangle
    /// against the best squared distance so far (`first`: none found yet) and returns its
    /// own when it takes the lead. Returns the best distance and its entry in `corners`.
    #[inline(always)]
    fn walk<D: Dist>(
        &self,
        bound: D,
        boxes: impl Fn(&Node4) -> [D; 4],
        mut leaf: impl FnMut([Vec3A; 3], D, bool) -> Option<D>,
    ) -> Option<(D, usize)> {
        if self.order.is_empty() {
            return None;
        }
        let mut best = bound;
        let mut best_entry = u32::MAX;
        // A fixed array covers every tree the SAH builds in practice; a degenerate tree
        // deeper than that gets a heap stack instead of a wrong answer.
        let mut small = [(0u32, D::ZERO); 96];
        let mut large = Vec::new();
        let stack: &mut [(u32, D)] = if 3 * self.depth + 4 < small.len() {
            &mut small
        } else {
            large.resize(3 * self.depth + 4, (0, D::ZERO));
            &mut large
        };
        let mut sp = 0usize;
        let mut node_idx = 0u32;
        loop {
            let node = &self.nodes4[node_idx as usize];
            let d = boxes(node);
            // Leaves are tested at once (they tighten `best`), inner children kept for
            // descending nearest first. Sorting the four slots by distance first was
            // measured slower than this.
            let mut inner = [(0u32, D::ZERO); 4];
            let mut n_inner = 0;
            for k in 0..4 {
                if !(d[k] <= best) || node.count[k] == EMPTY {
                    continue;
                }
                if node.count[k] == 0 {
                    inner[n_inner] = (node.child[k], d[k]);
                    n_inner += 1;
                    continue;
                }
                let s = node.child[k] as usize;
                for e in s..s + node.count[k] as usize {
                    if let Some(dist) = leaf(self.corners[e], best, best_entry == u32::MAX) {
                        best = dist;
                        best_entry = e as u32;
                    }
                }
            }
            // Sort the inner candidates farthest first, push all but the nearest.
            let inner = &mut inner[..n_inner];
            inner.sort_unstable_by(|a, b| b.1.total_cmp(&a.1));
            let mut next = None;
            for (k, &(child, dist)) in inner.iter().enumerate() {
                if dist > best {
                    continue;
                }
                if k + 1 == n_inner {
                    next = Some(child);
                } else {
                    stack[sp] = (child, dist);
                    sp += 1;
                }
            }
            if let Some(child) = next {
                node_idx = child;
                continue;
            }
            // Pop the next subtree that can still hold something nearer.
            loop {
                if sp == 0 {
                    return (best_entry != u32::MAX).then_some((best, best_entry as usize));
                }
                sp -= 1;
                // The box distance was computed when the node was pushed; `best` can only
                // have shrunk since.
                let (candidate, dist) = stack[sp];
                if dist <= best {
                    node_idx = candidate;
                    break;
                }
            }
        }
    }

    /// Unsigned distance to the mesh (infinite for a mesh without triangles).
    pub fn distance(&self, p: [f32; 3]) -> f32 {
        self.closest(p).map_or(f32::INFINITY, |c| c.dist_sq.sqrt())
    }
}

fn half_area(n: &Node) -> f32 {
    let d = [0, 1, 2].map(|k| (n.max[k] - n.min[k]).max(0.0));
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// Collapses the binary tree into a 4-wide one: each 4-wide node takes the up to four
/// largest descendants reachable by opening inner children of its binary node. Returns
/// the nodes (root first) and the depth.
fn collapse_to_4_wide(bin: &[Node]) -> (Vec<Node4>, usize) {
    let empty = Node4 {
        min_x: Vec4::INFINITY,
        min_y: Vec4::INFINITY,
        min_z: Vec4::INFINITY,
        max_x: Vec4::NEG_INFINITY,
        max_y: Vec4::NEG_INFINITY,
        max_z: Vec4::NEG_INFINITY,
        child: [0; 4],
        count: [EMPTY; 4],
    };
    let mut out = vec![empty];
    if bin.len() == 1 && bin[0].count == 0 {
        // No triangles: a root whose slots are all empty.
        return (out, 1);
    }
    let mut depth = 0;
    // (binary node, 4-wide slot, level); a binary leaf at the root becomes one leaf child.
    let mut todo = vec![(0usize, 0usize, 1usize)];
    while let Some((b, slot, level)) = todo.pop() {
        depth = depth.max(level);
        let mut kids: Vec<usize> =
            if bin[b].count > 0 { vec![b] } else { vec![bin[b].start as usize, bin[b].start as usize + 1] };
        while kids.len() < 4 {
            let open = kids
                .iter()
                .enumerate()
                .filter(|(_, &k)| bin[k].count == 0)
                .max_by(|a, b| half_area(&bin[*a.1]).total_cmp(&half_area(&bin[*b.1])));
            let Some((pos, &k)) = open else { break };
            kids.swap_remove(pos);
            kids.push(bin[k].start as usize);
            kids.push(bin[k].start as usize + 1);
        }
        let mut node = empty;
        let (mut nx, mut ny, mut nz) = (node.min_x.to_array(), node.min_y.to_array(), node.min_z.to_array());
        let (mut xx, mut xy, mut xz) = (node.max_x.to_array(), node.max_y.to_array(), node.max_z.to_array());
        for (i, &k) in kids.iter().enumerate() {
            let n = &bin[k];
            [nx[i], ny[i], nz[i]] = n.min;
            [xx[i], xy[i], xz[i]] = n.max;
            if n.count > 0 {
                node.child[i] = n.start;
                node.count[i] = n.count;
            } else {
                let idx = out.len();
                out.push(empty);
                node.child[i] = idx as u32;
                node.count[i] = 0;
                todo.push((k, idx, level + 1));
            }
        }
        node.min_x = Vec4::from_array(nx);
        node.min_y = Vec4::from_array(ny);
        node.min_z = Vec4::from_array(nz);
        node.max_x = Vec4::from_array(xx);
        node.max_y = Vec4::from_array(xy);
        node.max_z = Vec4::from_array(xz);
        out[slot] = node;
    }
    (out, depth)
}

/// Partitions `ids` by the best binned-SAH plane; returns the split position, or `None`
/// when no plane separates the centroids.
fn sah_split(ids: &mut [u32], centroids: &[Vec3A], boxes: &[(Vec3A, Vec3A)]) -> Option<usize> {
    let (clo, chi) = ids.iter().fold((Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY)), |(lo, hi), &t| {
        (lo.min(centroids[t as usize]), hi.max(centroids[t as usize]))
    });
    let extent = chi - clo;
    let mut best: Option<(f32, usize, f32)> = None; // (cost, axis, plane)
    for axis in 0..3 {
        if extent[axis] <= 0.0 {
            continue;
        }
        let mut count = [0usize; BINS];
        let mut bounds = [(Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY)); BINS];
        let scale = BINS as f32 / extent[axis];
        for &t in ids.iter() {
            let b = (((centroids[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
            count[b] += 1;
            bounds[b].0 = bounds[b].0.min(boxes[t as usize].0);
            bounds[b].1 = bounds[b].1.max(boxes[t as usize].1);
        }
        let area = |lo: Vec3A, hi: Vec3A| {
            let d = (hi - lo).max(Vec3A::ZERO);
            d.x * d.y + d.y * d.z + d.z * d.x
        };
        // Sweep from the left and from the right to cost every plane between bins.
        let mut left_cost = [0f32; BINS];
        let (mut lo, mut hi, mut n) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY), 0usize);
        for i in 0..BINS - 1 {
            lo = lo.min(bounds[i].0);
            hi = hi.max(bounds[i].1);
            n += count[i];
            left_cost[i] = if n > 0 { area(lo, hi) * n as f32 } else { 0.0 };
        }
        let (mut lo, mut hi, mut n) = (Vec3A::splat(f32::INFINITY), Vec3A::splat(f32::NEG_INFINITY), 0usize);
        for i in (1..BINS).rev() {
            lo = lo.min(bounds[i].0);
            hi = hi.max(bounds[i].1);
            n += count[i];
            let left_n: usize = count[..i].iter().sum();
            if n == 0 || left_n == 0 {
                continue;
            }
            let cost = left_cost[i - 1] + area(lo, hi) * n as f32;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, clo[axis] + i as f32 / scale));
            }
        }
    }
    let (_, axis, plane) = best?;
    let scale = BINS as f32 / extent[axis];
    // Partition with the same bin arithmetic as the costing, so both sides are non-empty.
    let bin_of = |t: u32| (((centroids[t as usize][axis] - clo[axis]) * scale) as usize).min(BINS - 1);
    let split_bin = ((plane - clo[axis]) * scale).round() as usize;
    let mut i = 0;
    let mut j = ids.len();
    while i < j {
        if bin_of(ids[i]) < split_bin {
            i += 1;
        } else {
            j -= 1;
            ids.swap(i, j);
        }
    }
    (i > 0 && i < ids.len()).then_some(i)
}

/// The triangle test in both precisions, one body: `$V` the vector type, `$S` its scalar.
macro_rules! closest_on_triangle_in {
    ($(#[$doc:meta])* $name:ident, $degenerate:ident, $V:ty, $S:ty) => {
        $(#[$doc])*
        #[inline]
        pub fn $name(p: $V, a: $V, b: $V, c: $V) -> ($V, [$S; 3]) {
            let ab = b - a;
            let ac = c - a;
            let ap = p - a;
            let d1 = ab.dot(ap);
            let d2 = ac.dot(ap);
            if d1 <= 0.0 && d2 <= 0.0 {
                return (a, [1.0, 0.0, 0.0]);
            }
            let bp = p - b;
            let d3 = ab.dot(bp);
            let d4 = ac.dot(bp);
            if d3 >= 0.0 && d4 <= d3 {
                return (b, [0.0, 1.0, 0.0]);
            }
            let vc = d1 * d4 - d3 * d2;
            if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
                let v = d1 / (d1 - d3);
                return (a + ab * v, [1.0 - v, v, 0.0]);
            }
            let cp = p - c;
            let d5 = ab.dot(cp);
            let d6 = ac.dot(cp);
            if d6 >= 0.0 && d5 <= d6 {
                return (c, [0.0, 0.0, 1.0]);
            }
            let vb = d5 * d2 - d1 * d6;
            if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
                let w = d2 / (d2 - d6);
                return (a + ac * w, [1.0 - w, 0.0, w]);
            }
            let va = d3 * d6 - d5 * d4;
            if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
                let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
                return (b + (c - b) * w, [0.0, 1.0 - w, w]);
            }
            let sum = va + vb + vc;
            if sum.abs() <= <$S>::MIN_POSITIVE || !sum.is_finite() {
                // Degenerate (zero-area) triangle that slipped past the region tests: take the best
                // of its edges.
                return $degenerate(p, a, b, c);
            }
            let denom = 1.0 / sum;
            let v = vb * denom;
            let w = vc * denom;
            (a + ab * v + ac * w, [1.0 - v - w, v, w])
        }

        fn $degenerate(p: $V, a: $V, b: $V, c: $V) -> ($V, [$S; 3]) {
            let seg = |x: $V, y: $V| {
                let d = y - x;
                let len = d.length_squared();
                let t = if len > 0.0 { ((p - x).dot(d) / len).clamp(0.0, 1.0) } else { 0.0 };
                (x + d * t, t)
            };
            let (p_ab, t_ab) = seg(a, b);
            let (p_bc, t_bc) = seg(b, c);
            let (p_ca, t_ca) = seg(c, a);
            let cands = [(p_ab, [1.0 - t_ab, t_ab, 0.0]), (p_bc, [0.0, 1.0 - t_bc, t_bc]), (p_ca, [t_ca, 0.0, 1.0 - t_ca])];
            let mut best = cands[0];
            for c in &cands[1..] {
                if (c.0 - p).length_squared() < (best.0 - p).length_squared() {
                    best = *c;
                }
            }
            best
        }
    };
}

closest_on_triangle_in!(
    /// Closest point on triangle `abc` to `p` and its barycentrics (Ericson, Real-Time
    /// Collision Detection, 5.1.5). A vertex region returns an exact unit barycentric and an
    /// edge region an exact zero, which the signed-distance code relies on to pick the
    /// pseudo-normal of the feature.
    closest_on_triangle,
    closest_on_degenerate,
    Vec3A,
    f32
);

closest_on_triangle_in!(
    /// [`closest_on_triangle`] in f64 (see [`TriangleBvh::closest_f64`]).
    closest_on_triangle_f64,
    closest_on_degenerate_f64,
    DVec3,
    f64
);

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A random triangle soup plus a jittered sphere, so that the tree sees both clutter and
    /// a closed surface.
    pub(crate) fn random_mesh(seed: u64, n_tris: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut pos = Vec::new();
        let mut tris = Vec::new();
        for _ in 0..n_tris {
            let c: [f32; 3] = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let base = pos.len() as u32;
            for _ in 0..3 {
                pos.push([
                    c[0] + rng.random_range(-0.2..0.2),
                    c[1] + rng.random_range(-0.2..0.2),
                    c[2] + rng.random_range(-0.2..0.2),
                ]);
            }
            tris.push([base, base + 1, base + 2]);
        }
        // A degenerate (collinear) triangle and a repeated one.
        let base = pos.len() as u32;
        pos.extend([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [1.0, 1.0, 1.0]]);
        tris.push([base, base + 1, base + 2]);
        tris.push(tris[0]);
        (pos, tris)
    }

    pub(crate) fn brute_force(pos: &[[f32; 3]], tris: &[[u32; 3]], p: [f32; 3]) -> f32 {
        let q = Vec3A::from(p);
        tris.iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Vec3A::from(pos[i as usize]));
                (closest_on_triangle(q, a, b, c).0 - q).length_squared()
            })
            .fold(f32::INFINITY, f32::min)
    }

    #[test]
    fn closest_matches_brute_force_on_random_meshes() {
        for seed in 0..4 {
            let (pos, tris) = random_mesh(seed, 300 + 200 * seed as usize);
            let bvh = TriangleBvh::new(&pos, &tris);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(100 + seed);
            for _ in 0..500 {
                let p = [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
                let c = bvh.closest(p).unwrap();
                let bf = brute_force(&pos, &tris, p);
                assert_eq!(c.dist_sq, bf, "seed {seed} query {p:?}");
                // The reported point lies on the reported triangle at the reported barycentrics.
                let [a, b, cc] = tris[c.triangle as usize].map(|i| Vec3A::from(pos[i as usize]));
                let from_bary = a * c.bary[0] + b * c.bary[1] + cc * c.bary[2];
                assert!((from_bary - Vec3A::from(c.point)).length() < 1e-5);
                assert!(((Vec3A::from(c.point) - Vec3A::from(p)).length_squared() - c.dist_sq).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn closest_f64_matches_brute_force_in_f64_and_the_f32_query() {
        for seed in 0..3 {
            let (pos, tris) = random_mesh(seed, 300 + 200 * seed as usize);
            let bvh = TriangleBvh::new(&pos, &tris);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(200 + seed);
            for _ in 0..300 {
                let p: [f64; 3] =
                    [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)];
                let c = bvh.closest_f64(p).unwrap();
                let q = glam::DVec3::from(p);
                let bf = tris
                    .iter()
                    .map(|t| {
                        let [a, b, cc] = t.map(|i| Vec3A::from(pos[i as usize]).as_dvec3());
                        (closest_on_triangle_f64(q, a, b, cc).0 - q).length_squared()
                    })
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(c.dist_sq, bf, "seed {seed} query {p:?}");
                let [a, b, cc] = tris[c.triangle as usize].map(|i| Vec3A::from(pos[i as usize]).as_dvec3());
                let from_bary = a * c.bary[0] + b * c.bary[1] + cc * c.bary[2];
                assert!((from_bary - glam::DVec3::from(c.point)).length() < 1e-12);
                let f = bvh.closest(p.map(|x| x as f32)).unwrap();
                assert!((f.dist_sq as f64 - c.dist_sq).abs() < 1e-5, "f32 {} f64 {}", f.dist_sq, c.dist_sq);
            }
        }
        assert!(TriangleBvh::new(&[[0.0; 3]], &[]).closest_f64([1.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn closest_within_respects_the_bound() {
        let (pos, tris) = random_mesh(7, 200);
        let bvh = TriangleBvh::new(&pos, &tris);
        let p = [5.0, 5.0, 5.0];
        let d = bvh.closest(p).unwrap().dist_sq;
        assert!(bvh.closest_within(p, d * 0.99).is_none());
        assert_eq!(bvh.closest_within(p, d * 1.01).unwrap().dist_sq, d);
    }

    #[test]
    fn empty_and_out_of_range_triangles() {
        let bvh = TriangleBvh::new(&[[0.0; 3]], &[]);
        assert!(bvh.closest([1.0, 0.0, 0.0]).is_none());
        let bvh = TriangleBvh::new(&[[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], &[[0, 1, 2], [0, 1, 9]]);
        assert_eq!(bvh.triangle_count(), 1);
        assert_eq!(bvh.closest([0.2, 0.2, 1.0]).unwrap().dist_sq, 1.0);
    }

    #[test]
    fn triangle_regions_give_exact_barycentrics() {
        let (a, b, c) = (Vec3A::ZERO, Vec3A::X, Vec3A::Y);
        assert_eq!(closest_on_triangle(Vec3A::new(-1.0, -1.0, 0.3), a, b, c).1, [1.0, 0.0, 0.0]);
        let (p, bary) = closest_on_triangle(Vec3A::new(0.5, -1.0, 0.0), a, b, c);
        assert_eq!((p, bary[2]), (Vec3A::new(0.5, 0.0, 0.0), 0.0));
        let (p, bary) = closest_on_triangle(Vec3A::new(0.25, 0.25, 2.0), a, b, c);
        assert_eq!(p, Vec3A::new(0.25, 0.25, 0.0));
        assert!(bary.iter().all(|&x| x > 0.0));
    }
}
