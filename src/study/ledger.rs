//! The ledger: `job.json` of every job and `study.json` of the study — what was run, with which
//! parameters and code, where, when, how long each stage took, and how it ended.
//!
//! `job.json` is the authority on a job's state; it is rewritten atomically (through
//! [`crate::store::write_atomic`]) at every event of the job. `study.json` summarises; it is
//! rewritten at the start and end of every `study run`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{Error, Result};
use super::manifest::Manifest;
use super::plan::{Plan, PlannedJob};
use super::provenance::{host_name, now_rfc3339, CodeVersion};
use crate::analysis::AnalysisParams;
use crate::engine::StageTimes;
use crate::protocol::{
    sum_phase_costs, AngleOfRepose, Balance, JobSpec, PhaseCost, Progress, RecordedState,
};
use crate::store::write_atomic;

/// File name of a job's record.
pub const JOB_FILE: &str = "job.json";
/// File name of the study's record.
pub const STUDY_FILE: &str = "study.json";
/// Version of the layout of `job.json` and `study.json`.
pub const RECORD_FORMAT: u32 = 1;

/// Where a job stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// Not started.
    Pending,
    /// Being run (when no live process holds the job's lock, `study status` shows it as
    /// interrupted: the process was killed).
    Running,
    /// Stopped before the end (Ctrl-C, SIGTERM, kill); the next `study run` resumes it from its
    /// last checkpoint.
    Interrupted,
    /// All states and the analysis are stored.
    Done,
    /// Ended with an error; the next `study run` retries it.
    Failed,
}

impl JobStatus {
    /// The lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Pending => "pending",
            JobStatus::Running => "running",
            JobStatus::Interrupted => "interrupted",
            JobStatus::Done => "done",
            JobStatus::Failed => "failed",
        }
    }
}

impl std::fmt::Display for JobStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Wall time per stage in s (not physics: never part of any result).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    /// Neighbour-list rebuilds.
    pub broad_phase: f64,
    /// Polygon overlaps, contact geometry and the contact law.
    pub narrow_phase: f64,
    /// Gear predictor and corrector (with the per-particle force gather).
    pub integration: f64,
    /// Writing recorded states (Parquet) and job records.
    pub output: f64,
    /// The analysis at the end of the job.
    pub analysis: f64,
}

impl StageSeconds {
    /// The engine's stages.
    pub fn from_engine(t: &StageTimes) -> Self {
        StageSeconds {
            broad_phase: t.broad_phase.as_secs_f64(),
            narrow_phase: t.narrow_phase.as_secs_f64(),
            integration: (t.predict + t.correct).as_secs_f64(),
            output: 0.0,
            analysis: 0.0,
        }
    }

    /// Adds `other` stage by stage.
    pub fn add(&mut self, other: &StageSeconds) {
        self.broad_phase += other.broad_phase;
        self.narrow_phase += other.narrow_phase;
        self.integration += other.integration;
        self.output += other.output;
        self.analysis += other.analysis;
    }
}

/// Angle of repose in degrees, read two ways (SPEC §5); `null` where undefined (a flank too
/// short to fit, no pile). Records written before the triangle measure have `null` there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AngleRecord {
    /// Flank fit: slopes of straight lines fitted to the flanks.
    pub left_deg: Option<f64>,
    pub right_deg: Option<f64>,
    pub mean_deg: Option<f64>,
    /// Triangle: apex height over the distance from the apex to each flank's foot.
    #[serde(default)]
    pub triangle_left_deg: Option<f64>,
    #[serde(default)]
    pub triangle_right_deg: Option<f64>,
    #[serde(default)]
    pub triangle_mean_deg: Option<f64>,
    /// Apex height above the floor top and base width (foot to foot) of the triangle, m.
    #[serde(default)]
    pub apex_height: Option<f64>,
    #[serde(default)]
    pub base_width: Option<f64>,
}

impl From<&AngleOfRepose> for AngleRecord {
    fn from(a: &AngleOfRepose) -> Self {
        let finite = |x: f64| x.is_finite().then_some(x);
        AngleRecord {
            left_deg: finite(a.left_deg),
            right_deg: finite(a.right_deg),
            mean_deg: finite(a.mean_deg),
            triangle_left_deg: finite(a.triangle_left_deg),
            triangle_right_deg: finite(a.triangle_right_deg),
            triangle_mean_deg: finite(a.triangle_mean_deg),
            apex_height: finite(a.apex_height),
            base_width: finite(a.base_width),
        }
    }
}

