//! Walk alignment (HUMANISE rules, METHOD.md 4; thesis 4.2.3, eq. 4.1).
//!
//! Candidates are sampled, not optimised: end positions of the clip's last-frame pelvis on a
//! grid around the object (within arm's reach), and end headings in yaw bins. Reach and facing
//! are measured to the object's footprint (its rectangle on the support, [`Footprint`]), so
//! that a long or flat object is reached at its near end rather than at its centre, which may
//! lie out of reach although its handle is at hand (`reach_from = "centre"`: the centre point,
//! as HUMANISE does). A candidate is
//! the rigid motion (rotation about +z, translation) that puts the clip's last frame there.
//! It must pass, in order of cost: facing the object within a tolerance at the last frame,
//! every frame's pelvis over the scene floor, the first 22 joints clear of walls and windows
//! in every frame, each foot clear of occupied geometry, and a whole-body occupancy check
//! over every frame. The valid candidates met in a seeded random order are scored by body
//! penetration and end distance, and the best is kept.

use geom::spatial::TriangleBvh;
use geom::Mesh;
use rand::seq::SliceRandom;
use rand::Rng;
use serde::{Deserialize, Serialize};

use items::grids::FloorHeight;

/// SMPL-X joint indices used here.
pub mod joints {
    pub const PELVIS: usize = 0;
    pub const LEFT_HIP: usize = 1;
    pub const RIGHT_HIP: usize = 2;
    pub const LEFT_ANKLE: usize = 7;
    pub const RIGHT_ANKLE: usize = 8;
    pub const LEFT_FOOT: usize = 10;
    pub const RIGHT_FOOT: usize = 11;
    pub const LEFT_SHOULDER: usize = 16;
    pub const RIGHT_SHOULDER: usize = 17;
    /// The body joints checked against walls (pelvis to wrists).
    pub const BODY: usize = 22;
    pub const FEET: [usize; 4] = [LEFT_ANKLE, RIGHT_ANKLE, LEFT_FOOT, RIGHT_FOOT];
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WalkAlignSettings {
    /// Spacing of candidate end positions, metres.
    pub grid_m: f32,
    pub yaw_bins: usize,
    pub max_facing_deg: f32,
    /// End distance (xy, pelvis to the object's footprint or centre) band: arm's reach.
    pub min_reach_m: f32,
    pub max_reach_m: f32,
    /// What reach and facing are measured to: "footprint" or "centre".
    pub reach_from: ReachFrom,
    /// Joints closer than this to walls or windows (xy) reject a candidate.
    pub wall_clearance_m: f32,
    /// Feet closer than this to occupied geometry reject a candidate.
    pub foot_clearance_m: f32,
    /// Whole-body check: largest share of body vertices in occupied voxels in any frame, %.
    pub max_scene_penetration_pct: f32,
    /// Valid candidates scored before choosing.
    pub scored_candidates: usize,
    /// Labels that count as walls for the clearance check (wall, door, window).
    pub wall_labels: Vec<u32>,
}

impl Default for WalkAlignSettings {
    fn default() -> Self {
        WalkAlignSettings {
            grid_m: 0.1,
            yaw_bins: 36,
            max_facing_deg: 30.0,
            min_reach_m: 0.25,
            max_reach_m: 0.6,
            reach_from: ReachFrom::Footprint,
            wall_clearance_m: 0.1,
            foot_clearance_m: 0.05,
            max_scene_penetration_pct: 2.0,
            scored_candidates: 8,
            wall_labels: vec![1, 8, 9],
        }
    }
}

/// What walk alignment measures reach and facing to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReachFrom {
    /// The object's footprint rectangle.
    #[default]
    Footprint,
    /// The footprint's centre.
    Centre,
}

impl ReachFrom {
    /// What reach and facing are measured to for the object's `footprint`.
    pub fn target(self, footprint: &Footprint) -> Footprint {
        match self {
            ReachFrom::Footprint => *footprint,
            ReachFrom::Centre => Footprint::point(footprint.center),
        }
    }
}

