//! The one Parquet writer and reader every sandpile table goes through.
//!
//! Settings (all explicit, none left to library defaults that might change):
//! - zstd level [`ZSTD_LEVEL`] on every column (the parquet-rs default is no compression);
//! - at most [`MAX_ROW_GROUP_ROWS`] rows per row group;
//! - no dictionary encoding (floats do not repeat; plain + zstd is smaller and faster);
//! - the caller's metadata both as Arrow schema metadata (embedded `ARROW:schema`, which pyarrow
//!   shows as `schema.metadata`) and as file-level key-value metadata (which polars'
//!   `read_parquet_metadata` shows), keys sorted.
//!
//! The same input gives the same bytes: no timestamps, no hash-map ordering, a fixed codec.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, ArrowPrimitiveType, AsArray, RecordBatch};
use arrow::datatypes::{DataType, Float64Type, Int32Type, Schema, SchemaRef, UInt32Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use super::atomic::write_atomic_with;
use super::{Result, StoreError};

/// zstd level of every column chunk (zstd's own default).
pub const ZSTD_LEVEL: i32 = 3;

/// Row-group row limit: large enough that a typical state is one row group, small enough that
/// a reader can stream a very large table.
pub const MAX_ROW_GROUP_ROWS: usize = 64 * 1024;

/// Batch size used when reading.
const READ_BATCH_ROWS: usize = 64 * 1024;

/// A table read back: all rows in one batch (columns in file order, or in the expected order
/// for [`read_table_checked`]) and the merged schema and file key-value metadata.
#[derive(Debug, Clone)]
pub struct Table {
    pub batch: RecordBatch,
    pub metadata: BTreeMap<String, String>,
}

/// The writer properties of every sandpile Parquet file, with `metadata` as file-level
/// key-value metadata.
pub fn writer_properties(metadata: &BTreeMap<String, String>) -> WriterProperties {
    let level = ZstdLevel::try_new(ZSTD_LEVEL).expect("ZSTD_LEVEL is a valid zstd level");
    let kv = metadata.iter().map(|(k, v)| KeyValue::new(k.clone(), v.clone())).collect();
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_dictionary_enabled(false)
        .set_max_row_group_row_count(Some(MAX_ROW_GROUP_ROWS))
        .set_max_row_group_bytes(None)
        .set_key_value_metadata(Some(kv))
        .build()
}

/// Atomically writes one batch to `path` (see [`write_batches_atomic`]).
pub fn write_table_atomic(
    path: &Path,
    batch: &RecordBatch,
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    write_batches_atomic(path, &batch.schema(), std::slice::from_ref(batch), metadata)
}

/// Atomically writes `batches` (all with the fields of `schema`) to the Parquet file `path`.
/// `metadata` is merged over the schema's own metadata and stored both as Arrow schema metadata
/// and as file-level key-value metadata.
pub fn write_batches_atomic(
    path: &Path,
    schema: &SchemaRef,
    batches: &[RecordBatch],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    write_atomic_with(path, |file| {
        let mut out = BufWriter::new(file);
        encode_parquet(&mut out, path, schema, batches, metadata)?;
        out.flush().map_err(|e| StoreError::io("writing", path, e))
    })
}

/// Encodes `batches` as a complete Parquet file into `out` (no atomicity: the building block of
/// the atomic writers, and of writers that need the bytes, e.g. to digest them). `path` only
/// names the file in errors.
pub fn encode_parquet<W: Write + Send>(
    out: W,
    path: &Path,
    schema: &SchemaRef,
    batches: &[RecordBatch],
    metadata: &BTreeMap<String, String>,
) -> Result<W> {
    let mut merged: BTreeMap<String, String> =
        schema.metadata().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    merged.extend(metadata.iter().map(|(k, v)| (k.clone(), v.clone())));
    let schema = Arc::new(Schema::new_with_metadata(schema.fields().clone(), merged.clone()));

    let pq = |e| StoreError::parquet(path, e);
    let mut writer =
        ArrowWriter::try_new(out, schema.clone(), Some(writer_properties(&merged))).map_err(pq)?;
    for batch in batches {
        if batch.schema().fields() != schema.fields() {
            return Err(StoreError::inconsistent(
                path,
                format!(
                    "batch fields {:?} differ from the table schema {:?}",
                    batch.schema().fields(),
                    schema.fields()
                ),
            ));
        }
        let batch = RecordBatch::try_new(schema.clone(), batch.columns().to_vec())
            .map_err(|e| StoreError::arrow(path, e))?;
        writer.write(&batch).map_err(pq)?;
    }
    // `into_inner` writes the footer; a dropped writer would leave a file without one.
    writer.into_inner().map_err(pq)
}

/// Reads a whole Parquet file: all row groups concatenated into one batch, plus the metadata
/// (file key-value metadata merged over the Arrow schema metadata, without `ARROW:schema`).
pub fn read_table(path: &Path) -> Result<Table> {
    read_table_from(path, open(path)?)
}

/// Opens a file for reading, naming it on error.
pub(crate) fn open(path: &Path) -> Result<File> {
    File::open(path).map_err(|e| StoreError::io("opening", path, e))
}

/// [`read_table`] on an already opened file (`path` names it in errors). Reading through one
/// handle sees one version of the file even if it is replaced meanwhile.
pub(crate) fn read_table_from(path: &Path, file: File) -> Result<Table> {
    let pq = |e| StoreError::parquet(path, e);
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    let schema = builder.schema().clone();
    let reader = builder.with_batch_size(READ_BATCH_ROWS).build().map_err(pq)?;
    let mut batches = Vec::new();
    for batch in reader {
        batches.push(batch.map_err(|e| StoreError::arrow(path, e))?);
    }
    let batch = arrow::compute::concat_batches(&schema, &batches)
        .map_err(|e| StoreError::arrow(path, e))?;
    let metadata = schema.metadata().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    Ok(Table { batch, metadata })
}

/// Reads a Parquet file and checks it against `expected`: every expected column present with a
/// compatible type and without nulls (see [`validate_schema`]). The returned batch holds the
/// expected columns in the expected order; extra columns are dropped.
pub fn read_table_checked(path: &Path, expected: &Schema) -> Result<Table> {
    read_table_checked_from(path, open(path)?, expected)
}

/// [`read_table_checked`] on an already opened file.
pub(crate) fn read_table_checked_from(path: &Path, file: File, expected: &Schema) -> Result<Table> {
    check_table(path, read_table_from(path, file)?, expected)
}

/// The check of [`read_table_checked`] on a table read from `path`.
pub(crate) fn check_table(path: &Path, table: Table, expected: &Schema) -> Result<Table> {
    let indices = validate_schema(path, &table.batch.schema(), expected)?;
    let batch = table.batch.project(&indices).map_err(|e| StoreError::arrow(path, e))?;
    for (field, column) in expected.fields().iter().zip(batch.columns()) {
        let nulls = null_count_deep(column.as_ref());
        if !field.is_nullable() && nulls > 0 {
            return Err(StoreError::NullValues {
                path: path.to_path_buf(),
                column: field.name().clone(),
                count: nulls,
            });
        }
    }
    Ok(Table { batch, metadata: table.metadata })
}

/// Finds every field of `expected` in `found` by name and checks its type; returns the indices
/// into `found`, in expected order. Types are compared structurally: list item names, item
/// nullability and field metadata may differ (other writers name list items `element`), nulls
/// are checked on the data instead.
pub fn validate_schema(path: &Path, found: &Schema, expected: &Schema) -> Result<Vec<usize>> {
    expected
        .fields()
        .iter()
        .map(|want| {
            let (index, got) = found.column_with_name(want.name()).ok_or_else(|| {
                StoreError::MissingColumn { path: path.to_path_buf(), column: want.name().clone() }
            })?;
            if !same_shape(got.data_type(), want.data_type()) {
                return Err(StoreError::ColumnType {
                    path: path.to_path_buf(),
                    column: want.name().clone(),
                    expected: want.data_type().to_string(),
                    found: got.data_type().to_string(),
                });
            }
            Ok(index)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Columns by name. The batches come from `read_table_checked`, so names and types are known to
// match; the lookups still return errors (naming the file and the column) rather than panic.

/// A column of a batch read from `path`, by name.
pub(crate) fn column<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| StoreError::MissingColumn { path: PathBuf::from(path), column: name.into() })
}

/// Column `name` of `path` is not of the `expected` type.
pub(crate) fn type_error(path: &Path, name: &str, expected: &str, array: &dyn Array) -> StoreError {
    StoreError::ColumnType {
        path: path.into(),
        column: name.into(),
        expected: expected.into(),
        found: array.data_type().to_string(),
    }
}

/// The values of primitive column `name` (nulls read as the buffer holds them).
fn read_primitive<T: ArrowPrimitiveType>(
    path: &Path,
    batch: &RecordBatch,
    name: &str,
) -> Result<Vec<T::Native>> {
    let array = column(path, batch, name)?;
    let values = array
        .as_primitive_opt::<T>()
        .ok_or_else(|| type_error(path, name, &T::DATA_TYPE.to_string(), array.as_ref()))?;
    Ok(values.values().to_vec())
}

/// Float64 column `name`.
pub(crate) fn read_f64(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<f64>> {
    read_primitive::<Float64Type>(path, batch, name)
}

/// Int32 column `name`.
pub(crate) fn read_i32(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<i32>> {
    read_primitive::<Int32Type>(path, batch, name)
}

/// UInt32 column `name`.
pub(crate) fn read_u32(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<u32>> {
    read_primitive::<UInt32Type>(path, batch, name)
}

/// Utf8 column `name`, nulls as `None`.
pub(crate) fn read_opt_strings(
    path: &Path,
    batch: &RecordBatch,
    name: &str,
) -> Result<Vec<Option<String>>> {
    let array = column(path, batch, name)?;
    let values = array
        .as_string_opt::<i32>()
        .ok_or_else(|| type_error(path, name, "Utf8", array.as_ref()))?;
    Ok(values.iter().map(|s| s.map(str::to_owned)).collect())
}

/// Utf8 column `name`, nulls as empty strings.
pub(crate) fn read_strings(path: &Path, batch: &RecordBatch, name: &str) -> Result<Vec<String>> {
    let values = read_opt_strings(path, batch, name)?;
    Ok(values.into_iter().map(Option::unwrap_or_default).collect())
}

/// Structural type equality, ignoring names, nullability and metadata of nested fields.
fn same_shape(a: &DataType, b: &DataType) -> bool {
    match (a, b) {
        (DataType::List(x), DataType::List(y)) => same_shape(x.data_type(), y.data_type()),
        _ => a == b,
    }
}

/// Nulls in a column, including the values of list columns.
fn null_count_deep(array: &dyn Array) -> usize {
    let own = array.null_count();
    match array.data_type() {
        DataType::List(_) => own + null_count_deep(array.as_list::<i32>().values().as_ref()),
        _ => own,
    }
}
