//! Thesis Algorithm 2 (FA-QEM), phase by phase, over flat arrays:
//!
//! 1. [`validate`] the input (finite values, indices in range, attribute lengths);
//! 2. [`weld_wedges`]: vertices sharing a position (and label) become one geometric vertex with
//!    one attribute wedge per input vertex, so seams are split wedges, not split surfaces;
//! 3. [`build_adjacency`]: vertex → face lists, dropping faces that welding made degenerate;
//! 4. [`classify_vertices`]: border, seam, label-boundary and locked (non-manifold) vertices,
//!    the feature edges and the per-vertex curvature (dihedral angles, feature-line turning);
//! 5. [`fill_quadrics`]: the composite `Q_gf + w_area·Q^A` of each vertex from the terms;
//! 6. [`rank_edges`]: the cost and placement of every edge into a min-heap (with AVX2, four
//!    edges at a time: `simplify/lanes.rs`);
//! 7. [`collapse_edges`]: pop, re-check the constraints (link condition, feature edges,
//!    labels, wedge mapping, normal rotation), collapse, update the survivor's quadric and the
//!    costs of its edges; stale entries are skipped by version stamps (lazy invalidation);
//! 8. [`compact`]: the surviving faces and wedges as output arrays.
//!
//! Everything is allocated up front; the collapse loop only appends to the face-list store and
//! the queue.

use crate::quadric::{cross, dot, norm, normalize, sub, Quadric};
use crate::terms;

#[cfg(target_arch = "x86_64")]
mod lanes;
use crate::{DecimateError, Decimated, MeshView, Report, Settings, Stop, Target, Weights};

const BORDER: u8 = 1;
const SEAM: u8 = 2;
const LABEL: u8 = 4;
const FEATURE: u8 = BORDER | SEAM | LABEL;
const LOCKED: u8 = 8;
const DEAD: u8 = 128;

const NONE: u32 = u32::MAX;

/// Algorithm 2 over the whole mesh at once: one queue, strictly cheapest collapse first.
pub fn decimate_greedy(mesh: &MeshView, settings: &Settings) -> Result<Decimated, DecimateError> {
    validate(mesh, settings)?;
    Ok(decimate_validated(mesh, settings, false))
}

/// The greedy pass over a mesh that [`validate`] accepted: a whole mesh (`tile == false`) or
/// one tile of a larger mesh, whose locked vertices are the tile borders.
pub(crate) fn decimate_validated(mesh: &MeshView, settings: &Settings, tile: bool) -> Decimated {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { decimate_validated_avx2(mesh, settings, tile) };
    }
    decimate_validated_body(mesh, settings, tile, false)
}

/// [`decimate_validated`] compiled for AVX2 (three-operand, 256-bit instructions: about 4 %
/// less time over the shared meshes, docs/decimation.md "Speed"). Floating-point results are
/// the same bit for bit: the compiler never fuses or reorders float operations, whatever the
/// target (tested below).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn decimate_validated_avx2(mesh: &MeshView, settings: &Settings, tile: bool) -> Decimated {
    decimate_validated_body(mesh, settings, tile, true)
}

/// The pass itself. It and the phase functions it calls are `#[inline(always)]` so that each of
/// the two copies above holds the whole pass: a phase left out of line would be compiled once,
/// for the baseline target, and the AVX2 copy would call it.
///
/// `lanes`: plan the edges four at a time (`lanes::priorities_both_ways`) when the CPU has AVX2
/// (checked here, whoever asks).
#[inline(always)]
fn decimate_validated_body(mesh: &MeshView, settings: &Settings, tile: bool, lanes: bool) -> Decimated {
    let mut work = Work::new(mesh, settings, tile);
    #[cfg(target_arch = "x86_64")]
    {
        work.lanes = lanes && std::arch::is_x86_feature_detected!("avx2");
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = lanes;
    let target_faces = work.target_faces(settings.target, mesh.triangles.len());
    let max_error = match settings.target {
        Target::MaxError(e) => Some(e),
        _ => None,
    };
    let mut clock = PhaseClock::start();
    let heap = rank_edges(&mut work);
    clock.lap(Phase::Rank);
    let (stop, collapses) = collapse_edges(&mut work, heap, target_faces, max_error);
    clock.lap(Phase::Collapse);
    if work.refit && collapses > 0 {
        refit(&mut work, mesh);
    }
    clock.lap(Phase::Refit);
    let out = compact(&work, mesh, settings, target_faces, stop, collapses);
    clock.lap(Phase::Compact);
    out
}

/// The phases of [`decimate_validated`] after validation, for [`take_phase_times`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Weld,
    Adjacency,
    Classify,
    Quadrics,
    Rank,
    Collapse,
    Refit,
    Compact,
}

/// The number of [`Phase`]s.
pub const PHASES: usize = 8;

impl Phase {
    pub const ALL: [Phase; PHASES] = [
        Phase::Weld,
        Phase::Adjacency,
        Phase::Classify,
        Phase::Quadrics,
        Phase::Rank,
        Phase::Collapse,
        Phase::Refit,
        Phase::Compact,
    ];

    pub fn name(self) -> &'static str {
        ["weld", "adjacency", "classify", "quadrics", "rank", "collapse loop", "refit", "compact"][self as usize]
    }
}

thread_local! {
    static PHASE_SECONDS: std::cell::Cell<[f64; PHASES]> = const { std::cell::Cell::new([0.0; PHASES]) };
}

/// Wall seconds spent in each [`Phase`] by the decimations run on this thread (every tile and
/// finishing pass included) since the last call, which resets them: for profiling the
/// phases apart (`bench_decimate`'s phase table). Costs two clock reads per phase.
pub fn take_phase_times() -> [f64; PHASES] {
    PHASE_SECONDS.with(|c| c.replace([0.0; PHASES]))
}

struct PhaseClock(std::time::Instant);

impl PhaseClock {
    fn start() -> Self {
        PhaseClock(std::time::Instant::now())
    }

    fn lap(&mut self, phase: Phase) {
        let now = std::time::Instant::now();
        let dt = (now - self.0).as_secs_f64();
        self.0 = now;
        PHASE_SECONDS.with(|c| {
            let mut t = c.get();
            t[phase as usize] += dt;
            c.set(t);
        });
    }
}

/// Phase 1: everything the loop relies on without checking again.
pub fn validate(mesh: &MeshView, settings: &Settings) -> Result<(), DecimateError> {
    let n = mesh.positions.len();
    if n >= NONE as usize {
        return Err(DecimateError::TooManyVertices(n));
    }
    for (vertex, p) in mesh.positions.iter().enumerate() {
        if !p.iter().all(|x| x.is_finite()) {
            return Err(DecimateError::NonFinitePosition { vertex, value: *p });
        }
    }
    for (triangle, t) in mesh.triangles.iter().enumerate() {
        for &index in t {
            if index as usize >= n {
                return Err(DecimateError::IndexOutOfRange { triangle, index, vertex_count: n });
            }
        }
    }
    fn check_len(attribute: &'static str, len: Option<usize>, n: usize) -> Result<(), DecimateError> {
        match len {
            Some(len) if len != n => Err(DecimateError::AttributeLength { attribute, len, vertex_count: n }),
            _ => Ok(()),
        }
    }
    check_len("colors", mesh.colors.map(|c| c.len()), n)?;
    check_len("uvs", mesh.uvs.map(|c| c.len()), n)?;
    check_len("labels", mesh.labels.map(|c| c.len()), n)?;
    check_len("importance", mesh.importance.map(|c| c.len()), n)?;
    check_len("locked", mesh.locked.map(|c| c.len()), n)?;
    if let Some(colors) = mesh.colors {
        if let Some(vertex) = colors.iter().position(|c| !c.iter().all(|x| x.is_finite())) {
            return Err(DecimateError::NonFiniteAttribute { attribute: "color", vertex });
        }
    }
    if let Some(uvs) = mesh.uvs {
        if let Some(vertex) = uvs.iter().position(|c| !c.iter().all(|x| x.is_finite())) {
            return Err(DecimateError::NonFiniteAttribute { attribute: "uv", vertex });
        }
    }
    if let Some(imp) = mesh.importance {
        if let Some(vertex) = imp.iter().position(|x| !x.is_finite()) {
            return Err(DecimateError::NonFiniteAttribute { attribute: "importance", vertex });
        }
        if let Some(vertex) = imp.iter().position(|&x| x < 0.0) {
            return Err(DecimateError::NegativeImportance { vertex, value: imp[vertex] });
        }
    }
    let w = settings.weights;
    for (key, v) in [
        ("area", w.area),
        ("plane_area", w.plane_area),
        ("boundary", w.boundary),
        ("normal", w.normal),
        ("curvature", w.curvature),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(DecimateError::Setting {
                key: format!("weights.{key}"),
                reason: format!("{v} must be finite and >= 0"),
            });
        }
    }
    match settings.target {
        Target::Ratio(r) if !(r > 0.0 && r <= 1.0) => {
            return Err(DecimateError::Setting { key: "ratio".into(), reason: format!("{r} must be in (0, 1]") })
        }
        Target::MaxError(e) if !(e >= 0.0 && e.is_finite()) => {
            return Err(DecimateError::Setting {
                key: "max_error".into(),
                reason: format!("{e} must be finite and >= 0"),
            })
        }
        _ => {}
    }
    let a = settings.max_normal_rotation_deg;
    if !(a > 0.0 && a <= 180.0) {
        return Err(DecimateError::Setting {
            key: "max_normal_rotation_deg".into(),
            reason: format!("{a} must be in (0, 180]"),
        });
    }
    Ok(())
}

/// One geometric vertex: everything a collapse reads about a vertex in one 128-byte record
/// (two cache lines), because the collapse order follows the costs and so jumps across the
/// mesh: with one array per field, each neighbour visited cost one cache miss per field.
#[repr(C, align(64))]
#[derive(Clone, Copy, Default)]
pub(crate) struct Vert {
    pos: [f64; 3],
    /// This vertex's face list: `refs[first..first + count]`.
    first: u32,
    count: u32,
    label: u32,
    flags: u8,
    q: Quadric,
}

/// One face: its geometric vertices (`NONE` marks a collapsed face), its wedges, and its unit
/// normal at input (zero for slivers; quantised to 1/32767, ample for the rotation limit) in
/// one aligned 32-byte record, read in one access per visit.
#[repr(C, align(32))]
#[derive(Clone, Copy)]
pub(crate) struct Face {
    geo: [u32; 3],
    wedge: [u32; 3],
    n0: [i16; 3],
}

impl Face {
    #[inline]
    fn normal0(&self) -> [f64; 3] {
        self.n0.map(|x| x as f64 * (1.0 / 32767.0))
    }
}

/// The working state: wedges (input vertices) and geometric vertices, faces over wedges.
pub(crate) struct Work {
    // Per wedge.
    geo: Vec<u32>,
    colors: Vec<[f32; 4]>,
    uvs: Vec<[f32; 2]>,
    /// Whether attribute wedges are tracked; without attributes every geometric vertex has a
    /// single wedge and the wedge mapping check is skipped.
    wedged: bool,
    has_labels: bool,
    /// This mesh is one tile of a larger one ([`crate::parallel`]): its locked vertices may
    /// have faces in the neighbouring tiles, which the link condition must allow for.
    tile: bool,
    /// This pass ends with [`refit`] (the setting, and not a tile), so [`fill_quadrics`] keeps
    /// the samples' weights and normals.
    refit: bool,
    /// Plans may use `lanes::plan_both_ways`: set only where the CPU has AVX2.
    lanes: bool,
    // Per geometric vertex.
    rep: Vec<u32>,
    v: Vec<Vert>,
    /// Version stamps (16 bits, as in the queue entries): a small array of its own so that the
    /// staleness test of every popped entry stays in cache.
    stamp: Vec<u16>,
    mark: Vec<u32>,
    mark_counter: u32,
    /// Where each vertex went: the survivor of the collapse that removed it (itself while
    /// alive), for [`refit`]; written in every pass (one store a collapse, no branch).
    parent: Vec<u32>,
    /// Each input vertex's weight as a sample of the surface in [`refit`]: a third of its
    /// faces' area, times its interaction importance (empty unless `refit`).
    sample_weight: Vec<f64>,
    /// Each input vertex's normal, not normalised: the sum of its faces' normals times their
    /// area, for [`refit`] (empty unless `refit`).
    sample_normal: Vec<[f32; 3]>,
    refs: Vec<u32>,
    /// Every edge once as (lower end, higher end), listed by [`classify_vertices`] for the
    /// first [`rank_edges`], which takes it: that scan of every vertex's faces is then done once.
    edges: Vec<[u32; 2]>,
    // Per face.
    faces: Vec<Face>,
    /// Scratch buffers for the stars of a collapse's two ends, less the faces on the edge:
    /// the first `n_remove` / `n_keep` entries ([`gather_star`]).
    star_remove: Vec<StarFace>,
    star_keep: Vec<StarFace>,
    n_remove: usize,
    n_keep: usize,
    /// The neighbours of a collapse's two ends, each once (neither end itself): the first
    /// `ring_len` entries, listed by [`check_stars`] for [`push_edges_of`].
    ring: Vec<u32>,
    ring_len: usize,
    alive_faces: usize,
    degenerate_dropped: usize,
    diagonal: f64,
    cos_max_rotation: f64,
    max_error_done: f64,
}

impl Work {
    #[inline(always)]
    fn new(mesh: &MeshView, settings: &Settings, tile: bool) -> Work {
        let mut clock = PhaseClock::start();
        let mut work = weld_wedges(mesh, settings);
        work.tile = tile;
        // A tile's vertices are refitted once, in the finishing pass over the stitched tiles.
        work.refit = settings.refit && !tile;
        clock.lap(Phase::Weld);
        build_adjacency(&mut work, mesh);
        clock.lap(Phase::Adjacency);
        let features = classify_vertices(&mut work);
        clock.lap(Phase::Classify);
        fill_quadrics(&mut work, mesh, &settings.weights, &features);
        clock.lap(Phase::Quadrics);
        work
    }

    fn target_faces(&self, target: Target, input_faces: usize) -> usize {
        match target {
            Target::Ratio(r) => (r * input_faces as f64).round() as usize,
            Target::Faces(n) => n,
            Target::MaxError(_) => 0,
        }
    }

    #[inline]
    fn next_mark(&mut self) -> u32 {
        self.mark_counter = self.mark_counter.wrapping_add(1);
        if self.mark_counter == 0 {
            self.mark.iter_mut().for_each(|m| *m = 0);
            self.mark_counter = 1;
        }
        self.mark_counter
    }

    #[inline]
    fn faces_of(&self, v: u32) -> std::ops::Range<usize> {
        let s = self.v[v as usize].first as usize;
        s..s + self.v[v as usize].count as usize
    }

    /// The corner of face `f` at geometric vertex `v`.
    #[inline]
    fn corner(&self, f: usize, v: u32) -> usize {
        corner_of(self.faces[f].geo, v)
    }

    #[inline]
    fn face_geo(&self, f: usize) -> [u32; 3] {
        self.faces[f].geo
    }

    #[inline]
    fn face_alive(&self, f: usize) -> bool {
        self.faces[f].geo[0] != NONE
    }
}

/// The corner of a face (its geometric vertices `fg`) at vertex `v`.
#[inline(always)]
fn corner_of(fg: [u32; 3], v: u32) -> usize {
    if fg[0] == v {
        0
    } else if fg[1] == v {
        1
    } else {
        2
    }
}

