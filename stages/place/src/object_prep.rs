//! `object_prep` (source): the object meshes (PLY or OBJ) as users have them, brought into the
//! frame the later stages use:
//! 1. read, scaled from the files' `units` to metres, and checked for a plausible size (a
//!    file in millimetres read as metres is an object tens of metres tall: an error naming
//!    the file, not a scene);
//! 2. seams welded for topology (vertices split along UV seams count as one): watertight means
//!    closed, manifold and consistently oriented. The centre of mass is the uniform solid's
//!    for a watertight mesh; an open scan (a hole, a flipped face) gets the solid's only when
//!    it still encloses a positive volume, and otherwise the area-weighted surface centroid;
//! 3. its stable resting poses ([`crate::resting`]) with their quasi-static probabilities;
//! 4. turned onto its most probable pose (`orient = "most_stable"`) or kept as given
//!    (`"as_given"`, for files already standing upright);
//! 5. xy centred on the bounding box, the lowest point at z = 0.
//!
//! Parts: `object.glb` (the mesh in that frame) and `poses.parquet` (`object_poses`, in the
//! same frame).

use glam::DVec3;
use items::poses::{write_poses, PoseRow};
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::resting::{center_of_mass, resting_poses, topology};
use crate::support::PlacedObjectShape;

/// `object_prep` (source): object meshes, resting frame (xy centred, lowest point at z = 0).
pub struct ObjectPrep;

/// The unit of the files' coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    #[default]
    M,
    Cm,
    Mm,
}

impl Units {
    fn metres(self) -> f32 {
        match self {
            Units::M => 1.0,
            Units::Cm => 0.01,
            Units::Mm => 0.001,
        }
    }
}

/// Which way up the object is written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Orient {
    /// As the file has it, z up.
    #[default]
    AsGiven,
    /// On its most probable resting pose.
    MostStable,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectPrepParams {
    /// Folder inside the `objects` input.
    pub dir: String,
    /// Only these objects (empty: all).
    pub objects: Vec<String>,
    /// Unit of the files' coordinates: "m", "cm" or "mm".
    pub units: Units,
    /// Plausible range of an object's largest extent, metres (after `units`).
    pub min_size_m: f64,
    pub max_size_m: f64,
    /// "as_given" or "most_stable".
    pub orient: Orient,
    /// Resting poses less probable than this are left out of `poses.parquet` (when none is
    /// this probable, as for a ball, the most probable one is kept alone).
    pub min_pose_probability: f64,
}

impl Default for ObjectPrepParams {
    fn default() -> Self {
        ObjectPrepParams {
            dir: String::new(),
            objects: Vec::new(),
            units: Units::M,
            min_size_m: 0.01,
            max_size_m: 1.5,
            orient: Orient::AsGiven,
            min_pose_probability: 0.01,
        }
    }
}

