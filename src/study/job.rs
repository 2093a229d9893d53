//! One job in its directory: lock, decide why it runs, run (or resume) the simulation while
//! storing each recorded state, analyse, and keep `job.json` up to date at every event.

use std::cell::{Cell, RefCell};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use super::analyze::{analyze_job, StoredState, ANALYSIS_DIR};
use super::error::{Error, Result};
use super::keys;
use super::ledger::{Attempt, JobRecord, JobStatus, ProgressRecord, StageSeconds, StateRecord};
use super::lock::JobLock;
use super::plan::PlannedJob;
use super::provenance::{host_name, now_rfc3339, CodeVersion};
use crate::error::chain;
use crate::protocol::{
    run_job, Frame, FramePosition, JobControl, JobError, Progress, RecordedState, SinkError,
    StateSink,
};
use crate::store::schema::PARTICLE_STRESS_COLUMNS;
use crate::store::{
    remove_stale_temporaries, write_state_with_columns, CheckpointStore, ExtraColumn,
    FrameRecorder, StateMeta,
};

/// Wall time between writes of `job.json` for progress alone.
const PROGRESS_SAVE_INTERVAL: Duration = Duration::from_secs(5);

/// Settings every job of a run shares.
pub struct JobContext<'a> {
    /// Study name (recorded in `job.json`).
    pub study: &'a str,
    /// Force-loop threads of the job.
    pub threads: usize,
    /// Wall time between checkpoints.
    pub checkpoint_interval: Duration,
    /// Set by Ctrl-C / SIGTERM.
    pub cancel: &'a AtomicBool,
    /// Tests only: see [`JobControl::abort_at_step`].
    pub abort_at_step: Option<u64>,
}

/// Something a running job reports.
#[derive(Debug, Clone)]
pub enum JobEvent {
    /// The job got its lock and starts; why it runs.
    Started {
        reason: String,
    },
    Progress(Progress),
    /// A state was stored.
    Recorded {
        name: String,
        time: f64,
    },
    /// The simulation is over; the analysis runs.
    Analyzing,
    /// Something the user should know (also recorded in `job.json`): a damaged checkpoint
    /// replaced by the previous one, a time step close to the limit, a lock taken over.
    Warning(String),
}

/// How a job ended in this process.
#[derive(Debug, Clone, PartialEq)]
pub enum JobOutcome {
    /// Completed now.
    Done { wall_seconds: f64, resumed_from: Option<f64> },
    /// Was complete already.
    AlreadyDone,
    /// Was complete already with other analysis settings: its stored states were analysed
    /// again with the plan's (the simulation did not run).
    Reanalysed { wall_seconds: f64 },
    /// Another live process holds the job.
    Busy(String),
    /// Failed (recorded in `job.json`); the reason.
    Failed(String),
    /// Stopped by the cancel flag after writing a checkpoint.
    Cancelled { time: f64 },
    /// Stopped by the test hook, leaving everything as a SIGKILL would.
    Aborted,
    /// Not started: the run was interrupted first.
    NotStarted,
}

impl JobOutcome {
    /// A one-line description.
    pub fn describe(&self) -> String {
        match self {
            JobOutcome::Done { wall_seconds, resumed_from: None } => {
                format!("done in {wall_seconds:.1} s")
            }
            JobOutcome::Done { wall_seconds, resumed_from: Some(t) } => {
                format!("done in {wall_seconds:.1} s (resumed from t = {t:.4} s)")
            }
            JobOutcome::AlreadyDone => "already done".into(),
            JobOutcome::Reanalysed { wall_seconds } => {
                format!("re-analysed with the plan's analysis settings in {wall_seconds:.1} s")
            }
            JobOutcome::Busy(why) => format!("skipped: {why}"),
            JobOutcome::Failed(why) => format!("FAILED: {why}"),
            JobOutcome::Cancelled { time } => {
                format!("cancelled at t = {time:.4} s (checkpoint written)")
            }
            JobOutcome::Aborted => "aborted (test hook)".into(),
            JobOutcome::NotStarted => "not started (interrupted)".into(),
        }
    }
}

/// Analyses the stored states of done job `record` again with the plan's analysis settings,
/// under the job's lock. On failure the job is marked failed (its states stay; the next run
/// re-simulates it, as for any failed job).
fn reanalyse(
    job: &PlannedJob,
    dir: &Path,
    mut record: JobRecord,
    lock: JobLock,
    events: &dyn Fn(JobEvent),
) -> Result<JobOutcome> {
    events(JobEvent::Analyzing);
    let clock = Instant::now();
    let analysis = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        analyze_job(job, dir, &job.analysis, Vec::new())
    }));
    let wall_seconds = clock.elapsed().as_secs_f64();
    let analysis = match analysis {
        Ok(result) => result.map_err(|e| format!("re-analysis failed: {}", chain(&e))),
        Err(payload) => Err(format!("re-analysis panicked: {}", panic_message(payload.as_ref()))),
    };
    record.analysis_params = job.analysis.clone();
    match analysis {
        Ok(a) => {
            record.analysis = Some(a);
            record.write(dir)?;
            drop(lock);
            Ok(JobOutcome::Reanalysed { wall_seconds })
        }
        Err(reason) => {
            record.analysis = None;
            record.failure = Some(reason.clone());
            record.status = JobStatus::Failed;
            record.ended = Some(now_rfc3339());
            record.write(dir)?;
            Ok(JobOutcome::Failed(reason))
        }
    }
}