/// The object's footprint on its support: a rectangle of half extents `half` about `center`,
/// turned by `yaw` (xy, scene frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    pub center: [f32; 2],
    pub half: [f32; 2],
    pub yaw: f32,
}

impl Footprint {
    /// A point (a footprint of no extent).
    pub fn point(xy: [f32; 2]) -> Footprint {
        Footprint { center: xy, half: [0.0; 2], yaw: 0.0 }
    }

    /// `p` in the rectangle's own axes, relative to its centre.
    fn local(&self, p: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.yaw.sin_cos();
        let d = [p[0] - self.center[0], p[1] - self.center[1]];
        [c * d[0] + s * d[1], -s * d[0] + c * d[1]]
    }

    /// Distance (xy) from `p` to the rectangle; 0 inside it.
    pub fn distance(&self, p: [f32; 2]) -> f32 {
        let l = self.local(p);
        let (dx, dy) = ((l[0].abs() - self.half[0]).max(0.0), (l[1].abs() - self.half[1]).max(0.0));
        dx.hypot(dy)
    }

    /// The smallest angle, degrees, between `heading` (radians, from +x) at `p` and a direction
    /// from `p` into the rectangle: 0 when the heading points at any part of it.
    pub fn facing_deg(&self, p: [f32; 2], heading: f32) -> f32 {
        let to_center = (self.center[1] - p[1]).atan2(self.center[0] - p[0]);
        if self.distance(p) <= 0.0 {
            return 0.0;
        }
        // Seen from outside, the rectangle spans less than a half turn: the corners' bearings
        // about the centre's bearing bound it.
        let (s, c) = self.yaw.sin_cos();
        let (mut lo, mut hi) = (0f32, 0f32);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let (lx, ly) = (sx * self.half[0], sy * self.half[1]);
            let q = [self.center[0] + c * lx - s * ly, self.center[1] + s * lx + c * ly];
            let b = wrap((q[1] - p[1]).atan2(q[0] - p[0]) - to_center);
            lo = lo.min(b);
            hi = hi.max(b);
        }
        let h = wrap(heading - to_center);
        if (lo..=hi).contains(&h) {
            0.0
        } else {
            (h - lo).abs().min((h - hi).abs()).to_degrees()
        }
    }
}

/// The clip as the checks see it: per frame, the first 22 joints and a subsample of the
/// body's vertices, in the clip's own frame.
#[derive(Clone, Debug)]
pub struct ClipGeometry {
    pub joints: Vec<[[f32; 3]; joints::BODY]>,
    pub body: Vec<Vec<[f32; 3]>>,
}

impl ClipGeometry {
    pub fn frames(&self) -> usize {
        self.joints.len()
    }

    /// Body heading (radians, about +z) at a frame, from hips and shoulders.
    pub fn heading(&self, frame: usize) -> f32 {
        let j = &self.joints[frame];
        let across = [0, 1].map(|k| {
            j[joints::LEFT_HIP][k] - j[joints::RIGHT_HIP][k] + j[joints::LEFT_SHOULDER][k]
                - j[joints::RIGHT_SHOULDER][k]
        });
        // forward = across × up, in xy: (across.y, −across.x).
        (-across[0]).atan2(across[1])
    }
}

/// The 2-D distance (xy) to walls and windows, on a grid (walls are vertical, so xy distance
/// is the distance that matters for a walking body).
pub struct WallDistance {
    min: [f32; 2],
    cell: f32,
    dims: [usize; 2],
    dist: Vec<f32>,
}

