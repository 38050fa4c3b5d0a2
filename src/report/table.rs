//! Parquet tables read by column name and arrow type, whatever schema wrote them: the report
//! reads run directories of other code versions too (`mogras diff`), so it does not check
//! the columns against today's schemas.

use std::path::Path;

use anyhow::{Context, Result};
use arrow_array::{Array, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, StringArray};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

/// One column, nulls kept.
#[derive(Clone, Debug)]
pub enum Column {
    Str(Vec<Option<String>>),
    F64(Vec<Option<f64>>),
    I64(Vec<Option<i64>>),
    Bool(Vec<Option<bool>>),
    /// A fixed-size list of float32: row-major values and the width.
    F32Vec(Vec<f32>, usize),
    /// A column of a type the report does not show.
    Other(usize),
}

impl Column {
    pub fn len(&self) -> usize {
        match self {
            Column::Str(v) => v.len(),
            Column::F64(v) => v.len(),
            Column::I64(v) => v.len(),
            Column::Bool(v) => v.len(),
            Column::F32Vec(v, w) => v.len().checked_div(*w).unwrap_or(0),
            Column::Other(n) => *n,
        }
    }

    /// The value of row `i` as a number (booleans as 0/1), if it is one.
    pub fn num(&self, i: usize) -> Option<f64> {
        match self {
            Column::F64(v) => v[i].filter(|x| x.is_finite()),
            Column::I64(v) => v[i].map(|x| x as f64),
            Column::Bool(v) => v[i].map(|b| if b { 1.0 } else { 0.0 }),
            _ => None,
        }
    }

    pub fn is_numeric(&self) -> bool {
        matches!(self, Column::F64(_) | Column::I64(_) | Column::Bool(_))
    }

    /// The value of row `i` as JSON (null for nulls and non-finite numbers).
    pub fn json(&self, i: usize) -> serde_json::Value {
        use serde_json::Value;
        match self {
            Column::Str(v) => v[i].clone().map(Value::String).unwrap_or(Value::Null),
            Column::F64(v) => v[i].and_then(serde_json::Number::from_f64).map(Value::Number).unwrap_or(Value::Null),
            Column::I64(v) => v[i].map(Value::from).unwrap_or(Value::Null),
            Column::Bool(v) => v[i].map(Value::Bool).unwrap_or(Value::Null),
            Column::F32Vec(v, w) => Value::from(v[i * w..(i + 1) * w].iter().map(|&x| x as f64).collect::<Vec<_>>()),
            Column::Other(_) => Value::Null,
        }
    }
}

/// A table: its columns in file order.
#[derive(Clone, Debug, Default)]
pub struct Columns {
    pub names: Vec<String>,
    pub columns: Vec<Column>,
    pub rows: usize,
}

impl Columns {
    pub fn get(&self, name: &str) -> Option<&Column> {
        self.names.iter().position(|n| n == name).map(|i| &self.columns[i])
    }

    /// A text column's values (empty strings for nulls).
    pub fn strings(&self, name: &str) -> Result<Vec<String>> {
        match self.get(name) {
            Some(Column::Str(v)) => Ok(v.iter().map(|s| s.clone().unwrap_or_default()).collect()),
            Some(_) => anyhow::bail!("column `{name}` is not text"),
            None => anyhow::bail!("no column `{name}`"),
        }
    }

    /// A fixed-size float32 list column: values and width.
    pub fn f32_vecs(&self, name: &str) -> Result<(&[f32], usize)> {
        match self.get(name) {
            Some(Column::F32Vec(v, w)) => Ok((v, *w)),
            Some(_) => anyhow::bail!("column `{name}` is not a list of float32"),
            None => anyhow::bail!("no column `{name}`"),
        }
    }

