//! [`priorities_both_ways`] (and `plan_both_ways` for the tests): [`super::plan_collapse`] for
//! four edges at once in AVX registers.
//!
//! Planning is a large share of the pass: every edge once at the ranking, then about
//! seven edges per collapse (the survivor's), each a quadric sum, three evaluations and a 3×3
//! solve. Doubling every plan (a probe, the second result discarded) raised the time of the
//! whole call by about 30 % over the shared meshes. Here each arithmetic step runs on four
//! edges in one instruction. Measured (BENCH_SPEED, alternated rounds, shared meshes): the
//! ranking phase takes about 25 % less time and the whole call about 3 % less; in the collapse
//! loop, where the seven plans of a collapse overlap with the rest of its work, the time is the
//! same within the noise.
//!
//! Hand-written intrinsics rather than arrays left to the auto-vectoriser: written as
//! `[f64; 4]` lanes, the compiler kept every operation scalar (4× the work, 30 % slower). The
//! lanes do exactly the operations of [`Quadric::sum`], [`Quadric::eval`],
//! [`Quadric::minimizer`] and [`Quadric::eval_at_minimizer`], in their order and without fusing:
//! IEEE add, sub, mul and div give the same bits in a vector lane as in a scalar register. The
//! one operation that could differ is `max(x, 0)`, in the sign of a zero result (see [`max0`]),
//! which the costs never have. So every plan equals the scalar one bit for bit (tests
//! `lane_plans_equal_the_scalar_plans` and `avx2_build_matches_the_baseline_build_bit_for_bit`).
//!
//! [`Quadric::sum`]: crate::quadric::Quadric::sum
//! [`Quadric::eval`]: crate::quadric::Quadric::eval
//! [`Quadric::minimizer`]: crate::quadric::Quadric::minimizer
//! [`Quadric::eval_at_minimizer`]: crate::quadric::Quadric::eval_at_minimizer

use super::{Plan, Vert, Work, TIE_BREAK};
use crate::quadric::Quadric;
use std::arch::x86_64::{
    __m256d, _mm256_add_pd, _mm256_and_pd, _mm256_andnot_pd, _mm256_blendv_pd, _mm256_cmp_pd, _mm256_div_pd,
    _mm256_loadu_pd, _mm256_max_pd, _mm256_movemask_pd, _mm256_mul_pd, _mm256_permute2f128_pd, _mm256_set1_pd,
    _mm256_setzero_pd, _mm256_storeu_pd, _mm256_sub_pd, _mm256_unpackhi_pd, _mm256_unpacklo_pd, _CMP_EQ_OQ, _CMP_GT_OQ,
    _CMP_LE_OQ, _CMP_LT_OQ,
};

type X = __m256d;

#[inline]
#[target_feature(enable = "avx2")]
fn lanes(x: X) -> [f64; 4] {
    let mut out = [0.0; 4];
    // SAFETY: writes the four f64 of `out`.
    unsafe { _mm256_storeu_pd(out.as_mut_ptr(), x) };
    out
}

#[inline]
#[target_feature(enable = "avx2")]
fn add(a: X, b: X) -> X {
    _mm256_add_pd(a, b)
}

#[inline]
#[target_feature(enable = "avx2")]
fn sub(a: X, b: X) -> X {
    _mm256_sub_pd(a, b)
}

#[inline]
#[target_feature(enable = "avx2")]
fn mul(a: X, b: X) -> X {
    _mm256_mul_pd(a, b)
}

/// `max(e, 0)` as `f64::max(e, 0.0)`: a NaN lane gives 0 (the instruction returns its second
/// operand when either is NaN, or when both are zeros). For `e = −0` it gives +0, where Rust
/// leaves the sign of `f64::max`'s zero unspecified; a cost is never −0 (its constant term is a
/// sum of `w·d²` with `w ≥ 0`, at least +0, and `−0 + +0 = +0`).
#[inline]
#[target_feature(enable = "avx2")]
fn max0(e: X) -> X {
    _mm256_max_pd(e, _mm256_setzero_pd())
}

/// `a₀b₀ + a₁b₁ + a₂b₂`, summed left to right as [`crate::quadric::dot`] does.
#[inline]
#[target_feature(enable = "avx2")]
fn dot(a: [X; 3], b: [X; 3]) -> X {
    add(add(mul(a[0], b[0]), mul(a[1], b[1])), mul(a[2], b[2]))
}