impl Stage for ObjectPrep {
    type Params = ObjectPrepParams;
    fn info(&self) -> StageInfo {
        StageInfo {
            kind: "object_prep",
            code_version: "3",
            shape: Shape::Source,
            description: "object meshes (PLY/OBJ) in metres, welded, on a resting pose, with their stable poses",
            inputs: vec![],
            output: "object",
            metrics: vec![
                Metric::new("vertices", MetricType::I64, "", "object vertices"),
                Metric::new("triangles", MetricType::I64, "", "object triangles"),
                Metric::new("radius_m", MetricType::F64, "m", "footprint radius about the centre"),
                Metric::new("height_m", MetricType::F64, "m", "object height"),
                Metric::new(
                    "watertight",
                    MetricType::Bool,
                    "",
                    "closed, manifold and consistently oriented once seams are welded",
                ),
                Metric::new("boundary_edges", MetricType::I64, "", "edges with one face (holes), after welding"),
                Metric::new("nonmanifold_edges", MetricType::I64, "", "edges with more than two faces, after welding"),
                Metric::new("volume_m3", MetricType::F64, "m3", "enclosed volume (0 when the mesh encloses none)"),
                Metric::new(
                    "resting_poses",
                    MetricType::I64,
                    "",
                    "stable poses at least min_pose_probability likely (the most probable alone when none is)",
                ),
                Metric::new("top_pose_probability", MetricType::F64, "", "probability of the most probable pose"),
                Metric::new(
                    "rests_as_given",
                    MetricType::Bool,
                    "",
                    "the file's own orientation (z up) is a stable pose: a facet within 10° of its bottom",
                ),
            ],
            datasets: vec!["objects"],
        }
    }
    fn plan(&self, p: &ObjectPrepParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        if !(p.min_size_m > 0.0 && p.min_size_m < p.max_size_m) {
            anyhow::bail!(
                "object_prep: min_size_m ({}) must be positive and below max_size_m ({})",
                p.min_size_m,
                p.max_size_m
            );
        }
        if !(0.0..1.0).contains(&p.min_pose_probability) {
            anyhow::bail!("object_prep: min_pose_probability ({}) must be in [0, 1)", p.min_pose_probability);
        }
        let files = view.list_files("objects", &p.dir)?;
        let mut tasks = Vec::new();
        for f in files {
            let name = f.rsplit('/').next().unwrap_or(&f);
            let Some(stem) = name.strip_suffix(".ply").or_else(|| name.strip_suffix(".obj")) else { continue };
            if f.contains('/') && f.rsplit_once('/').map(|(d, _)| d) != Some(p.dir.trim_end_matches('/')) {
                continue; // only the folder itself
            }
            if !p.objects.is_empty() && !p.objects.iter().any(|o| o == stem) {
                continue;
            }
            tasks.push(TaskSpec::new(stem.to_string()).file("objects", &f).args(serde_json::json!({ "file": f })));
        }
        tasks.sort_by(|a, b| a.key.cmp(&b.key));
        if let Some(w) = tasks.windows(2).find(|w| w[0].key == w[1].key) {
            anyhow::bail!("object `{}` exists as both .ply and .obj", w[0].key);
        }
        Ok(tasks)
    }
    fn run(&self, p: &ObjectPrepParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let file = task.args["file"].as_str().unwrap_or_default().to_string();
        let bytes = task.file("objects", &file)?;
        let name = format!("objects/{file}");
        let mut mesh = if file.ends_with(".obj") {
            geom::obj::read_obj_bytes(bytes, &name)?
        } else {
            geom::ply::read_ply_bytes(bytes, &name)?
        };
        mesh.validate().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;

        // 1. Units and size.
        let scale = p.units.metres();
        if scale != 1.0 {
            for q in &mut mesh.positions {
                *q = q.map(|x| x * scale);
            }
        }
        let (lo, hi) = mesh.bounds().ok_or_else(|| anyhow::anyhow!("{name}: no vertices"))?;
        let extent = (0..3).map(|k| (hi[k] - lo[k]) as f64).fold(0.0, f64::max);
        if !(p.min_size_m..=p.max_size_m).contains(&extent) {
            anyhow::bail!(
                "{name}: the object's largest extent is {extent:.4} m ({:.1} mm) with units = \"{}\", outside the \
                 plausible {}–{} m of a graspable object (are the coordinates in other units? set `units` to m, cm \
                 or mm)",
                extent * 1000.0,
                serde_json::to_value(p.units)?.as_str().unwrap_or_default(),
                p.min_size_m,
                p.max_size_m
            );
        }

        // 2. Topology and mass.
        let topo = topology(&mesh);
        let (com, volume) = center_of_mass(&mesh);

        // 3. Resting poses, in the file's frame.
        // A round object spreads its probability over many hull facets, each under the
        // minimum: the most probable one is then kept alone (any facet of a ball is as good a
        // resting pose as another).
        let mut poses = resting_poses(&mesh.positions, com, 0.0).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        if poses.iter().any(|q| q.probability >= p.min_pose_probability) {
            poses.retain(|q| q.probability >= p.min_pose_probability);
        } else {
            poses.truncate(1);
        }
        let top = poses.first().ok_or_else(|| anyhow::anyhow!("{name}: the convex hull has no resting facet"))?;
        let rests_as_given = poses.iter().any(|q| q.normal.dot(DVec3::NEG_Z) >= 10f64.to_radians().cos());

        // 4. Orientation.
        let rotation = match p.orient {
            Orient::AsGiven => glam::DQuat::IDENTITY,
            Orient::MostStable => top.rotation(),
        };
        if p.orient == Orient::MostStable {
            let m = glam::Mat3::from_quat(rotation.as_quat());
            let rows = [m.row(0), m.row(1), m.row(2)];
            mesh.transform(&[
                [rows[0].x, rows[0].y, rows[0].z, 0.0],
                [rows[1].x, rows[1].y, rows[1].z, 0.0],
                [rows[2].x, rows[2].y, rows[2].z, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]);
        }

        // 5. Resting frame.
        let (lo, hi) = mesh.bounds().ok_or_else(|| anyhow::anyhow!("{name}: no vertices"))?;
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]];
        for q in &mut mesh.positions {
            for k in 0..3 {
                q[k] -= c[k];
            }
        }
        let rows: Vec<PoseRow> = poses
            .iter()
            .map(|q| PoseRow {
                probability: q.probability,
                normal: (rotation * q.normal).as_vec3().to_array(),
                com_height_m: q.com_height,
            })
            .collect();
        let shape = PlacedObjectShape::new(&mesh);
        Ok(Outcome::ok()
            .metric("vertices", mesh.positions.len())
            .metric("triangles", mesh.triangles.len())
            .metric("radius_m", shape.radius as f64)
            .metric("height_m", (hi[2] - lo[2]) as f64)
            .metric("watertight", topo.watertight())
            .metric("boundary_edges", topo.boundary_edges)
            .metric("nonmanifold_edges", topo.nonmanifold_edges)
            .metric("volume_m3", volume.unwrap_or(0.0))
            .metric("resting_poses", poses.len())
            .metric("top_pose_probability", top.probability)
            .metric("rests_as_given", rests_as_given)
            .part("object.glb", geom::gltf_io::write_glb_bytes(&mesh)?)
            .part("poses.parquet", write_poses(&rows)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use items::poses::read_poses;

    /// A 0.07 × 0.16 × 0.21 m box (the cracker box's size) turned by an arbitrary rotation, as
    /// an OBJ the way scans arrive: every triangle on its own three vertices (seams
    /// everywhere), a `mtllib` naming a file that is not there, coordinates times `scale`.
    fn box_obj(scale: f32, drop_faces: usize) -> Vec<u8> {
        let mut m = geom::shapes::cuboid([0.0; 3], [0.07, 0.16, 0.21]);
        let r = glam::Mat3::from_euler(glam::EulerRot::XYZ, 0.7, -0.4, 1.9);
        let mut obj = String::from("mtllib textured.mtl\nusemtl material_0\n");
        m.triangles.truncate(m.triangles.len() - drop_faces);
        for (k, t) in m.triangles.iter().enumerate() {
            for &i in t {
                let p = r * glam::Vec3::from(m.positions[i as usize]) * scale;
                obj += &format!("v {} {} {}\n", p.x, p.y, p.z);
            }
            obj += &format!("f {} {} {}\n", 3 * k + 1, 3 * k + 2, 3 * k + 3);
        }
        obj.into_bytes()
    }

    fn prep(params: &ObjectPrepParams, bytes: Vec<u8>) -> anyhow::Result<Outcome> {
        let args = serde_json::json!({ "file": "box.obj" });
        let files = vec![("objects".to_string(), "box.obj".to_string(), bytes)];
        let mut ctx = TaskCtx::detached("object_prep", "box", &args, &[], vec![], files, 1);
        ObjectPrep.run(params, &mut ctx)
    }

    fn f64_metric(out: &Outcome, name: &str) -> f64 {
        match out.metrics[name] {
            pipeline::MetricValue::F64(x) => x,
            ref v => panic!("{name}: {v:?}"),
        }
    }

    #[test]
    fn a_turned_scan_is_welded_and_laid_on_its_most_probable_face() {
        let params = ObjectPrepParams { orient: Orient::MostStable, ..Default::default() };
        let out = prep(&params, box_obj(1.0, 0)).unwrap();
        assert_eq!(out.metrics["watertight"], true.into(), "seams welded: {:?}", out.metrics);
        assert_eq!(out.metrics["rests_as_given"], false.into(), "turned arbitrarily");
        assert!((f64_metric(&out, "volume_m3") - 0.07 * 0.16 * 0.21).abs() < 1e-7);
        // Lying on its 0.16 × 0.21 face: 7 cm tall.
        assert!((f64_metric(&out, "height_m") - 0.07).abs() < 1e-5, "{:?}", out.metrics["height_m"]);
        let mesh = geom::gltf_io::read_gltf_bytes(&out.parts["object.glb"], "object.glb").unwrap();
        let (lo, hi) = mesh.bounds().unwrap();
        assert!(lo[2].abs() < 1e-6 && (lo[0] + hi[0]).abs() < 1e-5 && (lo[1] + hi[1]).abs() < 1e-5);
        let poses = read_poses(&out.parts["poses.parquet"]).unwrap();
        assert_eq!(poses.len(), 6);
        assert!(poses.windows(2).all(|w| w[0].probability >= w[1].probability));
        assert!((poses.iter().map(|p| p.probability).sum::<f64>() - 1.0).abs() < 1e-6);
        // In the written frame the chosen pose's facet faces straight down, centre 3.5 cm up.
        assert!((glam::Vec3::from(poses[0].normal) - glam::Vec3::NEG_Z).length() < 1e-5, "{:?}", poses[0]);
        assert!((poses[0].com_height_m - 0.035).abs() < 1e-6);
        // Kept as given, the same file is written turned, and says it would not rest so.
        let given = prep(&ObjectPrepParams::default(), box_obj(1.0, 0)).unwrap();
        assert!(f64_metric(&given, "height_m") > 0.1);
    }

    #[test]
    fn a_ball_keeps_its_most_probable_pose_when_no_facet_reaches_the_minimum() {
        let m = geom::shapes::uv_sphere(0.04, 24, 48);
        let mut obj = String::new();
        for p in &m.positions {
            obj += &format!("v {} {} {}\n", p[0], p[1], p[2] + 0.04);
        }
        for t in &m.triangles {
            obj += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
        }
        let params = ObjectPrepParams { orient: Orient::MostStable, ..Default::default() };
        let out = prep(&params, obj.into_bytes()).unwrap();
        let poses = read_poses(&out.parts["poses.parquet"]).unwrap();
        assert_eq!(poses.len(), 1, "{} poses", poses.len());
        assert!(poses[0].probability < 0.01, "{}", poses[0].probability);
        assert_eq!(out.metrics["resting_poses"], pipeline::MetricValue::I64(1));
        assert!((f64_metric(&out, "height_m") - 0.08).abs() < 2e-3, "{:?}", out.metrics["height_m"]);
    }

    #[test]
    fn units_scale_the_file_and_an_implausible_size_names_the_file() {
        let mm = ObjectPrepParams { units: Units::Mm, orient: Orient::MostStable, ..Default::default() };
        let out = prep(&mm, box_obj(1000.0, 0)).unwrap();
        assert!((f64_metric(&out, "height_m") - 0.07).abs() < 1e-5);
        let err = prep(&ObjectPrepParams::default(), box_obj(1000.0, 0)).unwrap_err().to_string();
        // Turned, the 210 mm box spans 262 mm along some axis: read as metres, 262 m.
        assert!(err.contains("objects/box.obj") && err.contains("262.") && err.contains("set `units`"), "{err}");
        let tiny = prep(&ObjectPrepParams { units: Units::Mm, ..Default::default() }, box_obj(1.0, 0));
        assert!(tiny.unwrap_err().to_string().contains("outside the plausible"));
        let p: ObjectPrepParams = toml::from_str("units = \"cm\"\norient = \"most_stable\"").unwrap();
        assert_eq!((p.units, p.orient), (Units::Cm, Orient::MostStable));
        assert!(toml::from_str::<ObjectPrepParams>("units = \"inch\"").is_err());
    }

    #[test]
    fn an_open_scan_is_reported_open_and_still_gets_resting_poses() {
        let out =
            prep(&ObjectPrepParams { orient: Orient::MostStable, ..Default::default() }, box_obj(1.0, 2)).unwrap();
        assert_eq!(out.metrics["watertight"], false.into());
        assert_eq!(out.metrics["boundary_edges"], 4usize.into(), "{:?}", out.metrics);
        assert!(read_poses(&out.parts["poses.parquet"]).unwrap().len() >= 5);
    }
}