    pub fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        let c = self.get(name).ok_or_else(|| anyhow::anyhow!("no column `{name}`"))?;
        match c {
            Column::F64(_) | Column::I64(_) => Ok((0..c.len()).map(|i| c.num(i).unwrap_or(f64::NAN)).collect()),
            Column::F32Vec(v, 1) => Ok(v.iter().map(|&x| x as f64).collect()),
            _ => anyhow::bail!("column `{name}` is not numeric"),
        }
    }

    pub fn f32s(&self, name: &str) -> Result<Vec<f32>> {
        Ok(self.f64s(name)?.into_iter().map(|x| x as f32).collect())
    }
}

/// Reads Parquet bytes; `what` names the table in errors.
pub fn read_parquet(bytes: &[u8], what: &str) -> Result<Columns> {
    let data = bytes::Bytes::copy_from_slice(bytes);
    let reader = ParquetRecordBatchReaderBuilder::try_new(data)
        .and_then(|b| b.build())
        .with_context(|| format!("{what}: not a readable Parquet table"))?;
    let mut out = Columns::default();
    for (bi, batch) in reader.enumerate() {
        let batch = batch.with_context(|| format!("{what}: reading a row batch"))?;
        if bi == 0 {
            out.names = batch.schema().fields().iter().map(|f| f.name().clone()).collect();
            out.columns = batch.columns().iter().map(|c| empty_like(c.as_ref())).collect();
        }
        for (col, arr) in out.columns.iter_mut().zip(batch.columns()) {
            append(col, arr.as_ref());
        }
        out.rows += batch.num_rows();
    }
    Ok(out)
}

/// Reads a Parquet file, naming it in errors.
pub fn read_parquet_file(path: &Path) -> Result<Columns> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    read_parquet(&bytes, &path.display().to_string())
}

fn empty_like(a: &dyn Array) -> Column {
    let any = a.as_any();
    if any.is::<StringArray>() {
        Column::Str(Vec::new())
    } else if any.is::<Float64Array>() || any.is::<Float32Array>() {
        Column::F64(Vec::new())
    } else if any.is::<Int64Array>() {
        Column::I64(Vec::new())
    } else if any.is::<BooleanArray>() {
        Column::Bool(Vec::new())
    } else if let Some(l) = any.downcast_ref::<FixedSizeListArray>() {
        if l.values().as_any().is::<Float32Array>() {
            Column::F32Vec(Vec::new(), l.value_length() as usize)
        } else {
            Column::Other(0)
        }
    } else {
        Column::Other(0)
    }
}

fn append(col: &mut Column, a: &dyn Array) {
    let any = a.as_any();
    let n = a.len();
    match col {
        Column::Str(v) => {
            if let Some(s) = any.downcast_ref::<StringArray>() {
                v.extend((0..n).map(|i| (!s.is_null(i)).then(|| s.value(i).to_string())));
            }
        }
        Column::F64(v) => {
            if let Some(s) = any.downcast_ref::<Float64Array>() {
                v.extend((0..n).map(|i| (!s.is_null(i)).then(|| s.value(i))));
            } else if let Some(s) = any.downcast_ref::<Float32Array>() {
                v.extend((0..n).map(|i| (!s.is_null(i)).then(|| s.value(i) as f64)));
            }
        }
        Column::I64(v) => {
            if let Some(s) = any.downcast_ref::<Int64Array>() {
                v.extend((0..n).map(|i| (!s.is_null(i)).then(|| s.value(i))));
            }
        }
        Column::Bool(v) => {
            if let Some(s) = any.downcast_ref::<BooleanArray>() {
                v.extend((0..n).map(|i| (!s.is_null(i)).then(|| s.value(i))));
            }
        }
        Column::F32Vec(v, w) => {
            if let Some(l) = any.downcast_ref::<FixedSizeListArray>() {
                if let Some(vals) = l.values().as_any().downcast_ref::<Float32Array>() {
                    let start = if n > 0 { l.value_offset_at(0) } else { 0 };
                    v.extend_from_slice(&vals.values()[start..start + n * *w]);
                }
            }
        }
        Column::Other(k) => *k += n,
    }
}
