//! How an object can rest on a flat surface, from its mesh alone: seams welded for topology,
//! watertightness, the centre of mass, and the stable resting poses with their quasi-static
//! probabilities (the method of `trimesh.poses.compute_stable_poses`, without its noise
//! sampling): the object rests on a face of its convex hull; dropped in a uniformly random
//! orientation it first lands on hull face `f` with probability Ω_f / 4π (Ω_f: the solid
//! angle `f` subtends at the centre of mass); a face whose plane does not hold the centre of
//! mass's projection inside it tips over its edge nearest that projection onto the
//! neighbouring face, so its probability flows on until it reaches a face that holds it.
//! Coplanar hull triangles (one facet) make one pose.

use glam::DVec3;

pub use geom::mesh::Topology;

/// The topology of `mesh` after welding its vertices by exact position.
pub fn topology(mesh: &geom::Mesh) -> Topology {
    geom::mesh::topology(&mesh.positions, &mesh.triangles)
}

/// Centre of mass of a uniformly dense solid bounded by `mesh` (signed tetrahedra from the
/// origin), with its volume; for a mesh that encloses no volume (open, flat, or turned inside
/// out: |volume| below 1e-12 m³ or negative) the area-weighted centroid of the surface, and
/// volume `None`.
pub fn center_of_mass(mesh: &geom::Mesh) -> (DVec3, Option<f64>) {
    let p = |i: u32| DVec3::from(mesh.positions[i as usize].map(f64::from));
    let mut volume = 0.0;
    let mut moment = DVec3::ZERO;
    let mut area = 0.0;
    let mut surface = DVec3::ZERO;
    for t in &mesh.triangles {
        let (a, b, c) = (p(t[0]), p(t[1]), p(t[2]));
        let v = a.dot(b.cross(c)) / 6.0;
        volume += v;
        moment += v * (a + b + c) / 4.0;
        let s = 0.5 * (b - a).cross(c - a).length();
        area += s;
        surface += s * (a + b + c) / 3.0;
    }
    if volume > 1e-12 {
        (moment / volume, Some(volume))
    } else if area > 0.0 {
        (surface / area, None)
    } else {
        (DVec3::ZERO, None)
    }
}

/// One way the object rests on a plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestingPose {
    /// Outward unit normal, in the object's frame, of the hull facet it rests on.
    pub normal: DVec3,
    /// Quasi-static probability of coming to rest on it.
    pub probability: f64,
    /// Height of the centre of mass above the support plane, metres.
    pub com_height: f64,
}