/// Phase 2: weld by exact position (and label), so duplicate vertices and UV/colour seams share
/// one geometric vertex.
#[inline(always)]
fn weld_wedges(mesh: &MeshView, settings: &Settings) -> Work {
    let (mut geo, rep) = weld_ids(mesh);
    let rep = spatial_order(mesh, &mut geo, rep);
    let labels = mesh.labels;
    let g = rep.len();
    let wedged = settings.attributes && (mesh.colors.is_some() || mesh.uvs.is_some());
    let mut v: Vec<Vert> = rep
        .iter()
        .map(|&w| {
            let p = mesh.positions[w as usize];
            Vert {
                pos: [p[0] as f64, p[1] as f64, p[2] as f64],
                label: labels.map_or(0, |l| l[w as usize]),
                ..Vert::default()
            }
        })
        .collect();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for x in &v {
        for k in 0..3 {
            lo[k] = lo[k].min(x.pos[k]);
            hi[k] = hi[k].max(x.pos[k]);
        }
    }
    let diagonal = if v.is_empty() { 1.0 } else { norm(sub(hi, lo)).max(f64::MIN_POSITIVE) };
    if let Some(locked) = mesh.locked {
        for (i, &l) in locked.iter().enumerate() {
            if l {
                v[geo[i] as usize].flags |= LOCKED;
            }
        }
    }
    let (colors, uvs) = if wedged {
        (mesh.colors.map(|c| c.to_vec()).unwrap_or_default(), mesh.uvs.map(|c| c.to_vec()).unwrap_or_default())
    } else {
        (Vec::new(), Vec::new())
    };
    Work {
        geo,
        colors,
        uvs,
        wedged,
        has_labels: labels.is_some(),
        tile: false,
        refit: false,
        lanes: false,
        rep,
        v,
        stamp: vec![0; g],
        mark: vec![0; g],
        mark_counter: 0,
        parent: (0..g as u32).collect(),
        sample_weight: Vec::new(),
        sample_normal: Vec::new(),
        refs: Vec::new(),
        edges: Vec::new(),
        faces: Vec::new(),
        star_remove: Vec::with_capacity(64),
        star_keep: Vec::with_capacity(64),
        n_remove: 0,
        n_keep: 0,
        ring: Vec::new(),
        ring_len: 0,
        alive_faces: 0,
        degenerate_dropped: 0,
        diagonal,
        cos_max_rotation: settings.max_normal_rotation_deg.to_radians().cos(),
        max_error_done: 0.0,
    }
}

/// Phase 3: faces over wedges (one wedge per geometric vertex without attributes), degenerate
/// faces dropped, and the vertex → face lists in one flat store with room to grow: a collapse
/// appends the survivor's merged list instead of editing lists in place.
#[inline(always)]
fn build_adjacency(work: &mut Work, mesh: &MeshView) {
    let mut tri = Vec::with_capacity(mesh.triangles.len());
    for t in mesh.triangles {
        let g = [work.geo[t[0] as usize], work.geo[t[1] as usize], work.geo[t[2] as usize]];
        if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] {
            work.degenerate_dropped += 1;
            continue;
        }
        if work.wedged {
            tri.push(*t);
        } else {
            tri.push([work.rep[g[0] as usize], work.rep[g[1] as usize], work.rep[g[2] as usize]]);
        }
    }
    // Faces in the order of their first vertex, so that a vertex's faces sit together.
    let keys: Vec<u32> = tri.iter().map(|t| t.iter().map(|&w| work.geo[w as usize]).min().unwrap_or(0)).collect();
    let tri: Vec<[u32; 3]> = radix_order(&keys).into_iter().map(|f| tri[f as usize]).collect();
    let nf = tri.len();
    for t in &tri {
        for &w in t {
            work.v[work.geo[w as usize] as usize].count += 1;
        }
    }
    let mut acc = 0u32;
    for v in 0..work.v.len() {
        work.v[v].first = acc;
        acc += work.v[v].count;
        work.v[v].count = 0;
    }
    let mut refs = Vec::with_capacity(3 * nf + 3 * nf / 2 + 16);
    refs.resize(3 * nf, 0u32);
    for (f, t) in tri.iter().enumerate() {
        for &w in t {
            let v = work.geo[w as usize] as usize;
            refs[(work.v[v].first + work.v[v].count) as usize] = f as u32;
            work.v[v].count += 1;
        }
    }
    work.refs = refs;
    // Normals are filled in by `classify_vertices`.
    work.faces = tri.iter().map(|t| Face { geo: t.map(|w| work.geo[w as usize]), wedge: *t, n0: [0; 3] }).collect();
    work.alive_faces = nf;
}

/// What [`classify_vertices`] finds for [`fill_quadrics`].
pub(crate) struct Features {
    face_normal: Vec<[f64; 3]>,
    face_area: Vec<f64>,
    /// Largest `1 − cos θ` over each vertex's manifold edges.
    max_dihedral: Vec<f64>,
    /// Turning of the feature line through each vertex (1 at junctions and ends).
    turning: Vec<f64>,
    /// Feature edges as (a, b, face, open border?); one entry per adjacent face.
    feature_edges: Vec<(u32, u32, u32, bool)>,
}

#[derive(Clone, Copy)]
struct EdgeScan {
    /// The faces on the edge (low half) and how many of them lead out of `v` (high half): one
    /// counter, so that a visit updates both in one store.
    counts: u64,
    w: u32,
    /// The first two faces; the third slot takes the writes of later ones.
    f: [u32; 3],
}

impl EdgeScan {
    const BLANK: EdgeScan = EdgeScan { counts: 0, w: NONE, f: [NONE; 3] };

    fn faces(&self) -> u32 {
        self.counts as u32
    }

    fn out(&self) -> u32 {
        (self.counts >> 32) as u32
    }
}

/// The edges of vertex `v` from its faces (`faces_of_v`) into `scan`, one entry per neighbour
/// with its face count, up to three faces and how many of them lead out of `v`; returns the
/// entry count. A function of its own over plain slices (inlined all the same): with the
/// arrays reached through `Work`, the compiler reloaded their addresses at every visit, since
/// the writes into `scan` might have changed them as far as it could tell.
///
/// `tag[w]` holds `(v + 1) << 32 | entry` once `v` has seen `w`: the mark and the entry's
/// index in one word, one load and one store per visit where a mark array and a slot array
/// took two of each (a visit is mostly stores: the new entry's counters and neighbour, the
/// tag, the face and the counters again, five in all, where it had been seven; this loop is
/// most of the classification's time).
#[inline(always)]
fn scan_edges(v: u32, faces_of_v: &[u32], faces: &[Face], tag: &mut [u64], scan: &mut [EdgeScan]) -> usize {
    // Written without branches on whether an edge is new (half of the visits, unpredictable):
    // every visit starts a fresh entry at `len` and counts it only when the edge is new.
    let key = v + 1;
    let mut len = 0usize;
    for &f in faces_of_v {
        let fg = faces[f as usize].geo;
        let k = corner_of(fg, v);
        let next = fg[(k + 1) % 3];
        let prev = fg[(k + 2) % 3];
        for (w, out) in [(next, 1u64), (prev, 0u64)] {
            let wi = w as usize;
            let t = tag[wi];
            let new = (t >> 32) as u32 != key;
            scan[len].counts = 0;
            scan[len].w = w;
            let at = if new { len } else { t as u32 as usize };
            tag[wi] = (key as u64) << 32 | at as u64;
            len += new as usize;
            let e = &mut scan[at];
            let c = e.counts;
            e.f[(c as u32).min(2) as usize] = f;
            e.counts = c + (1 | out << 32);
        }
    }
    len
}

/// Phase 4: per vertex, scan its edges: 1 face = border, > 2 faces or inconsistent orientation
/// = non-manifold (locked), 2 faces with different wedges = seam, an edge between same-label
/// vertices facing a differently labelled vertex = label boundary.
#[inline(always)]
fn classify_vertices(work: &mut Work) -> Features {
    let nf = work.faces.len();
    let g = work.v.len();
    let mut face_normal = Vec::with_capacity(nf);
    let mut face_area = Vec::with_capacity(nf);
    for f in 0..nf {
        let [a, b, c] = work.face_geo(f);
        let (n, area) = terms::face_normal_area(work.v[a as usize].pos, work.v[b as usize].pos, work.v[c as usize].pos);
        face_normal.push(n);
        face_area.push(area);
    }
    for (face, n) in work.faces.iter_mut().zip(&face_normal) {
        face.n0 = n.map(|x| (x * 32767.0).round() as i16);
    }
    let mut max_dihedral = vec![0.0f64; g];
    let mut feature_nb = vec![[NONE; 2]; g];
    let mut feature_nb_count = vec![0u8; g];
    let mut feature_edges = Vec::new();
    let blank = EdgeScan::BLANK;
    let mut scan: Vec<EdgeScan> = vec![blank; 64];
    let mut tag = vec![0u64; g];
    let mut edges = Vec::with_capacity(3 * g + 16);
    let has_labels = work.has_labels;
    for v in 0..g as u32 {
        // Two visits per face, each writing at most one entry past the live ones.
        let room = 2 * work.v[v as usize].count as usize + 1;
        if scan.len() < room {
            scan.resize(room, blank);
        }
        let faces_of_v = &work.refs[work.faces_of(v)];
        let len = scan_edges(v, faces_of_v, &work.faces, &mut tag, &mut scan);
        // Each edge is classified once, from its lower end, for both ends: every test below is
        // symmetric in the two (orientation: each end counts the faces it leads into, and both
        // counts are 1 exactly when the edge is consistently oriented).
        let mut fl = work.v[v as usize].flags;
        for e in scan[..len].iter().filter(|e| e.w > v) {
            let (w, wi) = (e.w, e.w as usize);
            edges.push([v, w]);
            let mut bits = 0u8;
            let mut edge_feature = false;
            if e.faces() == 1 {
                bits |= BORDER;
                edge_feature = true;
            } else if e.faces() > 2 || e.out() != 1 {
                bits |= LOCKED;
            } else {
                let (f0, f1) = (e.f[0] as usize, e.f[1] as usize);
                let d = terms::dihedral(face_normal[f0], face_normal[f1]);
                max_dihedral[v as usize] = max_dihedral[v as usize].max(d);
                max_dihedral[wi] = max_dihedral[wi].max(d);
                if work.wedged {
                    let t0 = work.faces[f0].wedge;
                    let t1 = work.faces[f1].wedge;
                    let (kv0, kv1) = (work.corner(f0, v), work.corner(f1, v));
                    let (kw0, kw1) = (work.corner(f0, w), work.corner(f1, w));
                    // A seam gets no quadric of its own: the wedge mapping and the feature
                    // rule already keep its vertices on it, and on the test meshes extra seam
                    // planes cost more geometric error than they saved UV error.
                    if t0[kv0] != t1[kv1] || t0[kw0] != t1[kw1] {
                        bits |= SEAM;
                    }
                }
            }
            if has_labels && e.faces() <= 2 && work.v[v as usize].label == work.v[wi].label {
                for &f in &e.f[..e.faces().min(2) as usize] {
                    let fg = work.face_geo(f as usize);
                    let third = fg.iter().copied().find(|&x| x != v && x != w).unwrap_or(v);
                    if work.v[third as usize].label != work.v[v as usize].label {
                        bits |= LABEL;
                        edge_feature = true;
                    }
                }
            }
            fl |= bits;
            work.v[wi].flags |= bits;
            if edge_feature {
                for (a, b) in [(v as usize, w), (wi, v)] {
                    let c = feature_nb_count[a];
                    if c < 2 {
                        feature_nb[a][c as usize] = b;
                    }
                    feature_nb_count[a] = c.saturating_add(1);
                }
                for &f in &e.f[..e.faces().min(2) as usize] {
                    feature_edges.push((v, w, f, e.faces() == 1));
                }
            }
        }
        work.v[v as usize].flags = fl;
    }
    work.edges = edges;
    let turning = (0..g)
        .map(|v| {
            if feature_nb_count[v] == 2 {
                let [a, b] = feature_nb[v];
                terms::feature_line_turning(work.v[a as usize].pos, work.v[v].pos, work.v[b as usize].pos)
            } else {
                1.0
            }
        })
        .collect();
    Features { face_normal, face_area, max_dihedral, turning, feature_edges }
}

/// Phase 5: the composite quadric of every vertex, term by term (eqs. 5.5–5.6).
#[inline(always)]
fn fill_quadrics(work: &mut Work, mesh: &MeshView, w: &Weights, features: &Features) {
    let g = work.v.len();
    let mut area_gradient = vec![[0.0f64; 3]; g];
    let mut normal_sum = vec![[0.0f64; 3]; g];
    let mut vertex_area = vec![0.0f64; g];
    for f in 0..work.faces.len() {
        let vs = work.face_geo(f);
        let n = features.face_normal[f];
        let area = features.face_area[f];
        let p = [work.v[vs[0] as usize].pos, work.v[vs[1] as usize].pos, work.v[vs[2] as usize].pos];
        let q = terms::base_quadric(p[0], n, area);
        for k in 0..3 {
            let v = vs[k] as usize;
            work.v[v].q.add(&q);
            let ga = terms::corner_area_gradient(n, p[(k + 1) % 3], p[(k + 2) % 3]);
            for d in 0..3 {
                area_gradient[v][d] += ga[d];
                normal_sum[v][d] += n[d] * area;
            }
            vertex_area[v] += area / 3.0;
        }
    }
    for v in 0..g {
        let x = work.v[v].pos;
        if w.area > 0.0 {
            work.v[v].q.add(&terms::area_preservation_quadric(x, area_gradient[v], w.area));
        }
        if w.normal > 0.0 {
            if let Some(n) = normalize(normal_sum[v]) {
                work.v[v].q.add(&terms::normal_alignment_quadric(x, n, vertex_area[v], w.normal));
            }
        }
    }
    if w.plane_area > 0.0 || w.boundary > 0.0 {
        for &(a, b, f, open) in &features.feature_edges {
            // Label lines are held on their line by the planar-area plane; the curvature
            // stiffening is for open borders, whose shape is the geometry (a label line
            // zigzags along mesh edges, so its "turning" is tessellation, not shape).
            let q = terms::boundary_curvature_quadric(
                work.v[a as usize].pos,
                work.v[b as usize].pos,
                features.face_normal[f as usize],
                [features.turning[a as usize], features.turning[b as usize]],
                w.plane_area,
                if open { w.boundary } else { 0.0 },
            );
            work.v[a as usize].q.add(&q);
            work.v[b as usize].q.add(&q);
        }
    }
    let mut importance = vec![0.0f64; if mesh.importance.is_some() { g } else { 0 }];
    if let Some(imp) = mesh.importance {
        // A geometric vertex takes the largest importance of its wedges.
        for (i, &x) in imp.iter().enumerate() {
            let v = work.geo[i] as usize;
            importance[v] = importance[v].max(x as f64);
        }
    }
    for v in 0..g {
        let mut s = terms::curvature_weight(features.max_dihedral[v], w.curvature);
        if !importance.is_empty() {
            let i = terms::interaction_importance(importance[v]);
            s *= i;
            vertex_area[v] *= i;
        }
        if s != 1.0 {
            let wsum = work.v[v].q.w;
            work.v[v].q.scale(s);
            // The weight sum stays the area so that errors remain distances.
            work.v[v].q.w = wsum;
        }
    }
    if work.refit {
        work.sample_weight = vertex_area;
        work.sample_normal = normal_sum.iter().map(|n| n.map(|c| c as f32)).collect();
    }
}

/// For each vertex its geometric vertex (vertices with the same position and label share one),
/// and for each geometric vertex its first vertex. An open-addressing table over the f32 bit
/// patterns, because the standard map's DoS-resistant hashing costs more than the rest of the
/// weld on 10⁶ vertices.
pub(crate) fn weld_ids(mesh: &MeshView) -> (Vec<u32>, Vec<u32>) {
    let n = mesh.positions.len();
    let labels = mesh.labels;
    let key = |i: usize| -> [u32; 4] {
        let p = mesh.positions[i];
        // +0.0 folds −0.0 into 0.0 so that the two weld.
        [(p[0] + 0.0).to_bits(), (p[1] + 0.0).to_bits(), (p[2] + 0.0).to_bits(), labels.map_or(0, |l| l[i])]
    };
    let cap = (2 * n).next_power_of_two().max(16);
    let mut table = vec![NONE; cap];
    let mut geo = vec![NONE; n];
    let mut rep: Vec<u32> = Vec::with_capacity(n);
    for i in 0..n {
        let k = key(i);
        let mut h = mix64(mix64(k[0] as u64 | (k[1] as u64) << 32) ^ (k[2] as u64 | (k[3] as u64) << 32)) as usize;
        loop {
            h &= cap - 1;
            let slot = table[h];
            if slot == NONE {
                table[h] = i as u32;
                geo[i] = rep.len() as u32;
                rep.push(i as u32);
                break;
            }
            if key(slot as usize) == k {
                geo[i] = geo[slot as usize];
                break;
            }
            h += 1;
        }
    }
    (geo, rep)
}