/// A recorded state, as measured when it was recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateRecord {
    /// "pre" or the relaxation target's name (= the folder name).
    pub name: String,
    /// Simulated time, s.
    pub time: f64,
    /// Gravity, m/s².
    pub gravity: f64,
    /// Floor top, m (origin of the RVE grid).
    pub floor_top: f64,
    /// Particles removed so far because they fell off the floor.
    pub removed: u64,
    /// Movable particles.
    pub particles: usize,
    /// Contacts.
    pub contacts: usize,
    pub angle_of_repose: AngleRecord,
    /// Static balance (`null` in records written before it was measured).
    #[serde(default)]
    pub balance: Option<BalanceRecord>,
}

/// Unbalanced forces of a state's movable particles: r = |contact forces + weight| / weight
/// per particle (0: in balance; 1: in free fall); `null` where undefined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BalanceRecord {
    /// 95th percentile (nearest rank) of r.
    pub p95: Option<f64>,
    pub median: Option<f64>,
    pub max: Option<f64>,
    /// Particles with r > 0.1 and r > 0.5.
    pub above_10_percent: usize,
    pub above_50_percent: usize,
}

impl From<&Balance> for BalanceRecord {
    fn from(b: &Balance) -> Self {
        let finite = |x: f64| x.is_finite().then_some(x);
        BalanceRecord {
            p95: finite(b.p95),
            median: finite(b.median),
            max: finite(b.max),
            above_10_percent: b.above_10_percent,
            above_50_percent: b.above_50_percent,
        }
    }
}

impl StateRecord {
    pub fn of(state: &RecordedState) -> Self {
        let p = &state.snapshot.particles;
        StateRecord {
            name: state.name.clone(),
            time: state.snapshot.time,
            gravity: state.snapshot.gravity,
            floor_top: state.floor_top,
            removed: state.removed,
            particles: p.fixed.iter().filter(|f| !**f).count(),
            contacts: state.snapshot.contacts.len(),
            angle_of_repose: AngleRecord::from(&state.angle),
            balance: Some(BalanceRecord::from(&state.balance)),
        }
    }
}

/// The last progress report of a job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProgressRecord {
    /// pouring, settling, ramping, relaxing, done.
    pub phase: String,
    /// Relaxation target while ramping or relaxing.
    pub target: Option<String>,
    /// Simulated time, s.
    pub time: f64,
    pub particles: usize,
    pub target_particles: u32,
    pub steps: u64,
    /// Wall time of the current attempt when it was reported, s.
    pub attempt_seconds: f64,
    /// When it was reported (RFC 3339).
    pub updated: String,
}

impl ProgressRecord {
    pub fn of(p: &Progress, attempt_seconds: f64) -> Self {
        ProgressRecord {
            phase: p.phase.to_string(),
            target: p.target_name.clone(),
            time: p.time,
            particles: p.particles,
            target_particles: p.target_particles,
            steps: p.steps,
            attempt_seconds,
            updated: now_rfc3339(),
        }
    }
}

/// One run of a job by one process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// 1, 2, …
    pub number: u32,
    /// Why it ran: "new job", "resumed after interruption", "retried after failure: …"; with
    /// "; resumed from checkpoint at t = … s" once known.
    pub reason: String,
    pub host: String,
    pub pid: u32,
    pub code: CodeVersion,
    pub started: String,
    pub ended: Option<String>,
    /// How it ended: "done", "failed: …", "cancelled at t = … s"; `null` while running or
    /// when the process was killed.
    pub outcome: Option<String>,
    /// Simulated time of the checkpoint it resumed from.
    pub resumed_from: Option<f64>,
    pub wall_seconds: Option<f64>,
    pub steps: Option<u64>,
    pub stage_seconds: Option<StageSeconds>,
    /// Force-loop threads it ran with (absent in records written before it was kept).
    #[serde(default)]
    pub threads: Option<usize>,
    /// Steps, particle-steps and wall time per phase (pouring, settling, ramping / relaxing
    /// per target), as of its last progress save or its end; steps a killed process took after
    /// its last checkpoint are counted again by the attempt that resumes.
    #[serde(default)]
    pub phases: Vec<PhaseCost>,
    pub warnings: Vec<String>,
}

/// The analysis stored in `analysis/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnalysisRecord {
    pub params: AnalysisParams,
    /// RVE box side in m.
    pub box_side: f64,
    /// States in `boxes.parquet`; strain is from `pre` to each of the others.
    pub states: Vec<String>,
    pub box_rows: usize,
    pub strain_rows: usize,
    pub computed: String,
    pub seconds: f64,
}

