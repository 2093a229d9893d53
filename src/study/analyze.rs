//! Analysis of stored states: box stress of every state and the strain from the `pre` state to
//! every other, written to `analysis/boxes.parquet` and `analysis/strain.parquet`.
//!
//! Runs at the end of every job, and again on demand (`study analyze`) on the stored states of
//! a study or of any directory of states written by this tool, e.g. with another box size.
//! A job hands over the states it recorded itself as it stored them, with the particle stress
//! it computed for their files, instead of reading back the files it has just written; every
//! other state (one recorded before a resume, or for `study analyze`) is read from disk. A
//! stored state reads back bit for bit, so the same states give the same bytes either way.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use arrow::array::RecordBatch;

use super::error::{Error, Result};
use super::keys;
use super::ledger::{AnalysisRecord, JobRecord, JobStatus};
use super::lock::JobLock;
use super::plan::{Plan, PlannedJob};
use super::provenance::{now_rfc3339, CodeVersion};
use super::tables::{boxes_batch, strain_batch, ANALYSIS_SCHEMA_VERSION};
use crate::analysis::{
    box_stress_with, particle_stress_of, strain, AnalysisParams, BoxTable, NamedState,
    ParticleStress, StrainTable,
};
use crate::model::params::ShapeParams;
use crate::model::snapshot::StateSnapshot;
use crate::protocol::JobSpec;
use crate::store::{read_state, write_table_atomic, CONTACTS_FILE, PARTICLES_FILE};

pub use crate::store::schema::{ANALYSIS_DIR, BOXES_FILE, STRAIN_FILE};
/// Name of the state strains start from.
pub const REFERENCE_STATE: &str = "pre";

fn named(s: &StoredState) -> NamedState<'_> {
    NamedState { name: &s.name, state: &s.snapshot }
}

/// One stored state, with its particle stress (computed once, here or when it was recorded).
#[derive(Debug, Clone)]
pub struct StoredState {
    pub name: String,
    pub snapshot: StateSnapshot,
    /// Floor top in m.
    pub floor_top: f64,
    pub stress: ParticleStress,
}

impl StoredState {
    /// The state `name` with its particle stress (errors name the state).
    pub fn new(name: String, snapshot: StateSnapshot, floor_top: f64) -> Result<Self> {
        let stress = particle_stress_of(NamedState { name: &name, state: &snapshot })
            .map_err(|source| Error::AnalyseState { what: format!("state {name}"), source })?;
        Ok(StoredState { name, snapshot, floor_top, stress })
    }
}

/// What an analysis wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct AnalysisSummary {
    pub dir: PathBuf,
    pub states: Vec<String>,
    pub box_side: f64,
    pub box_rows: usize,
    pub strain_rows: usize,
}

