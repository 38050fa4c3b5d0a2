//! `floor_refine` (map, per scene): piecewise-rigid floor refinement (thesis 4.2.2 step 3;
//! the algorithm is [`crate::floor`]): the floor field is fitted, every vertex of the scene
//! and of its collision copy is moved by it, the grids are derived again, and, where the
//! synthetic world ships its floor truth, the residual before and after is measured.

use items::grids::{derive, floor_points, GridSettings};
use items::PreparedScene;
use pipeline::{Metric, MetricType, Outcome, PlanView, Shape, Slot, Stage, StageInfo, TaskCtx, TaskSpec};
use serde::{Deserialize, Serialize};

use crate::floor::{fit_floor, height_residual, median_edge_change, FloorRefineSettings};
use crate::scene_prep::{scene_metrics, scene_outcome};

/// `floor_refine` (map, per scene): piecewise-rigid refinement, grids recomputed.
pub struct FloorRefine;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FloorRefineParams {
    #[serde(flatten)]
    pub refine: FloorRefineSettings,
    /// Grid settings for the refined scene (as `scene_prep`'s).
    pub grids: GridSettings,
    /// Floor ground truth inside the `scannet` input, `{scene}` replaced by the scene id;
    /// used for the residual metrics when the file exists (synthetic worlds have it).
    pub truth_file: String,
}

impl Default for FloorRefineParams {
    fn default() -> Self {
        FloorRefineParams {
            refine: FloorRefineSettings::default(),
            grids: GridSettings::default(),
            truth_file: "scans/{scene}/floor_truth.json".into(),
        }
    }
}

/// Ground truth of a synthetic floor (`mogras synth`'s `floor_truth.json`, format
/// "mogras synthetic floor truth v1"): the warped floor's height on a grid, in the aligned
/// frame (the scene file after its axisAlignment).
#[derive(Clone, Debug, Deserialize)]
pub struct FloorTruth {
    pub format: String,
    pub frame: String,
    pub grid: FloorTruthGrid,
    /// The room's floor outline (xy); grid points outside it are not floor.
    #[serde(default)]
    pub floor_polygon: Vec<[f32; 2]>,
}

/// Even-odd point-in-polygon test.
fn inside_polygon(poly: &[[f32; 2]], x: f32, y: f32) -> bool {
    let mut inside = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + n - 1) % n]);
        if (a[1] > y) != (b[1] > y) && x < (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
    }
    inside
}

#[derive(Clone, Debug, Deserialize)]
pub struct FloorTruthGrid {
    pub origin: [f32; 2],
    pub spacing: f32,
    pub nx: usize,
    pub ny: usize,
    /// `heights[iy][ix]` = floor height at (origin + ix·spacing, origin + iy·spacing).
    pub heights: Vec<Vec<f32>>,
}

