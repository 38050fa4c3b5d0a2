//! A small typed layer over arrow/parquet.
//!
//! Every table the project writes has its schema defined once in code as a [`TableSchema`]
//! (fields, types, units, coordinate frames) and published as `schemas/<table>.json`.
//! Writing is deterministic: no timestamps or host names, a fixed row-group size, fixed
//! compression, and the rows in the order the caller gives (callers sort by item key).

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::builder::{
    BooleanBuilder, FixedSizeListBuilder, Float32Builder, Float64Builder, Int64Builder, StringBuilder,
};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, RecordBatch, StringArray,
};
use arrow_schema::{DataType, Field as ArrowField, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterVersion};
use serde::{Deserialize, Serialize};

/// Rows per row group: fixed so that the same rows always give the same bytes.
pub const ROW_GROUP_SIZE: usize = 65_536;

/// Column types used by the project's tables.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColumnType {
    Utf8,
    Bool,
    Int64,
    Float32,
    Float64,
    /// A fixed-length vector of f32 per row (e.g. `body_pose`, 63 values).
    #[serde(rename = "float32_vec")]
    F32Vec(usize),
}

impl ColumnType {
    fn arrow(&self) -> DataType {
        match self {
            ColumnType::Utf8 => DataType::Utf8,
            ColumnType::Bool => DataType::Boolean,
            ColumnType::Int64 => DataType::Int64,
            ColumnType::Float32 => DataType::Float32,
            ColumnType::Float64 => DataType::Float64,
            ColumnType::F32Vec(n) => {
                DataType::FixedSizeList(Arc::new(ArrowField::new("item", DataType::Float32, false)), *n as i32)
            }
        }
    }
}

/// One column: its name, type and meaning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Field {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: ColumnType,
    #[serde(default)]
    pub nullable: bool,
    /// Physical unit (`m`, `ms`, `%`, `rad`, ...); empty when unitless.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub unit: String,
    /// Coordinate frame for geometric quantities (e.g. `scene, z up`); empty otherwise.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub frame: String,
    pub description: String,
}

impl Field {
    pub fn new(name: &str, ty: ColumnType, description: &str) -> Self {
        Field {
            name: name.to_string(),
            ty,
            nullable: false,
            unit: String::new(),
            frame: String::new(),
            description: description.to_string(),
        }
    }
    pub fn nullable(mut self) -> Self {
        self.nullable = true;
        self
    }
    pub fn unit(mut self, unit: &str) -> Self {
        self.unit = unit.to_string();
        self
    }
    pub fn frame(mut self, frame: &str) -> Self {
        self.frame = frame.to_string();
        self
    }
}

/// A table's schema: defined once in code, published as `schemas/<name>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableSchema {
    pub name: String,
    pub description: String,
    pub fields: Vec<Field>,
}

impl TableSchema {
    pub fn new(name: &str, description: &str, fields: Vec<Field>) -> Self {
        TableSchema { name: name.to_string(), description: description.to_string(), fields }
    }

    pub fn arrow_schema(&self) -> Arc<Schema> {
        Arc::new(Schema::new(
            self.fields.iter().map(|f| ArrowField::new(&f.name, f.ty.arrow(), f.nullable)).collect::<Vec<_>>(),
        ))
    }

    /// The schema as the JSON document published under `schemas/`.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string_pretty(self).expect("schema serialises");
        s.push('\n');
        s
    }

    pub fn field_index(&self, name: &str) -> Option<usize> {
        self.fields.iter().position(|f| f.name == name)
    }
}

/// One cell value, for row-wise building.
#[derive(Clone, Debug, PartialEq)]
pub enum Cell {
    Null,
    Str(String),
    Bool(bool),
    I64(i64),
    F32(f32),
    F64(f64),
    F32Vec(Vec<f32>),
}