/// Analyses `states` (the one named `from`, if any, is the strain reference) on the grid of
/// `params` for particles of mean diameter `mean_diameter` (m), and writes both tables to
/// `out_dir` atomically. `extra` is added to the Parquet metadata of both files.
pub fn analyze_states(
    out_dir: &Path,
    states: &[StoredState],
    from: Option<&str>,
    mean_diameter: f64,
    params: &AnalysisParams,
    extra: &BTreeMap<String, String>,
) -> Result<AnalysisSummary> {
    let Some(first) = states.first() else { return Err(Error::NoStates) };
    let reference = match from {
        Some(name) => Some(
            states
                .iter()
                .find(|s| s.name == name)
                .ok_or_else(|| Error::NoReferenceState { name: name.to_owned() })?,
        ),
        None => None,
    };
    // One grid for all states: the floor does not move.
    let floor_top = reference.unwrap_or(first).floor_top;
    let grid = params.grid(mean_diameter, floor_top);

    let mut boxes = BoxTable::default();
    for s in states {
        boxes.append(
            box_stress_with(named(s), &grid, &s.stress).map_err(|source| Error::AnalyseState {
                what: format!("state {}", s.name),
                source,
            })?,
        );
    }
    let mut strains = StrainTable::default();
    if let Some(pre) = reference {
        for post in states.iter().filter(|s| s.name != pre.name) {
            let result = strain(named(pre), named(post), &grid, params).map_err(|source| {
                Error::AnalyseState {
                    what: format!("strain {} → {}", pre.name, post.name), source
                }
            })?;
            strains.append(result.table);
        }
    }

    let mut meta = extra.clone();
    let params_json = serde_json::to_string(params)
        .map_err(|source| Error::EncodeJson { what: "the analysis settings", source })?;
    meta.insert(keys::ANALYSIS_PARAMS.into(), params_json);
    meta.insert(keys::BOX_SIDE.into(), format!("{:?}", grid.side));
    meta.insert(keys::BOX_STRIDE.into(), format!("{:?}", grid.stride));
    meta.insert(keys::FLOOR_TOP.into(), format!("{floor_top:?}"));
    meta.insert(keys::CODE_VERSION.into(), CodeVersion::current().label());
    meta.insert(keys::ANALYSIS_SCHEMA_VERSION.into(), ANALYSIS_SCHEMA_VERSION.to_string());

    std::fs::create_dir_all(out_dir).map_err(Error::io_at("creating", out_dir))?;
    let write = |file: &str, table: &str, batch: arrow::error::Result<RecordBatch>| {
        let path = out_dir.join(file);
        let batch = batch.map_err(|source| Error::BuildTable { path: path.clone(), source })?;
        let mut meta = meta.clone();
        meta.insert(keys::TABLE.into(), table.into());
        write_table_atomic(&path, &batch, &meta)?;
        Ok::<_, Error>(())
    };
    write(BOXES_FILE, "boxes", boxes_batch(&boxes))?;
    write(STRAIN_FILE, "strain", strain_batch(&strains))?;
    Ok(AnalysisSummary {
        dir: out_dir.to_owned(),
        states: states.iter().map(|s| s.name.clone()).collect(),
        box_side: grid.side,
        box_rows: boxes.len(),
        strain_rows: strains.len(),
    })
}

/// The states a job records, in order: `pre`, then its targets.
pub fn job_state_names(spec: &JobSpec) -> Vec<String> {
    std::iter::once(REFERENCE_STATE.to_owned())
        .chain(spec.relaxation.targets.iter().map(|t| t.name.clone()))
        .collect()
}

/// Reads one stored state; the floor top comes from its metadata, else from the top of its
/// fixed particles.
pub fn read_stored_state(dir: &Path, name: Option<&str>) -> Result<StoredState> {
    let (snapshot, meta) = read_state(dir)?;
    let floor_top = match meta.extra.get(keys::FLOOR_TOP) {
        Some(text) => text.parse::<f64>().map_err(|source| Error::FloorTop {
            dir: dir.to_owned(),
            text: text.clone(),
            source,
        })?,
        None => fixed_top(&snapshot),
    };
    let name = name.map_or(meta.state, str::to_owned);
    StoredState::new(name, snapshot, floor_top)
}

/// Highest vertex of the fixed particles (the floor top of this tool's floors), 0 without any.
fn fixed_top(s: &StateSnapshot) -> f64 {
    let p = &s.particles;
    let top = (0..p.len())
        .filter(|&k| p.fixed[k])
        .flat_map(|k| p.vertices(k).map(|v| v.y))
        .fold(f64::NEG_INFINITY, f64::max);
    if top.is_finite() {
        top
    } else {
        0.0
    }
}

