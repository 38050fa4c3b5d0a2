//! The FA-QEM feature terms (thesis §5.3, DECIMATION.md), one function per term. Each returns
//! the quadric (or weight) that term contributes; `simplify::fill_quadrics` composes them into
//! the per-vertex `Q_gf + w_area·Q^A` following eqs. 5.5–5.6 (`Q = Σ w_i Q_i`).
//!
//! Units: every quadric is (area × squared distance), so that the terms' weights are
//! dimensionless and the same defaults work for a 5 cm toy and a 10 m scan.

use crate::quadric::{cross, dot, norm, normalize, scale, sub, Quadric};

/// Base term: the face's plane, weighted by its area (Garland–Heckbert). Area weighting makes
/// the cost independent of how finely a flat region was tessellated.
#[inline]
pub fn base_quadric(p0: [f64; 3], normal: [f64; 3], area: f64) -> Quadric {
    Quadric::from_point_normal(p0, normal, area)
}

/// Area-preservation term `Q^A` (Lindstrom–Turk style): the first-order change of the surface
/// area when the vertex moves, `(∇A · (p − x))²`. `area_gradient` is `∇A` at the vertex,
/// `Σ ½ n_f × (opposite edge)`, the area-weighted mean-curvature normal; it vanishes on flat
/// regions and grows with curvature, so it resists the shrinking of curved parts that plain
/// QEM shows at low resolution, without stiffening planes.
#[inline]
pub fn area_preservation_quadric(x: [f64; 3], area_gradient: [f64; 3], w_area: f64) -> Quadric {
    // The rank-1 quadric of an unnormalised plane: its weight is |∇A|², which has the units of
    // area × 1 as required; `w` is kept as 0 so the error normalisation stays area-based.
    let mut q = Quadric::from_point_normal(x, area_gradient, w_area);
    q.w = 0.0;
    q
}

/// Normal-alignment term: the tangent plane at the vertex, weighted by the vertex's area
/// (a third of its faces' area). It penalises moving the vertex off its smoothed normal
/// direction, which keeps smooth surfaces from faceting and rippling.
#[inline]
pub fn normal_alignment_quadric(x: [f64; 3], vertex_normal: [f64; 3], vertex_area: f64, w_normal: f64) -> Quadric {
    let mut q = Quadric::from_point_normal(x, vertex_normal, w_normal * vertex_area);
    q.w = 0.0;
    q
}

/// Boundary-curvature term for one feature edge (open border, UV seam or label boundary) in
/// one adjacent face, in units of |e|² so that it compares with the area-weighted base planes:
/// - the plane through the edge perpendicular to the face, weighted `w_plane_area +
///   w_boundary · κ̄`: `w_plane_area` is the Lindstrom–Turk planar-area term (the squared area
///   swept in the face plane when the edge moves sideways is exactly this quadric times
///   |e|²/4), the curvature part stiffens it where the line bends;
/// - at each end, the plane through that end across the line (normal along the edge), weighted
///   `w_boundary · κ_end`: where the feature line turns (a rectangle's corner, a notch in a hole's
///   rim) the vertex must not slide along the line, which the sideways plane alone allows (it
///   is the same plane on both sides of a corner whose faces are perpendicular to it, like a
///   box standing open on the floor). On straight lines κ = 0 and the line may still slide.
#[inline]
pub fn boundary_curvature_quadric(
    a: [f64; 3],
    b: [f64; 3],
    face_normal: [f64; 3],
    turning: [f64; 2],
    w_plane_area: f64,
    w_boundary: f64,
) -> Quadric {
    let e = sub(b, a);
    let len2 = dot(e, e);
    let Some(m) = normalize(cross(e, face_normal)) else {
        return Quadric::default();
    };
    let kappa = 0.5 * (turning[0] + turning[1]);
    let mut q = Quadric::from_point_normal(a, m, len2 * (w_plane_area + w_boundary * kappa));
    if w_boundary > 0.0 {
        if let Some(t) = normalize(e) {
            for (end, k) in [(a, turning[0]), (b, turning[1])] {
                if k > 0.0 {
                    q.add(&Quadric::from_point_normal(end, t, len2 * w_boundary * k));
                }
            }
        }
    }
    q.w = 0.0;
    q
}