impl WallDistance {
    /// Distances from cell centres to the wall triangles of `scene`, probed at three heights.
    pub fn new(scene: &Mesh, wall_labels: &[u32], cell: f32) -> WallDistance {
        let (lo, hi) = scene.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let pad = 0.5;
        let min = [lo[0] - pad, lo[1] - pad];
        let dims = [
            ((hi[0] - lo[0] + 2.0 * pad) / cell).ceil() as usize + 1,
            ((hi[1] - lo[1] + 2.0 * pad) / cell).ceil() as usize + 1,
        ];
        let walls: Vec<[u32; 3]> = match &scene.labels {
            Some(l) => scene
                .triangles
                .iter()
                .filter(|t| t.iter().all(|&i| wall_labels.contains(&l[i as usize])))
                .copied()
                .collect(),
            None => Vec::new(),
        };
        let mut dist = vec![f32::INFINITY; dims[0] * dims[1]];
        if !walls.is_empty() {
            let bvh = TriangleBvh::new(&scene.positions, &walls);
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let (x, y) = (min[0] + i as f32 * cell, min[1] + j as f32 * cell);
                    let d = [0.3f32, 1.0, 1.6].iter().map(|&z| bvh.distance([x, y, z])).fold(f32::INFINITY, f32::min);
                    dist[j * dims[0] + i] = d;
                }
            }
        }
        WallDistance { min, cell, dims, dist }
    }

    /// Distance at (x, y) (nearest node; ∞ beyond the grid or without walls).
    pub fn at(&self, x: f32, y: f32) -> f32 {
        let i = ((x - self.min[0]) / self.cell).round();
        let j = ((y - self.min[1]) / self.cell).round();
        if i < 0.0 || j < 0.0 || i >= self.dims[0] as f32 || j >= self.dims[1] as f32 {
            return f32::INFINITY;
        }
        self.dist[j as usize * self.dims[0] + i as usize]
    }
}

/// What a candidate is checked against.
pub struct SceneView<'a> {
    pub floor: &'a FloorHeight,
    pub walls: &'a WallDistance,
    pub occupied: &'a (dyn Fn([f32; 3]) -> bool + Sync),
}

/// A candidate rigid motion: p ↦ R(yaw)·(p − anchor) + end, with z unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Where the last frame's pelvis lands (xy).
    pub end: [f32; 2],
    /// Rotation about +z applied to the clip.
    pub yaw: f32,
    /// The last frame's pelvis (xy) in the clip's frame.
    pub anchor: [f32; 2],
}

impl Candidate {
    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let (s, c) = self.yaw.sin_cos();
        let (x, y) = (p[0] - self.anchor[0], p[1] - self.anchor[1]);
        [c * x - s * y + self.end[0], s * x + c * y + self.end[1], p[2]]
    }
}

/// Why a candidate failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    Facing,
    Reach,
    PelvisOffFloor,
    WallTooClose,
    FootInFurniture,
    BodyPenetration,
}

impl Reject {
    pub fn name(self) -> &'static str {
        match self {
            Reject::Facing => "not facing the object",
            Reject::Reach => "end out of arm's reach",
            Reject::PelvisOffFloor => "pelvis not over the floor",
            Reject::WallTooClose => "a joint too close to a wall",
            Reject::FootInFurniture => "a foot inside furniture",
            Reject::BodyPenetration => "body penetrates the scene",
        }
    }
    const ALL: [Reject; 6] = [
        Reject::Facing,
        Reject::Reach,
        Reject::PelvisOffFloor,
        Reject::WallTooClose,
        Reject::FootInFurniture,
        Reject::BodyPenetration,
    ];
}

/// A valid candidate with its figures.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scored {
    pub candidate: Candidate,
    pub end_distance_m: f32,
    pub facing_deg: f32,
    /// Worst frame: share of body vertices in occupied voxels, %.
    pub scene_penetration_pct: f32,
}

fn wrap(a: f32) -> f32 {
    let t = std::f32::consts::TAU;
    let mut a = a % t;
    if a > std::f32::consts::PI {
        a -= t;
    } else if a < -std::f32::consts::PI {
        a += t;
    }
    a
}

