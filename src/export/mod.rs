//! `study export`: stored states (and a job's history frames) as files for ParaView and OVITO.
//!
//! Reads stored outputs only, like the report. For a job directory it writes, under the export
//! directory (default `<job dir>/vtk/`):
//!
//! ```text
//! <id>.pvd                         the states in time order (ParaView's time slider), with the
//!                                  parts particles, contacts, contact_points, boxes
//! <state>/particles.vtp            one polygon per particle with its true corners
//! <state>/contacts.vtp             one line per contact, centre to centre (force chains)
//! <state>/contact_points.vtp       the contact points as a point cloud
//! <state>/boxes.vtp                the RVE boxes with box stress and the four strains
//! <id>-history-<state>.pvd         when the job recorded frames (`output.frames_every`): the
//!                                  frames leading to that state, in time order
//! history/frame-<k>.vtp            frame k: particles with position, orientation, velocity
//! ```
//!
//! The array names, units and layouts are in [`state`] and [`history`]; the file encoding in
//! [`vtk`]; the collections in [`pvd`].

pub mod history;
pub mod pvd;
pub mod state;
pub mod vtk;

use std::path::{Path, PathBuf};

use arrow::array::{BooleanArray, RecordBatch, StringArray};

use crate::model::snapshot::StateSnapshot;
use crate::store::schema::{boxes_schema, strain_schema};
use crate::store::{read_state, read_table_checked, StoreError, CONTACTS_FILE, PARTICLES_FILE};
use crate::study::analyze::{
    job_state_names, ANALYSIS_DIR, BOXES_FILE, REFERENCE_STATE, STRAIN_FILE,
};
use crate::study::ledger::{JobRecord, JobStatus};
use crate::study::Plan;
use pvd::{timesteps, write_collection, PvdEntry};
use state::{StateBoxes, BOXES_VTP, CONTACTS_VTP, CONTACT_POINTS_VTP, PARTICLES_VTP};

/// Default export folder inside a job directory.
pub const EXPORT_DIR: &str = "vtk";

/// Why an export failed. Every variant names the file or directory concerned.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The directory holds no stored state.
    #[error(
        "{} holds no state: expected state folders (pre/, post/, …) each with {PARTICLES_FILE} \
         and {CONTACTS_FILE}, as `study run` writes them into a job directory",
        dir.display()
    )]
    NoStates { dir: PathBuf },
    /// `--states` names a state the directory does not hold.
    #[error(
        "{} has no state named {name:?} (--states); it holds: {}",
        dir.display(),
        available.join(", ")
    )]
    UnknownState { dir: PathBuf, name: String, available: Vec<String> },
    /// Reading a stored table failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// `vtkio` could not encode a file.
    #[error("encoding {} as VTK: {message}", path.display())]
    Vtk { path: PathBuf, message: String },
    /// Stored data contradict themselves.
    #[error("{}: {problem}", path.display())]
    Inconsistent { path: PathBuf, problem: String },
    /// A file-system operation failed.
    #[error("{op} {}: {source}", path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `job.json` is unreadable.
    #[error("{}: {message}", path.display())]
    Record { path: PathBuf, message: String },
}

/// What to export.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExportOptions {
    /// States to export, in this order (default: every stored state, `pre` first).
    pub states: Option<Vec<String>>,
    /// Leave out the history frames even where the job recorded them.
    pub no_history: bool,
}

/// What one export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// Export directory.
    pub dir: PathBuf,
    /// The collection of the states.
    pub pvd: PathBuf,
    pub states: Vec<String>,
    /// Whether `boxes.vtp` was written (the job has an analysis).
    pub boxes: bool,
    /// History collections written, and the frames they list.
    pub history: Vec<PathBuf>,
    pub frames: usize,
}

impl ExportSummary {
    /// One line about the export.
    pub fn describe(&self) -> String {
        let mut text = format!(
            "{}: states {} (open {})",
            self.dir.display(),
            self.states.join(", "),
            self.pvd.display()
        );
        if !self.boxes {
            text.push_str("; no analysis, so no boxes.vtp");
        }
        if !self.history.is_empty() {
            text.push_str(&format!("; history of {} frames", self.frames));
        }
        text
    }
}

fn is_state_dir(dir: &Path) -> bool {
    dir.join(PARTICLES_FILE).is_file() && dir.join(CONTACTS_FILE).is_file()
}

/// The states stored in `job_dir`, in the job's order (`pre`, then the targets) when it has a
/// `job.json`, else `pre` first and the others by name.
pub fn stored_states(job_dir: &Path) -> Result<Vec<String>, ExportError> {
    let record = read_record(job_dir)?;
    let names: Vec<String> = match &record {
        Some(r) => job_state_names(&r.spec),
        None => {
            let entries = std::fs::read_dir(job_dir).map_err(|source| ExportError::Io {
                op: "listing",
                path: job_dir.to_owned(),
                source,
            })?;
            let mut names: Vec<String> = entries
                .filter_map(|e| e.ok())
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect();
            names.sort_by_key(|n| (n != REFERENCE_STATE, n.clone()));
            names
        }
    };
    Ok(names.into_iter().filter(|n| is_state_dir(&job_dir.join(n))).collect())
}

fn read_record(job_dir: &Path) -> Result<Option<JobRecord>, ExportError> {
    JobRecord::read(job_dir).map_err(|e| ExportError::Record {
        path: JobRecord::path(job_dir),
        message: format!("{e:#}"),
    })
}

