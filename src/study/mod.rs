//! The study orchestrator: manifest (raw, as written) → plan (validated, resolved, hashed job
//! ids) → pool of workers → ledger of job states → analysis.
//!
//! # Output layout
//!
//! ```text
//! <output>/study.json                             resolved manifest, code version, runs, job list
//! <output>/jobs/<job_id>/job.json                 parameters, seed, provenance, status, timings,
//!                                                 angle of repose per state, attempts
//! <output>/jobs/<job_id>/<state>/particles.parquet    state = pre, then one folder per
//! <output>/jobs/<job_id>/<state>/contacts.parquet     relaxation target (named in the manifest)
//! <output>/jobs/<job_id>/analysis/boxes.parquet   box stress of every state
//! <output>/jobs/<job_id>/analysis/strain.parquet  strain pre → each post state, four methods
//! <output>/jobs/<job_id>/job.lock                 while a process runs the job
//! <output>/jobs/<job_id>/checkpoint*.bin          while the job is unfinished
//! <output>/superseded/<job_id>/                   results of other parameters, moved by --force
//! ```
//!
//! Every file is written atomically (dot-prefixed temporary, fsync, rename), so a kill at any
//! instant leaves complete files only; `job.json` says how far a job got, and the checkpoints
//! let the next `study run` continue it.
//!
//! # Modules
//!
//! - [`manifest`]: the JSON types, parsing with JSON paths in errors, the JSON Schema.
//! - [`plan`]: overrides merged, values checked, seeds derived, job ids hashed.
//! - [`run`] and [`pool`]: `study run`: the pre-flight check of the output, the worker pool.
//! - [`job`]: one job in its directory: lock, run or resume, store states, analyse.
//! - [`lock`]: per-job lock files with stale-lock recovery.
//! - [`error`]: what can go wrong, naming the file, option or command concerned.
//! - [`ledger`]: `job.json` and `study.json`.
//! - [`analyze`] and [`tables`]: the analysis tables of a job or of any directory of states.
//! - [`status`], [`progress`], [`provenance`]: reporting.
//! - [`submit`]: `study slurm`, the study as a Slurm job array and an `afterany` reducer.
//! - [`reduce`]: `study reduce`, the outcome check (and, later, the study-level results).

pub mod analyze;
pub mod cost;
pub mod error;
pub mod job;
pub mod ledger;
pub mod lock;
pub mod manifest;
pub mod plan;
pub mod pool;
pub mod progress;
pub mod provenance;
pub mod reduce;
pub mod run;
pub mod status;
pub mod submit;
pub mod tables;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

pub use analyze::{analyze_directory, analyze_study, AnalysisSummary, JobAnalysis};
pub use error::{Error, Result};
pub use job::JobOutcome;
pub use manifest::{manifest_schema_json, read_manifest, Manifest, ManifestError, Problem};
pub use plan::{Plan, PlannedJob};
pub use progress::ProgressMode;
pub use run::{run_study, RunOptions, RunSummary, SupersededResults};
pub use status::{study_status, StatusReport};

/// Folder of the job directories in an output directory.
pub const JOBS_DIR: &str = "jobs";
/// Folder that `--force` moves job directories of other parameters to.
pub const SUPERSEDED_DIR: &str = "superseded";
/// Lock file serialising updates of `study.json`.
pub const STUDY_LOCK_FILE: &str = ".study.lock";

/// Parquet metadata keys: the store's, plus the orchestrator's own.
pub mod keys {
    pub use crate::store::schema::keys::*;
    /// Id of the job the file belongs to.
    pub const JOB_ID: &str = "sandpile.job_id";
    /// The job's seed (decimal).
    pub const SEED: &str = "sandpile.seed";
    /// Floor top in m (shortest round-trip decimal): the RVE grid's origin.
    pub const FLOOR_TOP: &str = "sandpile.floor_top";
    /// Particles removed (fell off the floor) before the state was recorded.
    pub const REMOVED: &str = "sandpile.removed";
    /// Analysis tables: the analysis settings as JSON.
    pub const ANALYSIS_PARAMS: &str = "sandpile.analysis_params";
    /// Analysis tables: RVE box side and stride in m.
    pub const BOX_SIDE: &str = "sandpile.box_side";
    pub const BOX_STRIDE: &str = "sandpile.box_stride";
    /// Analysis tables: the schema version of the analysis tables.
    pub const ANALYSIS_SCHEMA_VERSION: &str = SCHEMA_VERSION;
}

/// A flag set by the first SIGINT (Ctrl-C), SIGTERM or SIGUSR1 (what Slurm's
/// `--signal=B:USR1@<lead>` sends before a time limit); a second one ends the process at once
/// with status 130. Jobs watching the flag write a checkpoint and stop, and the run exits
/// non-zero, so an interrupted Slurm task does not count as done.
pub fn cancel_on_signals() -> Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    #[cfg(unix)]
    for signal in
        [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM, signal_hook::consts::SIGUSR1]
    {
        // Registered first, so it sees the flag as the previous signal left it.
        signal_hook::flag::register_conditional_shutdown(signal, 130, Arc::clone(&flag))
            .map_err(Error::Signals)?;
        signal_hook::flag::register(signal, Arc::clone(&flag)).map_err(Error::Signals)?;
    }
    #[cfg(not(unix))]
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&flag))
        .map_err(Error::Signals)?;
    Ok(flag)
}

/// What `study validate` prints: the groups, the job count and the output; with `list_jobs`,
/// every job id and seed.
pub fn describe_plan(plan: &Plan, list_jobs: bool) -> String {
    let mut text = format!(
        "{}: valid study {:?}: {} jobs, output {}",
        plan.manifest_path.display(),
        plan.name(),
        plan.jobs.len(),
        plan.output.display()
    );
    for group in &plan.manifest.groups {
        let first = plan.jobs.iter().find(|j| j.group == group.name).expect("groups have jobs");
        let targets: Vec<String> = first
            .spec
            .relaxation
            .targets
            .iter()
            .map(|t| match (t.factor, t.gravity) {
                (Some(f), _) => format!("{} (×{f})", t.name),
                (_, Some(g)) => format!("{} (g = {g})", t.name),
                _ => t.name.clone(),
            })
            .collect();
        text.push_str(&format!(
            "\n  group {}: {} × {}, {} particles, g = {} m/s², dt = {:e} s, targets {}",
            group.name,
            group.replicas,
            serde_json::to_value(first.spec.protocol).expect("serialises").as_str().unwrap_or("?"),
            first.spec.particles,
            first.spec.gravity,
            first.spec.integrator.dt,
            targets.join(", ")
        ));
    }
    if list_jobs {
        for job in &plan.jobs {
            text.push_str(&format!("\n  {}  seed {}", job.id, job.spec.seed));
        }
    }
    text
}