/// Checks one candidate; `Ok` carries its score.
pub fn check(
    clip: &ClipGeometry,
    scene: &SceneView,
    object: &Footprint,
    c: &Candidate,
    s: &WalkAlignSettings,
) -> Result<Scored, Reject> {
    let last = clip.frames() - 1;
    let object = s.reach_from.target(object);
    let end_distance = object.distance(c.end);
    let heading = wrap(clip.heading(last) + c.yaw);
    let facing = object.facing_deg(c.end, heading);
    if facing > s.max_facing_deg {
        return Err(Reject::Facing);
    }
    if end_distance < s.min_reach_m || end_distance > s.max_reach_m {
        return Err(Reject::Reach);
    }
    // Frames from the last one back: the end, near the receptacle, fails most often.
    for f in (0..clip.frames()).rev() {
        let p = c.apply(clip.joints[f][joints::PELVIS]);
        if scene.floor.at(p[0], p[1]).is_none() {
            return Err(Reject::PelvisOffFloor);
        }
    }
    for f in (0..clip.frames()).rev() {
        for j in &clip.joints[f] {
            let p = c.apply(*j);
            if scene.walls.at(p[0], p[1]) < s.wall_clearance_m {
                return Err(Reject::WallTooClose);
            }
        }
    }
    let d = s.foot_clearance_m;
    for f in (0..clip.frames()).rev() {
        for &k in &joints::FEET {
            let p = c.apply(clip.joints[f][k]);
            for o in [[0.0, 0.0, 0.0], [d, 0.0, 0.0], [-d, 0.0, 0.0], [0.0, d, 0.0], [0.0, -d, 0.0], [0.0, 0.0, d]] {
                if (scene.occupied)([p[0] + o[0], p[1] + o[1], p[2] + o[2]]) {
                    return Err(Reject::FootInFurniture);
                }
            }
        }
    }
    let mut worst = 0f32;
    for f in (0..clip.frames()).rev() {
        let n = clip.body[f].len().max(1);
        let allowed = (s.max_scene_penetration_pct / 100.0 * n as f32).floor() as usize;
        let mut inside = 0;
        for v in &clip.body[f] {
            if (scene.occupied)(c.apply(*v)) {
                inside += 1;
                if inside > allowed {
                    return Err(Reject::BodyPenetration);
                }
            }
        }
        worst = worst.max(100.0 * inside as f32 / n as f32);
    }
    Ok(Scored { candidate: *c, end_distance_m: end_distance, facing_deg: facing, scene_penetration_pct: worst })
}

/// The outcome of a search.
#[derive(Clone, Debug)]
pub struct Alignment {
    pub best: Option<Scored>,
    pub candidates: usize,
    pub valid: usize,
    /// Rejections per check, in the order of [`Reject`].
    pub rejections: [usize; 6],
}

impl Alignment {
    pub fn reason(&self) -> String {
        let mut parts: Vec<(usize, &str)> =
            Reject::ALL.iter().zip(self.rejections).map(|(r, n)| (n, r.name())).filter(|(n, _)| *n > 0).collect();
        parts.sort_by_key(|p| std::cmp::Reverse(p.0));
        let list: Vec<String> = parts.iter().map(|(n, r)| format!("{r} ({n})")).collect();
        format!("no valid candidate among {}: {}", self.candidates, list.join(", "))
    }
}

