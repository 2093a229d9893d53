//! The reducer: ensemble means over the replicas of each group, written as
//! `<output>/reduced/fields.parquet` (every box) and `profiles.parquet` (the bottom row), plus
//! the summary (see [`super::summary`]).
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

use arrow::array::{
    ArrayRef, AsArray, Float64Array, Int32Array, RecordBatch, StringArray, UInt32Array,
};
use arrow::datatypes::{DataType, Field, Float64Type, Int32Type, Schema, SchemaRef};

use super::summary::{self, JobProblem};
use super::{create_dir, Component, FieldMethod, JobRecord, ReduceSummary, ReportError, Result};
use crate::store::schema::field;
use crate::store::{read_table, read_table_checked, write_batches_atomic};

/// Folder of the reduced tables in an output directory.
pub const REDUCED_DIR: &str = "reduced";
/// File name of the per-box ensemble table.
pub const FIELDS_FILE: &str = "fields.parquet";
/// File name of the bottom-row ensemble table.
pub const PROFILES_FILE: &str = "profiles.parquet";
/// Version of the layout of the reduced tables and the summary.
pub const REDUCED_FORMAT: u32 = 1;

/// Where a job keeps its analysis tables, relative to the job directory.
const ANALYSIS_DIR: &str = "analysis";
const BOXES_FILE: &str = "boxes.parquet";
const STRAIN_FILE: &str = "strain.parquet";

/// Relative tolerance (in box sides) on box bounds that must agree between replicas.
const BOUNDS_TOLERANCE: f64 = 1e-9;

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

/// Sort key of a reduced row (the table order).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Key {
    group: String,
    method: FieldMethod,
    from_state: String,
    to_state: Option<String>,
    component: Component,
    iy: i32,
    ix: i32,
}

/// Box bounds and centre: x0, y0, x1, y1, xc, yc.
type Bounds = [f64; 6];

/// The finite values of one key, in job order.
struct Acc {
    bounds: Bounds,
    values: Vec<f64>,
}

/// One row of a job's `boxes.parquet`, reduced to what is averaged.
struct BoxRow {
    state: String,
    ix: i32,
    iy: i32,
    bounds: Bounds,
    /// In the order of [`Component::STRESS`].
    values: [f64; 5],
}

/// One row of a job's `strain.parquet`, reduced to what is averaged.
struct StrainRow {
    from_state: String,
    to_state: String,
    method: FieldMethod,
    ix: i32,
    iy: i32,
    bounds: Bounds,
    /// In the order of [`Component::STRAIN`]; NaN when the box is flagged.
    values: [f64; 4],
}

/// The analysis tables of one job.
struct JobTables {
    boxes: Vec<BoxRow>,
    strains: Vec<StrainRow>,
}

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

