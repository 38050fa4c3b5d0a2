//! Analytic hand-grasp candidates: approach directions around the object, the palm placed on
//! the surface along its normal, the fingers closed on the object, and the checks that make a
//! candidate usable from where the walk ended (reach, a clear hand, a clear approach path).

use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};

use crate::geometry::trace;
pub use crate::geometry::{ObjectGeom, SceneGeom};
use crate::hand::{CloseSettings, HandModel, HandPose};
use crate::quality::Contact;

/// The kind of grasp a candidate makes: the palm against the object with the fingers round
/// it, or the thumb against one or two fingertips with the palm clear.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GraspKind {
    Power,
    Pinch,
}

impl GraspKind {
    pub fn name(self) -> &'static str {
        match self {
            GraspKind::Power => "power",
            GraspKind::Pinch => "pinch",
        }
    }
}

/// Contact regions of a hand: its 15 finger segments, then the palm.
pub const REGIONS: usize = 16;

/// The contacts of a hand for the grasp-quality measure: for each region (finger segment or
/// palm) with a vertex within `threshold` of the object, the mean of those vertices moved onto
/// the surface along the object's normal there. `pts` and `dist` are indexed by hand vertex.
pub fn region_contacts(
    hand: &HandModel,
    object: &ObjectGeom,
    pts: &[DVec3],
    dist: &[f64],
    threshold: f64,
) -> Vec<Contact> {
    let mut sum = [(DVec3::ZERO, 0usize); REGIONS];
    for i in 0..hand.len() {
        if dist[i].abs() <= threshold {
            let r = hand.segment(i).unwrap_or(REGIONS - 1);
            sum[r].0 += pts[i];
            sum[r].1 += 1;
        }
    }
    sum.iter()
        .filter(|(_, n)| *n > 0)
        .filter_map(|&(p, n)| {
            let p = p / n as f64;
            let normal = object.normal(p);
            (normal != DVec3::ZERO).then(|| Contact { point: p - normal * object.distance(p, 0.05), normal })
        })
        .collect()
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ApproachSettings {
    /// Directions sampled around the object (azimuth steps).
    pub azimuths: usize,
    /// Elevations of the approach direction, degrees above horizontal (90 = from above).
    pub elevations_deg: Vec<f64>,
    /// Side approaches aim at these heights above the object's centre, as fractions of its
    /// half-height (a higher grasp keeps the hand off the surface the object stands on).
    pub side_heights: Vec<f64>,
    /// Palm-to-surface gap at placement, m.
    pub palm_gap_m: f64,
    /// Largest distance from the shoulder (final walking pose) to the wrist, m: an arm
    /// (about 0.6 m) plus a lean of the trunk and a shift of the root, which the whole-body
    /// solve makes (root, spine and hips are free). At 0.8 m, objects on low or deep supports
    /// were out of reach of every approach (on configs/ycb.toml 46 of 70 aligned walks were
    /// rejected so, most of them "out of reach" in every direction); the candidates this
    /// admits are still held to every check of the solved grasp and of the filter.
    pub max_reach_m: f64,
    /// Approach path checked this far back along the surface normal, m.
    pub approach_m: f64,
    /// Largest hand penetration of the object allowed for a candidate, m.
    pub max_hand_penetration_m: f64,
    /// Candidates kept for the whole-body solve, best first.
    pub keep: usize,
    /// Candidates that pass the approach checks before the ranking stops examining: the best
    /// `keep` of them (by the score, which the grasp quality lowers) are solved.
    pub pool: usize,
    /// Weight of the Ferrari–Canny ε (`crate::quality`, about 0 to 0.3 for a hand) in the
    /// candidate score (lower is better); a fingertip in contact counts 0.1.
    pub quality_weight: f64,
    /// Placements (in pre-score order: short reach, facing the body) whose fingers are
    /// closed and checked before giving up.
    pub max_examined: usize,
    /// Pinch grasps of thin objects (`crate::pinch`).
    pub pinch: crate::pinch::PinchSettings,
    #[serde(flatten)]
    pub close: CloseSettings,
}

impl Default for ApproachSettings {
    fn default() -> Self {
        ApproachSettings {
            azimuths: 12,
            elevations_deg: vec![0.0, 30.0, 60.0, 90.0],
            side_heights: vec![0.0, 0.4, 0.75],
            palm_gap_m: 0.003,
            max_reach_m: 1.0,
            approach_m: 0.15,
            max_hand_penetration_m: 0.004,
            keep: 5,
            pool: 5,
            quality_weight: 0.5,
            max_examined: 32,
            pinch: crate::pinch::PinchSettings::default(),
            close: CloseSettings::default(),
        }
    }
}

/// A hand placement on the object.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub hand: HandPose,
    /// Surface point under the palm and the outward normal there.
    pub surface: DVec3,
    pub normal: DVec3,
    /// Hand vertices (indices into the hand) within the contact threshold of the object.
    pub contacts: Vec<usize>,
    /// Fingers (of 5) with a tip in contact, and whether the palm touches.
    pub fingertips: usize,
    pub palm: bool,
    /// The thumb's tip in contact.
    pub thumb: bool,
    /// Ferrari–Canny ε of the closed hand's contact regions (0 without force closure).
    pub epsilon: f64,
    pub kind: GraspKind,
    pub score: f64,
}

