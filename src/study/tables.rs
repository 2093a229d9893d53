//! Arrow schemas and batches of the analysis tables `boxes.parquet` and `strain.parquet`
//! (columns of issue 5), written through the store's one Parquet writer.
//!
//! Every column is non-nullable and carries `unit` and `description` field metadata like the
//! state tables. Flagged strain rows hold NaN (a value, not a null).

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Schema, SchemaRef};

use crate::analysis::{BoxTable, StrainTable};
use crate::store::schema::field;

/// Schema version of the analysis tables (written as `sandpile.schema_version` beside the
/// state tables' own).
pub const ANALYSIS_SCHEMA_VERSION: u32 = 1;

const BOX_BOUNDS: [(&str, &str); 6] = [
    ("x0", "Left edge of the box (inclusive)."),
    ("y0", "Bottom edge of the box (inclusive)."),
    ("x1", "Right edge of the box (exclusive)."),
    ("y1", "Top edge of the box (exclusive)."),
    ("xc", "Box centre, x."),
    ("yc", "Box centre, y."),
];

fn index_fields() -> Vec<arrow::datatypes::Field> {
    let mut fields = vec![
        field("ix", DataType::Int32, "1", "Box column; 0 is centred on the pile axis x = 0."),
        field("iy", DataType::Int32, "1", "Box row; 0 sits on the floor top."),
    ];
    fields.extend(BOX_BOUNDS.iter().map(|(n, d)| field(n, DataType::Float64, "m", d)));
    fields
}

/// Schema of `boxes.parquet`: rows by (state, iy, ix).
pub fn boxes_schema() -> SchemaRef {
    let mut fields = vec![field("state", DataType::Utf8, "1", "Name of the state (pre, post, …).")];
    fields.extend(index_fields());
    fields.push(field(
        "n_particles",
        DataType::UInt32,
        "1",
        "Movable particles whose centre of mass lies in the box.",
    ));
    fields.push(field(
        "solid_fraction",
        DataType::Float64,
        "1",
        "Sum of the particle areas in the box over the box area.",
    ));
    for (name, what) in [
        ("sxx", "xx (branch x, force x)"),
        ("sxy", "xy (branch x, force y)"),
        ("syx", "yx (branch y, force x)"),
        ("syy", "yy (branch y, force y)"),
    ] {
        fields.push(field(
            name,
            DataType::Float64,
            "N/m",
            &format!(
                "Box stress component {what}: (1/L^2) sum_p A_p sigma^p, compression negative."
            ),
        ));
    }
    Arc::new(Schema::new(fields))
}

/// Schema of `strain.parquet`: rows by (from_state, to_state, method, iy, ix).
pub fn strain_schema() -> SchemaRef {
    let mut fields = vec![
        field("from_state", DataType::Utf8, "1", "State the increment starts from (pre)."),
        field("to_state", DataType::Utf8, "1", "State the increment ends in (a post state)."),
        field(
            "method",
            DataType::Utf8,
            "1",
            "cambou, cundall, liao, derivative (spacing h) or derivative_box_means.",
        ),
    ];
    fields.extend(index_fields());
    fields.push(field(
        "n_used",
        DataType::UInt32,
        "1",
        "Samples of the estimate: contacts (cambou, liao) or particles (cundall, derivative).",
    ));
    for (name, what) in [
        ("dux_dx", "d u_x / d x"),
        ("dux_dy", "d u_x / d y"),
        ("duy_dx", "d u_y / d x"),
        ("duy_dy", "d u_y / d y"),
    ] {
        fields.push(field(
            name,
            DataType::Float64,
            "1",
            &format!("Displacement gradient {what}; NaN unless flag is ok or one_sided."),
        ));
    }
    fields.push(field("uxx", DataType::Float64, "1", "Strain d u_x/d x, extension positive."));
    fields.push(field("uyy", DataType::Float64, "1", "Strain d u_y/d y, extension positive."));
    fields.push(field("uxy", DataType::Float64, "1", "Shear strain (d u_x/d y + d u_y/d x)/2."));
    fields.push(field(
        "rotation",
        DataType::Float64,
        "rad",
        "Rotation (d u_y/d x - d u_x/d y)/2, counter-clockwise.",
    ));
    fields.push(field(
        "flag",
        DataType::Utf8,
        "1",
        "ok, too_few, singular, no_neighbour or one_sided (a valid one-sided difference).",
    ));
    fields.push(field(
        "x_at",
        DataType::Float64,
        "m",
        "x the x-derivatives (uxx) refer to: box centre, or midpoint of the derivative stencil.",
    ));
    fields.push(field(
        "y_at",
        DataType::Float64,
        "m",
        "y the y-derivatives (uyy) refer to: box centre, or midpoint of the derivative stencil.",
    ));
    Arc::new(Schema::new(fields))
}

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