/// Reduces the analysis tables of every job that is done (see the module documentation of
/// [`super`] for the statistics), writes `<output>/reduced/fields.parquet`,
/// `profiles.parquet` and `summary.json` atomically, and returns the summary.
///
/// Jobs that failed, are unfinished, or whose tables are missing or unreadable are counted and
/// named in the summary, never averaged. Errors: writing fails, or the jobs contradict each
/// other (one group with two protocols, or replicas of one group on different RVE grids).
pub fn reduce(output_dir: &Path, jobs: &[JobRecord]) -> Result<ReduceSummary> {
    let mut jobs: Vec<&JobRecord> = jobs.iter().collect();
    jobs.sort_by(|a, b| (&a.group, a.replica, &a.job_id).cmp(&(&b.group, b.replica, &b.job_id)));
    if let Some(w) = jobs.windows(2).find(|w| w[0].job_id == w[1].job_id) {
        return Err(ReportError::Inconsistent(format!("job {} is listed twice", w[0].job_id)));
    }

    let mut fields: BTreeMap<Key, Acc> = BTreeMap::new();
    let mut replicas = summary::ReplicaProfiles::new();
    let mut used: Vec<&JobRecord> = Vec::new();
    let mut unreadable: Vec<(&JobRecord, String)> = Vec::new();
    for job in jobs.iter().copied().filter(|j| j.done) {
        match read_job_tables(&job.dir) {
            Ok(tables) => {
                accumulate(&mut fields, &job.group, &tables)?;
                accumulate_fabric(&mut fields, &job.group, &job_fabric(job, &tables))?;
                bottom_profiles(&mut replicas, job, &tables);
                used.push(job);
            }
            Err(e) => unreadable.push((job, e.to_string())),
        }
    }
    let mut rows: Vec<FieldRow> = fields.into_iter().map(|(k, acc)| finish(k, acc)).collect();
    rows.extend(derived_rows(&rows));
    rows.sort_by(|a, b| row_key(a).cmp(&row_key(b)));

    let reduced = output_dir.join(REDUCED_DIR);
    create_dir(&reduced)?;
    let used_ids: Vec<&str> = used.iter().map(|j| j.job_id.as_str()).collect();
    let metadata = table_metadata(&used_ids);
    let (schema, batch) = fields_batch(&rows)?;
    write_batches_atomic(&reduced.join(FIELDS_FILE), &schema, &[batch], &metadata("fields"))?;
    let profile_rows: Vec<&FieldRow> =
        rows.iter().filter(|r| r.iy == 0 && r.component.in_profiles()).collect();
    let (schema, batch) = profiles_batch(&profile_rows)?;
    write_batches_atomic(&reduced.join(PROFILES_FILE), &schema, &[batch], &metadata("profiles"))?;

    let problems: Vec<JobProblem> = unreadable
        .iter()
        .map(|(j, reason)| JobProblem { job_id: j.job_id.clone(), reason: reason.clone() })
        .collect();
    let rve = super::rve::rve_convergence(&used);
    let summary = summary::summarise(&jobs, &used, &problems, &rows, &replicas, rve)?;
    summary::write_summary(output_dir, &summary)?;
    Ok(summary)
}

