//! Batches of the analysis tables `boxes.parquet` and `strain.parquet` (columns of issue 5),
//! written through the store's one Parquet writer; their schemas are in
//! [`crate::store::schema`]. Flagged strain rows hold NaN (a value, not a null).

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array};

use crate::analysis::{BoxTable, StrainTable};
pub use crate::store::schema::{boxes_schema, strain_schema, ANALYSIS_SCHEMA_VERSION};

fn f64s(v: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

fn i32s(v: &[i32]) -> ArrayRef {
    Arc::new(Int32Array::from(v.to_vec()))
}

fn strings<S: AsRef<str>>(v: impl IntoIterator<Item = S>) -> ArrayRef {
    Arc::new(StringArray::from_iter_values(v))
}

/// `boxes.parquet` rows.
pub fn boxes_batch(t: &BoxTable) -> arrow::error::Result<RecordBatch> {
    let columns = vec![
        strings(&t.state),
        i32s(&t.ix),
        i32s(&t.iy),
        f64s(&t.x0),
        f64s(&t.y0),
        f64s(&t.x1),
        f64s(&t.y1),
        f64s(&t.xc),
        f64s(&t.yc),
        Arc::new(UInt32Array::from(t.n_particles.clone())) as ArrayRef,
        f64s(&t.solid_fraction),
        f64s(&t.sxx),
        f64s(&t.sxy),
        f64s(&t.syx),
        f64s(&t.syy),
    ];
    RecordBatch::try_new(boxes_schema(), columns)
}

/// `strain.parquet` rows.
pub fn strain_batch(t: &StrainTable) -> arrow::error::Result<RecordBatch> {
    let columns = vec![
        strings(&t.from_state),
        strings(&t.to_state),
        strings(t.method.iter().map(|m| m.as_str())),
        i32s(&t.ix),
        i32s(&t.iy),
        f64s(&t.x0),
        f64s(&t.y0),
        f64s(&t.x1),
        f64s(&t.y1),
        f64s(&t.xc),
        f64s(&t.yc),
        Arc::new(UInt32Array::from(t.n_used.clone())) as ArrayRef,
        f64s(&t.dux_dx),
        f64s(&t.dux_dy),
        f64s(&t.duy_dx),
        f64s(&t.duy_dy),
        f64s(&t.uxx),
        f64s(&t.uyy),
        f64s(&t.uxy),
        f64s(&t.rotation),
        strings(t.flag.iter().map(|f| f.as_str())),
        f64s(&t.x_at),
        f64s(&t.y_at),
    ];
    RecordBatch::try_new(strain_schema(), columns)
}
