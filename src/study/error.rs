//! What can go wrong in the orchestrator: every variant names the file, directory, option or
//! command concerned, and shows its cause in its own message.

use std::path::{Path, PathBuf};
use std::process::ExitStatus;

use super::ledger::RECORD_FORMAT;
use super::lock::LockError;
use super::run::{SupersededResults, MAX_THREADS_PER_JOB};
use crate::analysis::AnalysisError;
use crate::error::IoError;
use crate::slurm::SlurmError;
use crate::store::StoreError;

/// Errors of the study layer.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Io(#[from] IoError),
    /// Renaming a directory failed.
    #[error("moving {} to {}: {source}", from.display(), to.display())]
    Move {
        from: PathBuf,
        to: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A job or study record (`job.json`, `study.json`) cannot be read.
    #[error("cannot read {}: {source}", path.display())]
    ReadRecord {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A record is not valid JSON of the expected form; `what` is "job record" or "study record".
    #[error("{}: unreadable {what}: {source}", path.display())]
    UnreadableRecord {
        path: PathBuf,
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// A record without a usable `format` field.
    #[error(
        "{}: unreadable {what}: field `format` missing or not a non-negative integer (expected \
         {RECORD_FORMAT})",
        path.display()
    )]
    RecordFormatMissing { path: PathBuf, what: &'static str },
    /// A record of another [`RECORD_FORMAT`].
    #[error(
        "{}: {what} of format {found}, but this build reads format {RECORD_FORMAT} (written by {} \
         version of sandpile)",
        path.display(),
        if *found > u64::from(RECORD_FORMAT) { "a newer" } else { "an older" }
    )]
    RecordFormat { path: PathBuf, what: &'static str, found: u64 },
    /// An unreadable `study.json` could not be moved aside either.
    #[error("{unreadable}; moving it to {} failed too: {source}", aside.display())]
    SetAside {
        unreadable: Box<Error>,
        aside: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A JSON file written by `study slurm` (`slurm/submission.json`) cannot be parsed.
    #[error("reading {}: {source}", path.display())]
    ParseJson {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// Encoding `what` as JSON failed.
    #[error("encoding {what} as JSON: {source}")]
    EncodeJson {
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// A job directory holds a `job.json` of other parameters than the plan's.
    #[error(
        "{} was written for other parameters than the plan's (use a new output directory, or \
         --force to move it aside)",
        path.display()
    )]
    OtherParameters { path: PathBuf },
    /// The output holds results of other parameters (without `--force`).
    #[error(transparent)]
    Superseded(#[from] SupersededResults),
    /// `--force` cannot move a job directory that a live process runs.
    #[error("{} is being run by {holder}; stop that process first", dir.display())]
    BeingRun { dir: PathBuf, holder: String },
    /// `--job-index` beyond the plan.
    #[error(
        "--job-index {index}: the plan of {} has {jobs} jobs (indices 0 to {})",
        manifest.display(),
        jobs.saturating_sub(1)
    )]
    JobIndex { index: usize, manifest: PathBuf, jobs: usize },
    /// `--threads-per-job` out of range.
    #[error(
        "--threads-per-job {threads}: expected 1 to {MAX_THREADS_PER_JOB} force-loop threads per \
         job (this machine has {cores} cores)"
    )]
    ThreadsPerJob { threads: usize, cores: usize },
    /// A pool of `--threads-per-job` threads cannot be started.
    #[error("--threads-per-job {threads}: cannot start that many threads: {source}")]
    ThreadPool {
        threads: usize,
        #[source]
        source: rayon::ThreadPoolBuildError,
    },
    /// The signal handlers (Ctrl-C, SIGTERM, SIGUSR1) cannot be installed.
    #[error("installing the signal handlers: {0}")]
    Signals(#[source] std::io::Error),
    /// `study analyze` was given no state.
    #[error("no states to analyse")]
    NoStates,
    /// A directory given to `study analyze` holds no state.
    #[error(
        "{} holds no state: expected {} and {} in it or in its subdirectories",
        dir.display(),
        crate::store::PARTICLES_FILE,
        crate::store::CONTACTS_FILE
    )]
    NoStatesIn { dir: PathBuf },
    /// `--from` names no state of those analysed.
    #[error("no state named {name:?} to compute strains from")]
    NoReferenceState { name: String },
    /// A state's floor top in its metadata is not a number.
    #[error("{}: bad {} {text:?}: {source}", dir.display(), super::keys::FLOOR_TOP)]
    FloorTop {
        dir: PathBuf,
        text: String,
        #[source]
        source: std::num::ParseFloatError,
    },
    /// The analysis of a state (`what`: "state pre", "strain pre → post") failed.
    #[error("{what}: {source}")]
    AnalyseState {
        what: String,
        #[source]
        source: AnalysisError,
    },
    /// Invalid analysis settings.
    #[error(transparent)]
    AnalysisParams(#[from] AnalysisError),
    /// An analysis table could not be assembled.
    #[error("building {}: {source}", path.display())]
    BuildTable {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    /// The study executable's path cannot be found.
    #[error("finding the study executable: {0}")]
    CurrentExe(#[source] std::io::Error),
    /// A path cannot be made absolute for a batch script.
    #[error("making the {what} path {} absolute: {source}", path.display())]
    Absolute {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `sbatch` or `squeue` ran and failed; `command` is what ran (e.g. "sbatch <script>").
    #[error("{command} failed ({status}): {stderr}")]
    CommandFailed { command: String, status: ExitStatus, stderr: String },
    /// The array was submitted, its reducer was not.
    #[error(
        "the array {array_job_id} was submitted, its reducer was not: cancel the array (scancel \
         {array_job_id}) or run `study reduce` by hand once it has ended: {source}"
    )]
    ReducerNotSubmitted {
        array_job_id: u64,
        #[source]
        source: Box<Error>,
    },
    // The errors of other modules, boxed to keep `Result`s small.
    #[error(transparent)]
    Lock(Box<LockError>),
    #[error(transparent)]
    Store(Box<StoreError>),
    #[error(transparent)]
    Slurm(Box<SlurmError>),
}

macro_rules! from_boxed {
    ($($variant:ident($error:ty)),* $(,)?) => {
        $(impl From<$error> for Error {
            fn from(e: $error) -> Self {
                Error::$variant(Box::new(e))
            }
        })*
    };
}

from_boxed!(Lock(LockError), Store(StoreError), Slurm(SlurmError));

/// Result of the study layer.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io(IoError { op, path: path.into(), source })
    }

    /// An [`Error::Io`] maker for `map_err`.
    pub(crate) fn io_at<'a>(
        op: &'static str,
        path: &'a Path,
    ) -> impl FnOnce(std::io::Error) -> Error + 'a {
        move |source| Error::io(op, path, source)
    }
}