/// Content of `jobs/<id>/job.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    pub format: u32,
    pub job_id: String,
    pub study: String,
    pub group: String,
    pub replica: u32,
    pub seed: u64,
    pub status: JobStatus,
    /// Why the job failed (status failed).
    pub failure: Option<String>,
    /// The resolved parameters the job runs with.
    pub spec: JobSpec,
    pub analysis_params: AnalysisParams,
    /// Code of the latest attempt.
    pub code: CodeVersion,
    /// Host of the latest attempt.
    pub host: Option<String>,
    /// Start of the first attempt and end of the last one (RFC 3339).
    pub started: Option<String>,
    pub ended: Option<String>,
    /// Sums over attempts.
    pub wall_seconds: f64,
    pub steps: u64,
    pub stage_seconds: StageSeconds,
    /// The attempts' [`Attempt::phases`] summed phase by phase: what the job cost.
    #[serde(default)]
    pub phases: Vec<PhaseCost>,
    pub progress: Option<ProgressRecord>,
    /// Recorded states, in recording order.
    pub states: Vec<StateRecord>,
    pub analysis: Option<AnalysisRecord>,
    pub attempts: Vec<Attempt>,
}

impl JobRecord {
    /// The record of a job not yet started.
    pub fn new(study: &str, job: &PlannedJob) -> Self {
        JobRecord {
            format: RECORD_FORMAT,
            job_id: job.id.clone(),
            study: study.to_owned(),
            group: job.group.clone(),
            replica: job.replica,
            seed: job.spec.seed,
            status: JobStatus::Pending,
            failure: None,
            spec: job.spec.clone(),
            analysis_params: job.analysis.clone(),
            code: CodeVersion::current().clone(),
            host: None,
            started: None,
            ended: None,
            wall_seconds: 0.0,
            steps: 0,
            stage_seconds: StageSeconds::default(),
            phases: Vec::new(),
            progress: None,
            states: Vec::new(),
            analysis: None,
            attempts: Vec::new(),
        }
    }

    /// Sets attempt `k`'s phase costs and the job's sums over attempts.
    pub fn set_attempt_phases(&mut self, k: usize, phases: Vec<PhaseCost>) {
        self.attempts[k].phases = phases;
        self.phases = sum_phase_costs(self.attempts.iter().map(|a| a.phases.as_slice()));
    }

    /// Path of the record of the job in `job_dir`.
    pub fn path(job_dir: &Path) -> PathBuf {
        job_dir.join(JOB_FILE)
    }

    /// Reads `job_dir/job.json`; `Ok(None)` if absent. A record of another
    /// [`RECORD_FORMAT`] is an error naming both versions.
    pub fn read(job_dir: &Path) -> Result<Option<JobRecord>> {
        read_record(&Self::path(job_dir), "job record")
    }

    /// Atomically writes `job_dir/job.json`.
    pub fn write(&self, job_dir: &Path) -> Result<()> {
        write_record(&Self::path(job_dir), self, "the job record")
    }

    /// The record of a state, if recorded.
    pub fn state(&self, name: &str) -> Option<&StateRecord> {
        self.states.iter().find(|s| s.name == name)
    }

    /// Records (or replaces, on a rerun) a state.
    pub fn set_state(&mut self, state: StateRecord) {
        match self.states.iter_mut().find(|s| s.name == state.name) {
            Some(slot) => *slot = state,
            None => self.states.push(state),
        }
    }
}

/// A job as listed in `study.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyJob {
    pub id: String,
    pub group: String,
    pub replica: u32,
    pub seed: u64,
    pub status: JobStatus,
    pub failure: Option<String>,
    pub wall_seconds: f64,
}

/// One `study run` process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub host: String,
    pub pid: u32,
    pub code: CodeVersion,
    pub started: String,
    pub ended: Option<String>,
    pub workers: usize,
    pub threads_per_job: usize,
    /// "complete", "N failed", "cancelled", …; `null` while running or if killed.
    pub outcome: Option<String>,
}

/// Content of `<output>/study.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyRecord {
    pub format: u32,
    pub name: String,
    /// The manifest file as given on the command line.
    pub manifest_file: String,
    /// The manifest with every default filled in.
    pub manifest: Manifest,
    pub output: String,
    /// Code of the latest run.
    pub code: CodeVersion,
    /// Start of the first run, end of the latest.
    pub started: String,
    pub ended: Option<String>,
    /// Every job of the plan, ordered by id, with its status at the last update.
    pub jobs: Vec<StudyJob>,
    /// Every `study run` on this output, oldest first.
    pub runs: Vec<RunRecord>,
}

impl StudyRecord {
    /// Reads `output/study.json` if present and readable.
    pub fn read(output: &Path) -> Option<StudyRecord> {
        Self::load(output).ok().flatten()
    }

    /// Reads `output/study.json`: `Ok(None)` if absent; an error naming the file if it cannot
    /// be read or parsed, or is of another [`RECORD_FORMAT`].
    pub fn load(output: &Path) -> Result<Option<StudyRecord>> {
        read_record(&output.join(STUDY_FILE), "study record")
    }