/// Removes dot-temporaries left by a killed writer in the job directory and its subfolders.
fn sweep_temporaries(dir: &Path, job: &PlannedJob) -> Result<()> {
    let mut dirs = vec![dir.to_owned(), dir.join(ANALYSIS_DIR)];
    dirs.extend(super::analyze::job_state_names(&job.spec).iter().map(|n| dir.join(n)));
    for d in dirs.iter().filter(|d| d.is_dir()) {
        remove_stale_temporaries(d)?;
    }
    Ok(())
}

/// Why a job with this previous record runs again.
fn rerun_reason(previous: Option<&JobRecord>) -> String {
    match previous {
        None => "new job".into(),
        Some(r) => match r.status {
            JobStatus::Pending => "new job".into(),
            JobStatus::Running => "resumed after the previous process died".into(),
            JobStatus::Interrupted => "resumed after interruption".into(),
            JobStatus::Failed => format!(
                "retried after failure ({})",
                r.failure.as_deref().unwrap_or("no reason recorded")
            ),
            JobStatus::Done => "rerun".into(),
        },
    }
}

/// Stores recorded states in the job directory.
struct DirSink<'a> {
    dir: &'a Path,
    job: &'a PlannedJob,
    spec_json: String,
    record: &'a RefCell<JobRecord>,
    output_seconds: &'a Cell<f64>,
    events: &'a dyn Fn(JobEvent),
    /// History frames, once the job has begun recording them.
    frames: Option<FrameRecorder>,
    /// The states stored so far, for the analysis.
    recorded: Vec<StoredState>,
}

impl StateSink for DirSink<'_> {
    fn record(&mut self, state: &RecordedState) -> Result<(), SinkError> {
        let clock = Instant::now();
        let dir = self.dir.join(&state.name);
        std::fs::create_dir_all(&dir).map_err(Error::io_at("creating", &dir))?;
        remove_stale_temporaries(&dir)?;
        let mut meta = StateMeta::for_snapshot(
            state.name.clone(),
            &state.snapshot,
            self.spec_json.clone(),
            CodeVersion::current().label(),
        );
        meta.extra.insert(keys::JOB_ID.into(), self.job.id.clone());
        meta.extra.insert(keys::SEED.into(), self.job.spec.seed.to_string());
        meta.extra.insert(keys::FLOOR_TOP.into(), format!("{:?}", state.floor_top));
        meta.extra.insert(keys::REMOVED.into(), state.removed.to_string());
        // Particle stress σ^p = (1/A_p) Σ_c r^c ⊗ f^c (SPEC §7) as extra particle columns,
        // computed once: the analysis takes it over with the state.
        let stored = StoredState::new(state.name.clone(), state.snapshot.clone(), state.floor_top)?;
        let stress = &stored.stress;
        let columns = [&stress.sxx, &stress.sxy, &stress.syx, &stress.syy]
            .into_iter()
            .zip(&PARTICLE_STRESS_COLUMNS)
            .map(|(values, spec)| ExtraColumn {
                name: spec.name,
                values,
                unit: spec.unit,
                description: spec.description,
            })
            .collect::<Vec<_>>();
        write_state_with_columns(&dir, &state.snapshot, &meta, &columns)?;
        self.recorded.retain(|s| s.name != state.name);
        self.recorded.push(stored);
        {
            let mut record = self.record.borrow_mut();
            record.set_state(StateRecord::of(state));
            record.write(self.dir)?;
        }
        self.output_seconds.set(self.output_seconds.get() + clock.elapsed().as_secs_f64());
        (self.events)(JobEvent::Recorded { name: state.name.clone(), time: state.snapshot.time });
        Ok(())
    }

    fn frames_begin(&mut self, from: FramePosition) -> Result<(), SinkError> {
        let mut meta = std::collections::BTreeMap::new();
        meta.insert(keys::JOB_ID.to_owned(), self.job.id.clone());
        meta.insert(keys::SEED.to_owned(), self.job.spec.seed.to_string());
        meta.insert(crate::store::schema::keys::PARAMS.to_owned(), self.spec_json.clone());
        meta.insert(
            crate::store::schema::keys::CODE_VERSION.to_owned(),
            CodeVersion::current().label(),
        );
        let clock = Instant::now();
        self.frames = Some(FrameRecorder::begin(self.dir, from, meta)?);
        self.output_seconds.set(self.output_seconds.get() + clock.elapsed().as_secs_f64());
        Ok(())
    }

    fn frame(&mut self, frame: &Frame<'_>) -> Result<(), SinkError> {
        let clock = Instant::now();
        if let Some(frames) = &mut self.frames {
            frames.push(frame)?;
        }
        self.output_seconds.set(self.output_seconds.get() + clock.elapsed().as_secs_f64());
        Ok(())
    }

    fn frames_flush(&mut self) -> Result<(), SinkError> {
        let clock = Instant::now();
        if let Some(frames) = &mut self.frames {
            frames.flush()?;
        }
        self.output_seconds.set(self.output_seconds.get() + clock.elapsed().as_secs_f64());
        Ok(())
    }

    fn frames_finish(&mut self) -> Result<(), SinkError> {
        let clock = Instant::now();
        if let Some(frames) = &mut self.frames {
            frames.finish()?;
        }
        self.output_seconds.set(self.output_seconds.get() + clock.elapsed().as_secs_f64());
        Ok(())
    }
}