/// Renumbers the geometric vertices along a Morton (Z-order) curve. The collapse order follows
/// the costs and so jumps across the mesh; with neighbours close in memory each collapse
/// touches a few cache lines instead of one per neighbour, which on scene-sized meshes (far
/// beyond the L2 cache) roughly halves the run time.
fn spatial_order(mesh: &MeshView, geo: &mut [u32], rep: Vec<u32>) -> Vec<u32> {
    let grid = MortonGrid::new(rep.iter().map(|&w| mesh.positions[w as usize]));
    let codes: Vec<u32> = rep.iter().map(|&w| grid.code(mesh.positions[w as usize])).collect();
    let order = radix_order(&codes);
    let mut new_id = vec![0u32; rep.len()];
    for (new, &old) in order.iter().enumerate() {
        new_id[old as usize] = new as u32;
    }
    for g in geo.iter_mut() {
        *g = new_id[*g as usize];
    }
    order.iter().map(|&old| rep[old as usize]).collect()
}

/// A 1024³ grid over a bounding box, numbering its cells along a Morton (Z-order) curve.
pub(crate) struct MortonGrid {
    lo: [f32; 3],
    scale: [f32; 3],
}

impl MortonGrid {
    pub(crate) fn new(points: impl Iterator<Item = [f32; 3]>) -> MortonGrid {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let scale = std::array::from_fn(|k| if hi[k] > lo[k] { 1023.0 / (hi[k] - lo[k]) } else { 0.0 });
        MortonGrid { lo, scale }
    }

    #[inline]
    pub(crate) fn code(&self, p: [f32; 3]) -> u32 {
        let spread = |x: u32| {
            let mut x = x & 0x3ff;
            x = (x | (x << 16)) & 0x030000ff;
            x = (x | (x << 8)) & 0x0300f00f;
            x = (x | (x << 4)) & 0x030c30c3;
            (x | (x << 2)) & 0x09249249
        };
        let q: [u32; 3] = std::array::from_fn(|k| ((p[k] - self.lo[k]) * self.scale[k]).clamp(0.0, 1023.0) as u32);
        spread(q[0]) | spread(q[1]) << 1 | spread(q[2]) << 2
    }
}

/// The indices that sort `keys`, stably: an LSD radix sort in up to three 11-bit passes,
/// because a comparison sort of 10⁶ keys would cost more than the rest of the set-up
/// together. Passes over digits that are zero in every key are skipped (they would leave the
/// order as it is): [`compact_refs`]'s keys are offsets into the face-list store and rarely
/// need the third.
pub(crate) fn radix_order(keys: &[u32]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..keys.len() as u32).collect();
    let mut tmp = vec![0u32; keys.len()];
    let high = keys.iter().fold(0u32, |a, &k| a | k);
    for shift in [0u32, 11, 22].into_iter().filter(|&s| s == 0 || high >> s != 0) {
        let mut count = [0usize; 2049];
        for &i in &order {
            count[((keys[i as usize] >> shift) & 0x7ff) as usize + 1] += 1;
        }
        for b in 1..2049 {
            count[b] += count[b - 1];
        }
        for &i in &order {
            let b = ((keys[i as usize] >> shift) & 0x7ff) as usize;
            tmp[count[b]] = i;
            count[b] += 1;
        }
        std::mem::swap(&mut order, &mut tmp);
    }
    order
}

/// The splitmix64 finaliser: grid coordinates (0.25, 0.5, ...) have all-zero low mantissa
/// bits, so the bits must be mixed before masking.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
    z ^ (z >> 31)
}

/// A planned collapse: `remove` goes into `keep`, which moves to `pos`.
#[derive(Clone, Copy, Debug)]
struct Plan {
    keep: u32,
    remove: u32,
    pos: [f64; 3],
    /// The quadric error at `pos` (what `--max-error` bounds).
    cost: f64,
    /// The heap key: `cost` plus a tie-break that prefers short edges (see [`TIE_BREAK`]).
    priority: f64,
}

/// Weight of `|e|² · area` added to the heap key. Flat regions have exactly zero cost on every
/// edge; with ties broken by index the survivor of one collapse would be collapsed into again
/// and again, growing one huge fan (quadratic work, slivers). Preferring short edges among
/// equals spreads the collapses evenly; at 10⁻⁶ it is far below any real geometric error.
const TIE_BREAK: f64 = 1e-6;

/// Cost and placement of collapsing the edge (u, v), or `None` when the vertices' kinds forbid
/// it. A vertex may be removed only into one that has every feature it has (an interior vertex
/// into a border, a border vertex along the border), so features never move inwards; locked
/// vertices are never removed; labels never merge. When both ends are alike the placement is
/// optimal (the quadric's minimiser, else the best of the ends and the midpoint).
#[inline(always)]
fn plan_collapse(work: &Work, u: u32, v: u32) -> Option<Plan> {
    let (fu, fv) = (work.v[u as usize].flags, work.v[v as usize].flags);
    if (fu | fv) & DEAD != 0 {
        return None;
    }
    if work.has_labels && work.v[u as usize].label != work.v[v as usize].label {
        return None;
    }
    let u_into_v = fu & LOCKED == 0 && (fu & FEATURE) & !fv == 0;
    let v_into_u = fv & LOCKED == 0 && (fv & FEATURE) & !fu == 0;
    let q = work.v[u as usize].q.sum(&work.v[v as usize].q);
    let (pu, pv) = (work.v[u as usize].pos, work.v[v as usize].pos);
    let e = sub(pv, pu);
    let len2 = dot(e, e);
    let plan = match (u_into_v, v_into_u) {
        (false, false) => None,
        (true, false) => Some(Plan { keep: v, remove: u, pos: pv, cost: q.eval(pv), priority: 0.0 }),
        (false, true) => Some(Plan { keep: u, remove: v, pos: pu, cost: q.eval(pu), priority: 0.0 }),
        (true, true) => {
            let (cu, cv) = (q.eval(pu), q.eval(pv));
            let mut best = if cu < cv {
                Plan { keep: u, remove: v, pos: pu, cost: cu, priority: 0.0 }
            } else {
                Plan { keep: v, remove: u, pos: pv, cost: cv, priority: 0.0 }
            };
            let mid = [0.5 * (pu[0] + pv[0]), 0.5 * (pu[1] + pv[1]), 0.5 * (pu[2] + pv[2])];
            // An optimum far outside the edge comes from a nearly singular quadric; using it
            // would spike the surface, so it counts as ill-conditioned.
            let (candidate, c) = match q.minimizer() {
                Some(p) if dot(sub(p, mid), sub(p, mid)) <= 4.0 * len2 => (p, q.eval_at_minimizer(p)),
                _ => (mid, q.eval(mid)),
            };
            // Ties go to the endpoints: exact input positions survive (cube corners).
            if c < best.cost * (1.0 - 1e-9) {
                best = Plan { keep: best.keep, remove: best.remove, pos: candidate, cost: c, priority: 0.0 };
            }
            Some(best)
        }
    };
    plan.map(|mut p| {
        p.priority = p.cost + TIE_BREAK * len2 * q.w;
        p
    })
}

/// Whether the edge (u, v) may collapse either way (neither end dead or locked, the same
/// features at both ends, labels alike): the case of [`plan_collapse`] that places the
/// survivor optimally, which most edges are.
#[inline(always)]
fn both_ways(work: &Work, u: u32, v: u32) -> bool {
    let (fu, fv) = (work.v[u as usize].flags, work.v[v as usize].flags);
    (fu | fv) & (DEAD | LOCKED) == 0
        && fu & FEATURE == fv & FEATURE
        && (!work.has_labels || work.v[u as usize].label == work.v[v as usize].label)
}

/// Plans edges and pushes the plans. With AVX2, the both-ways edges wait until four are
/// there and are planned together (`lanes::plan_both_ways`); the others, and every edge
/// without AVX2, by [`plan_collapse`]. The order of pushes does not matter (the queue
/// orders its entries completely).
struct PlanBatch {
    pairs: [(u32, u32); 4],
    n: usize,
}

impl PlanBatch {
    fn new() -> Self {
        PlanBatch { pairs: [(0, 0); 4], n: 0 }
    }

    #[inline(always)]
    fn add<S: Sink>(&mut self, work: &Work, heap: &mut S, u: u32, v: u32) {
        if !(work.lanes && both_ways(work, u, v)) {
            if let Some(plan) = plan_collapse(work, u, v) {
                heap.push(plan.priority, entry(work, u, v));
            }
            return;
        }
        self.pairs[self.n] = (u, v);
        self.n += 1;
        if self.n == 4 {
            self.flush(work, heap);
        }
    }

    /// Plans the waiting edges (the unused lanes repeat the first) and pushes them.
    #[inline(always)]
    fn flush<S: Sink>(&mut self, work: &Work, heap: &mut S) {
        if self.n == 0 {
            return;
        }
        for l in self.n..4 {
            self.pairs[l] = self.pairs[0];
        }
        // SAFETY: `work.lanes` is set only where the CPU has AVX2 (`decimate_validated_body`
        // checks), and pairs wait here only when it is set.
        #[cfg(target_arch = "x86_64")]
        let keys = unsafe { lanes::priorities_both_ways(work, self.pairs) };
        // Never reached (no lanes off x86-64), but planned correctly all the same.
        #[cfg(not(target_arch = "x86_64"))]
        let keys = self.pairs.map(|(u, v)| plan_collapse(work, u, v).expect("a both-ways edge has a plan").priority);
        for (&key, &(u, v)) in keys.iter().zip(&self.pairs).take(self.n) {
            heap.push(key, entry(work, u, v));
        }
        self.n = 0;
    }
}

/// Where planned edges go: the queue, or the first ranking's list ([`Ranked`]).
trait Sink {
    fn push(&mut self, cost: f64, e: [u32; 4]);
}

/// The entries of a ranking, gathered in one list and then dealt into the queue's buckets
/// ([`CollapseQueue::from_ranked`]), which sizes the queue's store from their count: the
/// ranking's pushes then write one list in order (pushing straight into the buckets measured
/// slower, docs/decimation.md).
struct Ranked(Vec<u128>);

impl Sink for Ranked {
    #[inline(always)]
    fn push(&mut self, cost: f64, e: [u32; 4]) {
        // A new queue's last key is 0.
        self.0.push(pack(cost_key(cost, 0), e));
    }
}

impl Sink for CollapseQueue {
    #[inline(always)]
    fn push(&mut self, cost: f64, e: [u32; 4]) {
        CollapseQueue::push(self, cost, e)
    }
}

/// The queue key of a cost: its f32 bit pattern, clamped to the last popped key.
#[inline(always)]
fn cost_key(cost: f64, last: u32) -> u32 {
    ((cost as f32).min(f32::MAX).to_bits()).max(last)
}

/// The bucket of a queue entry: the top bits of its key.
#[inline(always)]
fn bucket_of(item: u128) -> usize {
    (item >> (96 + BUCKET_SHIFT)) as usize
}

/// A queue entry: the key, then the ends and their stamps (low 16 bits).
#[inline(always)]
fn pack(key: u32, e: [u32; 4]) -> u128 {
    (key as u128) << 96
        | (e[0] as u128) << 64
        | (e[1] as u128) << 32
        | ((e[2] & 0xffff) << 16 | (e[3] & 0xffff)) as u128
}

/// The collapse queue: a min-queue with lazy invalidation over the f32 bit patterns of the
/// costs (non-negative finite floats order like their bits). Entries wait in 4096 buckets by
/// the top 12 bits of their key (a sixteenth of an octave of cost each), an append; the lowest
/// non-empty bucket is sorted once when it becomes the lowest and then popped from its end, so
/// each entry moves once on the way in and a pop is a read (a binary heap over the bucket cost
/// a sift of about ten levels per pop, with six stale entries popped for every collapse).
/// Entries pushed into that bucket after it was sorted (keys never go below the last popped
/// one: a collapse can produce a cheaper edge than itself, which is clamped to the current key
/// and so is popped next, as an exact heap would also do) wait in a small binary heap beside
/// it, and a pop takes the smaller of the two fronts: the order is exactly that of one heap.
///
/// An entry is the key, the endpoints and their version stamps at push time (low 16 bits: a
/// wrapped stamp only lets a stale entry through, which is harmless since every popped
/// collapse is re-planned and re-checked), packed into a u128 that orders by key first.
/// Each bucket's entries live in a list of fixed-size chunks of one shared store, with a free
/// list of the chunks that consumed buckets gave back. With one vector per bucket, every
/// bucket that the rising costs reached grew from nothing by doubling: about a thousand
/// reallocations and copies per run on a 6k-face mesh, a few per cent of the whole call in
/// the allocator; a chunk is taken in one step from the free list and never copied.
struct CollapseQueue {
    /// Chunks of [`CHUNK`] entries each.
    store: Vec<u128>,
    /// Per chunk: the next chunk of its bucket's list, or of the free list; `NONE` ends both.
    next_chunk: Vec<u32>,
    free: u32,
    buckets: Vec<BucketList>,
    /// The entries of bucket `current` at the time it became the lowest, sorted descending.
    sorted: Vec<u128>,
    /// Entries pushed into bucket `current` since.
    late: std::collections::BinaryHeap<std::cmp::Reverse<u128>>,
    current: usize,
    last: u32,
    len: usize,
}

/// One bucket's chunk list: its first and last chunk (`NONE` when empty) and how many entries
/// the last one holds (every other chunk is full, and no chunk is empty; an empty list counts
/// as full, so that one test tells a push that it needs a chunk).
#[derive(Clone, Copy)]
struct BucketList {
    head: u32,
    tail: u32,
    fill: u32,
}

impl BucketList {
    const EMPTY: BucketList = BucketList { head: NONE, tail: NONE, fill: CHUNK as u32 };
}

/// Entries per chunk: 256 bytes, four cache lines.
const CHUNK: usize = 16;

const QUEUE_BUCKETS: usize = 4096;
/// Non-negative f32 bit patterns are below 2³¹; their top 12 bits pick the bucket.
const BUCKET_SHIFT: u32 = 19;

impl CollapseQueue {
    /// An empty queue with room for about `capacity` entries before its store grows.
    fn with_capacity(capacity: usize) -> Self {
        let chunks = capacity.div_ceil(CHUNK);
        CollapseQueue {
            store: Vec::with_capacity(chunks * CHUNK),
            next_chunk: Vec::with_capacity(chunks),
            free: NONE,
            buckets: vec![BucketList::EMPTY; QUEUE_BUCKETS],
            sorted: Vec::new(),
            late: Default::default(),
            current: 0,
            last: 0,
            len: 0,
        }
    }

    /// A new queue holding `ranked`'s entries, with room for half as many again (the loop's
    /// pushes). The entries are those that pushing them one by one would have left (bucket 0,
    /// the current one, takes its entries into `late`), so the pops come out the same.
    fn from_ranked(ranked: Ranked) -> Self {
        let n = ranked.0.len();
        let mut queue = CollapseQueue::with_capacity(n + n / 2 + QUEUE_BUCKETS.min(n));
        for item in ranked.0 {
            queue.insert(item);
        }
        queue
    }

    #[inline(always)]
    fn push(&mut self, cost: f64, e: [u32; 4]) {
        self.insert(pack(cost_key(cost, self.last), e));
    }

    /// Files an entry whose key is at least the last popped one: into the late heap when its
    /// bucket is the current one (the bucket of `last`, so no entry's bucket is below it), else
    /// appended to its bucket.
    #[inline(always)]
    fn insert(&mut self, item: u128) {
        let b = bucket_of(item);
        if b == self.current {
            self.late.push(std::cmp::Reverse(item));
        } else {
            let mut list = self.buckets[b];
            if list.fill as usize == CHUNK {
                list = self.add_chunk(b);
            }
            self.store[list.tail as usize * CHUNK + list.fill as usize] = item;
            self.buckets[b].fill = list.fill + 1;
        }
        self.len += 1;
    }