impl From<&str> for Cell {
    fn from(v: &str) -> Self {
        Cell::Str(v.to_string())
    }
}
impl From<String> for Cell {
    fn from(v: String) -> Self {
        Cell::Str(v)
    }
}
impl From<bool> for Cell {
    fn from(v: bool) -> Self {
        Cell::Bool(v)
    }
}
impl From<i64> for Cell {
    fn from(v: i64) -> Self {
        Cell::I64(v)
    }
}
impl From<f64> for Cell {
    fn from(v: f64) -> Self {
        Cell::F64(v)
    }
}
impl From<f32> for Cell {
    fn from(v: f32) -> Self {
        Cell::F32(v)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("table `{table}`: row {row} has {found} cells, the schema has {expected} columns")]
    RowWidth { table: String, row: usize, expected: usize, found: usize },
    #[error("table `{table}`: column `{column}` (row {row}) expects {expected:?}, got {found}")]
    CellType { table: String, column: String, row: usize, expected: ColumnType, found: String },
    #[error("table `{table}`: column `{column}` is not nullable but row {row} is null")]
    Null { table: String, column: String, row: usize },
    #[error("table `{table}`: {message}")]
    Schema { table: String, message: String },
    #[error("table `{table}`: parquet: {source}")]
    Parquet { table: String, source: parquet::errors::ParquetError },
    #[error("table `{table}`: arrow: {source}")]
    Arrow { table: String, source: arrow_schema::ArrowError },
}

enum ColumnBuilder {
    Utf8(StringBuilder),
    Bool(BooleanBuilder),
    Int64(Int64Builder),
    Float32(Float32Builder),
    Float64(Float64Builder),
    F32Vec(FixedSizeListBuilder<Float32Builder>, usize),
}

/// Builds one table row by row, checking each cell against the schema.
pub struct TableBuilder<'s> {
    schema: &'s TableSchema,
    columns: Vec<ColumnBuilder>,
    rows: usize,
}