/// [`crate::quadric::Quadric::eval`]; `a` holds a00, a01, a02, a11, a12, a22.
#[inline]
#[target_feature(enable = "avx2")]
fn eval(a: [X; 6], b: [X; 3], c: X, p: [X; 3]) -> X {
    let [a00, a01, a02, a11, a12, a22] = a;
    let [x, y, z] = p;
    let ax = add(add(mul(a00, x), mul(a01, y)), mul(a02, z));
    let ay = add(add(mul(a01, x), mul(a11, y)), mul(a12, z));
    let az = add(add(mul(a02, x), mul(a12, y)), mul(a22, z));
    let lin = mul(_mm256_set1_pd(2.0), dot(b, p));
    max0(add(add(dot(p, [ax, ay, az]), lin), c))
}

/// Transposes four rows of four: lane `l` of output `k` is element `k` of row `l`.
#[inline]
#[target_feature(enable = "avx2")]
fn transpose(r: [X; 4]) -> [X; 4] {
    let t0 = _mm256_unpacklo_pd(r[0], r[1]);
    let t1 = _mm256_unpackhi_pd(r[0], r[1]);
    let t2 = _mm256_unpacklo_pd(r[2], r[3]);
    let t3 = _mm256_unpackhi_pd(r[2], r[3]);
    [
        _mm256_permute2f128_pd::<0x20>(t0, t2),
        _mm256_permute2f128_pd::<0x20>(t1, t3),
        _mm256_permute2f128_pd::<0x31>(t0, t2),
        _mm256_permute2f128_pd::<0x31>(t1, t3),
    ]
}

// The layout `load_record` relies on (`Vert` and `Quadric` are `repr(C)`): `pos` at 0, the
// u32 pair `first, count` filling bytes 24–32, and the quadric's eleven f64 ending the record.
const _: () = {
    use std::mem::{offset_of, size_of};
    assert!(offset_of!(Vert, pos) == 0 && offset_of!(Vert, first) == 24 && offset_of!(Vert, count) == 28);
    assert!(offset_of!(Vert, q) == 8 * Q && size_of::<Quadric>() == 88);
    assert!(offset_of!(Vert, q) + size_of::<Quadric>() == size_of::<Vert>());
};

/// The f64 index of the quadric in a vertex record.
const Q: usize = 5;

/// Four consecutive f64 of a vertex record: from `pos` (which reads `pos` and the u32 pair
/// `first, count`: initialised bytes, never used as numbers) or from the quadric's
/// coefficient `k` (`k ≤ 7`). No read covers the padding after `flags`.
#[inline]
#[target_feature(enable = "avx2")]
fn load_record(v: &Vert, row: Row) -> X {
    let at = match row {
        Row::Pos => 0,
        Row::Quadric(k) => {
            assert!(k <= 7, "a read from coefficient {k} would pass the record's end");
            Q + k
        }
    };
    // SAFETY: `at` is 0 (bytes 0–32: `pos`, `first`, `count`) or within the quadric with four
    // coefficients left (asserted), by the layout checked above; `loadu` needs no alignment.
    unsafe { _mm256_loadu_pd((v as *const Vert as *const f64).add(at)) }
}

/// What [`load_record`] reads.
#[derive(Clone, Copy)]
enum Row {
    Pos,
    Quadric(usize),
}

/// The plans of four edges whose ends may each go into the other ([`super::both_ways`]),
/// equal bit for bit to [`super::plan_collapse`]'s (the tests compare them; the loop needs
/// only [`priorities_both_ways`]).
#[cfg(test)]
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn plan_both_ways(work: &Work, pairs: [(u32, u32); 4]) -> [Plan; 4] {
    plan_lanes::<true>(work, pairs)
}

/// The heap keys alone of `plan_both_ways`'s plans, which is all that ranking an edge needs
/// (the popped edge is planned again): a copy of its own without the placement's selection
/// and the unpacking of the plans.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn priorities_both_ways(work: &Work, pairs: [(u32, u32); 4]) -> [f64; 4] {
    plan_lanes::<false>(work, pairs).map(|p| p.priority)
}