impl Stage for FloorRefine {
    type Params = FloorRefineParams;
    fn info(&self) -> StageInfo {
        let mut metrics = scene_metrics();
        metrics.extend([
            Metric::new(
                "residual_rms_m",
                MetricType::F64,
                "m",
                "RMS floor height after refinement, on the known floor truth",
            ),
            Metric::new(
                "residual_max_m",
                MetricType::F64,
                "m",
                "largest |floor height| after refinement, on the known floor truth",
            ),
            Metric::new("residual_rms_before_m", MetricType::F64, "m", "the same before refinement"),
            Metric::new("residual_max_before_m", MetricType::F64, "m", "the same before refinement"),
            Metric::new(
                "nonfloor_edge_change_median",
                MetricType::F64,
                "",
                "median relative edge-length change of non-floor triangles",
            ),
            Metric::new("windows", MetricType::I64, "", "refinement windows"),
            Metric::new("windows_fitted", MetricType::I64, "", "windows with enough floor to fit their own plane"),
        ]);
        StageInfo {
            kind: "floor_refine",
            code_version: "3",
            shape: Shape::Map,
            description: "piecewise-rigid floor refinement: robust plane per window, transforms blended",
            inputs: vec![Slot { name: "scenes", accepts: "scene", description: "prepared scenes" }],
            output: "scene",
            metrics,
            datasets: vec!["scannet"],
        }
    }
    fn plan(&self, p: &FloorRefineParams, view: &dyn PlanView) -> anyhow::Result<Vec<TaskSpec>> {
        Ok(view
            .upstream("scenes")?
            .iter()
            .map(|u| {
                let t = TaskSpec::new(u.key.clone()).item("scenes", &u.key);
                let truth = p.truth_file.replace("{scene}", &u.key);
                if !p.truth_file.is_empty() && view.file_exists("scannet", &truth) {
                    t.file("scannet", &truth).args(serde_json::json!({ "truth": truth }))
                } else {
                    t
                }
            })
            .collect())
    }
    fn run(&self, p: &FloorRefineParams, task: &mut TaskCtx<'_>) -> anyhow::Result<Outcome> {
        let ps = PreparedScene::decode(task.one("scenes")?)?;
        let floor = floor_points(&ps.mesh, &p.grids.floor_labels);
        let field = fit_floor(&floor, &p.refine)?;
        let mut mesh = ps.mesh.clone();
        for v in &mut mesh.positions {
            *v = field.apply(*v);
        }
        let labels = ps.mesh.labels.clone().unwrap_or_default();
        let nonfloor = |i: usize| !p.grids.floor_labels.contains(&labels[i]);
        let edge = median_edge_change(&ps.mesh.positions, &mesh.positions, &ps.mesh.triangles, nonfloor);
        let collision = ps.collision.as_ref().map(|c| {
            let mut c = c.clone();
            for v in &mut c.positions {
                *v = field.apply(*v);
            }
            c
        });
        let derived = derive(&mesh, &p.grids)?;
        let refined =
            PreparedScene::new(task.key, ps.meta.transform, ps.meta.floor_offset, mesh, collision, derived, true);
        let mut out = scene_outcome(&refined)?
            .metric("windows", field.planes.len())
            .metric("windows_fitted", field.fitted)
            .metric("nonfloor_edge_change_median", edge.unwrap_or(f64::NAN));
        if let Some(truth) = truth_points(task, p)? {
            // Truth in the aligned frame → prepared frame (the floor offset) → refined.
            let before: Vec<[f32; 3]> = truth.iter().map(|&q| [q[0], q[1], q[2] + ps.meta.floor_offset]).collect();
            let after: Vec<[f32; 3]> = before.iter().map(|&q| field.apply(q)).collect();
            let (r0, m0) = height_residual(&before);
            let (r1, m1) = height_residual(&after);
            out = out
                .metric("residual_rms_before_m", r0)
                .metric("residual_max_before_m", m0)
                .metric("residual_rms_m", r1)
                .metric("residual_max_m", m1);
        }
        Ok(out)
    }
}

fn truth_points(task: &TaskCtx<'_>, _p: &FloorRefineParams) -> anyhow::Result<Option<Vec<[f32; 3]>>> {
    let Some(path) = task.args["truth"].as_str() else { return Ok(None) };
    let t: FloorTruth =
        serde_json::from_slice(task.file("scannet", path)?).map_err(|e| anyhow::anyhow!("scannet/{path}: {e}"))?;
    anyhow::ensure!(
        t.format.starts_with("mogras synthetic floor truth v1"),
        "scannet/{path}: unknown format `{}`",
        t.format
    );
    anyhow::ensure!(
        t.frame.starts_with("aligned"),
        "scannet/{path}: the truth must be in the aligned frame, found `{}`",
        t.frame
    );
    let g = &t.grid;
    anyhow::ensure!(
        g.heights.len() == g.ny && g.heights.iter().all(|r| r.len() == g.nx),
        "scannet/{path}: heights are not {} x {}",
        g.ny,
        g.nx
    );
    let mut pts = Vec::with_capacity(g.nx * g.ny);
    for (j, row) in g.heights.iter().enumerate() {
        for (i, &h) in row.iter().enumerate() {
            let (x, y) = (g.origin[0] + i as f32 * g.spacing, g.origin[1] + j as f32 * g.spacing);
            if h.is_finite() && (t.floor_polygon.len() < 3 || inside_polygon(&t.floor_polygon, x, y)) {
                pts.push([x, y, h]);
            }
        }
    }
    Ok(Some(pts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_in_an_l_shaped_room() {
        let l = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [2.0, 2.0], [2.0, 4.0], [0.0, 4.0]];
        assert!(inside_polygon(&l, 1.0, 3.0));
        assert!(inside_polygon(&l, 3.0, 1.0));
        assert!(!inside_polygon(&l, 3.0, 3.0));
    }
}
