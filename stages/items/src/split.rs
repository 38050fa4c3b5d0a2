//! The `split` record (`split.parquet`): which of train, val and test each scene and object
//! belongs to. Written by `split`, read by `placement` (pairs within one split only).

use std::collections::BTreeMap;

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};

pub const SPLITS: [&str; 3] = ["train", "val", "test"];

/// The `split` table: one row per scene or object.
pub fn split_schema() -> TableSchema {
    TableSchema::new(
        "split",
        "assignment of scenes and objects to train/val/test (disjoint)",
        vec![
            Field::new("kind", ColumnType::Utf8, "`scene` or `object`"),
            Field::new("id", ColumnType::Utf8, "scene id or object name"),
            Field::new("split", ColumnType::Utf8, "train, val or test"),
        ],
    )
}

/// The assignment: (kind, id) → split, kind being `scene` or `object`.
pub type Assignment = BTreeMap<(String, String), String>;

/// A `split.parquet` of the assignment, rows in (kind, id) order.
pub fn write_split(assignment: &Assignment) -> anyhow::Result<Vec<u8>> {
    let schema = split_schema();
    let mut b = TableBuilder::new(&schema);
    for ((kind, id), split) in assignment {
        b.push(vec![Cell::Str(kind.clone()), Cell::Str(id.clone()), Cell::Str(split.clone())])?;
    }
    Ok(b.to_parquet()?)
}

/// Reads a `split.parquet`.
pub fn read_split(bytes: &[u8]) -> anyhow::Result<Assignment> {
    let t = Table::from_parquet(bytes, &split_schema())?;
    let (k, i, s) = (t.strings("kind")?, t.strings("id")?, t.strings("split")?);
    Ok(k.into_iter().zip(i).zip(s).collect())
}