/// Text of a panic payload.
pub(crate) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_owned()
    }
}

/// Runs (or resumes, or skips) `job` in `dir`. Never panics on job failure: every way a job can
/// end is an outcome, and all but [`JobOutcome::Busy`] and [`JobOutcome::Aborted`] are
/// recorded in `job.json`.
pub fn run_job_in_dir(
    ctx: &JobContext<'_>,
    job: &PlannedJob,
    dir: &Path,
    events: &dyn Fn(JobEvent),
) -> JobOutcome {
    match run_locked(ctx, job, dir, events) {
        Ok(outcome) => outcome,
        Err(e) => JobOutcome::Failed(chain(&e)),
    }
}

fn run_locked(
    ctx: &JobContext<'_>,
    job: &PlannedJob,
    dir: &Path,
    events: &dyn Fn(JobEvent),
) -> Result<JobOutcome> {
    std::fs::create_dir_all(dir).map_err(Error::io_at("creating", dir))?;
    let lock = match JobLock::acquire(dir) {
        Ok(lock) => lock,
        Err(e @ super::lock::LockError::Busy { .. }) => return Ok(JobOutcome::Busy(e.to_string())),
        Err(e) => return Err(e.into()),
    };
    sweep_temporaries(dir, job)?;
    let previous = JobRecord::read(dir)?;
    if let Some(p) = &previous {
        if p.spec != job.spec {
            return Err(Error::OtherParameters { path: JobRecord::path(dir) });
        }
        if p.status == JobStatus::Done {
            if p.analysis_params == job.analysis {
                return Ok(JobOutcome::AlreadyDone);
            }
            let record = previous.expect("checked above");
            return reanalyse(job, dir, record, lock, events);
        }
    }
    let reason = rerun_reason(previous.as_ref());
    let mut record = previous.unwrap_or_else(|| JobRecord::new(ctx.study, job));
    // An unfinished job analyses its states with the plan's settings of today.
    record.analysis_params = job.analysis.clone();
    let mut warnings = Vec::new();
    if let Some(message) = lock.recovery_message() {
        events(JobEvent::Warning(message.clone()));
        warnings.push(message);
    }
    let started = now_rfc3339();
    record.attempts.push(Attempt {
        number: record.attempts.len() as u32 + 1,
        reason: reason.clone(),
        host: host_name(),
        pid: std::process::id(),
        code: CodeVersion::current().clone(),
        started: started.clone(),
        ended: None,
        outcome: None,
        resumed_from: None,
        wall_seconds: None,
        steps: None,
        stage_seconds: None,
        threads: Some(ctx.threads),
        phases: Vec::new(),
        warnings: warnings.clone(),
    });
    record.status = JobStatus::Running;
    record.failure = None;
    record.started.get_or_insert(started);
    record.ended = None;
    record.host = Some(host_name());
    record.code = CodeVersion::current().clone();
    record.write(dir)?;
    events(JobEvent::Started { reason });

    let wall = Instant::now();
    let record = RefCell::new(record);
    let output_seconds = Cell::new(0.0);
    let last_save = Cell::new(Instant::now());
    let checkpoints = CheckpointStore::new(dir);
    let mut sink = DirSink {
        dir,
        job,
        spec_json: job.spec_json(),
        record: &record,
        output_seconds: &output_seconds,
        events,
        frames: None,
        recorded: Vec::new(),
    };
    let mut progress = |p: &Progress| {
        let mut r = record.borrow_mut();
        r.progress = Some(ProgressRecord::of(p, wall.elapsed().as_secs_f64()));
        let attempt = r.attempts.len() - 1;
        r.set_attempt_phases(attempt, p.phases.clone());
        if last_save.get().elapsed() >= PROGRESS_SAVE_INTERVAL {
            let clock = Instant::now();
            // Progress is informative: a failed write is retried at the next report.
            if r.write(dir).is_ok() {
                last_save.set(Instant::now());
            }
            output_seconds.set(output_seconds.get() + clock.elapsed().as_secs_f64());
        }
        drop(r);
        events(JobEvent::Progress(p.clone()));
    };
    // Warnings go to the display as they arise, and into the attempt's record whatever the
    // outcome.
    let job_warnings = RefCell::new(Vec::new());
    let mut warn = |w: &str| {
        job_warnings.borrow_mut().push(w.to_owned());
        events(JobEvent::Warning(w.to_owned()));
    };
    let simulated = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_job(
            &job.spec,
            JobControl {
                threads: ctx.threads,
                checkpoints: Some(&checkpoints),
                checkpoint_interval: ctx.checkpoint_interval,
                cancel: ctx.cancel,
                progress: &mut progress,
                warn: &mut warn,
                sink: &mut sink,
                abort_at_step: ctx.abort_at_step,
            },
        )
    }));
    let recorded = std::mem::take(&mut sink.recorded);
    let mut record = record.into_inner();
    let attempt_index = record.attempts.len() - 1;
    record.attempts[attempt_index].warnings.extend(job_warnings.into_inner());
    let finish = |record: &mut JobRecord, status: JobStatus, outcome: String| {
        let now = now_rfc3339();
        record.status = status;
        record.ended = Some(now.clone());
        let attempt = &mut record.attempts[attempt_index];
        attempt.ended = Some(now);
        attempt.outcome = Some(outcome);
        let seconds = wall.elapsed().as_secs_f64();
        attempt.wall_seconds = Some(seconds);
        record.wall_seconds += seconds;
    };

    let out = match simulated {
        Ok(Ok(out)) => out,
        Ok(Err(JobError::Aborted)) => {
            // As a SIGKILL would leave it: no record update, lock file in place.
            lock.abandon();
            return Ok(JobOutcome::Aborted);
        }
        Ok(Err(JobError::Cancelled { time })) => {
            let outcome = format!("cancelled at t = {time:.4} s (checkpoint written)");
            finish(&mut record, JobStatus::Interrupted, outcome);
            record.write(dir)?;
            return Ok(JobOutcome::Cancelled { time });
        }
        Ok(Err(e)) => {
            let reason = chain(&e);
            record.failure = Some(reason.clone());
            finish(&mut record, JobStatus::Failed, format!("failed: {reason}"));
            record.write(dir)?;
            return Ok(JobOutcome::Failed(reason));
        }
        Err(payload) => {
            let reason = format!("panicked: {}", panic_message(payload.as_ref()));
            record.failure = Some(reason.clone());
            finish(&mut record, JobStatus::Failed, format!("failed: {reason}"));
            record.write(dir)?;
            return Ok(JobOutcome::Failed(reason));
        }
    };

    events(JobEvent::Analyzing);
    let clock = Instant::now();
    let analysis = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        analyze_job(job, dir, &job.analysis, recorded)
    }));
    let analysis_seconds = clock.elapsed().as_secs_f64();
    let mut stages = StageSeconds::from_engine(&out.stage_times);
    stages.output = output_seconds.get();
    stages.analysis = analysis_seconds;
    {
        let attempt = &mut record.attempts[attempt_index];
        attempt.resumed_from = out.resumed_from;
        if let Some(t) = out.resumed_from {
            attempt.reason.push_str(&format!("; resumed from checkpoint at t = {t:.4} s"));
        }
        attempt.steps = Some(out.steps);
        attempt.stage_seconds = Some(stages);
    }
    record.set_attempt_phases(attempt_index, out.phases.clone());
    record.steps += out.steps;
    record.stage_seconds.add(&stages);
    let analysis = match analysis {
        Ok(result) => result.map_err(|e| format!("analysis failed: {}", chain(&e))),
        Err(payload) => Err(format!("analysis panicked: {}", panic_message(payload.as_ref()))),
    };
    match analysis {
        Ok(a) => {
            record.analysis = Some(a);
            record.failure = None;
            finish(&mut record, JobStatus::Done, "done".into());
            let wall_seconds = record.attempts[attempt_index].wall_seconds.unwrap_or_default();
            record.write(dir)?;
            drop(lock);
            Ok(JobOutcome::Done { wall_seconds, resumed_from: out.resumed_from })
        }
        Err(reason) => {
            record.failure = Some(reason.clone());
            finish(&mut record, JobStatus::Failed, format!("failed: {reason}"));
            record.write(dir)?;
            Ok(JobOutcome::Failed(reason))
        }
    }
}