/// Why directions were discarded.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Discarded {
    pub directions: usize,
    pub no_surface: usize,
    pub out_of_reach: usize,
    pub hand_in_object: usize,
    pub blocked: usize,
    /// Of `blocked`: by the hand itself, by its approach path, by the forearm's way in.
    pub blocked_hand: usize,
    pub blocked_path: usize,
    pub blocked_forearm: usize,
    /// Reachable placements left unexamined (beyond `max_examined`).
    pub not_examined: usize,
}

impl Discarded {
    pub fn reason(&self) -> String {
        format!(
            "no usable grasp approach: of {} directions, {} blocked by the scene ({} at the hand, {} on the approach path, {} on the forearm's way in), {} out of reach, {} with the hand in the object, {} without a surface hit, {} not examined",
            self.directions, self.blocked, self.blocked_hand, self.blocked_path, self.blocked_forearm, self.out_of_reach, self.hand_in_object, self.no_surface, self.not_examined
        )
    }
}

/// A placement before the fingers close: pre-score, surface point, its outward normal, wrist.
type Placement = (f64, DVec3, DVec3, DMat3, DVec3);

/// Placements on the rim of an open object (a bowl): when a vertical ray down the middle does
/// not meet the object within its top 30 %, the object has a cavity that the rays aimed at its
/// centre fall into. Then for each azimuth the rim's lip (the highest surface point traced
/// from above along the radius) gets the palm facing down on it, the hand turned either way
/// along the rim, so that the fingers reach over the outer wall and the thumb into the cavity.
fn rim_placements(
    hand: &HandModel,
    object: &ObjectGeom,
    shoulder: DVec3,
    to_body: DVec3,
    s: &ApproachSettings,
    placed: &mut Vec<Placement>,
    why: &mut Discarded,
) {
    let (c, height) = (object.center, object.max.z - object.min.z);
    let above = object.max.z + 0.05;
    if height <= 0.0
        || trace(object, DVec3::new(c.x, c.y, above), DVec3::new(c.x, c.y, object.max.z - 0.3 * height)).is_some()
    {
        return;
    }
    let reach_r = 0.5 * (object.max.x - object.min.x).max(object.max.y - object.min.y);
    let side = DVec3::Z.cross(to_body);
    for a in 0..s.azimuths.max(1) {
        let az = std::f64::consts::TAU * a as f64 / s.azimuths.max(1) as f64;
        let h = to_body * az.cos() + side * az.sin();
        // The lip: the highest hit of vertical rays from the outside inward, every 3 mm.
        let lip = (0..=(0.5 * reach_r / 0.003) as usize)
            .filter_map(|k| {
                let at = DVec3::new(c.x, c.y, 0.0) + h * (reach_r - 0.003 * k as f64);
                trace(object, DVec3::new(at.x, at.y, above), DVec3::new(at.x, at.y, object.min.z))
            })
            .max_by(|p, q| p.z.total_cmp(&q.z));
        for sign in [1.0, -1.0] {
            why.directions += 1;
            let Some(surface) = lip else {
                why.no_surface += 1;
                continue;
            };
            let (wrist_rot, wrist_pos) =
                hand.place(surface + DVec3::Z * s.palm_gap_m, DVec3::Z, DVec3::Z.cross(h) * sign);
            if wrist_pos.distance(shoulder) > s.max_reach_m {
                why.out_of_reach += 1;
                continue;
            }
            // The side of the rim facing the body first, like the side approaches.
            let pre = wrist_pos.distance(shoulder) + 0.25 * (1.0 - h.dot(to_body));
            placed.push((pre, surface, DVec3::Z, wrist_rot, wrist_pos));
        }
    }
}

/// Length of the forearm checked for the way in, m.
const FOREARM_M: f64 = 0.3;

/// Contact threshold for candidate contacts, m (the hand is closed to 1 mm).
pub const CANDIDATE_CONTACT_M: f64 = 0.005;

