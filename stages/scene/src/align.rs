//! Scene preparation before the grids: the axis alignment, the floor moved to z = 0, and the
//! optional FA-QEM-decimated collision copy.

use geom::Mesh;
use items::grids::PrepError;

/// Applies the axis alignment (row-major, p' = M·p) and moves the floor's mean height to
/// z = 0. Returns the z offset applied.
pub fn align_and_floor(
    mesh: &mut Mesh,
    alignment: Option<[[f32; 4]; 4]>,
    floor_labels: &[u32],
) -> Result<f32, PrepError> {
    mesh.validate()?;
    if let Some(m) = alignment {
        mesh.transform(&m);
    }
    let labels = mesh.labels.as_ref().ok_or(PrepError::NoLabels)?;
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (p, l) in mesh.positions.iter().zip(labels) {
        if floor_labels.contains(l) {
            sum += p[2] as f64;
            n += 1;
        }
    }
    if n == 0 {
        return Err(PrepError::NoFloor(floor_labels.to_vec()));
    }
    let dz = -(sum / n as f64) as f32;
    for p in &mut mesh.positions {
        p[2] += dz;
    }
    Ok(dz)
}

/// An FA-QEM-decimated copy of the scene for collision queries (labels kept, never blended).
pub fn collision_copy(mesh: &Mesh, ratio: f64) -> anyhow::Result<Mesh> {
    let mut view = decimate::MeshView::new(&mesh.positions, &mesh.triangles);
    view.labels = mesh.labels.as_deref();
    let mut settings = decimate::Settings::new(decimate::Target::Ratio(ratio));
    settings.attributes = false;
    let d = decimate::decimate(&view, &settings).map_err(|e| anyhow::anyhow!("decimating the collision copy: {e}"))?;
    let mut out = Mesh::new(d.positions, d.triangles);
    out.labels = d.labels;
    if let Some(inst) = &mesh.instances {
        out.instances = Some(d.source_vertex.iter().map(|&v| inst[v as usize]).collect());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use items::grids::{derive, nyu40, testscene, GridSettings};

    #[test]
    fn aligns_floors() {
        let mut m = testscene::room(|_, _| 0.3);
        let dz = align_and_floor(&mut m, None, &[nyu40::FLOOR]).unwrap();
        assert!((dz + 0.3).abs() < 1e-4, "{dz}");
        let d = derive(&m, &GridSettings::default()).unwrap();
        assert!(d.floor.at(2.5, 1.0).unwrap().abs() < 1e-3, "the floor is at z = 0 after alignment");
    }

    #[test]
    fn axis_alignment_is_applied() {
        let mut m = testscene::room(|_, _| 0.0);
        let shift = [[1.0, 0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        align_and_floor(&mut m, Some(shift), &[nyu40::FLOOR]).unwrap();
        let (lo, _) = m.bounds().unwrap();
        assert!((lo[0] - 5.0).abs() < 1e-4 && lo[1].abs() < 1e-4, "{lo:?}");
    }

    #[test]
    fn a_scene_without_labels_or_floor_is_an_error() {
        let mut m = geom::shapes::cuboid([0.0; 3], [1.0; 3]);
        assert!(matches!(align_and_floor(&mut m, None, &[2]), Err(PrepError::NoLabels)));
        m.labels = Some(vec![7; m.positions.len()]);
        assert!(align_and_floor(&mut m, None, &[2]).unwrap_err().to_string().contains("no floor"));
    }

    #[test]
    fn collision_copy_keeps_labels() {
        let m = testscene::room(|x, y| 0.01 * (x + y));
        let c = collision_copy(&m, 0.2).unwrap();
        assert!(c.triangles.len() < m.triangles.len() / 2);
        let labels: std::collections::BTreeSet<u32> = c.labels.unwrap().into_iter().collect();
        assert!(labels.contains(&nyu40::FLOOR) && labels.contains(&nyu40::TABLE));
    }
}