impl<'s> TableBuilder<'s> {
    pub fn new(schema: &'s TableSchema) -> Self {
        let columns =
            schema
                .fields
                .iter()
                .map(|f| match f.ty {
                    ColumnType::Utf8 => ColumnBuilder::Utf8(StringBuilder::new()),
                    ColumnType::Bool => ColumnBuilder::Bool(BooleanBuilder::new()),
                    ColumnType::Int64 => ColumnBuilder::Int64(Int64Builder::new()),
                    ColumnType::Float32 => ColumnBuilder::Float32(Float32Builder::new()),
                    ColumnType::Float64 => ColumnBuilder::Float64(Float64Builder::new()),
                    ColumnType::F32Vec(n) => ColumnBuilder::F32Vec(
                        FixedSizeListBuilder::new(Float32Builder::new(), n as i32)
                            .with_field(Arc::new(ArrowField::new("item", DataType::Float32, false))),
                        n,
                    ),
                })
                .collect();
        TableBuilder { schema, columns, rows: 0 }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Appends one row; the cells follow the schema's field order.
    pub fn push(&mut self, cells: Vec<Cell>) -> Result<(), TableError> {
        let table = &self.schema.name;
        if cells.len() != self.columns.len() {
            return Err(TableError::RowWidth {
                table: table.clone(),
                row: self.rows,
                expected: self.columns.len(),
                found: cells.len(),
            });
        }
        for (i, cell) in cells.into_iter().enumerate() {
            let field = &self.schema.fields[i];
            let mismatch = |found: &str| TableError::CellType {
                table: table.clone(),
                column: field.name.clone(),
                row: self.rows,
                expected: field.ty,
                found: found.to_string(),
            };
            if cell == Cell::Null && !field.nullable {
                return Err(TableError::Null { table: table.clone(), column: field.name.clone(), row: self.rows });
            }
            match (&mut self.columns[i], cell) {
                (ColumnBuilder::Utf8(b), Cell::Str(v)) => b.append_value(v),
                (ColumnBuilder::Utf8(b), Cell::Null) => b.append_null(),
                (ColumnBuilder::Bool(b), Cell::Bool(v)) => b.append_value(v),
                (ColumnBuilder::Bool(b), Cell::Null) => b.append_null(),
                (ColumnBuilder::Int64(b), Cell::I64(v)) => b.append_value(v),
                (ColumnBuilder::Int64(b), Cell::Null) => b.append_null(),
                (ColumnBuilder::Float32(b), Cell::F32(v)) => b.append_value(v),
                (ColumnBuilder::Float32(b), Cell::Null) => b.append_null(),
                (ColumnBuilder::Float64(b), Cell::F64(v)) => b.append_value(v),
                (ColumnBuilder::Float64(b), Cell::Null) => b.append_null(),
                (ColumnBuilder::F32Vec(b, n), Cell::F32Vec(v)) => {
                    if v.len() != *n {
                        return Err(mismatch(&format!("a vector of {} values", v.len())));
                    }
                    b.values().append_slice(&v);
                    b.append(true);
                }
                (ColumnBuilder::F32Vec(b, n), Cell::Null) => {
                    for _ in 0..*n {
                        b.values().append_value(0.0);
                    }
                    b.append(false);
                }
                (_, other) => return Err(mismatch(&format!("{other:?}"))),
            }
        }
        self.rows += 1;
        Ok(())
    }

    pub fn finish(mut self) -> Result<RecordBatch, TableError> {
        let arrays: Vec<ArrayRef> = self
            .columns
            .iter_mut()
            .map(|c| -> ArrayRef {
                match c {
                    ColumnBuilder::Utf8(b) => Arc::new(b.finish()),
                    ColumnBuilder::Bool(b) => Arc::new(b.finish()),
                    ColumnBuilder::Int64(b) => Arc::new(b.finish()),
                    ColumnBuilder::Float32(b) => Arc::new(b.finish()),
                    ColumnBuilder::Float64(b) => Arc::new(b.finish()),
                    ColumnBuilder::F32Vec(b, _) => Arc::new(b.finish()),
                }
            })
            .collect();
        RecordBatch::try_new(self.schema.arrow_schema(), arrays)
            .map_err(|source| TableError::Arrow { table: self.schema.name.clone(), source })
    }

    /// Finishes the table and encodes it as Parquet bytes.
    pub fn to_parquet(self) -> Result<Vec<u8>, TableError> {
        let schema = self.schema;
        let batch = self.finish()?;
        write_parquet(schema, &batch)
    }
}

/// Writer settings shared by every table: fixed, so equal rows give equal bytes.
fn writer_properties() -> WriterProperties {
    WriterProperties::builder()
        .set_writer_version(WriterVersion::PARQUET_1_0)
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(ROW_GROUP_SIZE))
        .set_statistics_enabled(EnabledStatistics::Chunk)
        .set_created_by("mogras".to_string())
        .build()
}

/// Encodes a record batch of `schema` as Parquet bytes.
pub fn write_parquet(schema: &TableSchema, batch: &RecordBatch) -> Result<Vec<u8>, TableError> {
    let table = schema.name.clone();
    let mut out = Vec::new();
    let mut writer = ArrowWriter::try_new(&mut out, schema.arrow_schema(), Some(writer_properties()))
        .map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    writer.write(batch).map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    writer.close().map_err(|source| TableError::Parquet { table, source })?;
    Ok(out)
}

/// Re-encodes Parquet bytes without the columns named in `drop` (same writer settings), so
/// that two tables can be compared byte for byte apart from measured columns such as the
/// audit tables' `wall_ms`. `label` names the table in errors.
pub fn parquet_without_columns(bytes: &[u8], drop: &[&str], label: &str) -> Result<Vec<u8>, TableError> {
    let table = label.to_string();
    let reader = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::copy_from_slice(bytes))
        .map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    let keep: Vec<usize> = reader
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| !drop.contains(&f.name().as_str()))
        .map(|(i, _)| i)
        .collect();
    let schema =
        Arc::new(reader.schema().project(&keep).map_err(|source| TableError::Arrow { table: table.clone(), source })?);
    let reader = reader.build().map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    let mut out = Vec::new();
    let mut writer = ArrowWriter::try_new(&mut out, schema, Some(writer_properties()))
        .map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    for batch in reader {
        let batch = batch.map_err(|source| TableError::Arrow { table: table.clone(), source })?;
        let batch = batch.project(&keep).map_err(|source| TableError::Arrow { table: table.clone(), source })?;
        writer.write(&batch).map_err(|source| TableError::Parquet { table: table.clone(), source })?;
    }
    writer.close().map_err(|source| TableError::Parquet { table, source })?;
    Ok(out)
}