/// The checks every hand placement goes through, analytic or proposed.
struct Examine<'a> {
    hand: &'a HandModel,
    object: &'a ObjectGeom,
    scene: &'a SceneGeom<'a>,
    shoulder: DVec3,
    s: &'a ApproachSettings,
}

impl Examine<'_> {
    /// Closes the fingers from `start` (fingers stop at the object or at the scene, whichever
    /// comes first; a hand that still penetrates, a thumb or palm edge on a flat face, backs
    /// off along the normal by its depth and closes again, twice at most), then checks reach,
    /// penetration and blocking, counting failures in `why`.
    fn examine(
        &self,
        start: HandPose,
        surface: DVec3,
        normal: DVec3,
        pre: f64,
        close: bool,
        kind: GraspKind,
        why: &mut Discarded,
    ) -> Option<Candidate> {
        let Examine { hand, object, scene, shoulder, s, .. } = *self;
        let all = 0..hand.len();
        // With the exact signed distance, only it decides: voxels a few centimetres wide
        // would block every hand resting near the support surface.
        let clear = |p: DVec3| match scene.sdf {
            Some(_) => scene.distance(p, 0.02) > -1e-3,
            None => !(scene.occupied)(p.as_vec3().to_array()),
        };
        // The forearm's way in: the line from the wrist toward the shoulder, over a forearm's
        // length (30 cm, or three quarters of the way when closer), every centimetre, so that
        // no panel is stepped over; beyond it the elbow can bend around what the straight
        // line would meet.
        let forearm_clear = |wrist: DVec3| {
            let to_shoulder = shoulder - wrist;
            let reach = (0.75 * to_shoulder.length()).min(FOREARM_M);
            let steps = (reach / 0.01).ceil() as usize;
            let dir = to_shoulder.normalize_or_zero();
            (1..=steps).all(|k| clear(wrist + dir * (reach * k as f64 / steps as f64)))
        };
        // Neither the palm nor the wrist moves when the fingers close: a palm inside the scene
        // or a blocked forearm is blocked whatever they do, and closing them (most of an
        // examination's time) is skipped. (The back-off below moves them by millimetres.)
        if !hand.positions(&start, hand.palm().iter().copied()).into_iter().all(clear) {
            why.blocked_hand += 1;
            why.blocked += 1;
            return None;
        }
        if !forearm_clear(start.wrist_pos) {
            why.blocked_forearm += 1;
            why.blocked += 1;
            return None;
        }
        let start_wrist = start.wrist_pos;
        let stop = crate::hand::stop_distance(object, scene, &s.close, 0.03);
        let mut pose = start;
        let (mut closed, mut pts, mut dist);
        let mut tries = 0;
        loop {
            closed = if close { hand.close(&pose, &stop, &s.close) } else { pose.clone() };
            pts = hand.positions(&closed, all.clone());
            // Only compared with the contact threshold and, where negative (exact at any
            // bound), with the penetration limit: a bound just above the threshold gives the
            // same answers as any larger one and lets the far-field grid settle most vertices.
            dist = pts.iter().map(|p| object.distance(*p, CANDIDATE_CONTACT_M + 1e-4)).collect::<Vec<f64>>();
            let deepest = dist.iter().copied().fold(f64::INFINITY, f64::min);
            if deepest >= -s.max_hand_penetration_m || tries == 2 {
                break;
            }
            tries += 1;
            pose.wrist_pos += normal * (s.palm_gap_m - deepest);
        }
        let wrist_pos = closed.wrist_pos;
        if wrist_pos.distance(shoulder) > s.max_reach_m {
            why.out_of_reach += 1;
            return None;
        }
        if dist.iter().any(|d| *d < -s.max_hand_penetration_m) {
            why.hand_in_object += 1;
            return None;
        }
        let sparse = (0..hand.len()).step_by(4);
        let steps_back = (s.approach_m / 0.025).ceil() as usize;
        let blocked = if !pts.iter().all(|p| clear(*p)) {
            Some(&mut why.blocked_hand)
        } else if !(1..=steps_back).all(|k| {
            let back = normal * (s.approach_m * k as f64 / steps_back as f64);
            sparse.clone().all(|i| clear(pts[i] + back))
        }) {
            Some(&mut why.blocked_path)
        } else if wrist_pos != start_wrist && !forearm_clear(wrist_pos) {
            // (Checked before closing at the start wrist; only a back-off moves it.)
            Some(&mut why.blocked_forearm)
        } else {
            None
        };
        if let Some(count) = blocked {
            *count += 1;
            why.blocked += 1;
            return None;
        }
        let contacts: Vec<usize> = (0..hand.len()).filter(|&i| dist[i].abs() <= CANDIDATE_CONTACT_M).collect();
        let fingertips = (0..5).filter(|&f| hand.tips(f).iter().any(|&i| dist[i].abs() <= CANDIDATE_CONTACT_M)).count();
        let palm = hand.palm().iter().any(|&i| dist[i].abs() <= CANDIDATE_CONTACT_M);
        // Prefer many fingertips and the palm in contact, a short reach, facing the body, and
        // a hand clear of the occupied voxels (the filter's scene-penetration measure counts
        // vertices in voxels, which reach up to a voxel above a support surface).
        let in_voxels =
            pts.iter().filter(|p| (scene.occupied)(p.as_vec3().to_array())).count() as f64 / pts.len().max(1) as f64;
        let thumb = hand.tips(crate::hand::THUMB).iter().any(|&i| dist[i].abs() <= CANDIDATE_CONTACT_M);
        let epsilon = object.epsilon(&region_contacts(hand, object, &pts, &dist, CANDIDATE_CONTACT_M));
        let score =
            pre - 0.1 * fingertips as f64 - if palm { 0.1 } else { 0.0 } + 2.0 * in_voxels - s.quality_weight * epsilon;
        Some(Candidate { hand: closed, surface, normal, contacts, fingertips, palm, thumb, epsilon, kind, score })
    }
}