/// Analyses the states of a job into `job_dir/analysis` and returns the record for its
/// `job.json`: those in `recorded` (the states this process recorded and stored) as they are,
/// the others read from their folders in `job_dir`.
pub fn analyze_job(
    job: &PlannedJob,
    job_dir: &Path,
    params: &AnalysisParams,
    mut recorded: Vec<StoredState>,
) -> Result<AnalysisRecord> {
    let clock = Instant::now();
    let states = job_state_names(&job.spec)
        .iter()
        .map(|name| match recorded.iter().position(|s| s.name == *name) {
            Some(k) => Ok(recorded.swap_remove(k)),
            None => read_stored_state(&job_dir.join(name), Some(name)),
        })
        .collect::<Result<Vec<_>>>()?;
    let mut extra = BTreeMap::new();
    extra.insert(keys::JOB_ID.to_owned(), job.id.clone());
    extra.insert(keys::PARAMS.to_owned(), job.spec_json());
    let summary = analyze_states(
        &job_dir.join(ANALYSIS_DIR),
        &states,
        Some(REFERENCE_STATE),
        job.spec.shapes.mean_diameter,
        params,
        &extra,
    )?;
    Ok(AnalysisRecord {
        params: params.clone(),
        box_side: summary.box_side,
        states: summary.states,
        box_rows: summary.box_rows,
        strain_rows: summary.strain_rows,
        computed: now_rfc3339(),
        seconds: clock.elapsed().as_secs_f64(),
    })
}

/// How one job fared in `study analyze`.
#[derive(Debug)]
pub enum JobAnalysis {
    Done(AnalysisRecord),
    /// Not done yet, or locked by a running process.
    Skipped(String),
    Failed(Error),
}

/// `study analyze <manifest>`: recomputes the analysis of every done job of the plan (the
/// manifest's analysis settings, with the box side replaced by `box_side_diameters` if given),
/// updating its `job.json`. Jobs are processed in id order, one after the other.
pub fn analyze_study(
    plan: &Plan,
    box_side_diameters: Option<f64>,
    mut report: impl FnMut(&PlannedJob, &JobAnalysis),
) -> Vec<(String, JobAnalysis)> {
    let mut out = Vec::new();
    for job in &plan.jobs {
        let dir = plan.job_dir(&job.id);
        let result = analyze_one(job, &dir, box_side_diameters);
        report(job, &result);
        out.push((job.id.clone(), result));
    }
    out
}

fn analyze_one(job: &PlannedJob, dir: &Path, box_side_diameters: Option<f64>) -> JobAnalysis {
    let record = match JobRecord::read(dir) {
        Ok(Some(r)) if r.status == JobStatus::Done => r,
        Ok(Some(r)) => return JobAnalysis::Skipped(format!("job is {}", r.status)),
        Ok(None) => return JobAnalysis::Skipped("job has not run".into()),
        Err(e) => return JobAnalysis::Failed(e),
    };
    let lock = match JobLock::acquire(dir) {
        Ok(lock) => lock,
        Err(e) => return JobAnalysis::Skipped(e.to_string()),
    };
    let mut params = job.analysis.clone();
    if let Some(d) = box_side_diameters {
        params.box_side_diameters = d;
    }
    if let Err(e) = params.validate() {
        return JobAnalysis::Failed(e.into());
    }
    let result = analyze_job(job, dir, &params, Vec::new()).and_then(|analysis| {
        let mut record = record;
        record.analysis = Some(analysis.clone());
        record.write(dir)?;
        Ok(analysis)
    });
    drop(lock);
    match result {
        Ok(a) => JobAnalysis::Done(a),
        Err(e) => JobAnalysis::Failed(e),
    }
}