/// Turning of a feature line at a vertex: 0 where it runs straight through, 1 at a right
/// angle, 2 where it folds back. `prev` and `next` are the two feature neighbours.
#[inline]
pub fn feature_line_turning(prev: [f64; 3], x: [f64; 3], next: [f64; 3]) -> f64 {
    match (normalize(sub(x, prev)), normalize(sub(next, x))) {
        (Some(d0), Some(d1)) => 1.0 - dot(d0, d1),
        _ => 1.0,
    }
}

/// Curvature weighting from dihedral angles: `1 + w_curvature · κ` with κ the largest
/// `1 − cos θ` over the vertex's edges (0 on a plane, 1 at a right-angled crease). Multiplies
/// all of the vertex's quadrics (eq. 5.5), so vertices on sharp edges and in high-curvature
/// regions are collapsed last.
#[inline]
pub fn curvature_weight(max_dihedral: f64, w_curvature: f64) -> f64 {
    1.0 + w_curvature * max_dihedral
}

/// Dihedral measure `1 − cos θ` between two unit face normals.
#[inline]
pub fn dihedral(n0: [f64; 3], n1: [f64; 3]) -> f64 {
    (1.0 - dot(n0, n1)).clamp(0.0, 2.0)
}

/// Interaction-region importance (receptacle tops, contact regions): a per-vertex multiplier
/// of the vertex's quadric, 1 being neutral.
#[inline]
pub fn interaction_importance(importance: f64) -> f64 {
    importance
}

/// `½ n × (c − b)`: the gradient of a triangle's area with respect to its corner `a`, for the
/// area-preservation term.
#[inline]
pub fn corner_area_gradient(unit_normal: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    scale(cross(unit_normal, sub(c, b)), 0.5)
}

/// Unit normal and area of a triangle; a zero normal for degenerate ones.
#[inline]
pub fn face_normal_area(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3]) -> ([f64; 3], f64) {
    let n = cross(sub(p1, p0), sub(p2, p0));
    let l = norm(n);
    if l > 0.0 && l.is_finite() {
        (scale(n, 1.0 / l), 0.5 * l)
    } else {
        ([0.0; 3], 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_gradient_points_towards_the_opposite_edge() {
        let n = [0.0, 0.0, 1.0];
        let g = corner_area_gradient(n, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        // Moving the corner at the origin away from the edge b–c (towards −x−y) grows the area.
        assert!((g[0] + 0.5).abs() < 1e-12 && (g[1] + 0.5).abs() < 1e-12 && g[2].abs() < 1e-12);
    }

    #[test]
    fn boundary_plane_holds_the_edge_sideways_only() {
        let q = boundary_curvature_quadric([0.0; 3], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0; 2], 1.0, 0.0);
        assert!(q.eval([0.5, 0.0, 0.0]) < 1e-15, "sliding along the edge is free");
        assert!(q.eval([0.5, 0.0, 0.3]) < 1e-15, "lifting off the face is the base term's job");
        assert!((q.eval([0.5, 0.2, 0.0]) - 0.04).abs() < 1e-12, "sideways costs |e|²·d²");
    }

    #[test]
    fn turning_ends_hold_along_the_line() {
        let q = boundary_curvature_quadric([0.0; 3], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0], 0.0, 2.0);
        // Sliding the corner end along the edge costs w_boundary·κ·|e|²·d²; the far end is free.
        assert!((q.eval([0.25, 0.0, 0.0]) - 2.0 * 0.0625).abs() < 1e-12);
        let straight = boundary_curvature_quadric([0.0; 3], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0], 0.0, 2.0);
        assert!(straight.eval([0.25, 0.0, 0.0]) < 1e-15);
    }

    #[test]
    fn straight_feature_lines_do_not_turn() {
        assert!(feature_line_turning([-1.0, 0.0, 0.0], [0.0; 3], [1.0, 0.0, 0.0]).abs() < 1e-12);
        assert!((feature_line_turning([-1.0, 0.0, 0.0], [0.0; 3], [0.0, 1.0, 0.0]) - 1.0).abs() < 1e-12);
    }
}