/// Candidates from proposed hand placements (an ONNX grasp model's, in the scene frame): each
/// goes through the same checks as an analytic placement; with `refine`, the proposed fingers
/// are closed further onto the object (they open where they penetrate).
#[allow(clippy::too_many_arguments)]
pub fn candidates_from(
    hand: &HandModel,
    object: &ObjectGeom,
    scene: &SceneGeom<'_>,
    shoulder: DVec3,
    pelvis: DVec3,
    proposals: &[HandPose],
    refine: bool,
    s: &ApproachSettings,
) -> (Vec<Candidate>, Discarded) {
    let to_body = DVec3::new(pelvis.x - object.center.x, pelvis.y - object.center.y, 0.0).normalize_or(DVec3::X);
    let ctx = Examine { hand, object, scene, shoulder, s };
    let mut why = Discarded::default();
    let mut out = Vec::new();
    for p in proposals {
        why.directions += 1;
        // The surface under the palm and its normal, from the object's closest point.
        let palm = hand.positions(p, hand.palm().iter().copied());
        let centre = palm.iter().copied().sum::<DVec3>() / palm.len().max(1) as f64;
        let Some(q) = object.sdf.query(centre.as_vec3().to_array()) else {
            why.no_surface += 1;
            continue;
        };
        let surface = DVec3::new(q.closest.point[0] as f64, q.closest.point[1] as f64, q.closest.point[2] as f64);
        let normal = object.normal(surface + (centre - surface).normalize_or_zero() * 0.003);
        if normal == DVec3::ZERO {
            why.no_surface += 1;
            continue;
        }
        let pre = p.wrist_pos.distance(shoulder) + 0.25 * (1.0 - normal.dot(to_body));
        if let Some(c) = ctx.examine(p.clone(), surface, normal, pre, refine, GraspKind::Power, &mut why) {
            out.push(c);
        }
    }
    out.sort_by(|a, b| a.score.total_cmp(&b.score));
    out.truncate(s.keep.max(1));
    (out, why)
}

