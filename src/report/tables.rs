//! The reduced tables: their layout (schemas and file names are in [`crate::store::schema`]),
//! the row type [`FieldRow`] that the reducer, the summary, the RVE study and the figures share,
//! the per-replica profiles the reducer hands the summary, the ensemble statistic
//! [`mean_sem`], and writing and reading the tables (columns by name).
//!
//! # `fields.parquet`
//!
//! One row per (group, method, from_state, to_state, component, iy, ix), in that order (groups
//! by name; methods stress, cambou, cundall, liao, derivative; states by name; components in
//! the order of [`Component`]):
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `group` | utf8 | manifest group |
//! | `from_state` | utf8 | stress: the state; strain: the state the increment starts from |
//! | `to_state` | utf8, **nullable** | strain: the end state; stress: null |
//! | `method` | utf8 | `stress`, `cambou`, `cundall`, `liao`, `derivative` |
//! | `component` | utf8 | `uxx`, `uyy`, `uxy`, `rotation` (strain); `sxx`, `syy`, `sxy`, `syx`, `solid_fraction` (stress) |
//! | `ix`, `iy` | int32 | RVE box column (0 on the pile axis) and row (0 on the floor) |
//! | `x`, `y` | float64, m | box centre |
//! | `x0`, `y0`, `x1`, `y1` | float64, m | box bounds |
//! | `mean` | float64 | mean over the replicas with a finite value (units of the component) |
//! | `sem` | float64 | standard error sd/√n, NaN when n < 2 |
//! | `n` | uint32 | replicas contributing (≥ 1) |
//!
//! # `profiles.parquet`
//!
//! The rows of `fields.parquet` with iy = 0 and component in `uxx`, `uyy`, `uxy`, `sxx`,
//! `syy`, `sxy` (the paper's Figs. 6 and 7), with the columns `group`, `from_state`,
//! `to_state`, `method`, `component`, `ix`, `x`, `mean`, `sem`, `n`, same order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array};
use arrow::datatypes::SchemaRef;

use super::dip::Profile;
use super::{create_dir, Component, FieldMethod, ReportError, Result};
use crate::store::schema::{fields_schema, keys, profiles_schema};
use crate::store::table::{read_f64, read_i32, read_opt_strings, read_strings, read_u32};
use crate::store::{read_table_checked, write_batches_atomic};

pub use crate::store::schema::{FIELDS_FILE, PROFILES_FILE, REDUCED_DIR, REDUCED_FORMAT};

/// One row of `fields.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldRow {
    pub group: String,
    pub method: FieldMethod,
    pub from_state: String,
    pub to_state: Option<String>,
    pub component: Component,
    pub ix: i32,
    pub iy: i32,
    /// Box centre and bounds in m.
    pub x: f64,
    pub y: f64,
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    /// Ensemble mean, standard error (NaN for n < 2) and replica count.
    pub mean: f64,
    pub sem: f64,
    pub n: u32,
}

/// Per-replica bottom-row profiles: (group, method, from_state, to_state) → per used job in
/// job order, (job seed, profile). Stress profiles are σ_yy (method `stress`, no to_state),
/// strain profiles u_yy.
pub type ProfileKey = (String, FieldMethod, String, Option<String>);
pub type ReplicaProfiles = BTreeMap<ProfileKey, Vec<(u64, Profile)>>;

/// Mean, standard error and count of the finite values in `values` (summed in order):
/// sd with n − 1 in the denominator, sem = sd/√n, NaN for n < 2; mean NaN for n = 0.
pub fn mean_sem(values: &[f64]) -> (f64, f64, u32) {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let n = finite.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let mean = finite.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN, 1);
    }
    let ss: f64 = finite.iter().map(|v| (v - mean) * (v - mean)).sum();
    let sd = (ss / (n - 1) as f64).sqrt();
    (mean, sd / (n as f64).sqrt(), n as u32)
}

