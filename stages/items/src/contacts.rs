//! The `grasp_contacts` record (`contacts.parquet`): the hand vertices a grasp intends to touch
//! the object with. Written by `grasp`, read by `pen_filter` as the reference of its
//! object-contact metrics.

use pipeline::table::{Cell, ColumnType, Field, Table, TableBuilder, TableSchema};

/// The `grasp_contacts` table.
pub fn contacts_schema() -> TableSchema {
    TableSchema::new(
        "grasp_contacts",
        "the grasp candidate's intended hand-object contacts: body-model vertex indices within 5 mm of the object's surface at the candidate",
        vec![Field::new("vertex", ColumnType::Int64, "SMPL-X vertex index"), Field::new("hand", ColumnType::Utf8, "left or right")],
    )
}

/// A `contacts.parquet` of `hand`'s intended contact vertices.
pub fn write_contacts(hand: &str, vertices: &[u32]) -> anyhow::Result<Vec<u8>> {
    let schema = contacts_schema();
    let mut b = TableBuilder::new(&schema);
    for &v in vertices {
        b.push(vec![Cell::I64(v as i64), Cell::Str(hand.to_string())])?;
    }
    Ok(b.to_parquet()?)
}

/// Intended contact vertices from a `contacts.parquet`.
pub fn read_contacts(bytes: &[u8]) -> anyhow::Result<Vec<u32>> {
    let t = Table::from_parquet(bytes, &contacts_schema())?;
    t.i64s("vertex")?
        .into_iter()
        .map(|v| u32::try_from(v).map_err(|_| anyhow::anyhow!("contact vertex {v} out of range")))
        .collect()
}

/// The hand (`left` or `right`) a `contacts.parquet` is for; `None` when it has no rows.
pub fn read_contact_hand(bytes: &[u8]) -> anyhow::Result<Option<String>> {
    let t = Table::from_parquet(bytes, &contacts_schema())?;
    Ok(t.strings("hand")?.into_iter().next())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contacts_round_trip() {
        let bytes = write_contacts("right", &[3, 7, 10474]).unwrap();
        assert_eq!(read_contacts(&bytes).unwrap(), vec![3, 7, 10474]);
        assert_eq!(read_contact_hand(&bytes).unwrap().as_deref(), Some("right"));
    }
}