impl RestingPose {
    /// The rotation that puts the object on this facet (its normal to −z).
    pub fn rotation(&self) -> glam::DQuat {
        glam::DQuat::from_rotation_arc(self.normal, DVec3::NEG_Z)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RestingError {
    #[error("the object's vertices span no volume (flat or degenerate): it has no resting pose")]
    Flat,
}

/// The resting poses of an object with vertices `points` and centre of mass `com`, most
/// probable first; probabilities sum to 1 over all poses (the list keeps those of at least
/// `min_probability`).
pub fn resting_poses(points: &[[f32; 3]], com: DVec3, min_probability: f64) -> Result<Vec<RestingPose>, RestingError> {
    let pts: Vec<parry3d::math::Vector> = points.iter().map(|p| parry3d::math::Vector::new(p[0], p[1], p[2])).collect();
    if pts.len() < 4 {
        return Err(RestingError::Flat);
    }
    let (hull_pts, hull_tris) = parry3d::transformation::convex_hull(&pts);
    let hp: Vec<DVec3> = hull_pts.iter().map(|p| DVec3::new(p.x as f64, p.y as f64, p.z as f64)).collect();
    if hull_tris.len() < 4 || hp.is_empty() {
        return Err(RestingError::Flat);
    }
    let inner = hp.iter().copied().sum::<DVec3>() / hp.len() as f64;
    // Outward unit normals (oriented against a point inside the hull), dropping slivers.
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(hull_tris.len());
    let mut normals: Vec<DVec3> = Vec::with_capacity(hull_tris.len());
    for t in &hull_tris {
        let [a, b, c] = t.map(|i| hp[i as usize]);
        let n = (b - a).cross(c - a);
        let len = n.length();
        if len <= 1e-14 {
            continue;
        }
        let (t, n) = if n.dot(a - inner) < 0.0 { ([t[0], t[2], t[1]], -n / len) } else { (*t, n / len) };
        tris.push(t);
        normals.push(n);
    }
    let volume: f64 = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| hp[i as usize] - inner);
            a.dot(b.cross(c)) / 6.0
        })
        .sum();
    let extent = hp.iter().fold(0.0f64, |m, p| m.max((*p - inner).length()));
    if volume <= 1e-9 * extent.powi(3) {
        return Err(RestingError::Flat);
    }
    let mut across: std::collections::HashMap<(u32, u32), Vec<usize>> = std::collections::HashMap::new();
    for (f, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            across.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    // Each face's landing probability, and where it goes: itself when it holds the centre of
    // mass's projection, else the neighbour across the edge the projection lies furthest
    // beyond.
    let n = tris.len();
    let mut prob = vec![0.0f64; n];
    let mut next = vec![0usize; n];
    for f in 0..n {
        let [a, b, c] = tris[f].map(|i| hp[i as usize]);
        prob[f] = solid_angle(a - com, b - com, c - com) / (4.0 * std::f64::consts::PI);
        let q = com - normals[f] * (com - a).dot(normals[f]);
        let bary = barycentric(q, a, b, c, normals[f]);
        let (k, worst) =
            bary.iter().copied().enumerate().fold((0, f64::INFINITY), |m, (k, x)| if x < m.1 { (k, x) } else { m });
        next[f] = if worst >= -1e-9 {
            f
        } else {
            // The edge opposite corner k.
            let (u, v) = (tris[f][(k + 1) % 3], tris[f][(k + 2) % 3]);
            across[&(u.min(v), u.max(v))].iter().copied().find(|&g| g != f).unwrap_or(f)
        };
    }
    // Follow each face to the face it comes to rest on. Tipping lowers the centre of mass, so
    // chains end; a chain that revisits a face (rounding on coplanar faces) rests there.
    let mut rest = vec![usize::MAX; n];
    let mut path = Vec::new();
    for f in 0..n {
        path.clear();
        let mut g = f;
        while rest[g] == usize::MAX && next[g] != g && !path.contains(&g) && path.len() <= n {
            path.push(g);
            g = next[g];
        }
        let sink = if rest[g] != usize::MAX { rest[g] } else { g };
        rest[g] = sink;
        for &h in &path {
            rest[h] = sink;
        }
    }
    let mut sink_prob = vec![0.0f64; n];
    for f in 0..n {
        sink_prob[rest[f]] += prob[f];
    }
    // Coplanar sinks (one hull facet) are one pose.
    let mut poses: Vec<RestingPose> = Vec::new();
    for f in (0..n).filter(|&f| rest[f] == f) {
        let a = hp[tris[f][0] as usize];
        let height = (a - com).dot(normals[f]).abs();
        match poses
            .iter_mut()
            .find(|p| p.normal.dot(normals[f]) > 1.0 - 1e-9 && (p.com_height - height).abs() <= 1e-6 * extent)
        {
            Some(p) => p.probability += sink_prob[f],
            None => poses.push(RestingPose { normal: normals[f], probability: sink_prob[f], com_height: height }),
        }
    }
    poses.sort_by(|a, b| b.probability.total_cmp(&a.probability));
    poses.retain(|p| p.probability >= min_probability);
    Ok(poses)
}

/// Solid angle of the triangle (a, b, c) seen from the origin (Van Oosterom and Strackee).
fn solid_angle(a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let num = a.dot(b.cross(c)).abs();
    let den = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
    2.0 * num.atan2(den)
}

/// Barycentric coordinates of `q` (in the plane of the triangle with unit normal `n`).
fn barycentric(q: DVec3, a: DVec3, b: DVec3, c: DVec3, n: DVec3) -> [f64; 3] {
    let area = (b - a).cross(c - a).dot(n);
    [(c - b).cross(q - b).dot(n) / area, (a - c).cross(q - c).dot(n) / area, (b - a).cross(q - a).dot(n) / area]
}

#[cfg(test)]
mod tests {
    use super::*;
    use geom::shapes::cuboid;

    /// Solid angle of an a × b rectangle seen from distance d on its axis: an independent
    /// closed form, 4 atan(ab / (2d √(4d² + a² + b²))).
    fn rectangle_solid_angle(a: f64, b: f64, d: f64) -> f64 {
        4.0 * (a * b / (2.0 * d * (4.0 * d * d + a * a + b * b).sqrt())).atan()
    }