/// Writes `<output>/reduced/fields.parquet` and `profiles.parquet` (the rows with iy = 0 and a
/// profile component) atomically; `used_ids`, the jobs averaged, go into the tables' metadata.
pub(crate) fn write_reduced(output_dir: &Path, rows: &[FieldRow], used_ids: &[&str]) -> Result<()> {
    let reduced = output_dir.join(REDUCED_DIR);
    create_dir(&reduced)?;
    let metadata = table_metadata(used_ids);
    let (schema, batch) = fields_batch(rows)?;
    write_batches_atomic(&reduced.join(FIELDS_FILE), &schema, &[batch], &metadata("fields"))?;
    let profile_rows: Vec<&FieldRow> =
        rows.iter().filter(|r| r.iy == 0 && r.component.in_profiles()).collect();
    let (schema, batch) = profiles_batch(&profile_rows)?;
    write_batches_atomic(&reduced.join(PROFILES_FILE), &schema, &[batch], &metadata("profiles"))?;
    Ok(())
}

/// Parquet key-value metadata of a reduced table.
fn table_metadata(used_ids: &[&str]) -> impl Fn(&str) -> BTreeMap<String, String> {
    let ids = serde_json::to_string(used_ids).expect("a list of strings serialises");
    move |table: &str| {
        BTreeMap::from([
            (keys::TABLE.to_owned(), table.to_owned()),
            (keys::SCHEMA_VERSION.to_owned(), REDUCED_FORMAT.to_string()),
            (keys::CODE_VERSION.to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
            (keys::JOBS_USED.to_owned(), ids.clone()),
        ])
    }
}

pub(crate) fn malformed(path: &Path, problem: impl Into<String>) -> ReportError {
    ReportError::Malformed { path: path.to_path_buf(), problem: problem.into() }
}

// ------------------------------------------------------------------------------------------
// Writing and reading the reduced tables

fn key_columns<'a>(rows: impl Iterator<Item = &'a FieldRow> + Clone) -> Vec<ArrayRef> {
    let strings = |f: fn(&FieldRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.clone().map(f)))
    };
    vec![
        strings(|r| &r.group),
        strings(|r| &r.from_state),
        Arc::new(rows.clone().map(|r| r.to_state.as_deref()).collect::<StringArray>()),
        strings(|r| r.method.as_str()),
        strings(|r| r.component.as_str()),
    ]
}

fn stat_columns<'a>(rows: impl Iterator<Item = &'a FieldRow> + Clone) -> Vec<ArrayRef> {
    vec![
        Arc::new(rows.clone().map(|r| r.mean).collect::<Float64Array>()),
        Arc::new(rows.clone().map(|r| r.sem).collect::<Float64Array>()),
        Arc::new(rows.map(|r| r.n).collect::<UInt32Array>()),
    ]
}

fn f64s<'a>(rows: impl Iterator<Item = &'a FieldRow>, f: fn(&FieldRow) -> f64) -> ArrayRef {
    Arc::new(rows.map(f).collect::<Float64Array>())
}

fn batch_error(e: arrow::error::ArrowError) -> ReportError {
    ReportError::Inconsistent(format!("building a reduced table: {e}"))
}

fn fields_batch(rows: &[FieldRow]) -> Result<(SchemaRef, RecordBatch)> {
    let schema = fields_schema();
    let mut c = key_columns(rows.iter());
    c.push(Arc::new(rows.iter().map(|r| r.ix).collect::<Int32Array>()));
    c.push(Arc::new(rows.iter().map(|r| r.iy).collect::<Int32Array>()));
    c.push(f64s(rows.iter(), |r| r.x));
    c.push(f64s(rows.iter(), |r| r.y));
    c.push(f64s(rows.iter(), |r| r.x0));
    c.push(f64s(rows.iter(), |r| r.y0));
    c.push(f64s(rows.iter(), |r| r.x1));
    c.push(f64s(rows.iter(), |r| r.y1));
    c.extend(stat_columns(rows.iter()));
    let batch = RecordBatch::try_new(schema.clone(), c).map_err(batch_error)?;
    Ok((schema, batch))
}