/// A table read back from Parquet bytes, checked against its schema.
pub struct Table {
    pub schema: TableSchema,
    batch: RecordBatch,
}

impl Table {
    /// Reads Parquet bytes and checks that the columns match `schema` (names and types).
    pub fn from_parquet(bytes: &[u8], schema: &TableSchema) -> Result<Table, TableError> {
        let table = schema.name.clone();
        let data = bytes::Bytes::copy_from_slice(bytes);
        let reader = ParquetRecordBatchReaderBuilder::try_new(data)
            .map_err(|source| TableError::Parquet { table: table.clone(), source })?
            .build()
            .map_err(|source| TableError::Parquet { table: table.clone(), source })?;
        let mut batches = Vec::new();
        for b in reader {
            batches.push(b.map_err(|source| TableError::Arrow { table: table.clone(), source })?);
        }
        let arrow_schema = schema.arrow_schema();
        let batch = if batches.is_empty() {
            RecordBatch::new_empty(arrow_schema.clone())
        } else {
            arrow_select_concat(&arrow_schema, &batches)
                .map_err(|message| TableError::Schema { table: table.clone(), message })?
        };
        let found: Vec<(String, DataType)> =
            batch.schema().fields().iter().map(|f| (f.name().clone(), f.data_type().clone())).collect();
        let expected: Vec<(String, DataType)> =
            arrow_schema.fields().iter().map(|f| (f.name().clone(), f.data_type().clone())).collect();
        if found != expected {
            return Err(TableError::Schema {
                table,
                message: format!(
                    "columns do not match the schema: expected {:?}, found {:?}",
                    expected.iter().map(|(n, _)| n).collect::<Vec<_>>(),
                    found.iter().map(|(n, _)| n).collect::<Vec<_>>()
                ),
            });
        }
        Ok(Table { schema: schema.clone(), batch })
    }

    pub fn rows(&self) -> usize {
        self.batch.num_rows()
    }

    fn column<T: 'static>(&self, name: &str) -> Result<&T, TableError> {
        let idx = self.schema.field_index(name).ok_or_else(|| TableError::Schema {
            table: self.schema.name.clone(),
            message: format!("no column `{name}`"),
        })?;
        self.batch.column(idx).as_any().downcast_ref::<T>().ok_or_else(|| TableError::Schema {
            table: self.schema.name.clone(),
            message: format!("column `{name}` has another type"),
        })
    }

    pub fn strings(&self, name: &str) -> Result<Vec<String>, TableError> {
        let c: &StringArray = self.column(name)?;
        Ok((0..c.len()).map(|i| c.value(i).to_string()).collect())
    }
    pub fn i64s(&self, name: &str) -> Result<Vec<i64>, TableError> {
        let c: &Int64Array = self.column(name)?;
        Ok(c.values().to_vec())
    }
    pub fn f64s(&self, name: &str) -> Result<Vec<f64>, TableError> {
        let c: &Float64Array = self.column(name)?;
        Ok(c.values().to_vec())
    }
    pub fn f32s(&self, name: &str) -> Result<Vec<f32>, TableError> {
        let c: &Float32Array = self.column(name)?;
        Ok(c.values().to_vec())
    }
    pub fn bools(&self, name: &str) -> Result<Vec<bool>, TableError> {
        let c: &BooleanArray = self.column(name)?;
        Ok((0..c.len()).map(|i| c.value(i)).collect())
    }
    /// A fixed-size vector column as one row-major flat vector (rows × n).
    pub fn f32_vecs(&self, name: &str) -> Result<Vec<f32>, TableError> {
        let c: &FixedSizeListArray = self.column(name)?;
        let values = c.values().as_any().downcast_ref::<Float32Array>().ok_or_else(|| TableError::Schema {
            table: self.schema.name.clone(),
            message: format!("column `{name}` is not a list of float32"),
        })?;
        Ok(values.values().to_vec())
    }
}

