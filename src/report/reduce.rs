//! The reducer: ensemble means over the replicas of each group, from the jobs' analysis tables
//! (read by column name), written as `<output>/reduced/fields.parquet` (every box) and
//! `profiles.parquet` (the bottom row), whose layout [`super::tables`] documents; the summary
//! is made from its rows by [`super::summary`] ([`super::reduce()`] chains them).

use std::collections::BTreeMap;
use std::path::Path;

use arrow::array::RecordBatch;
use arrow::datatypes::Schema;

use super::tables::{malformed, mean_sem, write_reduced, FieldRow, ProfileKey, ReplicaProfiles};
use super::{Component, FieldMethod, JobRecord, ReportError, Result};
use crate::store::read_table_checked;
use crate::store::schema::{
    boxes_schema, select, strain_schema, ANALYSIS_DIR, BOXES_FILE, STRAIN_FILE,
};
use crate::store::table::{read_f64, read_i32, read_strings};

/// Relative tolerance (in box sides) on box bounds that must agree between replicas.
const BOUNDS_TOLERANCE: f64 = 1e-9;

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

/// What [`reduce_jobs`] made, for the summary.
pub struct Reduced<'a> {
    /// Every job, sorted by (group, replica, job id).
    pub jobs: Vec<&'a JobRecord>,
    /// The done jobs whose tables were read and averaged, in the same order.
    pub used: Vec<&'a JobRecord>,
    /// The done jobs whose tables could not be read, with the reason.
    pub unreadable: Vec<(&'a JobRecord, String)>,
    /// The rows of `fields.parquet`, in table order.
    pub rows: Vec<FieldRow>,
    /// Per-replica bottom-row profiles (the dip tests').
    pub replicas: ReplicaProfiles,
}

/// Reduces the analysis tables of every job that is done and writes `fields.parquet` and
/// `profiles.parquet` ([`super::reduce()`] adds the summary). Errors: writing
/// fails, a job is listed twice, or replicas of one group use different RVE grids.
pub fn reduce_jobs<'a>(output_dir: &Path, jobs: &'a [JobRecord]) -> Result<Reduced<'a>> {
    let mut jobs: Vec<&JobRecord> = jobs.iter().collect();
    jobs.sort_by(|a, b| (&a.group, a.replica, &a.job_id).cmp(&(&b.group, b.replica, &b.job_id)));
    if let Some(w) = jobs.windows(2).find(|w| w[0].job_id == w[1].job_id) {
        return Err(ReportError::Inconsistent(format!("job {} is listed twice", w[0].job_id)));
    }

    let mut fields: BTreeMap<Key, Acc> = BTreeMap::new();
    let mut replicas = ReplicaProfiles::new();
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

    let used_ids: Vec<&str> = used.iter().map(|j| j.job_id.as_str()).collect();
    write_reduced(output_dir, &rows, &used_ids)?;
    Ok(Reduced { jobs, used, unreadable, rows, replicas })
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
fn bottom_profiles(out: &mut ReplicaProfiles, job: &JobRecord, tables: &JobTables) {
    let mut mine: BTreeMap<ProfileKey, super::dip::Profile> = BTreeMap::new();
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

const BOUND_COLUMNS: [&str; 6] = ["x0", "y0", "x1", "y1", "xc", "yc"];
/// The stress columns of `boxes.parquet`, in the order of [`Component::STRESS`].
const STRESS_COLUMNS: [&str; 5] = ["sxx", "syy", "sxy", "syx", "solid_fraction"];
/// The strain columns of `strain.parquet`, in the order of [`Component::STRAIN`].
const STRAIN_COLUMNS: [&str; 4] = ["uxx", "uyy", "uxy", "rotation"];

/// The columns of `boxes.parquet` the reducer reads.
fn boxes_expected() -> Schema {
    let names = ["state", "ix", "iy"].into_iter().chain(BOUND_COLUMNS);
    select(&boxes_schema(), names.chain(["n_particles"]).chain(STRESS_COLUMNS))
}

/// The columns of `strain.parquet` the reducer reads.
fn strain_expected() -> Schema {
    let names = ["from_state", "to_state", "method", "ix", "iy"].into_iter().chain(BOUND_COLUMNS);
    select(&strain_schema(), names.chain(["n_used"]).chain(STRAIN_COLUMNS).chain(["flag"]))
}

fn bounds_at(columns: &[Vec<f64>], row: usize) -> Bounds {
    std::array::from_fn(|k| columns[k][row])
}

/// The columns `names` of a checked batch read from `path`, in that order.
fn f64_columns(path: &Path, batch: &RecordBatch, names: &[&str]) -> Result<Vec<Vec<f64>>> {
    Ok(names.iter().map(|n| read_f64(path, batch, n)).collect::<Result<_, _>>()?)
}

/// Reads `analysis/boxes.parquet` and `analysis/strain.parquet` of a job, columns by name.
fn read_job_tables(job_dir: &Path) -> Result<JobTables> {
    let dir = job_dir.join(ANALYSIS_DIR);

    let path = dir.join(BOXES_FILE);
    let b = read_table_checked(&path, &boxes_expected())?.batch;
    let state = read_strings(&path, &b, "state")?;
    let (ix, iy) = (read_i32(&path, &b, "ix")?, read_i32(&path, &b, "iy")?);
    let bounds = f64_columns(&path, &b, &BOUND_COLUMNS)?;
    let values = f64_columns(&path, &b, &STRESS_COLUMNS)?;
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
    let strings = |name: &str| read_strings(&path, &s, name);
    let (from, to, method) = (strings("from_state")?, strings("to_state")?, strings("method")?);
    let (ix, iy) = (read_i32(&path, &s, "ix")?, read_i32(&path, &s, "iy")?);
    let bounds = f64_columns(&path, &s, &BOUND_COLUMNS)?;
    let values = f64_columns(&path, &s, &STRAIN_COLUMNS)?;
    let flag = strings("flag")?;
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