/// Parquet key-value metadata of a reduced table.
fn table_metadata(used_ids: &[&str]) -> impl Fn(&str) -> BTreeMap<String, String> {
    let ids = serde_json::to_string(used_ids).expect("a list of strings serialises");
    move |table: &str| {
        BTreeMap::from([
            ("sandpile.table".to_owned(), table.to_owned()),
            ("sandpile.schema_version".to_owned(), REDUCED_FORMAT.to_string()),
            ("sandpile.code_version".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
            ("sandpile.jobs_used".to_owned(), ids.clone()),
        ])
    }
}

/// Adds one job's finite values to the accumulators.
fn accumulate(fields: &mut BTreeMap<Key, Acc>, group: &str, tables: &JobTables) -> Result<()> {
    for row in &tables.boxes {
        for (component, &v) in Component::STRESS.iter().zip(&row.values) {
            let key = Key {
                group: group.to_owned(),
                method: FieldMethod::Stress,
                from_state: row.state.clone(),
                to_state: None,
                component: *component,
                iy: row.iy,
                ix: row.ix,
            };
            push(fields, key, row.bounds, v)?;
        }
    }
    for row in &tables.strains {
        for (component, &v) in Component::STRAIN.iter().zip(&row.values) {
            let key = Key {
                group: group.to_owned(),
                method: row.method,
                from_state: row.from_state.clone(),
                to_state: Some(row.to_state.clone()),
                component: *component,
                iy: row.iy,
                ix: row.ix,
            };
            push(fields, key, row.bounds, v)?;
        }
    }
    Ok(())
}

/// One box's fabric and mobilisation in one state of one job.
struct FabricRow {
    state: String,
    ix: i32,
    iy: i32,
    bounds: Bounds,
    /// In the order of [`Component::FABRIC`].
    values: [f64; 4],
}

/// The fabric rows of every state of a job whose stored state can be read, on the job's RVE
/// grid as its `boxes.parquet` records it: L = x1 − x0, floor top = y0 of the bottom row,
/// stride = `stride_fraction`·L from the job's analysis settings (1 when unknown). A state
/// that cannot be read contributes nothing (the job is still used for the other quantities).
fn job_fabric(job: &JobRecord, tables: &JobTables) -> Vec<FabricRow> {
    let stride_fraction = job.analysis.as_ref().map_or(1.0, |a| a.stride_fraction);
    let mut states: Vec<&str> = tables.boxes.iter().map(|b| b.state.as_str()).collect();
    states.dedup();
    let mut out = Vec::new();
    for state in states {
        let boxes: Vec<&BoxRow> = tables.boxes.iter().filter(|b| b.state == state).collect();
        let Some(bottom) = boxes.iter().find(|b| b.iy == 0) else { continue };
        let side = bottom.bounds[2] - bottom.bounds[0];
        let grid = crate::analysis::GridSpec {
            side,
            stride: stride_fraction * side,
            floor_top: bottom.bounds[1],
        };
        let Ok((snap, _)) = crate::store::read_state(&job.dir.join(state)) else { continue };
        let named = crate::analysis::NamedState { name: state, state: &snap };
        let Ok(t) = crate::analysis::fabric::box_fabric(named, &grid) else { continue };
        for k in 0..t.ix.len() {
            let Some(b) = boxes.iter().find(|b| b.ix == t.ix[k] && b.iy == t.iy[k]) else {
                continue;
            };
            out.push(FabricRow {
                state: state.to_owned(),
                ix: t.ix[k],
                iy: t.iy[k],
                bounds: b.bounds,
                values: [t.fxx[k], t.fxy[k], t.fyy[k], t.mu_eff[k]],
            });
        }
    }
    out
}

/// Adds one job's fabric values to the accumulators.
fn accumulate_fabric(
    fields: &mut BTreeMap<Key, Acc>,
    group: &str,
    rows: &[FabricRow],
) -> Result<()> {
    for row in rows {
        for (component, &v) in Component::FABRIC.iter().zip(&row.values) {
            let key = Key {
                group: group.to_owned(),
                method: FieldMethod::Fabric,
                from_state: row.state.clone(),
                to_state: None,
                component: *component,
                iy: row.iy,
                ix: row.ix,
            };
            push(fields, key, row.bounds, v)?;
        }
    }
    Ok(())
}

/// Sort key of a finished row (the table order).
fn row_key(r: &FieldRow) -> (&str, FieldMethod, &str, Option<&str>, Component, i32, i32) {
    (&r.group, r.method, &r.from_state, r.to_state.as_deref(), r.component, r.iy, r.ix)
}

/// Rows derived from ensemble means (sem NaN, n the fewest replicas of the inputs): the major
/// principal stress tilt of each stress box, the fabric anisotropy and direction of each
/// fabric box.
fn derived_rows(rows: &[FieldRow]) -> Vec<FieldRow> {
    use crate::analysis::fabric::{fabric_anisotropy, major_stress_tilt};
    let mut by_box: BTreeMap<(&str, FieldMethod, &str, i32, i32), Vec<&FieldRow>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.to_state.is_none()) {
        by_box.entry((&r.group, r.method, &r.from_state, r.iy, r.ix)).or_default().push(r);
    }
    let mut out = Vec::new();
    for ((_, method, _, _, _), members) in by_box {
        let get = |c: Component| members.iter().find(|r| r.component == c).copied();
        let derive = |from: &FieldRow, component: Component, mean: f64, n: u32| FieldRow {
            component,
            mean,
            sem: f64::NAN,
            n,
            ..from.clone()
        };
        match method {
            FieldMethod::Stress => {
                let (Some(a), Some(b), Some(c), Some(d)) = (
                    get(Component::Sxx),
                    get(Component::Sxy),
                    get(Component::Syx),
                    get(Component::Syy),
                ) else {
                    continue;
                };
                let n = a.n.min(b.n).min(c.n).min(d.n);
                let tilt = major_stress_tilt(a.mean, b.mean, c.mean, d.mean);
                if tilt.is_finite() {
                    out.push(derive(a, Component::MajorTilt, tilt, n));
                }
            }
            FieldMethod::Fabric => {
                let (Some(a), Some(b), Some(d)) =
                    (get(Component::FabricXx), get(Component::FabricXy), get(Component::FabricYy))
                else {
                    continue;
                };
                let n = a.n.min(b.n).min(d.n);
                let (aniso, angle) = fabric_anisotropy(a.mean, b.mean, d.mean);
                if aniso.is_finite() && angle.is_finite() {
                    out.push(derive(a, Component::FabricAnisotropy, aniso, n));
                    out.push(derive(a, Component::FabricAngle, angle, n));
                }
            }
            _ => {}
        }
    }
    out
}