    /// Appends an empty chunk to bucket `b`'s list (from the free list, else new) and returns
    /// the list.
    #[inline(never)]
    fn add_chunk(&mut self, b: usize) -> BucketList {
        let c = if self.free != NONE {
            let c = self.free;
            self.free = self.next_chunk[c as usize];
            self.next_chunk[c as usize] = NONE;
            c
        } else {
            if self.store.len() == self.store.capacity() {
                // Half as much again, not the doubling of `Vec`: the copy is the peak.
                self.store.reserve_exact(self.store.len() / 2 + CHUNK);
                self.next_chunk.reserve_exact(self.next_chunk.len() / 2 + 1);
            }
            self.store.extend([0u128; CHUNK]);
            self.next_chunk.push(NONE);
            (self.next_chunk.len() - 1) as u32
        };
        let list = &mut self.buckets[b];
        if list.tail == NONE {
            list.head = c;
        } else {
            self.next_chunk[list.tail as usize] = c;
        }
        list.tail = c;
        list.fill = 0;
        *list
    }

    /// Puts the chunks of a list from `first` to `last` (linked) at the front of the free list.
    fn free_chunks(&mut self, first: u32, last: u32) {
        self.next_chunk[last as usize] = self.free;
        self.free = first;
    }

    /// The cheapest entry as (u, v, stamp_u mod 2¹⁶, stamp_v mod 2¹⁶). A bucket's entries that
    /// are already stale when it becomes the lowest are dropped as it is gathered for sorting
    /// (most of them are: a collapse invalidates the survivor's edges long before their turn);
    /// popping them would only have been skipped, so the fresh entries come out in the same
    /// order (short of a 16-bit stamp wrapping back to an entry's value while it waits, 65536
    /// changes of one vertex, which [`CollapseQueue::compact`] already accepts).
    #[inline(always)]
    fn pop(&mut self, stamp: &[u16]) -> Option<[u32; 4]> {
        while self.sorted.is_empty() && self.late.is_empty() {
            let next = (self.current + 1..QUEUE_BUCKETS).find(|&b| self.buckets[b].head != NONE)?;
            self.current = next;
            let list = self.buckets[next];
            let mut total = 0;
            for (c, n) in chunks(&self.next_chunk, list) {
                let at = c as usize * CHUNK;
                total += n;
                self.sorted.extend(self.store[at..at + n].iter().filter(|e| is_fresh(stamp, **e)));
            }
            self.free_chunks(list.head, list.tail);
            self.buckets[next] = BucketList::EMPTY;
            self.len -= total - self.sorted.len();
            self.sorted.sort_unstable_by(|a, b| b.cmp(a));
        }
        let item = match (self.sorted.last(), self.late.peek()) {
            (Some(&a), Some(&std::cmp::Reverse(b))) if b < a => self.late.pop().map(|r| r.0),
            (Some(_), _) => self.sorted.pop(),
            (None, _) => self.late.pop().map(|r| r.0),
        }?;
        self.len -= 1;
        self.last = (item >> 96) as u32;
        Some(unpack(item))
    }

    /// Drops the entries that stale stamps have invalidated, so that the queue shrinks with
    /// the mesh instead of keeping every superseded cost: each bucket's fresh entries move to
    /// the front of its list, in order, and the chunks left empty go back to the free list.
    #[inline(always)]
    fn compact(&mut self, stamp: &[u16]) {
        let mut len = 0;
        for b in 0..QUEUE_BUCKETS {
            let list = self.buckets[b];
            if list.head == NONE {
                continue;
            }
            // The write position never passes the read position, in the same list.
            let (mut w, mut j) = (list.head, 0usize);
            let mut kept = 0;
            for (c, n) in chunks(&self.next_chunk, list) {
                for i in 0..n {
                    let e = self.store[c as usize * CHUNK + i];
                    if !is_fresh(stamp, e) {
                        continue;
                    }
                    if j == CHUNK {
                        w = self.next_chunk[w as usize];
                        j = 0;
                    }
                    self.store[w as usize * CHUNK + j] = e;
                    j += 1;
                    kept += 1;
                }
            }
            len += kept;
            if kept == 0 {
                self.free_chunks(list.head, list.tail);
                self.buckets[b] = BucketList::EMPTY;
            } else {
                if w != list.tail {
                    let rest = self.next_chunk[w as usize];
                    self.free_chunks(rest, list.tail);
                }
                self.next_chunk[w as usize] = NONE;
                self.buckets[b] = BucketList { head: list.head, tail: w, fill: j as u32 };
            }
        }
        // `retain` keeps the order, so the front stays sorted.
        let fresh = |e: &u128| is_fresh(stamp, *e);
        self.sorted.retain(fresh);
        self.late.retain(|e| fresh(&e.0));
        self.len = len + self.sorted.len() + self.late.len();
    }
}

/// The chunks of a bucket's list in order, each with the number of entries it holds.
#[inline(always)]
fn chunks(next_chunk: &[u32], list: BucketList) -> impl Iterator<Item = (u32, usize)> + '_ {
    let first = (list.head != NONE).then_some(list.head);
    std::iter::successors(first, move |&c| (c != list.tail).then(|| next_chunk[c as usize]))
        .map(move |c| (c, if c == list.tail { list.fill as usize } else { CHUNK }))
}

/// A queue entry's (u, v, stamp_u mod 2¹⁶, stamp_v mod 2¹⁶).
#[inline(always)]
fn unpack(item: u128) -> [u32; 4] {
    [(item >> 64) as u32, (item >> 32) as u32, (item as u32) >> 16, item as u32 & 0xffff]
}

/// Whether both ends of a queue entry still carry the stamps it was pushed with.
#[inline(always)]
fn is_fresh(stamp: &[u16], item: u128) -> bool {
    // Both stamps against the entry's low word in one comparison (no branch between the two).
    let (u, v) = ((item >> 64) as u32, (item >> 32) as u32);
    ((stamp[u as usize] as u32) << 16 | stamp[v as usize] as u32) == item as u32
}

#[inline]
fn entry(work: &Work, u: u32, v: u32) -> [u32; 4] {
    [u, v, work.stamp[u as usize] as u32, work.stamp[v as usize] as u32]
}

/// Phase 6: every edge once, with its cost: from [`Work::edges`] the first time, by a scan of
/// every vertex's alive faces when the loop ranks again. The order of the pushes does not
/// matter: the queue orders its entries completely (key, then ends and stamps).
#[inline(always)]
fn rank_edges(work: &mut Work) -> CollapseQueue {
    let g = work.v.len();
    let mut queue = Ranked(Vec::with_capacity(3 * work.alive_faces / 2 + 16));
    let mut batch = PlanBatch::new();
    let edges = std::mem::take(&mut work.edges);
    if !edges.is_empty() {
        for &[v, w] in &edges {
            batch.add(work, &mut queue, v, w);
        }
    } else {
        for v in 0..g as u32 {
            let m = work.next_mark();
            for r in work.faces_of(v) {
                let f = work.refs[r] as usize;
                if !work.face_alive(f) {
                    continue;
                }
                for w in work.face_geo(f) {
                    if w > v && work.mark[w as usize] != m {
                        work.mark[w as usize] = m;
                        batch.add(work, &mut queue, v, w);
                    }
                }
            }
        }
    }
    batch.flush(work, &mut queue);
    CollapseQueue::from_ranked(queue)
}

/// Phase 7: the collapse loop. When the heap runs dry before the target, the edges are ranked
/// again once more: collapses rejected earlier (normal rotation, link condition) may have
/// become valid as their neighbourhood changed.
#[inline(always)]
fn collapse_edges(
    work: &mut Work,
    mut heap: CollapseQueue,
    target_faces: usize,
    max_error: Option<f64>,
) -> (Stop, usize) {
    let mut collapses = 0usize;
    let mut maps: [(u32, u32); 2] = [(NONE, NONE); 2];
    let lookahead = work.v.len() >= LOOKAHEAD_MIN_VERTICES;
    loop {
        let round_start = collapses;
        while work.alive_faces > target_faces {
            let Some([u, v, su, sv]) = heap.pop(&work.stamp) else { break };
            if work.stamp[u as usize] as u32 != su || work.stamp[v as usize] as u32 != sv {
                continue;
            }
            let Some(plan) = plan_collapse(work, u, v) else { continue };
            let qw = work.v[plan.keep as usize].q.w + work.v[plan.remove as usize].q.w;
            let error = if qw > 0.0 { (plan.cost / qw).sqrt() / work.diagonal } else { 0.0 };
            if let Some(limit) = max_error {
                if error > limit {
                    return (Stop::MaxError, collapses);
                }
            }
            let Some((shared, nmaps)) = check_collapse(work, &plan, &mut maps) else { continue };
            perform_collapse(work, &plan, shared, &maps[..nmaps]);
            work.max_error_done = work.max_error_done.max(error);
            collapses += 1;
            push_edges_of(work, &plan, &mut heap);
            if lookahead {
                prefetch_ahead(work, &heap);
            }
            if heap.len > 3 * work.alive_faces + 4096 {
                heap.compact(&work.stamp);
            }
        }
        if work.alive_faces <= target_faces {
            return (Stop::Target, collapses);
        }
        if collapses == round_start {
            return (Stop::ConstraintLimit, collapses);
        }
        heap = rank_edges(work);
    }
}

/// The alive faces around one vertex, gathered once per popped collapse: the checks and the
/// collapse then read this buffer instead of chasing face → wedge → vertex indices several
/// times (each chase a cache miss on scene-sized meshes).
#[derive(Clone, Copy)]
struct StarFace {
    face: u32,
    /// The face's other two vertices, in its order after the star's centre (so that no
    /// consumer asks again which is which).
    next: u32,
    prev: u32,
    /// Corner of the star's centre.
    corner: u8,
}

impl StarFace {
    const BLANK: StarFace = StarFace { face: NONE, next: NONE, prev: NONE, corner: 0 };

    #[inline(always)]
    fn holds(&self, x: u32) -> bool {
        (self.next == x) | (self.prev == x)
    }
}

/// Asks the cache for the line holding `p`.
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and cannot fault, whatever the address.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8);
    }
}

/// The vertex count from which [`prefetch_ahead`] runs: 2 MiB of vertex records, beyond the
/// L2 cache. Measured (BENCH_SPEED, two sets of four alternated rounds): the bunny (35k
/// vertices) at 10 % and 1 %, FA-QEM / meshopt 2.32–2.43 → 2.01–2.18. On the shared meshes of
/// 3k–10k vertices, whose records stay in the cache, the lookahead has nothing to hide, and
/// run on them it measured 3–7 % slower in one set (about this machine's noise).
const LOOKAHEAD_MIN_VERTICES: usize = 16_384;

/// Software pipelining of the next collapses' first reads, which otherwise miss the cache one
/// after the other (a popped edge lies anywhere in the mesh: its vertex records, then its face
/// lists, then its faces). The next three fresh entries at the queue's front are each one step
/// further along: the third's vertex records are asked for, the second's face lists (its
/// records were asked for one collapse ago), the next one's faces. Entries pushed since the
/// front was sorted are the survivor's, whose records are in the cache already. Hints only:
/// it holds shared references and issues prefetches, so it cannot change a result (the test
/// `avx2_build_matches_the_baseline_build_bit_for_bit` runs it, at 16386 vertices).
#[inline(always)]
fn prefetch_ahead(work: &Work, heap: &CollapseQueue) {
    let mut step = 0;
    for &item in heap.sorted.iter().rev().take(24) {
        if !is_fresh(&work.stamp, item) {
            continue;
        }
        let [u, v, _, _] = unpack(item);
        for x in [u, v] {
            let r = &work.v[x as usize];
            match step {
                0 => {
                    for &f in work.refs.get(r.first as usize..(r.first + r.count) as usize).unwrap_or(&[]) {
                        if let Some(face) = work.faces.get(f as usize) {
                            prefetch(face);
                        }
                    }
                }
                1 => {
                    if let Some(first) = work.refs.get(r.first as usize) {
                        prefetch(first);
                    }
                }
                _ => prefetch_vert(work, x),
            }
        }
        step += 1;
        if step == 3 {
            break;
        }
    }
}

/// Asks the cache for both lines of vertex `v`'s record ahead of its use. The addresses come
/// by `wrapping_add`, which makes no in-bounds claim, so that `v` may be anything (`NONE` for
/// a dead face's corner) without a branch: a prefetch of any address reads nothing.
#[inline(always)]
fn prefetch_vert(work: &Work, v: u32) {
    let p = work.v.as_ptr().wrapping_add(v as usize) as *const u8;
    prefetch(p);
    prefetch(p.wrapping_add(64));
}

/// The alive faces of `v` into `star`, those that also hold `other` (the faces on the edge)
/// apart into `on_edge`: returns how many of each. Every face is written to both places and
/// counted in one (a select, not a branch: a star's faces on the edge come at unpredictable
/// places), so that the checks and the collapse then walk the two lists without asking each
/// face again whether it holds the other end. `on_edge` keeps the first three; more than two
/// is a non-manifold edge, which the checks reject. Dead faces (two are left in the lists of
/// each collapse's third vertices) are written and not counted, for the same reason.
#[inline(always)]
fn gather_star(
    work: &Work,
    v: u32,
    other: u32,
    star: &mut Vec<StarFace>,
    on_edge: &mut [StarFace; 3],
) -> (usize, usize) {
    let range = work.faces_of(v);
    if star.len() < range.len() + 1 {
        star.resize(range.len() + 1, StarFace::BLANK);
    }
    let (mut n, mut ne) = (0usize, 0usize);
    for r in range {
        let f = work.refs[r] as usize;
        let fg = work.face_geo(f);
        let alive = fg[0] != NONE;
        for x in fg {
            prefetch_vert(work, x);
        }
        let k = corner_of(fg, v);
        let face = StarFace { face: f as u32, next: fg[(k + 1) % 3], prev: fg[(k + 2) % 3], corner: k as u8 };
        let edge = (fg[0] == other) | (fg[1] == other) | (fg[2] == other);
        star[n] = face;
        on_edge[ne.min(2)] = face;
        n += (alive & !edge) as usize;
        ne += (alive & edge) as usize;
    }
    (n, ne)
}

/// The constraints of thesis §5.3.5, on the current topology (the stars of both ends in
/// `work.star_remove` / `work.star_keep`, less the faces on the edge). Returns
/// the faces the collapse removes and the wedge mapping (removed wedge → kept wedge) for
/// attribute transfer.
#[inline(always)]
fn check_collapse(work: &mut Work, plan: &Plan, maps: &mut [(u32, u32); 2]) -> Option<([u32; 2], usize)> {
    let mut star_r = std::mem::take(&mut work.star_remove);
    let mut star_k = std::mem::take(&mut work.star_keep);
    let mut on_edge = [StarFace::BLANK; 3];
    let mut unused = [StarFace::BLANK; 3];
    let (nr, ne) = gather_star(work, plan.remove, plan.keep, &mut star_r, &mut on_edge);
    let (nk, _) = gather_star(work, plan.keep, plan.remove, &mut star_k, &mut unused);
    (work.n_remove, work.n_keep) = (nr, nk);
    let result = if (1..=2).contains(&ne) {
        check_stars(work, plan, maps, &star_r[..nr], &star_k[..nk], &on_edge[..ne], plan.keep, plan.remove)
    } else {
        None // no face on the edge, or a non-manifold edge
    };
    work.star_remove = star_r;
    work.star_keep = star_k;
    result
}

