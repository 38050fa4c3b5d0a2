//! The `placement` record (`placement.parquet`): one object placed on a receptacle of a
//! scene. Written by `placement`, read by `walk_align`, `grasp`, `pen_filter` and `export`.
//!
//! The object's points `p` (its `object.glb` frame) are in the scene at
//! `translation + Rz(yaw) · tilt · p`: `tilt` turns the object onto the resting pose it was
//! placed in (identity when it was placed as written), `yaw` turns it about the vertical.

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};

/// The `placement` table: one row, the object's pose in the scene.
pub fn placement_schema() -> TableSchema {
    TableSchema::new(
        "placement",
        "an object placed on a receptacle of a scene",
        vec![
            Field::new("scene", ColumnType::Utf8, "scene id"),
            Field::new("object", ColumnType::Utf8, "object name"),
            Field::new("split", ColumnType::Utf8, "train, val or test"),
            Field::new("receptacle_instance", ColumnType::Int64, "instance id of the support"),
            Field::new("receptacle_label", ColumnType::Utf8, "NYU40 name of the support"),
            Field::new("translation", ColumnType::F32Vec(3), "object origin (its object.glb frame) in the scene")
                .unit("m")
                .frame("prepared scene, z up"),
            Field::new("yaw", ColumnType::Float32, "object rotation about +z, after the tilt").unit("rad"),
            Field::new("surface_height_m", ColumnType::Float32, "support height above the floor").unit("m"),
            Field::new("clearance_m", ColumnType::Float32, "distance to scene geometry other than the support")
                .unit("m"),
            Field::new("edge_margin_m", ColumnType::Float32, "free surface around the footprint").unit("m"),
            Field::new("stand_xy", ColumnType::F32Vec(2), "a free standing spot next to the receptacle")
                .unit("m")
                .frame("prepared scene, z up"),
            Field::new("pose", ColumnType::Int64, "rank of the resting pose in object_poses (-1: placed as written)"),
            Field::new(
                "tilt",
                ColumnType::F32Vec(4),
                "rotation onto the resting pose, before the yaw (quaternion x, y, z, w)",
            ),
            Field::new("center", ColumnType::F32Vec(3), "centre of the object's footprint on the support")
                .unit("m")
                .frame("prepared scene, z up"),
            Field::new(
                "footprint_half_m",
                ColumnType::F32Vec(2),
                "half extents of the footprint rectangle about `center`, along the object's x and y turned by the yaw",
            )
            .unit("m"),
        ],
    )
}

/// One placement, every column of the table.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacementRow {
    pub scene: String,
    pub object: String,
    pub split: String,
    pub receptacle_instance: i64,
    /// NYU40 name of the support (`receptacle_label`).
    pub receptacle: String,
    pub translation: [f32; 3],
    pub yaw: f32,
    pub surface_height_m: f32,
    pub clearance_m: f32,
    pub edge_margin_m: f32,
    pub stand_xy: [f32; 2],
    /// Rank of the resting pose (`object_poses`), −1 when placed as written.
    pub pose: i64,
    /// Rotation onto the resting pose, applied before the yaw (quaternion x, y, z, w).
    pub tilt: [f32; 4],
    /// Centre of the object's footprint on the support, scene frame.
    pub center: [f32; 3],
    /// Half extents of the footprint rectangle about `center` (the tilted object's x and y
    /// extents, turned by the yaw).
    pub footprint_half_m: [f32; 2],
}

/// The identity `tilt`.
pub const NO_TILT: [f32; 4] = [0.0, 0.0, 0.0, 1.0];

/// `points` turned by the quaternion `tilt` (x, y, z, w) about the origin; unchanged for
/// [`NO_TILT`].
pub fn tilt_points(tilt: [f32; 4], points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    if tilt == NO_TILT {
        return points.to_vec();
    }
    let q = glam::DQuat::from_array(tilt.map(f64::from)).normalize();
    points.iter().map(|p| (q * glam::DVec3::from(p.map(f64::from))).as_vec3().to_array()).collect()
}

impl PlacementRow {
    /// The one-row `placement.parquet`.
    pub fn to_parquet(&self) -> anyhow::Result<Vec<u8>> {
        let schema = placement_schema();
        let mut b = TableBuilder::new(&schema);
        b.push(vec![
            Cell::Str(self.scene.clone()),
            Cell::Str(self.object.clone()),
            Cell::Str(self.split.clone()),
            Cell::I64(self.receptacle_instance),
            Cell::Str(self.receptacle.clone()),
            Cell::F32Vec(self.translation.to_vec()),
            Cell::F32(self.yaw),
            Cell::F32(self.surface_height_m),
            Cell::F32(self.clearance_m),
            Cell::F32(self.edge_margin_m),
            Cell::F32Vec(self.stand_xy.to_vec()),
            Cell::I64(self.pose),
            Cell::F32Vec(self.tilt.to_vec()),
            Cell::F32Vec(self.center.to_vec()),
            Cell::F32Vec(self.footprint_half_m.to_vec()),
        ])?;
        Ok(b.to_parquet()?)
    }