    /// Reads `output/study.json` for an update. One that cannot be read is not overwritten
    /// (it holds the run history): it is renamed to `study.json.unreadable` (`.1`, `.2`, … if
    /// taken), and the returned note says why and where it went.
    pub fn load_or_set_aside(output: &Path) -> Result<(Option<StudyRecord>, Option<String>)> {
        let error = match Self::load(output) {
            Ok(record) => return Ok((record, None)),
            Err(e) => e,
        };
        let path = output.join(STUDY_FILE);
        let mut aside = output.join(format!("{STUDY_FILE}.unreadable"));
        let mut n = 1;
        while aside.exists() {
            aside = output.join(format!("{STUDY_FILE}.unreadable.{n}"));
            n += 1;
        }
        if let Err(source) = std::fs::rename(&path, &aside) {
            return Err(Error::SetAside { unreadable: Box::new(error), aside, source });
        }
        let note = format!(
            "warning: {error}; kept it as {} and started a new {STUDY_FILE} (the run history \
             before now is in the old file)",
            aside.display()
        );
        Ok((None, Some(note)))
    }

    /// The record for `plan`, keeping the run history of `previous`.
    pub fn for_plan(plan: &Plan, previous: Option<StudyRecord>) -> Self {
        let (started, runs) = match previous {
            Some(p) => (p.started, p.runs),
            None => (now_rfc3339(), Vec::new()),
        };
        StudyRecord {
            format: RECORD_FORMAT,
            name: plan.name().to_owned(),
            manifest_file: plan.manifest_path.display().to_string(),
            manifest: plan.manifest.clone(),
            output: plan.output.display().to_string(),
            code: CodeVersion::current().clone(),
            started,
            ended: None,
            jobs: Vec::new(),
            runs,
        }
    }

    /// Refreshes the job list from the job records on disk.
    pub fn refresh_jobs(&mut self, plan: &Plan) {
        self.jobs = plan
            .jobs
            .iter()
            .map(|job| {
                let record = JobRecord::read(&plan.job_dir(&job.id)).ok().flatten();
                StudyJob {
                    id: job.id.clone(),
                    group: job.group.clone(),
                    replica: job.replica,
                    seed: job.spec.seed,
                    status: record.as_ref().map_or(JobStatus::Pending, |r| r.status),
                    failure: record.as_ref().and_then(|r| r.failure.clone()),
                    wall_seconds: record.as_ref().map_or(0.0, |r| r.wall_seconds),
                }
            })
            .collect();
    }

    /// Atomically writes `output/study.json`.
    pub fn write(&self, output: &Path) -> Result<()> {
        write_record(&output.join(STUDY_FILE), self, "the study record")
    }
}

/// Reads a `job.json` or `study.json` (`what`: "job record" or "study record"): `Ok(None)` if
/// absent.
fn read_record<T: serde::de::DeserializeOwned>(
    path: &Path,
    what: &'static str,
) -> Result<Option<T>> {
    match std::fs::read_to_string(path) {
        Ok(text) => parse_record(path, &text, what).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(Error::ReadRecord { path: path.to_owned(), source }),
    }
}

/// Parses a `job.json` or `study.json` text, checking its `format` first so that a record of
/// another version is reported as such rather than as a missing or unknown field.
fn parse_record<T: serde::de::DeserializeOwned>(
    path: &Path,
    text: &str,
    what: &'static str,
) -> Result<T> {
    let unreadable = |source| Error::UnreadableRecord { path: path.to_owned(), what, source };
    let value: serde_json::Value = serde_json::from_str(text).map_err(unreadable)?;
    match value.get("format").and_then(serde_json::Value::as_u64) {
        Some(f) if f == u64::from(RECORD_FORMAT) => {}
        Some(found) => return Err(Error::RecordFormat { path: path.to_owned(), what, found }),
        None => return Err(Error::RecordFormatMissing { path: path.to_owned(), what }),
    }
    serde_json::from_value(value).map_err(unreadable)
}

/// Atomically writes a record as pretty JSON with a final newline.
fn write_record<T: Serialize>(path: &Path, record: &T, what: &'static str) -> Result<()> {
    let mut text = serde_json::to_string_pretty(record)
        .map_err(|source| Error::EncodeJson { what, source })?;
    text.push('\n');
    write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// A new run record for this process.
pub fn this_run(workers: usize, threads_per_job: usize) -> RunRecord {
    RunRecord {
        host: host_name(),
        pid: std::process::id(),
        code: CodeVersion::current().clone(),
        started: now_rfc3339(),
        ended: None,
        workers,
        threads_per_job,
        outcome: None,
    }
}
