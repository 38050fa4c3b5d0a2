//! The `placement` record (`placement.parquet`): one object placed on a receptacle of a
//! scene. Written by `placement`, read by `walk_align`, `grasp`, `pen_filter` and `export`.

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
            Field::new("translation", ColumnType::F32Vec(3), "object origin (resting frame) in the scene")
                .unit("m")
                .frame("prepared scene, z up"),
            Field::new("yaw", ColumnType::Float32, "object rotation about +z").unit("rad"),
            Field::new("surface_height_m", ColumnType::Float32, "support height above the floor").unit("m"),
            Field::new("clearance_m", ColumnType::Float32, "distance to scene geometry other than the support")
                .unit("m"),
            Field::new("edge_margin_m", ColumnType::Float32, "free surface around the footprint").unit("m"),
            Field::new("stand_xy", ColumnType::F32Vec(2), "a free standing spot next to the receptacle")
                .unit("m")
                .frame("prepared scene, z up"),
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
        ])?;
        Ok(b.to_parquet()?)
    }

    /// Reads a `placement.parquet` (exactly one row).
    pub fn from_parquet(bytes: &[u8]) -> anyhow::Result<PlacementRow> {
        let t = Table::from_parquet(bytes, &placement_schema())?;
        anyhow::ensure!(t.rows() == 1, "a placement table has one row, found {}", t.rows());
        let tr = t.f32_vecs("translation")?;
        let st = t.f32_vecs("stand_xy")?;
        anyhow::ensure!(tr.len() == 3 && st.len() == 2, "a placement's translation has 3 values and stand_xy 2");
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
        })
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
        };
        assert_eq!(PlacementRow::from_parquet(&p.to_parquet().unwrap()).unwrap(), p);
    }
}