/// [`check_collapse`] over the stars less the edge's faces (`star_r`, `star_k`) and those
/// faces (`on_edge`, one or two).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn check_stars(
    work: &mut Work,
    plan: &Plan,
    maps: &mut [(u32, u32); 2],
    star_r: &[StarFace],
    star_k: &[StarFace],
    on_edge: &[StarFace],
    keep: u32,
    remove: u32,
) -> Option<([u32; 2], usize)> {
    // Faces on the edge, and their third vertices.
    let mut shared = [NONE; 2];
    let mut opp = [NONE; 2];
    let nshared = on_edge.len();
    for (i, s) in on_edge.iter().enumerate() {
        shared[i] = s.face;
        opp[i] = if s.next == keep { s.prev } else { s.next };
    }
    let others = star_r.len();
    // Feature edges: two border vertices may only merge along a border edge (else the mesh
    // pinches), two seam vertices along a seam, two label-boundary vertices along their line.
    let required = work.v[keep as usize].flags & work.v[remove as usize].flags & FEATURE;
    if required != 0 {
        let mut edge_bits = 0u8;
        if nshared == 1 {
            edge_bits |= BORDER;
        } else {
            let (f0, f1) = (shared[0] as usize, shared[1] as usize);
            let (t0, t1) = (work.faces[f0].wedge, work.faces[f1].wedge);
            if t0[work.corner(f0, keep)] != t1[work.corner(f1, keep)]
                || t0[work.corner(f0, remove)] != t1[work.corner(f1, remove)]
            {
                edge_bits |= SEAM;
            }
        }
        if work.has_labels {
            let l = work.v[keep as usize].label;
            if opp[..nshared].iter().any(|&o| work.v[o as usize].label != l) {
                edge_bits |= LABEL;
            }
        }
        if required & !edge_bits != 0 {
            return None;
        }
    }
    // Wedge mapping: each removed wedge must continue as one kept wedge (the one on the same
    // side of every seam); a removed wedge with no or two partners would tear the UV layout.
    let mut nmaps = 0usize;
    if work.wedged {
        for &f in &shared[..nshared] {
            let f = f as usize;
            let t = work.faces[f].wedge;
            let (wr, wk) = (t[work.corner(f, remove)], t[work.corner(f, keep)]);
            match maps[..nmaps].iter().find(|m| m.0 == wr) {
                Some(m) if m.1 != wk => return None,
                Some(_) => {}
                None => {
                    maps[nmaps] = (wr, wk);
                    nmaps += 1;
                }
            }
        }
        for s in star_r {
            let wr = work.faces[s.face as usize].wedge[s.corner as usize];
            if !maps[..nmaps].iter().any(|m| m.0 == wr) {
                return None;
            }
        }
    }
    // Link condition: the only common neighbours of the two ends are the third vertices of the
    // faces on the edge; anything else would make the result non-manifold. The same visits
    // list the neighbours of both ends once each for `push_edges_of` (which had marked them
    // all again): `m` marks the remove side's vertices, `mk` the keep side's others, and every
    // visit writes its vertex at `len`, counted only when new (a select, not a branch: half of
    // the visits find a vertex already seen, unpredictably).
    let m = work.next_mark();
    let mk = work.next_mark();
    // Each face's two visits write at the current end: at most as many writes as visits.
    let need = 2 * (star_r.len() + on_edge.len() + star_k.len());
    if work.ring.len() < need {
        work.ring.resize(need, NONE);
    }
    let (mark, ring) = (&mut work.mark, &mut work.ring);
    mark[keep as usize] = m;
    mark[remove as usize] = m;
    let mut len = 0usize;
    for s in star_r.iter().chain(on_edge) {
        for x in [s.next, s.prev] {
            let old = mark[x as usize];
            mark[x as usize] = m;
            ring[len] = x;
            len += (old != m) as usize;
        }
    }
    // Without branches as well (where `keep` sits in a face varies unpredictably): a shared
    // neighbour is noted and the collapse refused after the loop. With one face on the edge
    // `opp[1]` is `NONE`, which no face holds.
    let mut foreign = false;
    let mut duplicate_risk = false;
    for s in star_k {
        for x in [s.next, s.prev] {
            let old = mark[x as usize];
            foreign |= (old == m) & (x != opp[0]) & (x != opp[1]);
            mark[x as usize] = if old == m { m } else { mk };
            ring[len] = x;
            len += ((old != m) & (old != mk)) as usize;
        }
        duplicate_risk |= s.holds(opp[0]) & s.holds(opp[1]);
    }
    if foreign {
        return None;
    }
    work.ring_len = len;
    let keep_others = star_k.len();
    if others == 0 && keep_others == 0 {
        return None; // the collapse would delete a whole component
    }
    if work.tile && work.v[keep as usize].flags & LOCKED != 0 {
        // In a tile, a locked vertex may be a tile-border vertex whose other faces lie in a
        // neighbouring tile, invisible here. The removed vertex never is (it is not locked), so
        // all of its neighbours are visible: the collapse is valid for the whole mesh unless it
        // gives `keep` a new edge to another locked vertex (that edge may exist next door, and
        // would then have four faces), or turns a face (remove, a, b) of locked a, b into
        // (keep, a, b), which may already exist next door (the tetrahedron case across tiles).
        let mk = work.next_mark();
        for s in star_k.iter().chain(on_edge) {
            for x in [s.next, s.prev] {
                work.mark[x as usize] = mk;
            }
        }
        for s in star_r {
            let locked = |x: u32| work.v[x as usize].flags & LOCKED != 0;
            let (a, b) = (s.next, s.prev);
            if (locked(a) && work.mark[a as usize] != mk) || (locked(b) && work.mark[b as usize] != mk) {
                return None;
            }
            if nshared == 2 && locked(a) && locked(b) && opp[..2].contains(&a) && opp[..2].contains(&b) {
                return None;
            }
        }
    }
    if duplicate_risk {
        // The keep side already has the face (keep, a, b); a remove-side face (remove, a, b)
        // would become its twin (the tetrahedron case).
        for s in star_r {
            if s.holds(opp[0]) && s.holds(opp[1]) {
                return None;
            }
        }
    }
    // Normal rotation: no remaining face may flip, nor turn by more than the limit from its
    // input normal (so that rotations cannot add up over successive collapses).
    let cos2 = work.cos_max_rotation * work.cos_max_rotation;
    let keep_moves = work.v[keep as usize].pos != plan.pos;
    for (star, vertex) in [(star_r, remove), (star_k, keep)] {
        if vertex == keep && !keep_moves {
            continue;
        }
        let pv = work.v[vertex as usize].pos;
        for s in star {
            let (p1, p2) = (work.v[s.next as usize].pos, work.v[s.prev as usize].pos);
            if !turn_allowed(&work.faces, s.face as usize, [p1, p2], pv, plan.pos, cos2) {
                return None;
            }
        }
    }
    Some((shared, nmaps))
}

/// Whether face `f`, whose other two corners (in its order after the moving one) are at
/// `others`, keeps its orientation when its moving corner goes from `from` to `to`, and stays
/// within the rotation limit of its input normal (`cos2`: the limit's cosine squared). A
/// sliver has no normal to keep. The rule of both the collapses ([`check_stars`]) and the
/// refit's moves ([`refit_move_ok`]).
#[inline(always)]
fn turn_allowed(faces: &[Face], f: usize, others: [[f64; 3]; 2], from: [f64; 3], to: [f64; 3], cos2: f64) -> bool {
    let [p1, p2] = others;
    let old = cross(sub(p1, from), sub(p2, from));
    let new = cross(sub(p1, to), sub(p2, to));
    let (lo, ln) = (dot(old, old), dot(new, new));
    if lo <= 0.0 {
        return true;
    }
    let d = dot(old, new);
    if d <= 0.0 || ln <= 1e-16 * lo {
        return false;
    }
    let face = &faces[f];
    if face.n0 != [0; 3] {
        let d0 = dot(face.normal0(), new);
        if d0 <= 0.0 || d0 * d0 < cos2 * ln {
            return false;
        }
    }
    true
}

/// Moves `remove`'s faces to `keep`, kills the faces on the edge, transfers attributes along
/// the wedge mapping and merges the quadrics (the stars are those `check_collapse` gathered).
#[inline(always)]
fn perform_collapse(work: &mut Work, plan: &Plan, shared: [u32; 2], maps: &[(u32, u32)]) {
    let (keep, remove) = (plan.keep as usize, plan.remove as usize);
    for &f in &shared {
        if f != NONE {
            work.faces[f as usize].geo = [NONE; 3];
            work.alive_faces -= 1;
        }
    }
    if work.wedged {
        // Attribute at the new position: linear along the edge, by the projection of the new
        // position onto it (0 at the kept vertex), so values stay within the input range.
        let e = sub(work.v[remove].pos, work.v[keep].pos);
        let len2 = dot(e, e);
        let t = if len2 > 0.0 { (dot(sub(plan.pos, work.v[keep].pos), e) / len2).clamp(0.0, 1.0) as f32 } else { 0.0 };
        if t > 0.0 {
            for &(wr, wk) in maps {
                if !work.colors.is_empty() {
                    let (a, b) = (work.colors[wk as usize], work.colors[wr as usize]);
                    work.colors[wk as usize] = std::array::from_fn(|i| a[i] + t * (b[i] - a[i]));
                }
                if !work.uvs.is_empty() {
                    let (a, b) = (work.uvs[wk as usize], work.uvs[wr as usize]);
                    work.uvs[wk as usize] = std::array::from_fn(|i| a[i] + t * (b[i] - a[i]));
                }
            }
        }
    }
    let keep_wedge = work.rep[keep];
    let needed = work.n_remove + work.n_keep;
    if work.refs.len() + needed > work.refs.capacity() {
        compact_refs(work);
    }
    let start = work.refs.len() as u32;
    let star_r = std::mem::take(&mut work.star_remove);
    for s in &star_r[..work.n_remove] {
        let f = s.face as usize;
        let k = s.corner as usize;
        let wr = work.faces[f].wedge[k];
        work.faces[f].wedge[k] =
            if work.wedged { maps.iter().find(|m| m.0 == wr).map_or(wr, |m| m.1) } else { keep_wedge };
        work.faces[f].geo[k] = plan.keep;
        work.refs.push(f as u32);
    }
    work.star_remove = star_r;
    let star_k = std::mem::take(&mut work.star_keep);
    for s in &star_k[..work.n_keep] {
        work.refs.push(s.face);
    }
    work.star_keep = star_k;
    if work.wedged {
        // The removed wedges now continue as the kept ones.
        for &(wr, wk) in maps {
            work.geo[wr as usize] = work.geo[wk as usize];
        }
    }
    work.v[keep].first = start;
    work.v[keep].count = work.refs.len() as u32 - start;
    work.v[remove].count = 0;
    work.v[keep].pos = plan.pos;
    let q = work.v[remove].q;
    work.v[keep].q.add(&q);
    work.v[keep].flags |= work.v[remove].flags & FEATURE;
    work.v[remove].flags |= DEAD;
    work.parent[remove] = plan.keep;
    work.stamp[keep] = work.stamp[keep].wrapping_add(1);
    work.stamp[remove] = work.stamp[remove].wrapping_add(1);
}

/// Moves every live face list to the front of the store, in place, when appending would
/// grow it: the lists only shrink as the mesh does, so the store never needs more than its
/// initial capacity, and doubling it would cost ~20 bytes per input triangle at the peak.
#[inline(always)]
fn compact_refs(work: &mut Work) {
    let keys: Vec<u32> = work.v.iter().map(|x| x.first).collect();
    let order = radix_order(&keys);
    let mut at = 0usize;
    for v in order {
        let v = v as usize;
        let (s, n) = (work.v[v].first as usize, work.v[v].count as usize);
        if n == 0 {
            work.v[v].first = 0;
            continue;
        }
        // Lists are visited by ascending start, so the destination never passes the source.
        work.refs.copy_within(s..s + n, at);
        work.v[v].first = at as u32;
        at += n;
    }
    work.refs.truncate(at);
}

/// Re-ranks the edges of a collapse's survivor: its neighbours are those of the two stars,
/// which [`check_stars`] listed.
#[inline(always)]
fn push_edges_of(work: &mut Work, plan: &Plan, heap: &mut CollapseQueue) {
    let ring = std::mem::take(&mut work.ring);
    let mut batch = PlanBatch::new();
    for &w in &ring[..work.ring_len] {
        batch.add(work, heap, plan.keep, w);
    }
    batch.flush(work, heap);
    work.ring = ring;
}

/// One face of a survivor's star as [`refit`] projects onto it: a corner `o`, the two edges
/// `e` from it, and three rows that give, from `x − o`, the barycentric coordinates `b1`, `b2`
/// of the projection of `x` onto the face's plane and its height `h` above it (the edges'
/// dual vectors, and the unit normal).
#[derive(Clone, Copy)]
struct RefitFrame {
    verts: [u32; 3],
    o: [f64; 3],
    e: [[f64; 3]; 2],
    rows: [[f64; 3]; 3],
}

impl RefitFrame {
    /// `None` for a face without area.
    #[inline(always)]
    fn new(work: &Work, face: u32) -> Option<RefitFrame> {
        let verts = work.face_geo(face as usize);
        let p = verts.map(|x| work.v[x as usize].pos);
        let (e1, e2) = (sub(p[1], p[0]), sub(p[2], p[0]));
        let n = cross(e1, e2);
        let nn = dot(n, n);
        let scale = dot(e1, e1).max(dot(e2, e2));
        if nn.is_nan() || nn <= 1e-24 * scale * scale {
            return None;
        }
        let inv = 1.0 / nn;
        let rows = [cross(e2, n).map(|x| x * inv), cross(n, e1).map(|x| x * inv), n.map(|x| x * inv.sqrt())];
        Some(RefitFrame { verts, o: p[0], e: [e1, e2], rows })
    }

    /// The barycentric coordinates of `x`'s projection onto the face's plane, and `x`'s
    /// height above that plane.
    #[inline(always)]
    fn locate(&self, x: [f64; 3]) -> ([f64; 3], f64) {
        let d = sub(x, self.o);
        let [b1, b2, h] = self.rows.map(|r| dot(r, d));
        ([1.0 - b1 - b2, b1, b2], h)
    }

    /// A point of the triangle near `x` and its barycentric coordinates: the projection's
    /// coordinates clipped at 0 and renormalised (not always the closest point, but near it).
    fn clamped(&self, x: [f64; 3]) -> ([f64; 3], [f64; 3]) {
        let (b, _) = self.locate(x);
        let c = b.map(|v| v.max(0.0));
        let sum = c[0] + c[1] + c[2];
        let b = c.map(|v| v / sum);
        (b, std::array::from_fn(|k| self.o[k] + b[1] * self.e[0][k] + b[2] * self.e[1][k]))
    }
}

/// Up to [`RefitChunk::LANES`] frames of a star in f32, one array per value and relative to
/// the survivor's position, so that a sample is located against all of them in one pass of
/// vector instructions; padding lanes never hold a sample. The choice of face is all that
/// is taken from here: the chosen face's coordinates are computed again in f64.
struct RefitChunk {
    o: [[f32; 8]; 3],
    rows: [[[f32; 8]; 3]; 3],
}

impl RefitChunk {
    const LANES: usize = 8;

    fn new(frames: &[RefitFrame], centre: [f64; 3]) -> RefitChunk {
        // Padding: a face with no normal, which no sample faces.
        let mut c = RefitChunk { o: [[0.0; 8]; 3], rows: [[[0.0; 8]; 3]; 3] };
        for (i, f) in frames.iter().enumerate() {
            for k in 0..3 {
                c.o[k][i] = (f.o[k] - centre[k]) as f32;
                for row in 0..3 {
                    c.rows[row][k][i] = f.rows[row][k] as f32;
                }
            }
        }
        c
    }

    /// The lane of the face nearest to `x` (relative to the centre) among those that hold its
    /// projection and face like `normal`, and the height over it; infinity where none does.
    #[inline(always)]
    fn nearest_holding(&self, x: [f32; 3], normal: [f32; 3], threshold: f32) -> (usize, f32) {
        let mut score = [0.0f32; 8];
        for i in 0..8 {
            let d = [x[0] - self.o[0][i], x[1] - self.o[1][i], x[2] - self.o[2][i]];
            let r = &self.rows;
            let u = r[0][0][i] * d[0] + r[0][1][i] * d[1] + r[0][2][i] * d[2];
            let v = r[1][0][i] * d[0] + r[1][1][i] * d[1] + r[1][2][i] * d[2];
            let h = r[2][0][i] * d[0] + r[2][1][i] * d[1] + r[2][2][i] * d[2];
            let like = r[2][0][i] * normal[0] + r[2][1][i] * normal[1] + r[2][2][i] * normal[2];
            let inside = (1.0 - u - v).min(u).min(v);
            score[i] = if inside >= 0.0 && like >= threshold { h.abs() } else { f32::INFINITY };
        }
        let mut best = (0, score[0]);
        for (i, &sc) in score.iter().enumerate().skip(1) {
            best = if sc < best.1 { (i, sc) } else { best };
        }
        best
    }
}