fn arrow_select_concat(schema: &Arc<Schema>, batches: &[RecordBatch]) -> Result<RecordBatch, String> {
    if batches.len() == 1 {
        return Ok(batches[0].clone());
    }
    // Concatenate column by column; tables here fit in memory.
    let mut columns = Vec::new();
    for i in 0..schema.fields().len() {
        let arrays: Vec<&dyn Array> = batches.iter().map(|b| b.column(i).as_ref()).collect();
        columns.push(arrow_select::concat::concat(&arrays).map_err(|e| e.to_string())?);
    }
    RecordBatch::try_new(batches[0].schema(), columns).map_err(|e| e.to_string())
}

/// Every schema a component publishes, by table name (for `schemas/`).
pub type SchemaSet = BTreeMap<String, TableSchema>;

#[cfg(test)]
mod tests {
    use super::*;

    fn schema() -> TableSchema {
        TableSchema::new(
            "example",
            "a test table",
            vec![
                Field::new("item", ColumnType::Utf8, "item key"),
                Field::new("n", ColumnType::Int64, "count"),
                Field::new("x", ColumnType::Float64, "a length").unit("m").nullable(),
                Field::new("ok", ColumnType::Bool, "flag"),
                Field::new("pose", ColumnType::F32Vec(3), "axis-angle").unit("rad"),
            ],
        )
    }

    #[test]
    fn round_trip_and_determinism() {
        let s = schema();
        let build = || {
            let mut b = TableBuilder::new(&s);
            for i in 0..1000i64 {
                b.push(vec![
                    format!("k{i:04}").into(),
                    i.into(),
                    if i % 7 == 0 { Cell::Null } else { (i as f64 * 0.5).into() },
                    (i % 2 == 0).into(),
                    Cell::F32Vec(vec![i as f32, 1.0, 2.0]),
                ])
                .unwrap();
            }
            b.to_parquet().unwrap()
        };
        let a = build();
        let b = build();
        assert_eq!(a, b, "same rows must give the same bytes");
        let t = Table::from_parquet(&a, &s).unwrap();
        assert_eq!(t.rows(), 1000);
        assert_eq!(t.strings("item").unwrap()[5], "k0005");
        assert_eq!(t.i64s("n").unwrap()[999], 999);
        assert_eq!(t.f32_vecs("pose").unwrap()[3], 1.0);
        assert!(t.bools("ok").unwrap()[0]);
        assert_eq!(t.f64s("x").unwrap()[3], 1.5);
    }

    #[test]
    fn cell_type_errors_name_the_column() {
        let s = schema();
        let mut b = TableBuilder::new(&s);
        let e =
            b.push(vec!["a".into(), 1.5f64.into(), Cell::Null, true.into(), Cell::F32Vec(vec![0.0; 3])]).unwrap_err();
        assert!(e.to_string().contains("column `n`"), "{e}");
        let e = b.push(vec!["a".into()]).unwrap_err();
        assert!(e.to_string().contains("1 cells"), "{e}");
        let e = b.push(vec![Cell::Null, 1i64.into(), Cell::Null, true.into(), Cell::F32Vec(vec![0.0; 3])]).unwrap_err();
        assert!(e.to_string().contains("not nullable"), "{e}");
    }

    #[test]
    fn schema_mismatch_on_read_is_an_error() {
        let s = schema();
        let mut b = TableBuilder::new(&s);
        b.push(vec!["a".into(), 1i64.into(), Cell::Null, true.into(), Cell::F32Vec(vec![0.0; 3])]).unwrap();
        let bytes = b.to_parquet().unwrap();
        let other = TableSchema::new("other", "", vec![Field::new("item", ColumnType::Utf8, "")]);
        assert!(Table::from_parquet(&bytes, &other).is_err());
        assert!(Table::from_parquet(b"not parquet", &s).is_err());
    }
}