/// Adds one job's bottom-row σ_yy (per state) and u_yy (per increment and method) profiles.
fn bottom_profiles(out: &mut summary::ReplicaProfiles, job: &JobRecord, tables: &JobTables) {
    let mut mine: BTreeMap<summary::ProfileKey, super::dip::Profile> = BTreeMap::new();
    for row in tables.boxes.iter().filter(|r| r.iy == 0) {
        let key = (job.group.clone(), FieldMethod::Stress, row.state.clone(), None);
        let profile = mine.entry(key).or_default();
        if row.values[1].is_finite() {
            profile.insert(row.ix, row.values[1]);
        }
    }
    for row in tables.strains.iter().filter(|r| r.iy == 0) {
        let key =
            (job.group.clone(), row.method, row.from_state.clone(), Some(row.to_state.clone()));
        let profile = mine.entry(key).or_default();
        if row.values[1].is_finite() {
            profile.insert(row.ix, row.values[1]);
        }
    }
    for (key, profile) in mine {
        out.entry(key).or_default().push((job.seed, profile));
    }
}

/// Records value `v` under `key` if finite; checks that the box bounds agree with earlier
/// replicas'.
fn push(fields: &mut BTreeMap<Key, Acc>, key: Key, bounds: Bounds, v: f64) -> Result<()> {
    let Some(acc) = fields.get_mut(&key) else {
        let values = if v.is_finite() { vec![v] } else { Vec::new() };
        fields.insert(key, Acc { bounds, values });
        return Ok(());
    };
    let side = (acc.bounds[2] - acc.bounds[0]).abs().max(f64::MIN_POSITIVE);
    if acc.bounds.iter().zip(&bounds).any(|(a, b)| (a - b).abs() > BOUNDS_TOLERANCE * side) {
        return Err(ReportError::Inconsistent(format!(
            "replicas of group {} use different RVE grids: box ({}, {}) has bounds {:?} and {:?}",
            key.group, key.ix, key.iy, acc.bounds, bounds
        )));
    }
    if v.is_finite() {
        acc.values.push(v);
    }
    Ok(())
}

/// The reduced row of one key.
fn finish(k: Key, acc: Acc) -> FieldRow {
    let (mean, sem, n) = mean_sem(&acc.values);
    let [x0, y0, x1, y1, x, y] = acc.bounds;
    FieldRow {
        group: k.group,
        method: k.method,
        from_state: k.from_state,
        to_state: k.to_state,
        component: k.component,
        ix: k.ix,
        iy: k.iy,
        x,
        y,
        x0,
        y0,
        x1,
        y1,
        mean,
        sem,
        n,
    }
}

// ------------------------------------------------------------------------------------------
// Reading the per-job analysis tables

fn plain(name: &str, data_type: DataType) -> Field {
    Field::new(name, data_type, false)
}

const BOUND_COLUMNS: [&str; 6] = ["x0", "y0", "x1", "y1", "xc", "yc"];