    /// Reads a `placement.parquet` (exactly one row).
    pub fn from_parquet(bytes: &[u8]) -> anyhow::Result<PlacementRow> {
        let t = Table::from_parquet(bytes, &placement_schema())?;
        anyhow::ensure!(t.rows() == 1, "a placement table has one row, found {}", t.rows());
        let tr = t.f32_vecs("translation")?;
        let st = t.f32_vecs("stand_xy")?;
        let (tilt, center, half) = (t.f32_vecs("tilt")?, t.f32_vecs("center")?, t.f32_vecs("footprint_half_m")?);
        anyhow::ensure!(tr.len() == 3 && st.len() == 2, "a placement's translation has 3 values and stand_xy 2");
        anyhow::ensure!(
            tilt.len() == 4 && center.len() == 3 && half.len() == 2,
            "a placement's tilt has 4 values, center 3 and footprint_half_m 2"
        );
        Ok(PlacementRow {
            scene: t.strings("scene")?.remove(0),
            object: t.strings("object")?.remove(0),
            split: t.strings("split")?.remove(0),
            receptacle_instance: t.i64s("receptacle_instance")?[0],
            receptacle: t.strings("receptacle_label")?.remove(0),
            translation: [tr[0], tr[1], tr[2]],
            yaw: t.f32s("yaw")?[0],
            surface_height_m: t.f32s("surface_height_m")?[0],
            clearance_m: t.f32s("clearance_m")?[0],
            edge_margin_m: t.f32s("edge_margin_m")?[0],
            stand_xy: [st[0], st[1]],
            pose: t.i64s("pose")?[0],
            tilt: [tilt[0], tilt[1], tilt[2], tilt[3]],
            center: [center[0], center[1], center[2]],
            footprint_half_m: [half[0], half[1]],
        })
    }

    /// Whether the object stands as written (no tilt).
    pub fn untilted(&self) -> bool {
        self.tilt == NO_TILT
    }

    /// The tilt as a rotation.
    pub fn tilt_quat(&self) -> glam::DQuat {
        glam::DQuat::from_array(self.tilt.map(f64::from)).normalize()
    }

    /// The object's points tilted onto its resting pose (`tilt · p`), still about its own
    /// origin; the points unchanged when there is no tilt.
    pub fn tilted(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        tilt_points(self.tilt, points)
    }

    /// The object's whole rotation in the scene, `Rz(yaw) · tilt`.
    pub fn rotation(&self) -> glam::DQuat {
        let yaw = glam::DQuat::from_rotation_z(self.yaw as f64);
        if self.untilted() {
            yaw
        } else {
            yaw * self.tilt_quat()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placement_round_trips() {
        let p = PlacementRow {
            scene: "scene0001_00".into(),
            object: "cup".into(),
            split: "val".into(),
            receptacle_instance: 4,
            receptacle: "table".into(),
            translation: [1.0, -2.5, 0.75],
            yaw: 0.3,
            surface_height_m: 0.75,
            clearance_m: 0.12,
            edge_margin_m: 0.05,
            stand_xy: [1.5, -2.0],
            pose: 1,
            tilt: [0.0, 0.70710677, 0.0, 0.70710677],
            center: [1.0, -2.4, 0.75],
            footprint_half_m: [0.05, 0.1],
        };
        assert_eq!(PlacementRow::from_parquet(&p.to_parquet().unwrap()).unwrap(), p);
        // A quarter turn about y: the object's +x goes to -z, then the yaw turns nothing of it.
        let t = p.tilted(&[[1.0, 0.0, 0.0]])[0];
        assert!((t[0]).abs() < 1e-6 && (t[2] + 1.0).abs() < 1e-6, "{t:?}");
        let untilted = PlacementRow { tilt: NO_TILT, ..p };
        assert_eq!(untilted.tilted(&[[1.0, 2.0, 3.0]]), vec![[1.0, 2.0, 3.0]]);
        assert_eq!(untilted.rotation(), glam::DQuat::from_rotation_z(0.3f32 as f64));
    }
}