fn profiles_batch(rows: &[&FieldRow]) -> Result<(SchemaRef, RecordBatch)> {
    let schema = profiles_schema();
    let it = rows.iter().copied();
    let mut c = key_columns(it.clone());
    c.push(Arc::new(it.clone().map(|r| r.ix).collect::<Int32Array>()));
    c.push(f64s(it.clone(), |r| r.x));
    c.extend(stat_columns(it));
    let batch = RecordBatch::try_new(schema.clone(), c).map_err(batch_error)?;
    Ok((schema, batch))
}

/// Reads `fields.parquet` back (e.g. `<output>/reduced/fields.parquet`), rows in file order.
/// Columns are found by name; a missing one is an error naming the file and the column.
pub fn read_fields(path: &Path) -> Result<Vec<FieldRow>> {
    let b = read_table_checked(path, &fields_schema())?.batch;
    let strings = |name: &str| read_strings(path, &b, name);
    let f64s = |name: &str| read_f64(path, &b, name);
    let (group, from, method, component) =
        (strings("group")?, strings("from_state")?, strings("method")?, strings("component")?);
    let to = read_opt_strings(path, &b, "to_state")?;
    let (ix, iy) = (read_i32(path, &b, "ix")?, read_i32(path, &b, "iy")?);
    let (x, y) = (f64s("x")?, f64s("y")?);
    let (x0, y0, x1, y1) = (f64s("x0")?, f64s("y0")?, f64s("x1")?, f64s("y1")?);
    let (mean, sem, n) = (f64s("mean")?, f64s("sem")?, read_u32(path, &b, "n")?);
    (0..b.num_rows())
        .map(|r| {
            Ok(FieldRow {
                group: group[r].clone(),
                method: FieldMethod::parse(&method[r])
                    .ok_or_else(|| malformed(path, format!("unknown method {:?}", method[r])))?,
                from_state: from[r].clone(),
                to_state: to[r].clone(),
                component: Component::parse(&component[r]).ok_or_else(|| {
                    malformed(path, format!("unknown component {:?}", component[r]))
                })?,
                ix: ix[r],
                iy: iy[r],
                x: x[r],
                y: y[r],
                x0: x0[r],
                y0: y0[r],
                x1: x1[r],
                y1: y1[r],
                mean: mean[r],
                sem: sem[r],
                n: n[r],
            })
        })
        .collect()
}

/// `<output>/reduced/fields.parquet`.
pub fn fields_path(output_dir: &Path) -> PathBuf {
    output_dir.join(REDUCED_DIR).join(FIELDS_FILE)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_sem_of_known_values() {
        let (m, s, n) = mean_sem(&[1.0, 2.0, 3.0, f64::NAN, 6.0]);
        assert_eq!(n, 4);
        assert_eq!(m, 3.0);
        // sd² = (4 + 1 + 0 + 9)/3 = 14/3
        assert!((s - (14.0f64 / 3.0).sqrt() / 2.0).abs() < 1e-15);
        let (m, s, n) = mean_sem(&[5.0]);
        assert!(m == 5.0 && s.is_nan() && n == 1);
        let (m, _, n) = mean_sem(&[f64::INFINITY]);
        assert!(m.is_nan() && n == 0);
    }

    #[test]
    fn names_round_trip() {
        for m in [FieldMethod::Stress].into_iter().chain(FieldMethod::STRAINS) {
            assert_eq!(FieldMethod::parse(m.as_str()), Some(m));
        }
        for c in Component::STRAIN.into_iter().chain(Component::STRESS) {
            assert_eq!(Component::parse(c.as_str()), Some(c));
        }
        let six: Vec<_> = Component::STRAIN
            .into_iter()
            .chain(Component::STRESS)
            .filter(|c| c.in_profiles())
            .map(Component::as_str)
            .collect();
        assert_eq!(six, ["uxx", "uyy", "uxy", "sxx", "syy", "sxy"]);
    }
}