/// The columns of `boxes.parquet` the reducer reads.
fn boxes_expected() -> Schema {
    let mut f = vec![
        plain("state", DataType::Utf8),
        plain("ix", DataType::Int32),
        plain("iy", DataType::Int32),
    ];
    f.extend(BOUND_COLUMNS.iter().map(|n| plain(n, DataType::Float64)));
    f.push(plain("n_particles", DataType::UInt32));
    for n in ["sxx", "syy", "sxy", "syx", "solid_fraction"] {
        f.push(plain(n, DataType::Float64));
    }
    Schema::new(f)
}

/// The columns of `strain.parquet` the reducer reads.
fn strain_expected() -> Schema {
    let mut f = vec![
        plain("from_state", DataType::Utf8),
        plain("to_state", DataType::Utf8),
        plain("method", DataType::Utf8),
        plain("ix", DataType::Int32),
        plain("iy", DataType::Int32),
    ];
    f.extend(BOUND_COLUMNS.iter().map(|n| plain(n, DataType::Float64)));
    f.push(plain("n_used", DataType::UInt32));
    for n in ["uxx", "uyy", "uxy", "rotation"] {
        f.push(plain(n, DataType::Float64));
    }
    f.push(plain("flag", DataType::Utf8));
    Schema::new(f)
}

fn f64_column(batch: &RecordBatch, k: usize) -> Vec<f64> {
    batch.column(k).as_primitive::<Float64Type>().values().to_vec()
}

fn i32_column(batch: &RecordBatch, k: usize) -> Vec<i32> {
    batch.column(k).as_primitive::<Int32Type>().values().to_vec()
}

fn str_column(batch: &RecordBatch, k: usize) -> Vec<String> {
    batch.column(k).as_string::<i32>().iter().map(|s| s.unwrap_or_default().to_owned()).collect()
}

/// Bounds columns start at index `first`.
fn bounds_columns(batch: &RecordBatch, first: usize) -> Vec<Vec<f64>> {
    (first..first + 6).map(|k| f64_column(batch, k)).collect()
}

fn bounds_at(columns: &[Vec<f64>], row: usize) -> Bounds {
    std::array::from_fn(|k| columns[k][row])
}

/// Reads `analysis/boxes.parquet` and `analysis/strain.parquet` of a job.
fn read_job_tables(job_dir: &Path) -> Result<JobTables> {
    let dir = job_dir.join(ANALYSIS_DIR);

    let path = dir.join(BOXES_FILE);
    let b = read_table_checked(&path, &boxes_expected())?.batch;
    let (state, ix, iy) = (str_column(&b, 0), i32_column(&b, 1), i32_column(&b, 2));
    let bounds = bounds_columns(&b, 3);
    let values: Vec<Vec<f64>> = (10..15).map(|k| f64_column(&b, k)).collect();
    let boxes = (0..b.num_rows())
        .map(|r| BoxRow {
            state: state[r].clone(),
            ix: ix[r],
            iy: iy[r],
            bounds: bounds_at(&bounds, r),
            values: std::array::from_fn(|k| values[k][r]),
        })
        .collect();

    let path = dir.join(STRAIN_FILE);
    let s = read_table_checked(&path, &strain_expected())?.batch;
    let (from, to, method) = (str_column(&s, 0), str_column(&s, 1), str_column(&s, 2));
    let (ix, iy) = (i32_column(&s, 3), i32_column(&s, 4));
    let bounds = bounds_columns(&s, 5);
    let values: Vec<Vec<f64>> = (12..16).map(|k| f64_column(&s, k)).collect();
    let flag = str_column(&s, 16);
    let mut strains = Vec::with_capacity(s.num_rows());
    for r in 0..s.num_rows() {
        let method = FieldMethod::parse(&method[r])
            .filter(|m| *m != FieldMethod::Stress)
            .ok_or_else(|| malformed(&path, format!("unknown strain method {:?}", method[r])))?;
        let ok = flag[r] == "ok" || flag[r] == "one_sided";
        strains.push(StrainRow {
            from_state: from[r].clone(),
            to_state: to[r].clone(),
            method,
            ix: ix[r],
            iy: iy[r],
            bounds: bounds_at(&bounds, r),
            values: std::array::from_fn(|k| if ok { values[k][r] } else { f64::NAN }),
        });
    }
    Ok(JobTables { boxes, strains })
}