/// [`refit`] projects a sample only onto faces whose normal is within about 72° of the
/// input's normal at the sample (cosine 0.3), so that a sample is not fitted to another sheet
/// of the surface that happens to lie over it (the other side of a crease or a thin part).
const REFIT_NORMAL_COS: f64 = 0.3;

/// A surviving vertex is refitted when at least this many input vertices were collapsed
/// into it (itself included), and from at most this many of them, evenly spaced through
/// the group in its (spatial) order, each standing for its share of the group. Where a
/// survivor stands for a few vertices, its placement (the minimiser of their planes'
/// quadric) already fits them, and a step from a handful of samples fits their noise; at
/// high reductions a survivor stands for hundreds, and a few spread over its part are as
/// good for its one step. Measured on the shared meshes and the synthetic rooms
/// (docs/decimation.md).
const REFIT_GROUP: usize = 8;

/// Phase 8: moves the surviving vertices towards the input surface, one step fitted to the
/// input's vertices (as Hoppe's progressive meshes fit positions to the original points).
/// The loop's placements minimise each vertex's own quadric when it is made; the faces
/// between vertices that later collapses leave are what this fits.
///
/// - Samples: the input vertices, each weighted by a third of its faces' area (times its
///   interaction importance) and grouped by the survivor it was collapsed into; only groups
///   of at least [`REFIT_GROUP`] are used, and at most that many of each.
/// - Each sample goes to the nearest face of its survivor's star that holds its projection
///   and faces its way ([`REFIT_NORMAL_COS`]); its residual is its height over that face.
///   Where no face holds it (past a convex edge of the output, or where collapses slid the
///   survivor away along a flat part), it goes to the nearest point of the faces that face
///   its way, at clipped barycentric coordinates, if the residual from there points out of
///   the face's plane by at least 45° (past a convex edge it does; beside a face it does not:
///   there the sample says where it went, not how far the surface is from it), and its
///   residual is the part along the face's normal.
/// - Each surviving vertex of a large enough group moves by the mean of the residuals on its
///   faces (along their normals), weighted by the samples' weights times the vertex's
///   barycentric coordinate at each: where every residual is the same, the faces move by
///   exactly it.
/// - Vertices on open borders and locked vertices stay. A move that would flip one of the
///   vertex's faces, or turn one more than the rotation limit from its input normal, is
///   halved once and otherwise not made. The moves are made one vertex after the other,
///   each checked against the positions so far, so that every final face has been checked.
/// - Tiles are not refitted on their own: their vertices are, in the finishing pass over the
///   stitched tiles, whose vertices are then the samples.
#[inline(always)]
fn refit(work: &mut Work, mesh: &MeshView) {
    let g = work.v.len();
    // Each vertex's survivor, by path halving over the collapse records.
    let mut root = std::mem::take(&mut work.parent);
    for v in 0..g {
        let mut x = v;
        while root[x] as usize != x {
            let up = root[root[x] as usize];
            root[x] = up;
            x = up as usize;
        }
        root[v] = x as u32;
    }
    // The samples grouped by survivor (a counting sort).
    let mut start = vec![0u32; g + 1];
    for &r in &root {
        start[r as usize + 1] += 1;
    }
    for i in 0..g {
        start[i + 1] += start[i];
    }
    let mut order = vec![0u32; g];
    {
        let mut at = start.clone();
        for (v, &r) in root.iter().enumerate() {
            order[at[r as usize] as usize] = v as u32;
            at[r as usize] += 1;
        }
    }
    let mut num = vec![[0.0f64; 3]; g];
    let mut den = vec![0.0f64; g];
    let mut frames: Vec<RefitFrame> = Vec::new();
    let mut chunks: Vec<RefitChunk> = Vec::new();
    for r in 0..g {
        let samples = &order[start[r] as usize..start[r + 1] as usize];
        if samples.len() < REFIT_GROUP || work.v[r].flags & DEAD != 0 {
            continue;
        }
        frames.clear();
        for &f in &work.refs[work.faces_of(r as u32)] {
            if work.face_alive(f as usize) {
                frames.extend(RefitFrame::new(work, f));
            }
        }
        if frames.is_empty() {
            continue;
        }
        let centre = work.v[r].pos;
        chunks.clear();
        chunks.extend(frames.chunks(RefitChunk::LANES).map(|c| RefitChunk::new(c, centre)));
        let stride = samples.len().div_ceil(REFIT_GROUP);
        for &s in samples.iter().step_by(stride) {
            let w = work.sample_weight[s as usize] * stride as f64;
            let normal = work.sample_normal[s as usize];
            // A face faces like the sample where its unit normal's dot product with the
            // sample's (unnormalised) normal reaches this.
            let threshold = REFIT_NORMAL_COS * norm(normal.map(|c| c as f64));
            if !(w > 0.0 && threshold > 0.0) {
                continue;
            }
            let p = mesh.positions[work.rep[s as usize] as usize];
            let x = [p[0] as f64, p[1] as f64, p[2] as f64];
            let local = sub(x, centre).map(|c| c as f32);
            // The nearest face that holds the projection and faces the sample's way.
            let mut best = (usize::MAX, f32::INFINITY);
            for (c, chunk) in chunks.iter().enumerate() {
                let (i, h) = chunk.nearest_holding(local, normal, threshold as f32);
                if h < best.1 {
                    best = (c * RefitChunk::LANES + i, h);
                }
            }
            let found = if best.0 != usize::MAX {
                let frame = &frames[best.0];
                let (b, h) = frame.locate(x);
                Some((frame, b, h))
            } else {
                // Beyond the edges of every face near it that faces its way: see the list
                // above.
                let normal = normal.map(|c| c as f64);
                let mut near: Option<(&RefitFrame, [f64; 3], [f64; 3])> = None;
                for frame in frames.iter().filter(|f| dot(f.rows[2], normal) >= threshold) {
                    let (b, p) = frame.clamped(x);
                    let r = sub(x, p);
                    if near.is_none_or(|n| dot(r, r) < dot(n.2, n.2)) {
                        near = Some((frame, b, r));
                    }
                }
                near.and_then(|(f, b, r)| {
                    let h = dot(r, f.rows[2]);
                    (2.0 * h * h >= dot(r, r)).then_some((f, b, h))
                })
            };
            let Some((frame, b, h)) = found else { continue };
            let n = frame.rows[2];
            let residual = n.map(|c| c * h);
            for k in 0..3 {
                let v = frame.verts[k] as usize;
                let wb = w * b[k];
                den[v] += wb;
                for d in 0..3 {
                    num[v][d] += wb * residual[d];
                }
            }
        }
    }
    let cos2 = work.cos_max_rotation * work.cos_max_rotation;
    for v in 0..g {
        let group = (start[v + 1] - start[v]) as usize;
        if den[v] <= 0.0 || group < REFIT_GROUP || work.v[v].flags & (DEAD | LOCKED | BORDER) != 0 {
            continue;
        }
        let step = num[v].map(|x| x / den[v]);
        let pv = work.v[v].pos;
        for scale in [1.0, 0.5] {
            let to = std::array::from_fn(|k| pv[k] + scale * step[k]);
            if refit_move_ok(work, v as u32, pv, to, cos2) {
                work.v[v].pos = to;
                break;
            }
        }
    }
}

/// Whether moving vertex `v` from `from` to `to` keeps every one of its faces unflipped and
/// within the rotation limit of its input normal ([`turn_allowed`]).
#[inline(always)]
fn refit_move_ok(work: &Work, v: u32, from: [f64; 3], to: [f64; 3], cos2: f64) -> bool {
    for &f in &work.refs[work.faces_of(v)] {
        let f = f as usize;
        if !work.face_alive(f) {
            continue;
        }
        let fg = work.face_geo(f);
        let c = corner_of(fg, v);
        let others = [fg[(c + 1) % 3], fg[(c + 2) % 3]].map(|x| work.v[x as usize].pos);
        if !turn_allowed(&work.faces, f, others, from, to, cos2) {
            return false;
        }
    }
    true
}