/// `plan_both_ways`, with the placements (and the ends' order) only where `FULL`; else
/// their fields are zero.
#[inline]
#[target_feature(enable = "avx2")]
fn plan_lanes<const FULL: bool>(work: &Work, pairs: [(u32, u32); 4]) -> [Plan; 4] {
    let ends = pairs.map(|(u, v)| (&work.v[u as usize], &work.v[v as usize]));
    // Rows per lane: the summed quadric in three overlapping quarters (coefficients 0–3, 4–7
    // and 7–10, so no read passes its end) and both positions (the fourth element of a
    // position row is not a coordinate and is never used).
    let quarter = |k| ends.map(|(a, b)| add(load_record(a, Row::Quadric(k)), load_record(b, Row::Quadric(k))));
    let (qa, qb, qc) = (quarter(0), quarter(4), quarter(7));
    let [a00, a01, a02, a11] = transpose(qa);
    let [a12, a22, b0, b1] = transpose(qb);
    let [_, b2, c, w] = transpose(qc);
    let [pux, puy, puz, _] = transpose(ends.map(|(a, _)| load_record(a, Row::Pos)));
    let [pvx, pvy, pvz, _] = transpose(ends.map(|(_, b)| load_record(b, Row::Pos)));
    let (pu, pv) = ([pux, puy, puz], [pvx, pvy, pvz]);
    let (a, b) = ([a00, a01, a02, a11, a12, a22], [b0, b1, b2]);
    let e = [sub(pv[0], pu[0]), sub(pv[1], pu[1]), sub(pv[2], pu[2])];
    let len2 = dot(e, e);
    let cu = eval(a, b, c, pu);
    let cv = eval(a, b, c, pv);
    let half = _mm256_set1_pd(0.5);
    let mid = [mul(half, add(pu[0], pv[0])), mul(half, add(pu[1], pv[1])), mul(half, add(pu[2], pv[2]))];
    let cmid = eval(a, b, c, mid);
    // Quadric::minimizer, in every lane (an ill-conditioned lane is discarded below).
    let c00 = sub(mul(a11, a22), mul(a12, a12));
    let c01 = sub(mul(a02, a12), mul(a01, a22));
    let c02 = sub(mul(a01, a12), mul(a02, a11));
    let det = dot([a00, a01, a02], [c00, c01, c02]);
    let tr = add(add(a00, a11), a22);
    let bound = mul(mul(mul(_mm256_set1_pd(1e-9), tr), tr), tr);
    let c11 = sub(mul(a00, a22), mul(a02, a02));
    let c12 = sub(mul(a01, a02), mul(a00, a12));
    let c22 = sub(mul(a00, a11), mul(a01, a01));
    let inv = _mm256_div_pd(_mm256_set1_pd(-1.0), det);
    let pm = [mul(inv, dot([c00, c01, c02], b)), mul(inv, dot([c01, c11, c12], b)), mul(inv, dot([c02, c12, c22], b))];
    let cmin = max0(add(dot(b, pm), c));
    // The choices of plan_collapse as lane masks (all ones = true); an ordered comparison is
    // false on NaN, as the scalar `<`, `<=` and `>` are.
    let u_keeps = _mm256_cmp_pd::<_CMP_LT_OQ>(cu, cv);
    let best_cost = _mm256_blendv_pd(cv, cu, u_keeps);
    let best_pos: [X; 3] = std::array::from_fn(|k| _mm256_blendv_pd(pv[k], pu[k], u_keeps));
    // minimizer(): |det| > bound and every coordinate finite (x − x is 0 exactly for finite x).
    let zero = _mm256_setzero_pd();
    let abs_det = _mm256_andnot_pd(_mm256_set1_pd(-0.0), det);
    let mut solved = _mm256_cmp_pd::<_CMP_GT_OQ>(abs_det, bound);
    for x in pm {
        solved = _mm256_and_pd(solved, _mm256_cmp_pd::<_CMP_EQ_OQ>(sub(x, x), zero));
    }
    let d = [sub(pm[0], mid[0]), sub(pm[1], mid[1]), sub(pm[2], mid[2])];
    let near = _mm256_cmp_pd::<_CMP_LE_OQ>(dot(d, d), mul(_mm256_set1_pd(4.0), len2));
    let use_min = _mm256_and_pd(solved, near);
    let cand_cost = _mm256_blendv_pd(cmid, cmin, use_min);
    let cand_pos: [X; 3] = std::array::from_fn(|k| _mm256_blendv_pd(mid[k], pm[k], use_min));
    let better = _mm256_cmp_pd::<_CMP_LT_OQ>(cand_cost, mul(best_cost, _mm256_set1_pd(1.0 - 1e-9)));
    let cost = _mm256_blendv_pd(best_cost, cand_cost, better);
    let pos: [X; 3] = std::array::from_fn(|k| _mm256_blendv_pd(best_pos[k], cand_pos[k], better));
    let priority = add(cost, mul(mul(_mm256_set1_pd(TIE_BREAK), len2), w));
    let (cost, priority) = (lanes(cost), lanes(priority));
    if !FULL {
        return std::array::from_fn(|l| Plan {
            keep: 0,
            remove: 0,
            pos: [0.0; 3],
            cost: cost[l],
            priority: priority[l],
        });
    }
    let u_keeps = _mm256_movemask_pd(u_keeps);
    let pos = pos.map(|x| lanes(x));
    std::array::from_fn(|l| {
        let (u, v) = pairs[l];
        let (keep, remove) = if u_keeps & (1 << l) != 0 { (u, v) } else { (v, u) };
        Plan { keep, remove, pos: [pos[0][l], pos[1][l], pos[2][l]], cost: cost[l], priority: priority[l] }
    })
}