fn malformed(path: &Path, problem: impl Into<String>) -> ReportError {
    ReportError::Malformed { path: path.to_path_buf(), problem: problem.into() }
}

// ------------------------------------------------------------------------------------------
// Writing and reading the reduced tables

/// Columns shared by both reduced tables, before the box columns.
fn key_fields() -> Vec<Field> {
    vec![
        field("group", DataType::Utf8, "1", "Manifest group."),
        field(
            "from_state",
            DataType::Utf8,
            "1",
            "Stress: the state; strain: the state the increment starts from.",
        ),
        field(
            "to_state",
            DataType::Utf8,
            "1",
            "Strain: the state the increment ends in; null for stress.",
        )
        .with_nullable(true),
        field("method", DataType::Utf8, "1", "stress, cambou, cundall, liao or derivative."),
        field(
            "component",
            DataType::Utf8,
            "1",
            "uxx, uyy, uxy, rotation (strain, extension positive); sxx, syy, sxy, syx (stress \
             in N/m, compression negative), solid_fraction.",
        ),
    ]
}

/// Statistics columns shared by both tables.
fn stat_fields() -> Vec<Field> {
    vec![
        field(
            "mean",
            DataType::Float64,
            "component",
            "Mean over the replicas with a finite value; unit of the component (1, rad or N/m).",
        ),
        field("sem", DataType::Float64, "component", "Standard error sd/sqrt(n); NaN if n < 2."),
        field("n", DataType::UInt32, "1", "Replicas contributing."),
    ]
}

fn fields_schema() -> SchemaRef {
    let mut f = key_fields();
    f.push(field("ix", DataType::Int32, "1", "Box column; 0 is centred on the pile axis."));
    f.push(field("iy", DataType::Int32, "1", "Box row; 0 sits on the floor top."));
    f.push(field("x", DataType::Float64, "m", "Box centre x (pile axis at x = 0)."));
    f.push(field("y", DataType::Float64, "m", "Box centre y."));
    for (n, d) in [
        ("x0", "Box left edge."),
        ("y0", "Box bottom edge."),
        ("x1", "Box right edge."),
        ("y1", "Box top edge."),
    ] {
        f.push(field(n, DataType::Float64, "m", d));
    }
    f.extend(stat_fields());
    Arc::new(Schema::new(f))
}

fn profiles_schema() -> SchemaRef {
    let mut f = key_fields();
    f.push(field("ix", DataType::Int32, "1", "Box column of the bottom row; 0 on the axis."));
    f.push(field("x", DataType::Float64, "m", "Box centre x (pile axis at x = 0)."));
    f.extend(stat_fields());
    Arc::new(Schema::new(f))
}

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
pub fn read_fields(path: &Path) -> Result<Vec<FieldRow>> {
    let table = read_table(path)?;
    let b = table.batch;
    let schema = fields_schema();
    let indices = crate::store::table::validate_schema(path, &b.schema(), &schema)?;
    let b = b.project(&indices).map_err(|e| malformed(path, e.to_string()))?;
    let group = str_column(&b, 0);
    let from = str_column(&b, 1);
    let to: Vec<Option<String>> =
        b.column(2).as_string::<i32>().iter().map(|s| s.map(str::to_owned)).collect();
    let (method, component) = (str_column(&b, 3), str_column(&b, 4));
    let (ix, iy) = (i32_column(&b, 5), i32_column(&b, 6));
    let v: Vec<Vec<f64>> = (7..13).map(|k| f64_column(&b, k)).collect();
    let (mean, sem) = (f64_column(&b, 13), f64_column(&b, 14));
    let n = b.column(15).as_primitive::<arrow::datatypes::UInt32Type>().values().to_vec();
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
                x: v[0][r],
                y: v[1][r],
                x0: v[2][r],
                y0: v[3][r],
                x1: v[4][r],
                y1: v[5][r],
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