/// Candidates for grasping `object` with `hand` from a body whose grasping shoulder is at
/// `shoulder` and whose pelvis is at `pelvis` (final walking pose), best first.
pub fn candidates(
    hand: &HandModel,
    object: &ObjectGeom,
    scene: &SceneGeom<'_>,
    shoulder: DVec3,
    pelvis: DVec3,
    s: &ApproachSettings,
) -> (Vec<Candidate>, Discarded) {
    let mut out = Vec::new();
    let mut why = Discarded::default();
    let to_body = {
        let h = DVec3::new(pelvis.x - object.center.x, pelvis.y - object.center.y, 0.0);
        h.normalize_or(DVec3::X)
    };
    // Cheap checks first (a surface, reach), then the placements in order of a pre-score
    // (short reach, facing the body) get their fingers closed and the expensive checks,
    // until `keep` candidates are found.
    let mut placed: Vec<Placement> = Vec::new();
    let half_height = 0.5 * (object.max.z - object.min.z);
    let mut rays = Vec::new();
    for &elev in &s.elevations_deg {
        // From straight above every azimuth is the same ray; it turns the hand instead.
        let steps = s.azimuths.max(1);
        let heights: &[f64] = if elev.abs() < 1e-6 { &s.side_heights } else { &[0.0] };
        for a in 0..steps {
            for &h in heights {
                rays.push((elev, a, steps, h));
            }
        }
    }
    for (elev, a, steps, height) in rays {
        {
            why.directions += 1;
            let az = std::f64::consts::TAU * a as f64 / steps as f64;
            let (se, ce) = elev.to_radians().sin_cos();
            // Azimuth 0 faces the body, so that the first directions tried are the natural ones.
            let side = DVec3::Z.cross(to_body);
            let horizontal = to_body * az.cos() + side * az.sin();
            let dir = (horizontal * ce + DVec3::Z * se).normalize();
            let aim = object.center + DVec3::Z * (height * half_height);
            let start = aim + dir * (object.radius + 0.05);
            let Some(surface) = trace(object, start, aim) else {
                why.no_surface += 1;
                continue;
            };
            let normal = object.normal(surface + dir * 0.003);
            if normal == DVec3::ZERO || normal.dot(dir) < 0.3 {
                why.no_surface += 1;
                continue;
            }
            // Thumb side up on side approaches; on a face looking up, along the approach's
            // azimuth (toward the body first), so that a flat object in a cramped spot gets
            // every turn of the hand tried.
            let up_t = DVec3::Z - normal * normal.z;
            let lateral = if up_t.length() > 0.5 { up_t } else { horizontal - normal * normal.dot(horizontal) };
            let (wrist_rot, wrist_pos) = hand.place(surface + normal * s.palm_gap_m, normal, lateral);
            if wrist_pos.distance(shoulder) > s.max_reach_m {
                why.out_of_reach += 1;
                continue;
            }
            let pre = wrist_pos.distance(shoulder) + 0.25 * (1.0 - normal.dot(to_body));
            placed.push((pre, surface, normal, wrist_rot, wrist_pos));
        }
    }
    let ctx = Examine { hand, object, scene, shoulder, s };
    let examine_all = |mut list: Vec<Placement>, out: &mut Vec<Candidate>, why: &mut Discarded| {
        list.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (k, (pre, surface, normal, wrist_rot, wrist_pos)) in list.iter().copied().enumerate() {
            if out.len() >= s.pool.max(s.keep).max(1) || k == s.max_examined {
                why.not_examined += list.len() - k;
                break;
            }
            let open = HandPose { wrist_rot, wrist_pos, fingers: [0.0; 45] };
            if let Some(c) = ctx.examine(open, surface, normal, pre, true, GraspKind::Power, why) {
                out.push(c);
            }
        }
    };
    examine_all(placed, &mut out, &mut why);
    // Rim placements are a fallback, made and examined (with a budget of their own) only when
    // the approach directions leave fewer than `keep` candidates, so that a cup is still held
    // by its side.
    if out.len() < s.keep.max(1) {
        let mut rim = Vec::new();
        rim_placements(hand, object, shoulder, to_body, s, &mut rim, &mut why);
        examine_all(rim, &mut out, &mut why);
    }
    // A thin object (a phone, a banana, a flat box) gets pinch candidates, ranked before the
    // power ones (which it cannot be wrapped by); the axes are solved in order of reach
    // (short first, facing the body), within the same budget as the directions.
    let thin = crate::pinch::is_thin(object, &s.pinch);
    if thin {
        let mut axes: Vec<(f64, crate::pinch::Axis)> = crate::pinch::axes(hand, object, &s.pinch)
            .into_iter()
            .map(|a| {
                let facing = (a.far - object.center).normalize_or_zero().dot(-to_body);
                (a.base.wrist_pos.distance(shoulder) + 0.25 * (1.0 - facing), a)
            })
            .collect();
        axes.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut found = 0;
        for (k, (pre, axis)) in axes.iter().enumerate() {
            why.directions += 1;
            if found >= s.pool.max(s.keep).max(1) || k >= s.max_examined {
                why.not_examined += 1;
                continue;
            }
            if axis.base.wrist_pos.distance(shoulder) > s.max_reach_m + 0.1 {
                why.out_of_reach += 1;
                continue;
            }
            let Some(p) = crate::pinch::place(hand, object, scene, axis, &s.pinch) else {
                why.no_surface += 1;
                continue;
            };
            if let Some(c) = ctx.examine(p.hand, p.surface, p.normal, *pre, false, GraspKind::Pinch, &mut why) {
                out.push(c);
                found += 1;
            }
        }
    }
    out.sort_by(|a, b| {
        (thin && a.kind != GraspKind::Pinch)
            .cmp(&(thin && b.kind != GraspKind::Pinch))
            .then(a.score.total_cmp(&b.score))
    });
    out.truncate(s.keep.max(1));
    (out, why)
}