/// Samples the HUMANISE candidates around `object` and keeps the best of the first valid ones
/// met in a seeded random order.
pub fn align(
    clip: &ClipGeometry,
    scene: &SceneView,
    object: &Footprint,
    s: &WalkAlignSettings,
    rng: &mut impl Rng,
) -> Alignment {
    let last = clip.frames() - 1;
    let anchor = [clip.joints[last][joints::PELVIS][0], clip.joints[last][joints::PELVIS][1]];
    let heading = clip.heading(last);
    let reach_of = s.reach_from.target(object);
    let extent = reach_of.half[0].hypot(reach_of.half[1]);
    let r = ((s.max_reach_m + extent) / s.grid_m).ceil() as i32;
    let mut cands = Vec::new();
    for i in -r..=r {
        for j in -r..=r {
            let end = [object.center[0] + i as f32 * s.grid_m, object.center[1] + j as f32 * s.grid_m];
            let d = reach_of.distance(end);
            if d < s.min_reach_m - 1e-4 || d > s.max_reach_m + 1e-4 {
                continue;
            }
            for b in 0..s.yaw_bins.max(1) {
                let target = b as f32 * std::f32::consts::TAU / s.yaw_bins.max(1) as f32;
                cands.push(Candidate { end, yaw: wrap(target - heading), anchor });
            }
        }
    }
    cands.shuffle(rng);
    let mut out = Alignment { best: None, candidates: cands.len(), valid: 0, rejections: [0; 6] };
    let mut scored: Vec<Scored> = Vec::new();
    for c in &cands {
        match check(clip, scene, object, c, s) {
            Ok(sc) => {
                out.valid += 1;
                scored.push(sc);
                if scored.len() >= s.scored_candidates.max(1) {
                    break;
                }
            }
            Err(r) => out.rejections[Reject::ALL.iter().position(|x| *x == r).expect("listed")] += 1,
        }
    }
    let mid = (s.min_reach_m + s.max_reach_m) / 2.0;
    out.best = scored.into_iter().min_by(|a, b| {
        (a.scene_penetration_pct, (a.end_distance_m - mid).abs())
            .partial_cmp(&(b.scene_penetration_pct, (b.end_distance_m - mid).abs()))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use items::grids::{derive, testscene, GridSettings};
    use rand::SeedableRng;

    /// A straight 2 m walk along +x ending at x = 2, as joints only (pelvis 0.9 m high).
    pub fn straight_walk() -> ClipGeometry {
        let mut joints = Vec::new();
        let mut body = Vec::new();
        for f in 0..30 {
            let x = f as f32 * 2.0 / 29.0;
            let mut j = [[x, 0.0, 0.9]; joints::BODY];
            j[joints::LEFT_HIP] = [x, 0.1, 0.9];
            j[joints::RIGHT_HIP] = [x, -0.1, 0.9];
            j[joints::LEFT_SHOULDER] = [x, 0.18, 1.4];
            j[joints::RIGHT_SHOULDER] = [x, -0.18, 1.4];
            for (k, y) in [
                (joints::LEFT_ANKLE, 0.1),
                (joints::LEFT_FOOT, 0.1),
                (joints::RIGHT_ANKLE, -0.1),
                (joints::RIGHT_FOOT, -0.1),
            ] {
                j[k] = [x, y, 0.08];
            }
            joints.push(j);
            body.push((0..20).map(|k| [x, 0.0, 0.1 + k as f32 * 0.08]).collect());
        }
        ClipGeometry { joints, body }
    }

    fn scene_with_wall() -> (Mesh, items::grids::Derived) {
        let mut m = testscene::room(|_, _| 0.0);
        let mut wall = geom::shapes::cuboid([0.0, 2.95, 0.0], [4.0, 3.0, 2.5]);
        let n = wall.positions.len();
        wall.labels = Some(vec![1; n]);
        wall.instances = Some(vec![3; n]);
        m.append(&wall);
        let d = derive(&m, &GridSettings::default()).unwrap();
        (m, d)
    }

    #[test]
    fn heading_of_a_walk_along_x_is_zero() {
        assert!(straight_walk().heading(29).abs() < 1e-5);
    }

    /// Runs `f` on the walled test room's scene view.
    fn with_view(f: impl FnOnce(&SceneView)) {
        let (m, d) = scene_with_wall();
        let walls = WallDistance::new(&m, &[1, 8, 9], 0.05);
        let occ = |p: [f32; 3]| d.occupancy.is_occupied(p);
        f(&SceneView { floor: &d.floor, walls: &walls, occupied: &occ });
    }

    #[test]
    fn reach_and_facing_are_measured_to_the_footprint() {
        // A 0.6 x 0.04 m object (scissors, a ruler) along x, centre (1, 0); turned by 90 deg too.
        let long = Footprint { center: [1.0, 0.0], half: [0.3, 0.02], yaw: 0.0 };
        assert!((long.distance([0.5, 0.0]) - 0.2).abs() < 1e-6, "to its near end, not its centre");
        assert!((long.distance([1.0, 0.5]) - 0.48).abs() < 1e-6);
        assert_eq!(long.distance([1.2, 0.01]), 0.0);
        let turned = Footprint { yaw: std::f32::consts::FRAC_PI_2, ..long };
        assert!((turned.distance([1.0, -0.5]) - 0.2).abs() < 1e-5);
        // Standing at (1, 0.4) facing -y: the centre straight ahead. Facing along -x from
        // (1, 0.4) the centre is 90 deg off, yet the corner (0.7, 0.02) lies 52 deg from the heading.
        let p = [1.0, 0.4];
        assert!(long.facing_deg(p, -std::f32::consts::FRAC_PI_2) < 1e-4);
        let f = long.facing_deg(p, std::f32::consts::PI);
        let want = (0.38f32).atan2(0.3).to_degrees();
        assert!((f - want).abs() < 0.01, "{f} vs {want}");
        // Facing the object's end means facing it: no angle within its span.
        let towards_end = (0.02f32 - 0.4).atan2(1.25 - 1.0);
        assert_eq!(long.facing_deg(p, towards_end), 0.0);
        // A point footprint is the centre rule.
        let c = Footprint::point([1.0, 0.0]);
        assert!((c.facing_deg(p, std::f32::consts::PI) - 90.0).abs() < 1e-3);
        assert!((c.distance(p) - 0.4).abs() < 1e-6);
    }

    #[test]
    fn each_check_rejects_its_failing_case() {
        with_view(|view| {
            let clip = straight_walk();
            let s = WalkAlignSettings::default();
            let anchor = [2.0, 0.0];
            // Object at (3.0, 1.5); ending at (2.6, 1.5) facing +x is valid.
            let object = &Footprint::point([3.0, 1.5]);
            let good = Candidate { end: [2.6, 1.5], yaw: 0.0, anchor };
            // The walk spans x in [0.6, 2.6] at y = 1.5: clear of the table (y 0.6..1.2) and wall.
            let ok = check(&clip, view, object, &good, &s).expect("valid");
            assert!(ok.facing_deg < 1.0 && (ok.end_distance_m - 0.4).abs() < 1e-4);
            // Facing away.
            let away = Candidate { yaw: std::f32::consts::PI, end: [2.6, 1.5], anchor };
            assert_eq!(check(&clip, view, object, &away, &s), Err(Reject::Facing));
            // A wall too close: walking along y = 2.9, next to the wall at y = 2.95.
            let near_wall = Candidate { end: [2.6, 2.9], yaw: 0.0, anchor };
            assert_eq!(check(&clip, view, &Footprint::point([3.0, 2.9]), &near_wall, &s), Err(Reject::WallTooClose));
            // A foot inside furniture: the walk passes through the table's legs region at y = 0.9.
            let through_table = Candidate { end: [2.6, 0.67], yaw: 0.0, anchor };
            assert_eq!(
                check(&clip, view, &Footprint::point([3.0, 0.67]), &through_table, &s),
                Err(Reject::FootInFurniture)
            );
            // Off the floor: the walk starts outside the room.
            let outside = Candidate { end: [1.0, 1.5], yaw: 0.0, anchor };
            assert_eq!(check(&clip, view, &Footprint::point([1.4, 1.5]), &outside, &s), Err(Reject::PelvisOffFloor));
        });
    }

    #[test]
    fn search_finds_a_valid_candidate_deterministically() {
        with_view(|view| {
            let clip = straight_walk();
            let s = WalkAlignSettings::default();
            let object = &Footprint::point([1.0, 0.9]); // on the table
            let run = |seed| align(&clip, view, object, &s, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
            let a = run(1);
            let best = a.best.expect("a valid candidate");
            assert!(best.facing_deg <= 30.0 && best.end_distance_m >= 0.25 && best.end_distance_m <= 0.6);
            assert!(a.candidates > 1000 && a.valid >= 1);
            assert_eq!(run(1).best, a.best, "same seed, same choice");
        });
    }
}