/// `study analyze <dir>`: `dir` is a state directory (holding `particles.parquet` and
/// `contacts.parquet`) or holds state directories (e.g. a job directory). Box stress of every
/// state; strains from `from` (default `pre`, if present) to every other state. Settings: the
/// job's (from `job.json`, when `dir` is a job directory) or the defaults, with the box side
/// replaced if given. The mean diameter comes from the states' `sandpile.params`. Writes to
/// `dir/analysis/`; in a job directory, under the job's lock, also updating its `job.json`.
pub fn analyze_directory(
    dir: &Path,
    box_side_diameters: Option<f64>,
    from: Option<&str>,
) -> Result<AnalysisSummary> {
    let is_state = |d: &Path| d.join(PARTICLES_FILE).is_file() && d.join(CONTACTS_FILE).is_file();
    let mut states = Vec::new();
    if is_state(dir) {
        states.push(read_stored_state(dir, None)?);
    } else {
        let mut subdirs: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(Error::io_at("listing", dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && is_state(p))
            .collect();
        subdirs.sort();
        for sub in subdirs {
            let name = sub.file_name().map(|n| n.to_string_lossy().into_owned());
            states.push(read_stored_state(&sub, name.as_deref())?);
        }
    }
    if states.is_empty() {
        return Err(Error::NoStatesIn { dir: dir.to_owned() });
    }
    // The reference state first, the others by name.
    states.sort_by_key(|s| (s.name != from.unwrap_or(REFERENCE_STATE), s.name.clone()));
    let from = match from {
        Some(name) => Some(name),
        None => states.iter().any(|s| s.name == REFERENCE_STATE).then_some(REFERENCE_STATE),
    };

    // In a job directory: under the job's lock, and the job record follows.
    let record = JobRecord::read(dir)?;
    let lock = match &record {
        Some(_) => Some(JobLock::acquire(dir)?),
        None => None,
    };
    let mut params = record.as_ref().map(|r| r.analysis_params.clone()).unwrap_or_default();
    if let Some(d) = box_side_diameters {
        params.box_side_diameters = d;
    }
    params.validate()?;
    let first_dir = if is_state(dir) { dir.to_owned() } else { dir.join(&states[0].name) };
    let (_, meta) = read_state(&first_dir)?;
    let mean_diameter = match serde_json::from_str::<JobSpec>(&meta.params_json) {
        Ok(spec) => spec.shapes.mean_diameter,
        Err(_) => {
            let d = ShapeParams::default().mean_diameter;
            eprintln!(
                "warning: {}: no job parameters in the metadata; assuming the paper's mean \
                 diameter {d} m",
                first_dir.display()
            );
            d
        }
    };
    let mut extra = BTreeMap::new();
    extra.insert(keys::PARAMS.to_owned(), meta.params_json.clone());
    if let Some(id) = meta.extra.get(keys::JOB_ID) {
        extra.insert(keys::JOB_ID.to_owned(), id.clone());
    }
    let clock = Instant::now();
    let summary =
        analyze_states(&dir.join(ANALYSIS_DIR), &states, from, mean_diameter, &params, &extra)?;
    if let Some(mut record) = record {
        record.analysis = Some(AnalysisRecord {
            params,
            box_side: summary.box_side,
            states: summary.states.clone(),
            box_rows: summary.box_rows,
            strain_rows: summary.strain_rows,
            computed: now_rfc3339(),
            seconds: clock.elapsed().as_secs_f64(),
        });
        record.write(dir)?;
    }
    drop(lock);
    Ok(summary)
}

/// One line about an analysis.
pub fn describe_summary(s: &AnalysisSummary) -> String {
    format!(
        "{}: {} box rows, {} strain rows (states {}; box side {:.4} m)",
        s.dir.display(),
        s.box_rows,
        s.strain_rows,
        s.states.join(", "),
        s.box_side
    )
}

/// One line about a job's analysis.
pub fn describe_job_analysis(a: &JobAnalysis) -> String {
    match a {
        JobAnalysis::Done(r) => format!(
            "analysed: {} box rows, {} strain rows (box side {:.4} m) in {:.2} s",
            r.box_rows, r.strain_rows, r.box_side, r.seconds
        ),
        JobAnalysis::Skipped(why) => format!("skipped: {why}"),
        JobAnalysis::Failed(e) => format!("FAILED: {}", crate::error::chain(e)),
    }
}