/// The rows of `batch` whose string column `column` equals `value`.
fn rows_where(batch: &RecordBatch, column: &str, value: &str) -> Option<RecordBatch> {
    let names = batch.column_by_name(column)?.as_any().downcast_ref::<StringArray>()?;
    let mask: BooleanArray = names.iter().map(|n| Some(n == Some(value))).collect();
    let rows = arrow::compute::filter_record_batch(batch, &mask).ok()?;
    (rows.num_rows() > 0).then_some(rows)
}

/// Exports the states of the job (or state) directory `job_dir` into `out_dir`; see the
/// module documentation for the layout. The collection is named after the directory.
pub fn export_job_dir(
    job_dir: &Path,
    out_dir: &Path,
    opts: &ExportOptions,
) -> Result<ExportSummary, ExportError> {
    let available = stored_states(job_dir)?;
    if available.is_empty() {
        return Err(ExportError::NoStates { dir: job_dir.to_owned() });
    }
    let selected = match &opts.states {
        Some(names) => {
            for name in names {
                if !available.contains(name) {
                    return Err(ExportError::UnknownState {
                        dir: job_dir.to_owned(),
                        name: name.clone(),
                        available: available.clone(),
                    });
                }
            }
            names.clone()
        }
        None => available.clone(),
    };
    let id = job_dir
        .canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "states".to_owned());

    // Displacements are measured from the reference state, when there is one.
    let reference: Option<StateSnapshot> = if available.iter().any(|n| n == REFERENCE_STATE) {
        Some(read_state(&job_dir.join(REFERENCE_STATE))?.0)
    } else {
        None
    };
    let analysis = job_dir.join(ANALYSIS_DIR);
    let boxes = match analysis.join(BOXES_FILE) {
        p if p.is_file() => Some(read_table_checked(&p, &boxes_schema())?.batch),
        _ => None,
    };
    let strain = match analysis.join(STRAIN_FILE) {
        p if p.is_file() => Some(read_table_checked(&p, &strain_schema())?.batch),
        _ => None,
    };

    let mut times = Vec::new();
    for name in &selected {
        let dir = out_dir.join(name);
        std::fs::create_dir_all(&dir).map_err(|source| ExportError::Io {
            op: "creating",
            path: dir.clone(),
            source,
        })?;
        let (snap, _) = read_state(&job_dir.join(name))?;
        let against = reference.as_ref().filter(|_| name != REFERENCE_STATE);
        state::write_particles(&dir.join(PARTICLES_VTP), &snap, against)?;
        state::write_contacts(&dir.join(CONTACTS_VTP), &dir.join(CONTACT_POINTS_VTP), &snap)?;
        if boxes.is_some() {
            let tables = StateBoxes {
                boxes: boxes.as_ref().and_then(|b| rows_where(b, "state", name)),
                strain: strain.as_ref().and_then(|s| {
                    rows_where(s, "to_state", name)
                        .and_then(|s| rows_where(&s, "from_state", REFERENCE_STATE))
                }),
            };
            if tables.boxes.is_some() {
                state::write_boxes(&dir.join(BOXES_VTP), &tables)?;
            }
        }
        times.push(snap.time);
    }

    let mut entries = Vec::new();
    for (name, t) in selected.iter().zip(timesteps(&times)) {
        let parts = [PARTICLES_VTP, CONTACTS_VTP, CONTACT_POINTS_VTP, BOXES_VTP];
        for (part, file) in parts.iter().enumerate() {
            if out_dir.join(name).join(file).is_file() {
                entries.push(PvdEntry {
                    timestep: t,
                    part: part as u32,
                    name: file.trim_end_matches(".vtp").to_owned(),
                    file: format!("{name}/{file}"),
                });
            }
        }
    }
    let pvd = out_dir.join(format!("{id}.pvd"));
    write_collection(&pvd, &entries)?;

    let (history, frames) = if opts.no_history {
        (Vec::new(), 0)
    } else {
        history::export_history(job_dir, out_dir, &id, &selected)?
    };
    Ok(ExportSummary {
        dir: out_dir.to_owned(),
        pvd,
        states: selected,
        boxes: boxes.is_some(),
        history,
        frames,
    })
}

/// How one job of a study fared in `study export`.
#[derive(Debug)]
pub enum JobExport {
    Done(ExportSummary),
    /// Not done yet.
    Skipped(String),
    Failed(ExportError),
}

/// `study export <manifest>`: exports every done job of the plan, into `<out>/<job id>/` when
/// `out` is given, else into `<job dir>/vtk/`. Jobs in id order.
pub fn export_study(
    plan: &Plan,
    out: Option<&Path>,
    opts: &ExportOptions,
    mut report: impl FnMut(&str, &JobExport),
) -> Vec<(String, JobExport)> {
    let mut results = Vec::new();
    for job in &plan.jobs {
        let dir = plan.job_dir(&job.id);
        let result = match read_record(&dir) {
            Ok(Some(r)) if r.status == JobStatus::Done => {
                let target = out.map_or_else(|| dir.join(EXPORT_DIR), |o| o.join(&job.id));
                match export_job_dir(&dir, &target, opts) {
                    Ok(summary) => JobExport::Done(summary),
                    Err(e) => JobExport::Failed(e),
                }
            }
            Ok(Some(r)) => JobExport::Skipped(format!("job is {}", r.status)),
            Ok(None) => JobExport::Skipped("job has not run".into()),
            Err(e) => JobExport::Failed(e),
        };
        report(&job.id, &result);
        results.push((job.id.clone(), result));
    }
    results
}