    #[test]
    fn a_box_rests_on_its_six_faces_with_the_solid_angles_of_its_faces() {
        let (x, y, z) = (0.07, 0.16, 0.21);
        let m = cuboid([0.0, 0.0, 0.0], [x as f32, y as f32, z as f32]);
        assert!(topology(&m).watertight());
        let (com, volume) = center_of_mass(&m);
        assert!((volume.unwrap() - x * y * z).abs() < 1e-9);
        assert!((com - DVec3::new(x / 2.0, y / 2.0, z / 2.0)).length() < 1e-6);
        let poses = resting_poses(&m.positions, com, 0.0).unwrap();
        assert_eq!(poses.len(), 6, "{poses:?}");
        let total: f64 = poses.iter().map(|p| p.probability).sum();
        assert!((total - 1.0).abs() < 1e-6, "{total}");
        for p in &poses {
            // The facet's normal is an axis: the face is (the other two sides) at half the third.
            let axis = (0..3).find(|&k| p.normal[k].abs() > 0.999).expect("axis-aligned normal");
            let dims = [x, y, z];
            let (a, b) = (dims[(axis + 1) % 3], dims[(axis + 2) % 3]);
            let want = rectangle_solid_angle(a, b, dims[axis] / 2.0) / (4.0 * std::f64::consts::PI);
            assert!((p.probability - want).abs() < 1e-5, "face {axis}: {} vs {want}", p.probability);
            assert!((p.com_height - dims[axis] / 2.0).abs() < 1e-6);
        }
        // Most likely flat on its largest face (0.16 × 0.21), centre of mass 3.5 cm up.
        assert!(poses[0].normal.x.abs() > 0.999 && (poses[0].com_height - 0.035).abs() < 1e-6, "{:?}", poses[0]);
        let r = poses[0].rotation();
        assert!((r * poses[0].normal - DVec3::NEG_Z).length() < 1e-9);
    }

    #[test]
    fn a_face_that_cannot_hold_the_centre_of_mass_tips_onto_its_neighbour() {
        // A prism over the obtuse triangle A (0, 0), B (1, 0), C (−0.8, 0.3) in xz, 0.3 deep in
        // y. The centroid (0.0667, ·, 0.1) projects onto the line AC beyond A: resting on the
        // face AC, the prism tips over the edge at A onto the bottom AB.
        let (a, b, c) = ([0.0f32, 0.0], [1.0f32, 0.0], [-0.8f32, 0.3]);
        let pts: Vec<[f32; 3]> = [a, b, c].iter().flat_map(|p| [[p[0], 0.0, p[1]], [p[0], 0.3, p[1]]]).collect();
        let com = DVec3::new(0.2 / 3.0, 0.15, 0.1);
        let poses = resting_poses(&pts, com, 0.0).unwrap();
        let total: f64 = poses.iter().map(|p| p.probability).sum();
        assert!((total - 1.0).abs() < 1e-6, "probability is conserved: {total}");
        let ac_normal = DVec3::new(-0.3, 0.0, -0.8).normalize();
        assert!(poses.iter().all(|p| p.normal.dot(ac_normal) < 0.999), "AC cannot hold it: {poses:?}");
        assert_eq!(poses.len(), 4, "bottom, BC and the two caps: {poses:?}");
        // The bottom collects its own landing share and AC's: each face's solid angle at the
        // centre of mass, over its two triangles.
        let v = |p: [f32; 2], y: f64| DVec3::new(p[0] as f64, y, p[1] as f64) - com;
        let rect = |p: [f32; 2], q: [f32; 2]| {
            (solid_angle(v(p, 0.0), v(q, 0.0), v(q, 0.3)) + solid_angle(v(p, 0.0), v(q, 0.3), v(p, 0.3)))
                / (4.0 * std::f64::consts::PI)
        };
        let bottom = poses.iter().find(|p| p.normal.dot(DVec3::NEG_Z) > 0.999).expect("bottom");
        let want = rect(a, b) + rect(a, c);
        assert!((bottom.probability - want).abs() < 1e-6, "{} vs {want}", bottom.probability);
        assert!(bottom.probability > rect(a, b) + 1e-3);
    }

    #[test]
    fn flat_or_tiny_inputs_have_no_pose() {
        let square = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.0]];
        assert_eq!(resting_poses(&square, DVec3::ZERO, 0.0), Err(RestingError::Flat));
        assert_eq!(resting_poses(&square[..3], DVec3::ZERO, 0.0), Err(RestingError::Flat));
    }

    #[test]
    fn seams_are_welded_and_holes_flipped_faces_and_fins_counted() {
        let mut m = cuboid([0.0; 3], [1.0; 3]);
        // Split one corner's faces onto a copy of the vertex (a UV seam): still watertight.
        let corner = m.triangles[0][0];
        m.positions.push(m.positions[corner as usize]);
        let copy = m.positions.len() as u32 - 1;
        m.triangles[0] = m.triangles[0].map(|i| if i == corner { copy } else { i });
        assert!(topology(&m).watertight(), "{:?}", topology(&m));
        let mut open = m.clone();
        open.triangles.pop();
        assert_eq!(topology(&open).boundary_edges, 3);
        let mut flipped = m.clone();
        flipped.triangles[1].swap(1, 2);
        assert_eq!(topology(&flipped).inconsistent_edges, 3);
        let mut fin = m.clone();
        let t = fin.triangles[2];
        fin.triangles.push(t);
        assert!(topology(&fin).nonmanifold_edges > 0);
        // An open mesh has no volume to weigh: the surface centroid stands in.
        let sheet = geom::shapes::grid(1.0, 1.0, 0.0, 4, 4);
        let (c, v) = center_of_mass(&sheet);
        assert!(v.is_none() && (c - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-6, "{c:?}");
    }
}