/// Phase 9: the surviving faces over renumbered wedges.
#[inline(always)]
fn compact(
    work: &Work,
    mesh: &MeshView,
    settings: &Settings,
    target_faces: usize,
    stop: Stop,
    collapses: usize,
) -> Decimated {
    let n = mesh.positions.len();
    let mut remap = vec![NONE; n];
    let mut source_vertex = Vec::new();
    let mut triangles = Vec::with_capacity(work.alive_faces);
    for (f, t) in work.faces.iter().map(|x| &x.wedge).enumerate() {
        if !work.face_alive(f) {
            continue;
        }
        let mut out = [0u32; 3];
        for k in 0..3 {
            let w = t[k] as usize;
            if remap[w] == NONE {
                remap[w] = source_vertex.len() as u32;
                source_vertex.push(w as u32);
            }
            out[k] = remap[w];
        }
        triangles.push(out);
    }
    let positions = source_vertex
        .iter()
        .map(|&w| {
            let p = work.v[work.geo[w as usize] as usize].pos;
            [p[0] as f32, p[1] as f32, p[2] as f32]
        })
        .collect();
    let keep_attr = settings.attributes;
    let colors = match (keep_attr, mesh.colors) {
        (true, Some(c)) => Some(if work.colors.is_empty() {
            source_vertex.iter().map(|&w| c[w as usize]).collect()
        } else {
            source_vertex.iter().map(|&w| work.colors[w as usize]).collect()
        }),
        _ => None,
    };
    let uvs = match (keep_attr, mesh.uvs) {
        (true, Some(c)) => Some(if work.uvs.is_empty() {
            source_vertex.iter().map(|&w| c[w as usize]).collect()
        } else {
            source_vertex.iter().map(|&w| work.uvs[w as usize]).collect()
        }),
        _ => None,
    };
    let labels = mesh.labels.map(|l| source_vertex.iter().map(|&w| l[w as usize]).collect());
    Decimated {
        positions,
        triangles,
        colors,
        uvs,
        labels,
        source_vertex,
        report: Report {
            input_faces: mesh.triangles.len(),
            target_faces,
            output_faces: work.alive_faces,
            collapses,
            degenerate_faces_dropped: work.degenerate_dropped,
            max_error: work.max_error_done,
            stop,
        },
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::{decimate, mesh_metrics, MeshView, MetricsSettings, Settings, Target, Weights};
    use std::collections::HashMap;

    /// A cube of side 2 with each face an n×n grid, outward normals, welded corners and edges.
    pub(crate) fn tessellated_cube(n: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        let mut index: HashMap<[i64; 3], u32> = HashMap::new();
        // (normal axis, sign): the two in-plane axes are chosen so that u × v = outward normal.
        for (axis, sign) in [(0usize, 1i64), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)] {
            let (mut ua, mut va) = ((axis + 1) % 3, (axis + 2) % 3);
            if sign < 0 {
                std::mem::swap(&mut ua, &mut va);
            }
            let mut id = |i: u32, j: u32| {
                let mut c = [0i64; 3];
                c[axis] = sign * n as i64;
                c[ua] = 2 * i as i64 - n as i64;
                c[va] = 2 * j as i64 - n as i64;
                *index.entry(c).or_insert_with(|| {
                    positions.push(c.map(|x| x as f32 / n as f32));
                    positions.len() as u32 - 1
                })
            };
            for j in 0..n {
                for i in 0..n {
                    let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                    triangles.push([a, b, c]);
                    triangles.push([a, c, d]);
                }
            }
        }
        (positions, triangles)
    }

    /// An n×n grid on [0,1]², z from `height`.
    pub(crate) fn grid(n: u32, height: impl Fn(f32, f32) -> f32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        let mut t = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                let (x, y) = (i as f32 / n as f32, j as f32 / n as f32);
                p.push([x, y, height(x, y)]);
            }
        }
        let row = n + 1;
        for j in 0..n {
            for i in 0..n {
                let a = j * row + i;
                if (i + j) % 2 == 0 {
                    t.push([a, a + 1, a + row + 1]);
                    t.push([a, a + row + 1, a + row]);
                } else {
                    t.push([a, a + 1, a + row]);
                    t.push([a + 1, a + row + 1, a + row]);
                }
            }
        }
        (p, t)
    }

    /// A subdivided octahedron pushed onto a sphere, with radial noise.
    pub(crate) fn noisy_sphere(level: u32, noise: f32, seed: u64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let mut positions: Vec<[f32; 3]> =
            vec![[1., 0., 0.], [-1., 0., 0.], [0., 1., 0.], [0., -1., 0.], [0., 0., 1.], [0., 0., -1.]];
        let mut triangles: Vec<[u32; 3]> =
            vec![[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
        for _ in 0..level {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut next = Vec::with_capacity(triangles.len() * 4);
            for t in &triangles {
                let mut m = [0u32; 3];
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    m[k] = *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                        let (pa, pb) = (positions[a as usize], positions[b as usize]);
                        positions.push([(pa[0] + pb[0]) / 2., (pa[1] + pb[1]) / 2., (pa[2] + pb[2]) / 2.]);
                        positions.len() as u32 - 1
                    });
                }
                next.push([t[0], m[0], m[2]]);
                next.push([t[1], m[1], m[0]]);
                next.push([t[2], m[2], m[1]]);
                next.push([m[0], m[1], m[2]]);
            }
            triangles = next;
        }
        let mut s = seed.wrapping_mul(2862933555777941757).wrapping_add(3037000493);
        for p in &mut positions {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let r = 1.0 + noise * (((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5);
            let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            *p = p.map(|x| x / l * r);
        }
        (positions, triangles)
    }

    /// Undirected edge → (face count, sum of orientations): manifold oriented edges have one
    /// face (border) or two faces of opposite direction.
    pub(crate) fn check_manifold(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Result<usize, String> {
        let mut weld: HashMap<[u32; 3], u32> = HashMap::new();
        let ids: Vec<u32> = positions
            .iter()
            .map(|p| {
                let n = weld.len() as u32;
                *weld.entry(p.map(|x| (x + 0.0).to_bits())).or_insert(n)
            })
            .collect();
        let mut edges: HashMap<(u32, u32), (u32, i32)> = HashMap::new();
        let mut faces: HashMap<[u32; 3], usize> = HashMap::new();
        for t in triangles {
            let g = t.map(|i| ids[i as usize]);
            if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] {
                return Err(format!("degenerate face {t:?}"));
            }
            let mut key = g;
            key.sort();
            *faces.entry(key).or_default() += 1;
            for k in 0..3 {
                let (a, b) = (g[k], g[(k + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_default();
                e.0 += 1;
                e.1 += if a < b { 1 } else { -1 };
            }
        }
        if let Some((f, _)) = faces.iter().find(|(_, &c)| c > 1) {
            return Err(format!("duplicate face {f:?}"));
        }
        let mut border = 0;
        for (e, (count, orient)) in &edges {
            match (count, orient) {
                (1, _) => border += 1,
                (2, 0) => {}
                _ => return Err(format!("non-manifold edge {e:?}: {count} faces, orientation sum {orient}")),
            }
        }
        Ok(border)
    }

    /// Number of closed loops formed by the border edges.
    pub(crate) fn border_loops(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> usize {
        let mut weld: HashMap<[u32; 3], u32> = HashMap::new();
        let ids: Vec<u32> = positions
            .iter()
            .map(|p| {
                let n = weld.len() as u32;
                *weld.entry(p.map(|x| (x + 0.0).to_bits())).or_insert(n)
            })
            .collect();
        let mut count: HashMap<(u32, u32), u32> = HashMap::new();
        for t in triangles {
            for k in 0..3 {
                let (a, b) = (ids[t[k] as usize], ids[t[(k + 1) % 3] as usize]);
                *count.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let mut parent: HashMap<u32, u32> = HashMap::new();
        fn find(p: &mut HashMap<u32, u32>, x: u32) -> u32 {
            let mut r = x;
            while let Some(&q) = p.get(&r) {
                if q == r {
                    break;
                }
                r = q;
            }
            p.insert(x, r);
            r
        }
        for (&(a, b), &c) in &count {
            if c == 1 {
                parent.entry(a).or_insert(a);
                parent.entry(b).or_insert(b);
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                if ra != rb {
                    parent.insert(ra, rb);
                }
            }
        }
        let keys: Vec<u32> = parent.keys().copied().collect();
        let mut roots: Vec<u32> = keys.into_iter().map(|k| find(&mut parent, k)).collect();
        roots.sort();
        roots.dedup();
        roots.len()
    }

    fn settings(target: Target) -> Settings {
        Settings::new(target)
    }

    #[test]
    fn lone_triangles_are_kept_whole() {
        // A collapse in a lone triangle would delete its component, so none is done; the
        // checks still run on it first (a triangle's star has no faces but the one on the
        // edge). Alone, two apart, and beside a grid that does decimate; with and without
        // the vector lanes.
        let lone = |x: f32| [[x, 0.0, 0.0], [x + 1.0, 0.0, 0.0], [x, 1.0, 0.0]];
        let (mut gp, mut gt) = grid(8, |x, y| 0.1 * (3.0 * x).sin() * y);
        let base = gp.len() as u32;
        gp.extend(lone(5.0));
        gt.push([base, base + 1, base + 2]);
        let one: Vec<[f32; 3]> = lone(0.0).to_vec();
        let two: Vec<[f32; 3]> = lone(0.0).into_iter().chain(lone(3.0)).collect();
        // (points, triangles, the least x of the lone triangles' corners, how many there are):
        // beside the grid, which spans [0, 1]², the lone one starts at x = 5.
        let cases: [(&[[f32; 3]], Vec<[u32; 3]>, f32, usize); 3] =
            [(&one, vec![[0, 1, 2]], 0.0, 1), (&two, vec![[0, 1, 2], [3, 4, 5]], 0.0, 2), (&gp, gt.clone(), 5.0, 1)];
        for (p, t, lone_x, lone_count) in cases {
            for target in [Target::Faces(0), Target::Ratio(0.01)] {
                for lanes in [false, true] {
                    let out = decimate_validated_body(&MeshView::new(p, &t), &settings(target), false, lanes);
                    let kept = out
                        .triangles
                        .iter()
                        .filter(|tri| tri.iter().all(|&i| out.positions[i as usize][0] >= lone_x))
                        .count();
                    assert_eq!(kept, lone_count, "{target:?}, lanes {lanes}: {:?}", out.report);
                    if lone_x > 0.0 {
                        assert!(out.triangles.len() < t.len() / 4, "the grid beside it was not decimated");
                    }
                }
            }
        }
    }

    #[test]
    fn tessellated_cube_decimates_to_twelve_triangles_with_exact_corners() {
        let (p, t) = tessellated_cube(12);
        for weights in [Weights::FA_QEM, Weights::PLAIN_QEM] {
            let out = decimate(&MeshView::new(&p, &t), &Settings { weights, ..settings(Target::Faces(12)) })
                .expect("decimate");
            assert_eq!(out.triangles.len(), 12, "{:?}", out.report);
            assert_eq!(out.positions.len(), 8);
            for q in &out.positions {
                assert!(q.iter().all(|&x| x == 1.0 || x == -1.0), "corner {q:?} moved");
            }
            check_manifold(&out.positions, &out.triangles).expect("closed manifold cube");
            assert_eq!(out.report.stop, Stop::Target);
        }
    }

    #[test]
    fn label_boundary_on_a_plane_stays_straight() {
        let (p, t) = grid(24, |_, _| 0.0);
        let labels: Vec<u32> = p.iter().map(|q| if q[0] < 0.49 { 3 } else { 7 }).collect();
        let mesh = MeshView { labels: Some(&labels), ..MeshView::new(&p, &t) };
        let out = decimate(&mesh, &settings(Target::Ratio(0.1))).expect("decimate");
        assert!(out.triangles.len() <= t.len() / 10 + 1, "{:?}", out.report);
        let labels_out = out.labels.as_ref().expect("labels kept");
        let x_left = 11.0 / 24.0;
        for (q, &l) in out.positions.iter().zip(labels_out) {
            assert!(if l == 3 { q[0] <= x_left + 1e-6 } else { q[0] >= 0.5 - 1e-6 }, "label {l} vertex at {q:?}");
        }
        // The vertices on each side of the line stay exactly on it: x = 11/24 and x = 12/24.
        let mut sides = [0usize; 2];
        for t in &out.triangles {
            let ls: Vec<u32> = t.iter().map(|&i| labels_out[i as usize]).collect();
            if ls.contains(&3) && ls.contains(&7) {
                for &i in t {
                    let x = out.positions[i as usize][0];
                    assert!((x - x_left).abs() < 1e-6 || (x - 0.5).abs() < 1e-6, "boundary vertex off the line: {x}");
                    sides[(labels_out[i as usize] == 7) as usize] += 1;
                }
            }
        }
        assert!(sides[0] > 0 && sides[1] > 0);
        let mut set: Vec<u32> = labels_out.clone();
        set.sort();
        set.dedup();
        assert_eq!(set, vec![3, 7]);
    }

    #[test]
    fn random_spheres_keep_their_invariants() {
        for seed in 0..4u64 {
            let (p, t) = noisy_sphere(5, 0.05, seed);
            let colors: Vec<[f32; 4]> = p.iter().map(|q| [q[0].abs(), q[1].abs(), q[2].abs(), 1.0]).collect();
            let labels: Vec<u32> = p.iter().map(|q| (q[2] > 0.3) as u32 + 2 * (q[0] > 0.5) as u32).collect();
            let mesh = MeshView { colors: Some(&colors), labels: Some(&labels), ..MeshView::new(&p, &t) };
            for ratio in [0.1, 0.01] {
                let out = decimate(&mesh, &settings(Target::Ratio(ratio))).expect("decimate");
                let target = (ratio * t.len() as f64).round() as usize;
                assert_eq!(out.report.stop, Stop::Target, "seed {seed} ratio {ratio}: {:?}", out.report);
                assert!(out.triangles.len() <= target && out.triangles.len() + 2 >= target);
                check_manifold(&out.positions, &out.triangles).expect("manifold");
                let c = out.colors.as_ref().expect("colours kept");
                for k in 0..4 {
                    let lo = colors.iter().map(|x| x[k]).fold(f32::MAX, f32::min);
                    let hi = colors.iter().map(|x| x[k]).fold(f32::MIN, f32::max);
                    assert!(c.iter().all(|x| x[k] >= lo - 1e-6 && x[k] <= hi + 1e-6), "channel {k} out of range");
                }
                let mut set: Vec<u32> = out.labels.clone().expect("labels");
                set.sort();
                set.dedup();
                assert_eq!(set, vec![0, 1, 2, 3]);
                // Each face stays within the rotation limit of its input normal, so against the
                // true (radial) normal it is within the limit plus the input's own deviation.
                let radial_angle = |tri: [u32; 3], pos: &[[f32; 3]]| {
                    let [a, b, cc] = tri.map(|i| pos[i as usize].map(|x| x as f64));
                    let n = cross(sub(b, a), sub(cc, a));
                    let centre = [a[0] + b[0] + cc[0], a[1] + b[1] + cc[1], a[2] + b[2] + cc[2]];
                    (dot(n, centre) / norm(n) / norm(centre)).clamp(-1.0, 1.0).acos().to_degrees()
                };
                let input_dev = t.iter().map(|&tri| radial_angle(tri, &p)).fold(0.0, f64::max);
                let worst = out.triangles.iter().map(|&tri| radial_angle(tri, &out.positions)).fold(0.0, f64::max);
                let limit = Settings::new(Target::Ratio(1.0)).max_normal_rotation_deg;
                assert!(
                    worst <= limit + input_dev,
                    "seed {seed} ratio {ratio}: a face at {worst:.1}° from the surface normal"
                );
            }
        }
    }

    /// Whether the CPU has AVX2; says why the test is skipped when not.
    #[cfg(target_arch = "x86_64")]
    fn has_avx2(skipped: &str) -> bool {
        let yes = std::arch::is_x86_feature_detected!("avx2");
        if !yes {
            eprintln!("skipping: this CPU has no AVX2, so {skipped}");
        }
        yes
    }

    /// Four-lane plans against [`plan_collapse`], bit for bit, on well-conditioned quadrics
    /// (a noisy sphere: the minimiser), singular ones (a flat grid: endpoints and midpoint) and
    /// scrambled ones (coefficients over 600 decades, zeros, infinities and NaN).
    #[test]
    fn lane_plans_equal_the_scalar_plans() {
        #[cfg(target_arch = "x86_64")]
        {
            if !has_avx2("the four-lane planner never runs") {
                return;
            }
            let same = |a: &Plan, b: &Plan| {
                a.keep == b.keep
                    && a.remove == b.remove
                    && a.pos.map(f64::to_bits) == b.pos.map(f64::to_bits)
                    && a.cost.to_bits() == b.cost.to_bits()
                    && a.priority.to_bits() == b.priority.to_bits()
            };
            // Returns how many plans placed the survivor inside the edge (neither end).
            let check = |work: &Work, what: &str| -> usize {
                let pairs: Vec<(u32, u32)> =
                    work.edges.iter().map(|&[u, v]| (u, v)).filter(|&(u, v)| both_ways(work, u, v)).collect();
                assert!(pairs.len() > 400, "{what}: only {} edges to plan", pairs.len());
                let mut inside = 0;
                for c in pairs.chunks_exact(4) {
                    // SAFETY: the CPU has AVX2 (checked above).
                    let lanes = unsafe { lanes::plan_both_ways(work, [c[0], c[1], c[2], c[3]]) };
                    // SAFETY: as above.
                    let keys = unsafe { lanes::priorities_both_ways(work, [c[0], c[1], c[2], c[3]]) };
                    for ((plan, &(u, v)), key) in lanes.iter().zip(c).zip(keys) {
                        assert_eq!(key.to_bits(), plan.priority.to_bits(), "{what}: edge ({u}, {v}): the keys alone");
                        let scalar = plan_collapse(work, u, v).expect("a both-ways edge has a plan");
                        assert!(same(plan, &scalar), "{what}: edge ({u}, {v}): lanes {plan:?}, scalar {scalar:?}");
                        inside += (plan.pos != work.v[u as usize].pos && plan.pos != work.v[v as usize].pos) as usize;
                    }
                }
                inside
            };
            let s = settings(Target::Ratio(0.1));
            let (p, t) = noisy_sphere(4, 0.05, 3);
            let mut work = Work::new(&MeshView::new(&p, &t), &s, false);
            assert!(check(&work, "sphere") > 100, "the sphere should place most survivors at the minimiser");
            let (gp, gt) = grid(24, |_, _| 0.0);
            let flat = Work::new(&MeshView::new(&gp, &gt), &s, false);
            check(&flat, "flat grid");
            let mut z = 7u64;
            let mut next = || {
                z = mix64(z.wrapping_add(0x9e3779b97f4a7c15));
                z
            };
            for x in work.v.iter_mut() {
                let q = &mut x.q;
                for c in [
                    &mut q.a00, &mut q.a01, &mut q.a02, &mut q.a11, &mut q.a12, &mut q.a22, &mut q.b0, &mut q.b1,
                    &mut q.b2, &mut q.c, &mut q.w,
                ] {
                    let r = next();
                    *c = match r % 16 {
                        0 => 0.0,
                        1 => f64::INFINITY,
                        2 => f64::NAN,
                        3 => -0.0,
                        _ => {
                            let mag = 10f64.powi(((r >> 8) % 600) as i32 - 300);
                            if r & 16 != 0 {
                                -mag
                            } else {
                                mag
                            }
                        }
                    };
                }
            }
            check(&work, "scrambled quadrics");
        }
    }

    /// The AVX2 copy of the pass (with the four-lane plans) against the baseline copy (scalar
    /// plans) on a mesh with every kind of vertex: the same outputs bit for bit.
    #[test]
    fn avx2_build_matches_the_baseline_build_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if !has_avx2("only the baseline build runs") {
            return;
        }
        // Colours, labels and the tiles' locked borders, so that every branch of the loop runs.
        let (p, t) = noisy_sphere(6, 0.05, 11);
        let colors: Vec<[f32; 4]> = p.iter().map(|q| [q[0].abs(), q[1].abs(), q[2].abs(), 1.0]).collect();
        let labels: Vec<u32> = p.iter().map(|q| (q[2] > 0.3) as u32).collect();
        let locked: Vec<bool> = p.iter().map(|q| q[0] > 0.9).collect();
        let mesh =
            MeshView { colors: Some(&colors), labels: Some(&labels), locked: Some(&locked), ..MeshView::new(&p, &t) };
        for (ratio, tile) in [(0.1, false), (0.01, false), (0.1, true)] {
            let s = settings(Target::Ratio(ratio));
            let fast = decimate_validated(&mesh, &s, tile);
            let base = decimate_validated_body(&mesh, &s, tile, false);
            let bits = |d: &Decimated| -> Vec<u32> { d.positions.iter().flatten().map(|x| x.to_bits()).collect() };
            assert_eq!(bits(&fast), bits(&base), "ratio {ratio}: positions differ");
            assert_eq!(fast.triangles, base.triangles, "ratio {ratio}");
            assert_eq!(fast.colors, base.colors, "ratio {ratio}");
            assert_eq!(fast.labels, base.labels, "ratio {ratio}");
            assert_eq!(fast.source_vertex, base.source_vertex, "ratio {ratio}");
            assert!(fast.triangles.len() < t.len() / 2, "ratio {ratio}: the test mesh was not decimated");
        }
    }

    #[test]
    fn open_boundaries_keep_their_loops() {
        // A wavy sheet with a square hole: two border loops.
        let (p, t) = grid(40, |x, y| 0.05 * (6.0 * x).sin() * (5.0 * y).cos());
        let t: Vec<[u32; 3]> = t
            .into_iter()
            .filter(|tri| {
                let c = tri
                    .iter()
                    .fold([0.0f32; 2], |acc, &i| [acc[0] + p[i as usize][0] / 3.0, acc[1] + p[i as usize][1] / 3.0]);
                !(c[0] > 0.4 && c[0] < 0.6 && c[1] > 0.4 && c[1] < 0.6)
            })
            .collect();
        assert_eq!(border_loops(&p, &t), 2);
        for weights in [Weights::FA_QEM, Weights::PLAIN_QEM] {
            let out = decimate(&MeshView::new(&p, &t), &Settings { weights, ..settings(Target::Ratio(0.05)) })
                .expect("decimate");
            check_manifold(&out.positions, &out.triangles).expect("manifold");
            assert_eq!(border_loops(&out.positions, &out.triangles), 2, "{:?}", out.report);
            let target = (0.05 * t.len() as f64).round() as usize;
            assert!(out.triangles.len() <= target + target / 100 + 1, "{:?}", out.report);
        }
    }

    #[test]
    fn uv_seams_do_not_tear() {
        // A cylinder whose UV chart is cut along one line: the seam vertices are split.
        let (n, m) = (48u32, 16u32);
        let mut p = Vec::new();
        let mut uv = Vec::new();
        for j in 0..=m {
            for i in 0..=n {
                let a = (i % n) as f32 / n as f32 * std::f32::consts::TAU;
                p.push([a.cos(), a.sin(), j as f32 / m as f32 * 2.0]);
                uv.push([i as f32 / n as f32, j as f32 / m as f32]);
            }
        }
        let row = n + 1;
        let mut t = Vec::new();
        for j in 0..m {
            for i in 0..n {
                let a = j * row + i;
                t.push([a, a + 1, a + row + 1]);
                t.push([a, a + row + 1, a + row]);
            }
        }
        let mesh = MeshView { uvs: Some(&uv), ..MeshView::new(&p, &t) };
        let out = decimate(&mesh, &settings(Target::Ratio(0.1))).expect("decimate");
        check_manifold(&out.positions, &out.triangles).expect("welded result is manifold");
        // Only the two rims are borders: the seam did not open.
        assert_eq!(border_loops(&out.positions, &out.triangles), 2);
        let uvs = out.uvs.expect("uvs kept");
        assert!(uvs.iter().all(|q| (0.0..=1.0).contains(&q[0]) && (0.0..=1.0).contains(&q[1])));
        // No face spans the cut in UV space (that would smear the whole texture across it).
        for tri in &out.triangles {
            let us: Vec<f32> = tri.iter().map(|&i| uvs[i as usize][0]).collect();
            let spread = us.iter().cloned().fold(f32::MIN, f32::max) - us.iter().cloned().fold(f32::MAX, f32::min);
            assert!(spread < 0.5, "face across the seam: u = {us:?}");
        }
    }

    #[test]
    fn messy_input_does_not_panic() {
        let (mut p, mut t) = noisy_sphere(3, 0.1, 9);
        let n = p.len() as u32;
        // Duplicate vertices, an unreferenced vertex, degenerate and zero-area faces, a
        // non-manifold fin, a second component, an isolated triangle.
        p.push(p[0]);
        t.push([n, 1, 2]);
        p.push([5.0, 5.0, 5.0]);
        t.push([0, 0, 1]);
        t.push([3, 4, 3]);
        p.push(p[7]);
        t.push([7, 8, n + 2]);
        let fin = p.len() as u32;
        p.push([0.0, 0.0, 3.0]);
        t.push([t[10][0], t[10][1], fin]);
        t.push(t[11]);
        let (q, u) = tessellated_cube(4);
        let off = p.len() as u32;
        p.extend(q.iter().map(|x| [x[0] + 4.0, x[1], x[2]]));
        t.extend(u.iter().map(|x| x.map(|i| i + off)));
        let iso = p.len() as u32;
        p.extend([[9.0, 0.0, 0.0], [9.5, 0.0, 0.0], [9.0, 0.5, 0.0]]);
        t.push([iso, iso + 1, iso + 2]);
        for ratio in [0.5, 0.1, 0.01] {
            let out = decimate(&MeshView::new(&p, &t), &settings(Target::Ratio(ratio))).expect("decimate");
            assert!(out.triangles.len() < t.len());
            assert!(out.report.degenerate_faces_dropped >= 2);
        }
    }

    #[test]
    fn invalid_input_is_an_error() {
        let (mut p, t) = grid(2, |_, _| 0.0);
        let s = settings(Target::Ratio(0.5));
        p[3][1] = f32::NAN;
        assert!(matches!(
            decimate(&MeshView::new(&p, &t), &s),
            Err(DecimateError::NonFinitePosition { vertex: 3, .. })
        ));
        p[3][1] = 0.0;
        let bad = vec![[0u32, 1, 99]];
        assert!(matches!(
            decimate(&MeshView::new(&p, &bad), &s),
            Err(DecimateError::IndexOutOfRange { index: 99, .. })
        ));
        let colors = vec![[0.0f32; 4]; 2];
        let m = MeshView { colors: Some(&colors), ..MeshView::new(&p, &t) };
        assert!(matches!(decimate(&m, &s), Err(DecimateError::AttributeLength { attribute: "colors", .. })));
        assert!(decimate(&MeshView::new(&p, &t), &settings(Target::Ratio(0.0))).is_err());
        assert!(Weights::FA_QEM.parse_over("area=1,bogus=2").is_err());
        assert_eq!(Weights::PLAIN_QEM.parse_over("normal=0.5").map(|w| w.normal), Ok(0.5));
    }

    #[test]
    fn error_target_stops_at_the_bound() {
        let (p, t) = noisy_sphere(4, 0.0, 1);
        let out = decimate(&MeshView::new(&p, &t), &settings(Target::MaxError(1e-3))).expect("decimate");
        assert_eq!(out.report.stop, Stop::MaxError);
        assert!(out.report.max_error <= 1e-3);
        assert!(out.triangles.len() < t.len() && out.triangles.len() > 8);
    }

    /// Mean and largest distance of the output's vertices and face centroids to the unit
    /// sphere, worked out from the sphere itself (no mesh query involved).
    fn off_the_unit_sphere(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> (f64, f64) {
        let radius = |p: [f64; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let mut points: Vec<[f64; 3]> = positions.iter().map(|p| p.map(|c| c as f64)).collect();
        points.extend(triangles.iter().map(|t| {
            let c = t.map(|i| positions[i as usize]);
            std::array::from_fn(|k| (c[0][k] as f64 + c[1][k] as f64 + c[2][k] as f64) / 3.0)
        }));
        let d: Vec<f64> = points.iter().map(|&p| (radius(p) - 1.0).abs()).collect();
        (d.iter().sum::<f64>() / d.len() as f64, d.iter().cloned().fold(0.0, f64::max))
    }

    #[test]
    fn refit_brings_coarse_outputs_closer_to_the_input() {
        // A sphere at 2 % and 10 %: the collapses leave the faces inside the sphere; the
        // refit moves the vertices out so that the faces straddle it (measured: the mean
        // distance 0.82× and 0.83×, the Chamfer distance 0.61× and 0.70×).
        // Checked by two paths that share nothing with the refit: the distance to the sphere
        // itself, and the sampled metrics (a BVH over the other mesh).
        let (p, t) = noisy_sphere(5, 0.0, 1);
        let input = MeshView::new(&p, &t);
        for ratio in [0.02, 0.1] {
            let fitted = decimate(&input, &settings(Target::Ratio(ratio))).expect("decimate");
            let plain =
                decimate(&input, &Settings { refit: false, ..settings(Target::Ratio(ratio)) }).expect("decimate");
            // The refit moves vertices only: the faces are the same.
            assert_eq!(fitted.triangles, plain.triangles);
            let (mean_f, max_f) = off_the_unit_sphere(&fitted.positions, &fitted.triangles);
            let (mean_p, max_p) = off_the_unit_sphere(&plain.positions, &plain.triangles);
            assert!(
                mean_f < 0.9 * mean_p,
                "ratio {ratio}: mean distance {mean_f:.2e} vs {mean_p:.2e} without the refit"
            );
            // A fit of the mean, not of the largest distance, which may grow: at 2 % some
            // vertices end up farther outside the sphere than the faces were inside it
            // (measured: 1.15×; 0.94× at 10 %).
            assert!(max_f < 1.25 * max_p, "ratio {ratio}: largest distance {max_f:.2e} vs {max_p:.2e}");
            let ms = MetricsSettings { samples: 20_000, seed: 3 };
            let m_f = mesh_metrics(&input, &MeshView::new(&fitted.positions, &fitted.triangles), &ms).expect("metrics");
            let m_p = mesh_metrics(&input, &MeshView::new(&plain.positions, &plain.triangles), &ms).expect("metrics");
            assert!(
                m_f.chamfer < 0.8 * m_p.chamfer,
                "ratio {ratio}: Chamfer {:.2e} vs {:.2e}",
                m_f.chamfer,
                m_p.chamfer
            );
            assert!(
                m_f.hausdorff < 1.25 * m_p.hausdorff,
                "ratio {ratio}: Hausdorff {:.2e} vs {:.2e}",
                m_f.hausdorff,
                m_p.hausdorff
            );
        }
    }

    #[test]
    fn refit_leaves_borders_and_locked_vertices_where_they_are() {
        // A bumpy sheet: its border and a locked patch in the middle stay exactly where the
        // collapses (which never remove a locked vertex) put them; other vertices move.
        let (p, t) = grid(40, |x, y| 0.2 * (4.0 * x).sin() * (3.0 * y).cos());
        let locked: Vec<bool> = p.iter().map(|q| (q[0] - 0.5).abs() < 0.06 && (q[1] - 0.5).abs() < 0.06).collect();
        assert!(locked.iter().filter(|&&l| l).count() >= 9);
        let input = MeshView { locked: Some(&locked), ..MeshView::new(&p, &t) };
        let fitted = decimate(&input, &settings(Target::Ratio(0.05))).expect("decimate");
        let plain = decimate(&input, &Settings { refit: false, ..settings(Target::Ratio(0.05)) }).expect("decimate");
        assert_eq!(fitted.triangles, plain.triangles);
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for tri in &plain.triangles {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let mut border = vec![false; plain.positions.len()];
        for (&(a, b), &n) in &edges {
            if n == 1 {
                border[a as usize] = true;
                border[b as usize] = true;
            }
        }
        let (mut kept, mut moved) = (0, 0);
        for (i, (f, q)) in fitted.positions.iter().zip(&plain.positions).enumerate() {
            let is_locked = locked[plain.source_vertex[i] as usize];
            if border[i] || is_locked {
                assert_eq!(f, q, "vertex {i} (border {}, locked {is_locked}) moved", border[i]);
                kept += 1;
            } else if f != q {
                moved += 1;
            }
        }
        assert!(kept > 20 && moved > 20, "kept {kept}, moved {moved}");
    }

    #[test]
    fn refit_refuses_moves_that_flip_or_turn_faces() {
        // A flat hexagonal fan around vertex 0: moving it along the normal a little keeps its
        // faces; past its neighbours in the plane flips some; high above turns them more than
        // the rotation limit (75°) from their input normal.
        let mut p = vec![[0.0f32, 0.0, 0.0]];
        for k in 0..6 {
            let a = k as f32 * std::f32::consts::TAU / 6.0;
            p.push([a.cos(), a.sin(), 0.0]);
        }
        let t: Vec<[u32; 3]> = (0..6).map(|k| [0, 1 + k, 1 + (k + 1) % 6]).collect();
        let mesh = MeshView::new(&p, &t);
        let work = Work::new(&mesh, &settings(Target::Ratio(1.0)), false);
        let cos2 = work.cos_max_rotation * work.cos_max_rotation;
        let v = (0..work.v.len()).find(|&v| work.v[v].pos == [0.0; 3]).expect("centre") as u32;
        let from = [0.0; 3];
        assert!(refit_move_ok(&work, v, from, [0.0, 0.0, 0.05], cos2));
        assert!(refit_move_ok(&work, v, from, [0.3, 0.2, 0.0], cos2));
        assert!(!refit_move_ok(&work, v, from, [1.5, 0.0, 0.0], cos2), "a move past the fan flips faces");
        assert!(!refit_move_ok(&work, v, from, [0.0, 0.0, 5.0], cos2), "a move far above turns the faces by ~80°");
        assert!(refit_move_ok(&work, v, from, [0.0, 0.0, 2.0], cos2), "~67° is within the limit");
    }

    #[test]
    fn real_meshes_keep_their_invariants() {
        let dir = std::env::var("MOGRAS_SHARED_MESHES")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/meshes"));
        let Ok(entries) = std::fs::read_dir(&dir) else {
            eprintln!("skipping: no test meshes in {} (set MOGRAS_SHARED_MESHES)", dir.display());
            return;
        };
        let opts = tobj::LoadOptions { single_index: true, triangulate: true, ..Default::default() };
        let mut tested = 0;
        for path in entries.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "obj")) {
            let Ok((models, _)) = tobj::load_obj(&path, &opts) else { continue };
            let mut p: Vec<[f32; 3]> = Vec::new();
            let mut t: Vec<[u32; 3]> = Vec::new();
            for m in &models {
                let base = p.len() as u32;
                p.extend(m.mesh.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
                t.extend(m.mesh.indices.chunks_exact(3).map(|c| [c[0] + base, c[1] + base, c[2] + base]));
            }
            let manifold_in = check_manifold(&p, &t).is_ok();
            let loops_in = border_loops(&p, &t);
            let out = decimate(&MeshView::new(&p, &t), &settings(Target::Ratio(0.1))).expect("decimate");
            let target = (0.1 * t.len() as f64).round() as usize;
            let name = path.display();
            assert!(out.triangles.len() <= target + target / 100 + 1, "{name}: {:?}", out.report);
            if manifold_in {
                check_manifold(&out.positions, &out.triangles).unwrap_or_else(|e| panic!("{name}: {e}"));
                assert_eq!(border_loops(&out.positions, &out.triangles), loops_in, "{name}: border loops");
            }
            tested += 1;
        }
        eprintln!("checked {tested} meshes from {}", dir.display());
    }

    #[test]
    fn locked_vertices_stay() {
        let (p, t) = grid(16, |x, y| 0.1 * x * y);
        let locked: Vec<bool> = (0..p.len()).map(|i| i % 7 == 0).collect();
        let mesh = MeshView { locked: Some(&locked), ..MeshView::new(&p, &t) };
        let out = decimate(&mesh, &settings(Target::Ratio(0.05))).expect("decimate");
        for (i, _) in locked.iter().enumerate().filter(|(_, &l)| l) {
            let k = out.source_vertex.iter().position(|&s| s as usize == i).expect("locked vertex kept");
            assert_eq!(out.positions[k], p[i]);
        }
    }

    /// The chunked queue against a plain binary heap over the same entries: the fresh entries
    /// must come out in the same order through pushes into many buckets (costs over 40
    /// octaves, a quarter of them clamped into the current bucket), stamps going stale, and
    /// compactions.
    #[test]
    fn collapse_queue_pops_like_a_heap() {
        use std::cmp::Reverse;
        let mut state = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            state = mix64(state.wrapping_add(0x9e3779b97f4a7c15));
            state
        };
        let mut stamp = vec![0u16; 64];
        let mut ranked = Ranked(Vec::new());
        for _ in 0..3000 {
            let cost = if next() % 4 == 0 { 0.0 } else { f64::powf(2.0, (next() % 4000) as f64 / 100.0 - 20.0) };
            let (u, v) = ((next() % 64) as u32, (next() % 64) as u32);
            ranked.push(cost, [u, v, 0, 0]);
        }
        let mut reference: std::collections::BinaryHeap<Reverse<u128>> = ranked.0.iter().map(|&e| Reverse(e)).collect();
        let mut queue = CollapseQueue::from_ranked(ranked);
        let (mut popped, mut compactions) = (0, 0);
        for step in 0..40_000 {
            match next() % 8 {
                0..=2 => {
                    let cost = if next() % 4 == 0 {
                        0.0
                    } else {
                        f64::from(f32::from_bits(queue.last)) * (1.0 + (next() % 1000) as f64 / 10.0)
                    };
                    let (u, v) = ((next() % 64) as u32, (next() % 64) as u32);
                    let item =
                        pack(cost_key(cost, queue.last), [u, v, stamp[u as usize] as u32, stamp[v as usize] as u32]);
                    queue.insert(item);
                    reference.push(Reverse(item));
                }
                3 => {
                    let x = (next() % 64) as usize;
                    stamp[x] += 1;
                }
                _ => {
                    let fresh = |q: &mut CollapseQueue| loop {
                        let e = q.pop(&stamp)?;
                        if stamp[e[0] as usize] as u32 == e[2] && stamp[e[1] as usize] as u32 == e[3] {
                            return Some((e, q.last));
                        }
                    };
                    let expected = loop {
                        let Some(Reverse(item)) = reference.pop() else { break None };
                        if is_fresh(&stamp, item) {
                            break Some((unpack(item), (item >> 96) as u32));
                        }
                    };
                    assert_eq!(fresh(&mut queue), expected, "step {step}");
                    popped += expected.is_some() as usize;
                }
            }
            if step % 997 == 0 {
                queue.compact(&stamp);
                compactions += 1;
                let held = reference.iter().filter(|e| is_fresh(&stamp, e.0)).count();
                assert_eq!(queue.len, held, "step {step}: entries after compaction");
            }
        }
        assert!(popped > 10_000 && compactions > 30, "{popped} pops, {compactions} compactions");
        // Every chunk is in one bucket's list or in the free list, once.
        let mut owner = vec![0u32; queue.next_chunk.len()];
        let mut c = queue.free;
        while c != NONE {
            owner[c as usize] += 1;
            c = queue.next_chunk[c as usize];
        }
        for &list in &queue.buckets {
            for (c, _) in chunks(&queue.next_chunk, list) {
                owner[c as usize] += 1;
            }
        }
        assert!(
            owner.iter().all(|&n| n == 1),
            "chunks lost or shared: {:?}",
            owner.iter().filter(|&&n| n != 1).count()
        );
        assert!(
            queue.next_chunk.len() > QUEUE_BUCKETS / 8,
            "{} chunks: too few to test the free list",
            queue.next_chunk.len()
        );
    }

    /// The radix order is the stable sort's, whichever passes its keys need.
    #[test]
    fn radix_order_is_the_stable_order() {
        let mut state = 7u64;
        for bits in [1u32, 11, 12, 22, 23, 32] {
            let keys: Vec<u32> = (0..5000)
                .map(|_| {
                    state = mix64(state.wrapping_add(1));
                    (state as u32) >> (32 - bits) >> 1 << 1 // even keys, many repeats at few bits
                })
                .collect();
            let mut expected: Vec<u32> = (0..keys.len() as u32).collect();
            expected.sort_by_key(|&i| keys[i as usize]);
            assert_eq!(radix_order(&keys), expected, "{bits}-bit keys");
        }
        assert!(radix_order(&[]).is_empty());
    }
}
