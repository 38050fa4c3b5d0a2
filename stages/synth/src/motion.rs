//! Synthetic motions in the AMASS SMPL-X "stageii" layout (z up, 120 fps). Walks follow a
//! root path (straight, curved, turning) at a varying speed; footsteps are laid along the path
//! from the gait phase, each stance foot is held exactly still, and the legs reach their
//! ankle targets by analytic two-bone IK, so feet do not slide. The pelvis bobs and sways,
//! the arms swing against the legs. Non-walking clips (standing, waving, squatting,
//! reaching) keep both feet planted the same way.
use body::{joint_index, BodyModel, ShapedBody};
use glam::{DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

pub const FPS: f64 = 120.0;

fn j(name: &str) -> usize {
    joint_index(name).expect("SMPL-X joint name")
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum PathShape {
    Straight,
    /// Constant curvature (1/m, positive turns left).
    Curved {
        curvature: f64,
    },
    /// Straight, then a turn of `angle` (rad, positive left) at `radius` m starting at `after` m.
    Turn {
        after: f64,
        angle: f64,
        radius: f64,
    },
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum MotionKind {
    Walk { path: PathShape, speed: f64, speed_change: f64 },
    Stand,
    Wave,
    Squat,
    Reach,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MotionSpec {
    pub kind: MotionKind,
    pub duration: f64,
    /// World start position (xy) and heading (rad, 0 = facing +x).
    pub start: [f64; 2],
    pub heading: f64,
    pub betas: Vec<f64>,
}

/// One generated clip.
pub struct Motion {
    /// N x 165 full pose.
    pub poses: Vec<Vec<f64>>,
    /// N x 3 root translation.
    pub trans: Vec<[f64; 3]>,
    /// Per frame, whether the left and right foot are in stance (planted).
    pub stance: Vec<[bool; 2]>,
    /// Largest amount (m) by which an ankle target was out of the leg's reach.
    pub max_reach_deficit: f64,
}

/// The rotation that maps the model frame (y up, facing +z) to the world (z up) facing `heading`.
pub fn world_from_model(heading: f64) -> DMat3 {
    DMat3::from_rotation_z(heading + FRAC_PI_2) * DMat3::from_rotation_x(FRAC_PI_2)
}

struct Path {
    /// arc length samples every `ds`
    ds: f64,
    pos: Vec<DVec3>,
    heading: Vec<f64>,
    s0: f64,
}

impl Path {
    fn new(shape: &PathShape, start: [f64; 2], heading0: f64, s_min: f64, s_max: f64) -> Path {
        let ds = 0.005;
        let curv = |s: f64| -> f64 {
            match shape {
                PathShape::Straight => 0.0,
                PathShape::Curved { curvature } => *curvature,
                PathShape::Turn { after, angle, radius } => {
                    let len = angle.abs() * radius;
                    if s >= *after && s < after + len {
                        angle.signum() / radius
                    } else {
                        0.0
                    }
                }
            }
        };
        let n = ((s_max - s_min) / ds).ceil() as usize + 2;
        // integrate forward from s = 0 and backward to s_min
        let i0 = (-s_min / ds).round() as usize;
        let mut pos = vec![DVec3::ZERO; n];
        let mut heading = vec![0.0; n];
        pos[i0] = DVec3::new(start[0], start[1], 0.0);
        heading[i0] = heading0;
        for i in i0 + 1..n {
            let s = (i - i0) as f64 * ds;
            heading[i] = heading[i - 1] + curv(s - ds * 0.5) * ds;
            let h = 0.5 * (heading[i] + heading[i - 1]);
            pos[i] = pos[i - 1] + DVec3::new(h.cos(), h.sin(), 0.0) * ds;
        }
        for i in (0..i0).rev() {
            heading[i] = heading[i + 1];
            pos[i] = pos[i + 1] - DVec3::new(heading[i].cos(), heading[i].sin(), 0.0) * ds;
        }
        Path { ds, pos, heading, s0: s_min }
    }

    fn at(&self, s: f64) -> (DVec3, f64) {
        let x = ((s - self.s0) / self.ds).clamp(0.0, (self.pos.len() - 2) as f64);
        let i = x.floor() as usize;
        let t = x - i as f64;
        (self.pos[i].lerp(self.pos[i + 1], t), self.heading[i] * (1.0 - t) + self.heading[i + 1] * t)
    }
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Where a foot is at a time: ground point under the ankle, yaw, lift above the ground.
#[derive(Clone, Copy, Debug)]
struct FootState {
    /// Ankle joint target (world).
    ankle: DVec3,
    /// World rotation of the foot (the ankle joint's frame).
    foot_world: DMat3,
    /// Heel-off pitch (rad) that the toes undo, so that they stay flat on the floor.
    toe_pitch: f64,
    stance: bool,
}

/// Heel-off: the heel rises over the last part of stance, the foot rolling about the ball.
const HEEL_OFF_START: f64 = 0.4;
const HEEL_OFF_PITCH: f64 = 0.45;

const STANCE: f64 = 0.6;

/// Leg geometry of the shaped body in model coordinates.
struct Rig {
    rest: Vec<DVec3>,
    /// Ball of the foot (the `foot` joint) relative to the ankle, model frame.
    ankle_to_ball: DVec3,
    ankle_height: f64,
    pelvis_height: f64,
}

impl Rig {
    fn new(shaped: &ShapedBody) -> Rig {
        let rest = shaped.joints_rest.clone();
        let floor = shaped.v_shaped.chunks(3).map(|c| c[1]).fold(f64::INFINITY, f64::min);
        Rig {
            ankle_to_ball: rest[j("left_foot")] - rest[j("left_ankle")],
            ankle_height: rest[j("left_ankle")].y - floor,
            pelvis_height: rest[j("pelvis")].y - floor,
            rest,
        }
    }
    fn leg_length(&self, side: &str) -> (f64, f64) {
        let h = self.rest[j(&format!("{side}_hip"))];
        let k = self.rest[j(&format!("{side}_knee"))];
        let a = self.rest[j(&format!("{side}_ankle"))];
        (h.distance(k), k.distance(a))
    }
}

fn set(pose: &mut [f64], joint: usize, r: DMat3) {
    let aa = body::rotation::matrix_to_axis_angle(r);
    pose[3 * joint..3 * joint + 3].copy_from_slice(&aa.to_array());
}

/// Two-bone IK for one leg: sets hip, knee and ankle so that the ankle reaches `target` and
/// the foot has world rotation `foot_world`; knees bend toward `forward`. Returns the reach deficit.
fn solve_leg(
    rig: &Rig,
    pose: &mut [f64],
    side: &str,
    pelvis_rot: DMat3,
    pelvis_pos: DVec3,
    target: DVec3,
    foot_world: DMat3,
    forward: DVec3,
) -> f64 {
    let (hip, knee, ankle) = (j(&format!("{side}_hip")), j(&format!("{side}_knee")), j(&format!("{side}_ankle")));
    let (l1, l2) = rig.leg_length(side);
    let a_rest = rig.rest[knee] - rig.rest[hip];
    let b_rest = rig.rest[ankle] - rig.rest[knee];
    let hip_w = pelvis_pos + pelvis_rot * (rig.rest[hip] - rig.rest[j("pelvis")]);
    let to = target - hip_w;
    let reach = l1 + l2 - 1e-4;
    let dist = to.length();
    let deficit = (dist - reach).max(0.0);
    let d = dist.clamp((l1 - l2).abs() + 1e-4, reach);
    let u = to / dist;
    let pole = (forward - forward.dot(u) * u).normalize_or(DVec3::Z.cross(u).normalize());
    let cos_a = ((l1 * l1 + d * d - l2 * l2) / (2.0 * l1 * d)).clamp(-1.0, 1.0);
    let knee_w = hip_w + l1 * (cos_a * u + (1.0 - cos_a * cos_a).sqrt() * pole);
    let q1 = (knee_w - hip_w).normalize();
    let ankle_w = hip_w + u * d;
    let q2 = (ankle_w - knee_w).normalize();
    // hip: rest thigh -> q1, with the rest knee axis (model x) -> the bend axis
    let lateral_rest = {
        let a = a_rest.normalize();
        (DVec3::X - DVec3::X.dot(a) * a).normalize()
    };
    let n = q1.cross(q2);
    let bend_axis = if n.length() > 1e-6 {
        n.normalize()
    } else {
        (pelvis_rot * DVec3::X - (pelvis_rot * DVec3::X).dot(q1) * q1).normalize()
    };
    let frame = |a: DVec3, l: DVec3| DMat3::from_cols(l, a, l.cross(a));
    let w_hip = frame(q1, bend_axis) * frame(a_rest.normalize(), lateral_rest).transpose();
    set(pose, hip, pelvis_rot.transpose() * w_hip);
    let local_target = w_hip.transpose() * q2;
    let r_knee = DMat3::from_quat(DQuat::from_rotation_arc(b_rest.normalize(), local_target.normalize()));
    set(pose, knee, r_knee);
    let w_knee = w_hip * r_knee;
    set(pose, ankle, w_knee.transpose() * foot_world);
    deficit
}

/// Upper body of a frame: spine counter-rotation, arms down with a swing, relaxed hands.
fn upper_body(pose: &mut [f64], arm_swing: f64, spine_twist: f64) {
    for (k, name) in ["spine1", "spine2", "spine3"].iter().enumerate() {
        set(pose, j(name), DMat3::from_rotation_y(-spine_twist * (0.3 + 0.2 * k as f64)));
    }
    for (side, s) in [("left", 1.0), ("right", -1.0)] {
        let swing = arm_swing * if side == "left" { 1.0 } else { -1.0 };
        set(pose, j(&format!("{side}_shoulder")), DMat3::from_rotation_x(-swing) * DMat3::from_rotation_z(-1.2 * s));
        set(pose, j(&format!("{side}_elbow")), DMat3::from_rotation_y(-(0.25 + 0.25 * swing.max(0.0)) * s));
        for f in ["index", "middle", "ring", "pinky"] {
            for k in 1..=3 {
                set(pose, j(&format!("{side}_{f}{k}")), DMat3::from_rotation_z(-0.2 * s));
            }
        }
        set(pose, j(&format!("{side}_thumb2")), DMat3::from_rotation_y(0.2 * s));
    }
}

/// Generates one clip for the shaped body.
pub fn generate(model: &BodyModel, spec: &MotionSpec) -> Result<Motion, body::BodyError> {
    if model.num_joints() != body::SMPLX_NUM_JOINTS {
        return Err(body::BodyError::Params(format!(
            "motions need the SMPL-X joint layout (55 joints), the model has {}",
            model.num_joints()
        )));
    }
    if !(spec.duration > 0.0 && spec.duration.is_finite()) {
        return Err(body::BodyError::Params(format!("clip duration {} s", spec.duration)));
    }
    let shaped = model.shape(&spec.betas, &[])?;
    let rig = Rig::new(&shaped);
    let n = (spec.duration * FPS).round().max(2.0) as usize;
    let dt = 1.0 / FPS;
    let pelvis_rest = rig.rest[j("pelvis")];
    let half_width = rig.rest[j("left_hip")].x.abs() * 0.95;
    let (l1, l2) = rig.leg_length("left");
    let stand_height = rig.pelvis_height;
    let walk = match &spec.kind {
        MotionKind::Walk { path, speed, speed_change } => Some((path.clone(), *speed, *speed_change)),
        _ => None,
    };
    // time grid with margins so that footsteps before and after the clip exist
    let margin = 2.0;
    let total = spec.duration + 2.0 * margin;
    let m = (total * FPS).ceil() as usize + 1;
    let t_of = |i: usize| i as f64 * dt - margin;
    let speed_at = |t: f64| -> f64 {
        match &walk {
            Some((_, v, dv)) => (v + dv * smoothstep(t / spec.duration.max(1e-3))).max(0.3),
            None => 0.0,
        }
    };
    let mut s = vec![0.0; m];
    let mut phase = vec![0.0; m];
    let i0 = (margin * FPS).round() as usize;
    for i in 1..m {
        let v = speed_at(t_of(i) - 0.5 * dt);
        s[i] = s[i - 1] + v * dt;
        let cadence = (1.45 + 0.5 * v).min(2.2); // steps per second
        phase[i] = phase[i - 1] + 0.5 * cadence * dt;
    }
    let (s_ref, p_ref) = (s[i0], phase[i0]);
    s.iter_mut().for_each(|x| *x -= s_ref);
    phase.iter_mut().for_each(|x| *x -= p_ref - 0.15);
    let path = Path::new(
        walk.as_ref().map(|w| &w.0).unwrap_or(&PathShape::Straight),
        spec.start,
        spec.heading,
        s[0] - 1.0,
        s[m - 1] + 1.0,
    );
    let time_of_phase = |ph: f64| -> usize { phase.partition_point(|&x| x < ph).min(m - 1) };
    // The foot flat at ground point `g` (under the ankle) with yaw `h`, pitched by `pitch`
    // about its ball: the ankle target and the foot's world rotation.
    let placed = |g: DVec3, h: f64, pitch: f64, side: f64| -> (DVec3, DMat3) {
        let flat = world_from_model(h);
        let ball_offset = DVec3::new(rig.ankle_to_ball.x * side.signum(), rig.ankle_to_ball.y, rig.ankle_to_ball.z);
        let ankle_flat = g + DVec3::Z * rig.ankle_height;
        let ball = ankle_flat + flat * ball_offset;
        let w = flat * DMat3::from_rotation_x(pitch);
        (ball - w * ball_offset, w)
    };
    let foot_at = |side: f64, i: usize| -> FootState {
        let offset_phase = if side > 0.0 { 0.0 } else { 0.5 };
        let ph = phase[i] - offset_phase;
        let k = ph.floor();
        let within = ph - k;
        let step = |k: f64| -> (DVec3, f64) {
            let mid = time_of_phase(k + offset_phase + 0.5 * STANCE);
            let (p, h) = path.at(s[mid]);
            let left = DVec3::new(-h.sin(), h.cos(), 0.0);
            (p + left * half_width * side, h)
        };
        if walk.is_none() {
            let (p, h) = path.at(0.0);
            let left = DVec3::new(-h.sin(), h.cos(), 0.0);
            let (ankle, foot_world) = placed(p + left * half_width * side, h, 0.0, side);
            return FootState { ankle, foot_world, toe_pitch: 0.0, stance: true };
        }
        if within < STANCE {
            let (p, h) = step(k);
            let pitch = HEEL_OFF_PITCH * smoothstep((within - HEEL_OFF_START) / (STANCE - HEEL_OFF_START));
            let (ankle, foot_world) = placed(p, h, pitch, side);
            FootState { ankle, foot_world, toe_pitch: pitch, stance: true }
        } else {
            let u = (within - STANCE) / (1.0 - STANCE);
            let (a, ha) = step(k);
            let (b, hb) = step(k + 1.0);
            let e = smoothstep(u);
            let (start, _) = placed(a, ha, HEEL_OFF_PITCH, side);
            let (end, _) = placed(b, hb, 0.0, side);
            // toes drop back after toe-off and rise a little before the heel lands
            let pitch =
                HEEL_OFF_PITCH * (1.0 - smoothstep(u / 0.5)) - 0.12 * (PI * u).sin() * smoothstep((u - 0.4) / 0.3);
            let yaw = ha + (hb - ha) * e;
            FootState {
                ankle: start.lerp(end, e) + DVec3::Z * 0.06 * (PI * u).sin(),
                foot_world: world_from_model(yaw) * DMat3::from_rotation_x(pitch),
                toe_pitch: HEEL_OFF_PITCH * (1.0 - smoothstep(u / 0.3)),
                stance: false,
            }
        }
    };
    let mut out = Motion {
        poses: Vec::with_capacity(n),
        trans: Vec::with_capacity(n),
        stance: Vec::with_capacity(n),
        max_reach_deficit: 0.0,
    };
    for f in 0..n {
        let i = i0 + f;
        let t = f as f64 * dt;
        let ph = phase[i];
        let (centre, heading) = path.at(s[i]);
        let left_dir = DVec3::new(-heading.sin(), heading.cos(), 0.0);
        let forward = DVec3::new(heading.cos(), heading.sin(), 0.0);
        let mut pose = vec![0.0; 165];
        let feet = [foot_at(1.0, i), foot_at(-1.0, i)];
        let (mut pelvis_z, pelvis_xy, yaw, arm_swing, twist) = match &spec.kind {
            MotionKind::Walk { .. } => {
                let bob = 0.012 * (TAU * 2.0 * (ph - 0.15 - 0.5 * STANCE)).cos();
                let sway = 0.015 * (TAU * (ph - 0.15 - 0.5 * STANCE)).cos();
                let swing = 0.3 * (TAU * (ph - 0.15)).cos();
                (
                    stand_height * 0.95 + bob,
                    centre + left_dir * sway,
                    heading + 0.06 * (TAU * (ph - 0.15)).cos(),
                    swing,
                    0.06 * (TAU * (ph - 0.15)).cos(),
                )
            }
            MotionKind::Stand => (
                stand_height * 0.985 + 0.004 * (TAU * 0.3 * t).sin(),
                centre + left_dir * 0.01 * (TAU * 0.2 * t).sin(),
                heading,
                0.05 * (TAU * 0.25 * t).sin(),
                0.0,
            ),
            MotionKind::Squat => {
                let depth = 0.3 * (0.5 - 0.5 * (TAU * t / spec.duration).cos());
                (stand_height * 0.985 - depth, centre - forward * depth * 0.4, heading, 0.0, 0.0)
            }
            MotionKind::Wave | MotionKind::Reach => (stand_height * 0.985, centre, heading, 0.0, 0.0),
        };
        // lower the pelvis where a foot would be out of reach (as the body does in double support)
        for _ in 0..4 {
            let pelvis_rot = world_from_model(yaw);
            let pelvis_pos = DVec3::new(pelvis_xy.x, pelvis_xy.y, pelvis_z);
            let mut deficit = 0.0f64;
            for (k, side) in ["left", "right"].iter().enumerate() {
                let hip = pelvis_pos + pelvis_rot * (rig.rest[j(&format!("{side}_hip"))] - pelvis_rest);
                deficit = deficit.max(hip.distance(feet[k].ankle) - (l1 + l2) * 0.995);
            }
            if deficit <= 0.0 {
                break;
            }
            pelvis_z -= deficit * 1.3 + 1e-4;
        }
        let pelvis_rot = world_from_model(yaw);
        let pelvis_pos = DVec3::new(pelvis_xy.x, pelvis_xy.y, pelvis_z);
        set(&mut pose, 0, pelvis_rot);
        upper_body(&mut pose, arm_swing, twist);
        match &spec.kind {
            MotionKind::Wave => {
                let w = (TAU * 1.5 * t).sin();
                // upper arm out and a little up, forearm raised and swinging side to side
                set(&mut pose, j("right_shoulder"), DMat3::from_rotation_z(-0.3 + 0.05 * w));
                set(&mut pose, j("right_elbow"), DMat3::from_rotation_z(-(1.3 + 0.3 * w)));
            }
            MotionKind::Reach => {
                let e = smoothstep(2.0 * t / spec.duration) * smoothstep(2.0 - 2.0 * t / spec.duration);
                set(
                    &mut pose,
                    j("right_shoulder"),
                    DMat3::from_rotation_y(1.3 * e) * DMat3::from_rotation_z(1.2 * (1.0 - e)),
                );
                set(&mut pose, j("spine2"), DMat3::from_rotation_x(0.35 * e));
            }
            _ => {}
        }
        let mut worst = 0.0f64;
        for (k, side) in ["left", "right"].iter().enumerate() {
            let knee_dir = feet[k].foot_world * DVec3::Z;
            let knee_dir = DVec3::new(knee_dir.x, knee_dir.y, 0.0).normalize_or(forward);
            let d = solve_leg(
                &rig,
                &mut pose,
                side,
                pelvis_rot,
                pelvis_pos,
                feet[k].ankle,
                feet[k].foot_world,
                knee_dir + forward,
            );
            set(&mut pose, j(&format!("{side}_foot")), DMat3::from_rotation_x(-feet[k].toe_pitch));
            worst = worst.max(d);
        }
        out.max_reach_deficit = out.max_reach_deficit.max(worst);
        out.poses.push(pose);
        out.trans.push((pelvis_pos - pelvis_rest).to_array());
        out.stance.push([feet[0].stance, feet[1].stance]);
    }
    Ok(out)
}

/// The clip as an AMASS SMPL-X stageii motion (betas padded to the 16 HUMANISE uses).
pub fn to_amass(m: &Motion, betas: &[f64]) -> geom::npz::AmassMotion {
    let n = m.poses.len();
    let mut b16: Vec<f32> = betas.iter().map(|&b| b as f32).collect();
    b16.resize(16, 0.0);
    geom::npz::AmassMotion {
        poses: ndarray::Array2::from_shape_fn((n, 165), |(i, k)| m.poses[i][k] as f32),
        trans: ndarray::Array2::from_shape_fn((n, 3), |(i, k)| m.trans[i][k] as f32),
        betas: b16,
        mocap_frame_rate: FPS,
        gender: Some("neutral".into()),
        surface_model_type: Some("smplx".into()),
    }
}
