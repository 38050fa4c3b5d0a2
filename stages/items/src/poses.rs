//! The `object_poses` record (`poses.parquet`): the ways an object can rest on a flat
//! support, most probable first. Written by `object_prep` in the frame of the object it
//! writes (`object.glb`), so that the pose it was written in reads as normal (0, 0, −1).

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};

/// The `object_poses` table: one row per stable resting pose.
pub fn poses_schema() -> TableSchema {
    TableSchema::new(
        "object_poses",
        "stable resting poses of an object on a flat support, with their quasi-static probabilities",
        vec![
            Field::new("rank", ColumnType::Int64, "0 = most probable"),
            Field::new(
                "probability",
                ColumnType::Float64,
                "chance of coming to rest in this pose when dropped at random",
            ),
            Field::new(
                "normal",
                ColumnType::F32Vec(3),
                "outward normal of the convex hull facet it rests on, object frame",
            ),
            Field::new("com_height_m", ColumnType::Float64, "height of the centre of mass above the support, metres"),
        ],
    )
}

/// One resting pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseRow {
    pub probability: f64,
    pub normal: [f32; 3],
    pub com_height_m: f64,
}

/// A `poses.parquet` of `poses` (in rank order).
pub fn write_poses(poses: &[PoseRow]) -> anyhow::Result<Vec<u8>> {
    let schema = poses_schema();
    let mut b = TableBuilder::new(&schema);
    for (rank, p) in poses.iter().enumerate() {
        b.push(vec![
            Cell::I64(rank as i64),
            Cell::F64(p.probability),
            Cell::F32Vec(p.normal.to_vec()),
            Cell::F64(p.com_height_m),
        ])?;
    }
    Ok(b.to_parquet()?)
}

/// Reads a `poses.parquet`, in rank order.
pub fn read_poses(bytes: &[u8]) -> anyhow::Result<Vec<PoseRow>> {
    let t = Table::from_parquet(bytes, &poses_schema())?;
    let (p, n, h) = (t.f64s("probability")?, t.f32_vecs("normal")?, t.f64s("com_height_m")?);
    Ok(p.into_iter()
        .zip(n.chunks_exact(3))
        .zip(h)
        .map(|((probability, n), com_height_m)| PoseRow { probability, normal: [n[0], n[1], n[2]], com_height_m })
        .collect())
}
