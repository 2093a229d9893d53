//! `study run`: check the output directory against the plan, then run every job not yet done
//! on a pool of workers, and record the run in `study.json`.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::error::{Error, Result};
use super::job::{run_job_in_dir, JobContext, JobEvent, JobOutcome};
use super::ledger::{this_run, JobRecord, JobStatus, StudyRecord};
use super::lock::JobLock;
use super::plan::{Plan, PlannedJob};
use super::pool::{run_pool, PoolEvent, TaskResult};
use super::progress::{ProgressMode, Ui};
use super::provenance::now_rfc3339;
use super::{JOBS_DIR, SUPERSEDED_DIR};

/// Options of `study run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Jobs run at once (default: the machine's cores).
    pub workers: Option<usize>,
    /// Force-loop threads per job (default: cores / running jobs, at least 1).
    pub threads_per_job: Option<usize>,
    /// Move job directories of other parameters aside instead of refusing to run.
    pub force: bool,
    /// Wall time between checkpoints of a job.
    pub checkpoint_interval: Duration,
    pub progress: ProgressMode,
    /// Wall time between summaries in line mode.
    pub summary_interval: Duration,
    /// Tests only: every job stops at this step as if killed.
    #[doc(hidden)]
    pub abort_at_step: Option<u64>,
    /// Run only this job of the plan (its index in plan order, as `study validate --jobs`
    /// lists them): what a Slurm array task does. The summary then holds that job only.
    pub job_index: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            workers: None,
            threads_per_job: None,
            force: false,
            checkpoint_interval: Duration::from_secs(60),
            progress: ProgressMode::Auto,
            summary_interval: Duration::from_secs(30),
            abort_at_step: None,
            job_index: None,
        }
    }
}

/// A job directory that does not hold results of the plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Superseded {
    pub dir: PathBuf,
    /// What differs from the plan.
    pub why: String,
}

/// The output holds results of other parameters.
#[derive(Debug, thiserror::Error)]
#[error("{}", describe_superseded(output, manifest, found))]
pub struct SupersededResults {
    pub output: PathBuf,
    pub manifest: PathBuf,
    pub found: Vec<Superseded>,
}

fn describe_superseded(output: &Path, manifest: &Path, found: &[Superseded]) -> String {
    let mut text = format!(
        "{} holds results computed with other parameters than {} now gives:",
        output.display(),
        manifest.display()
    );
    for s in found {
        text.push_str(&format!("\n  {}: {}", s.dir.display(), s.why));
    }
    text.push_str(&format!(
        "\nRefusing to mix them with new results. Either write to a new output directory \
         (--output DIR), or rerun with --force to move these job directories to {} and go on.",
        output.join(SUPERSEDED_DIR).display()
    ));
    text
}

/// How the run went.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub output: PathBuf,
    /// Every job of the plan, in id order, with its outcome in this run.
    pub jobs: Vec<(String, JobOutcome)>,
    /// The run was interrupted (Ctrl-C, SIGTERM).
    pub cancelled: bool,
    pub workers: usize,
    pub threads_per_job: usize,
    /// Job directories moved aside by `--force`.
    pub superseded: Vec<Superseded>,
    /// The run was of this one job only (`--job-index`).
    pub job_index: Option<usize>,
}

impl RunSummary {
    /// Jobs that failed, with their reasons.
    pub fn failed(&self) -> Vec<(&str, &str)> {
        self.jobs
            .iter()
            .filter_map(|(id, o)| match o {
                JobOutcome::Failed(why) => Some((id.as_str(), why.as_str())),
                _ => None,
            })
            .collect()
    }

    /// Jobs not complete at the end of the run.
    pub fn unfinished(&self) -> usize {
        self.jobs
            .iter()
            .filter(|(_, o)| {
                !matches!(
                    o,
                    JobOutcome::Done { .. }
                        | JobOutcome::AlreadyDone
                        | JobOutcome::Reanalysed { .. }
                )
            })
            .count()
    }

    /// One-word outcome for `study.json`.
    pub fn outcome(&self) -> String {
        let failed = self.failed().len();
        match (self.cancelled, failed, self.unfinished()) {
            (true, _, _) => "cancelled".into(),
            (false, 0, 0) => "complete".into(),
            (false, 0, n) => format!("{n} jobs not finished"),
            (false, f, _) => format!("{f} jobs failed"),
        }
    }

    /// Process exit code: 0 all done (or run by another process), 1 some job failed, 130
    /// interrupted. With `--job-index`, 0 only if that job is done at the end: 1 if it failed
    /// or another process holds it, 130 if interrupted (a Slurm task must not count as done
    /// unless its job is).
    pub fn exit_code(&self) -> u8 {
        if !self.failed().is_empty() {
            1
        } else if self.cancelled {
            130
        } else if self.job_index.is_some() && self.unfinished() > 0 {
            1
        } else {
            0
        }
    }
}

/// Flattened JSON leaves, `a.b[2].c` → value text.
fn leaves(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                let p = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                leaves(&p, v, out);
            }
        }
        serde_json::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                leaves(&format!("{prefix}[{i}]"), v, out);
            }
            if a.is_empty() {
                out.push((prefix.to_owned(), "[]".into()));
            }
        }
        other => out.push((prefix.to_owned(), other.to_string())),
    }
}

/// "field: old → new; …" between a stored record and the plan (at most five fields).
pub fn parameter_differences(stored: &JobRecord, planned: &PlannedJob) -> String {
    let as_value = |spec: &crate::protocol::JobSpec, analysis: &crate::analysis::AnalysisParams| {
        let mut v = serde_json::to_value(spec).expect("serialises");
        v["analysis"] = serde_json::to_value(analysis).expect("serialises");
        v
    };
    let (mut old, mut new) = (Vec::new(), Vec::new());
    leaves("", &as_value(&stored.spec, &stored.analysis_params), &mut old);
    leaves("", &as_value(&planned.spec, &planned.analysis), &mut new);
    let old_map: std::collections::BTreeMap<_, _> = old.into_iter().collect();
    let new_map: std::collections::BTreeMap<_, _> = new.into_iter().collect();
    let keys: std::collections::BTreeSet<&String> = old_map.keys().chain(new_map.keys()).collect();
    let diffs: Vec<String> = keys
        .into_iter()
        .filter(|k| old_map.get(*k) != new_map.get(*k))
        .map(|k| {
            let show = |v: Option<&String>| v.cloned().unwrap_or_else(|| "(absent)".into());
            format!("{k}: {} → {}", show(old_map.get(k)), show(new_map.get(k)))
        })
        .collect();
    match diffs.len() {
        0 => "the same parameters under another id (written by another version?)".into(),
        n if n > 5 => format!("{}; … ({} differences)", diffs[..5].join("; "), n),
        _ => diffs.join("; "),
    }
}

/// Job directories of `plan.output` that hold results of other parameters than the plan's.
pub fn find_superseded(plan: &Plan) -> Result<Vec<Superseded>> {
    let jobs_dir = plan.output.join(JOBS_DIR);
    let entries = match fs::read_dir(&jobs_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io("listing", jobs_dir, e)),
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    names.sort();
    let mut found = Vec::new();
    for name in names {
        let dir = jobs_dir.join(&name);
        let record = JobRecord::read(&dir).ok().flatten();
        let planned = plan.jobs.iter().find(|j| j.id == name);
        let why = match (planned, &record) {
            (Some(job), Some(r)) if r.spec != job.spec => parameter_differences(r, job),
            (Some(_), _) => continue,
            (None, Some(r)) => {
                match plan.jobs.iter().find(|j| j.group == r.group && j.replica == r.replica) {
                    Some(job) => format!(
                        "group {} replica {} now has id {}: {}",
                        r.group,
                        r.replica,
                        job.id,
                        parameter_differences(r, job)
                    ),
                    None => {
                        format!("group {} replica {} is not in the manifest", r.group, r.replica)
                    }
                }
            }
            (None, None) => "not a job of this manifest (no readable job.json)".into(),
        };
        found.push(Superseded { dir, why });
    }
    Ok(found)
}

/// Moves superseded job directories to `<output>/superseded/`.
fn move_aside(plan: &Plan, found: &[Superseded]) -> Result<()> {
    let target_dir = plan.output.join(SUPERSEDED_DIR);
    fs::create_dir_all(&target_dir).map_err(Error::io_at("creating", &target_dir))?;
    for s in found {
        if let Some(holder) = JobLock::probe(&s.dir) {
            return Err(Error::BeingRun {
                dir: s.dir.clone(),
                holder: holder.map_or_else(|| "another process".to_owned(), |h| h.to_string()),
            });
        }
        let name = s.dir.file_name().expect("job dirs have names").to_string_lossy().into_owned();
        let mut target = target_dir.join(&name);
        let mut n = 1;
        while target.exists() {
            target = target_dir.join(format!("{name}.{n}"));
            n += 1;
        }
        fs::rename(&s.dir, &target).map_err(|source| Error::Move {
            from: s.dir.clone(),
            to: target.clone(),
            source,
        })?;
    }
    Ok(())
}

/// Most force-loop threads a job may be given.
pub const MAX_THREADS_PER_JOB: usize = 1024;

/// Checks a requested number of force-loop threads per job: 1 to [`MAX_THREADS_PER_JOB`],
/// and a pool of that many threads can be started here (the engine starts one per job).
pub fn check_threads_per_job(threads: usize) -> Result<usize> {
    if !(1..=MAX_THREADS_PER_JOB).contains(&threads) {
        return Err(Error::ThreadsPerJob { threads, cores: cores() });
    }
    if threads > 1 {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|source| Error::ThreadPool { threads, source })?;
    }
    Ok(threads)
}

/// Machine cores (1 if unknown).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Updates `study.json` under the study lock (several processes may run one study). Returns
/// a warning when the previous `study.json` could not be read and was kept aside.
fn update_study_record(plan: &Plan, edit: impl FnOnce(&mut StudyRecord)) -> Result<Option<String>> {
    let lock_path = plan.output.join(super::STUDY_LOCK_FILE);
    let lock = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&lock_path)
        .map_err(Error::io_at("opening", &lock_path))?;
    fs4::FileExt::lock(&lock).map_err(Error::io_at("locking", &lock_path))?;
    let (previous, note) = StudyRecord::load_or_set_aside(&plan.output)?;
    let mut record = StudyRecord::for_plan(plan, previous);
    edit(&mut record);
    record.refresh_jobs(plan);
    let result = record.write(&plan.output);
    drop(lock);
    result.map(|()| note)
}

/// Runs the plan: jobs done already are skipped, the others run (or resume) on a pool. Job
/// failures are outcomes, not errors; errors are reserved for what stops the run from starting
/// (superseded results without `--force`, an unwritable output directory).
pub fn run_study(plan: &Plan, opts: &RunOptions, cancel: &AtomicBool) -> Result<RunSummary> {
    let jobs_dir = plan.output.join(JOBS_DIR);
    fs::create_dir_all(&jobs_dir).map_err(Error::io_at("creating", &jobs_dir))?;
    let superseded = find_superseded(plan)?;
    if !superseded.is_empty() {
        if !opts.force {
            return Err(SupersededResults {
                output: plan.output.clone(),
                manifest: plan.manifest_path.clone(),
                found: superseded,
            }
            .into());
        }
        move_aside(plan, &superseded)?;
    }

    let selected: Vec<&PlannedJob> = match opts.job_index {
        None => plan.jobs.iter().collect(),
        Some(k) => match plan.jobs.get(k) {
            Some(job) => vec![job],
            None => {
                return Err(Error::JobIndex {
                    index: k,
                    manifest: plan.manifest_path.clone(),
                    jobs: plan.jobs.len(),
                })
            }
        },
    };
    // Jobs done already are not handed to the pool.
    let todo: Vec<&PlannedJob> = selected
        .iter()
        .copied()
        .filter(|job| {
            // Done with other analysis settings: handed over to be re-analysed.
            !matches!(
                JobRecord::read(&plan.job_dir(&job.id)),
                Ok(Some(r)) if r.status == JobStatus::Done && r.analysis_params == job.analysis
            )
        })
        .collect();
    let workers = opts.workers.unwrap_or_else(cores).max(1);
    let running = workers.min(todo.len()).max(1);
    let threads_per_job = match opts.threads_per_job {
        Some(t) => check_threads_per_job(t)?,
        None => (cores() / running).max(1),
    };

    let this = this_run(workers, threads_per_job);
    let set_aside = update_study_record(plan, |r| r.runs.push(this.clone()))?;

    let mut ui = Ui::new(opts.progress, todo.len(), opts.summary_interval);
    if let Some(note) = &set_aside {
        ui.line(note);
    }
    if let (Some(k), Some(job)) = (opts.job_index, selected.first()) {
        ui.line(&format!("study {}: job {k} of {} is {}", plan.name(), plan.jobs.len(), job.id));
    }
    ui.line(&format!(
        "study {}: {} jobs, {} done already, {} to run on {} workers × {} threads; output {}",
        plan.name(),
        selected.len(),
        selected.len() - todo.len(),
        todo.len(),
        workers.min(todo.len().max(1)),
        threads_per_job,
        plan.output.display()
    ));
    for s in &superseded {
        ui.line(&format!("moved {} aside ({})", s.dir.display(), s.why));
    }
    if workers * threads_per_job > cores() {
        ui.line(&format!(
            "note: {workers} workers × {threads_per_job} threads exceed the {} cores",
            cores()
        ));
    }

    let ctx = JobContext {
        study: plan.name(),
        threads: threads_per_job,
        checkpoint_interval: opts.checkpoint_interval,
        cancel,
        abort_at_step: opts.abort_at_step,
    };
    let mut cancel_noted = false;
    let results = run_pool(
        &todo,
        workers,
        cancel,
        Duration::from_millis(500),
        |_, job, report: &dyn Fn(JobEvent)| {
            run_job_in_dir(&ctx, job, &plan.job_dir(&job.id), report)
        },
        |event| match event {
            PoolEvent::Started(i) => {
                ui.started(i, &todo[i].id, super::cost::JobPlan::of(&todo[i].spec))
            }
            PoolEvent::Event(i, e) => ui.event(i, &e),
            PoolEvent::Finished(i, result) => {
                let outcome = task_outcome(result);
                ui.finished(i, &todo[i].id, &outcome);
            }
            PoolEvent::Tick => {
                if cancel.load(Ordering::SeqCst) && !cancel_noted {
                    cancel_noted = true;
                    ui.line(
                        "interrupted: running jobs write a checkpoint and stop (press Ctrl-C \
                         again to quit at once)",
                    );
                }
                ui.tick();
            }
        },
    );
    ui.finish();

    let mut outcomes = results.iter().map(task_outcome);
    let jobs: Vec<(String, JobOutcome)> = selected
        .iter()
        .map(|job| {
            let outcome = if todo.iter().any(|t| t.id == job.id) {
                outcomes.next().expect("one result per job to run")
            } else {
                JobOutcome::AlreadyDone
            };
            (job.id.clone(), outcome)
        })
        .collect();
    let summary = RunSummary {
        output: plan.output.clone(),
        jobs,
        cancelled: cancel.load(Ordering::SeqCst),
        workers,
        threads_per_job,
        superseded,
        job_index: opts.job_index,
    };
    let set_aside = update_study_record(plan, |r| {
        let now = now_rfc3339();
        r.ended = Some(now.clone());
        let mine = r.runs.iter_mut().rev().find(|run| {
            (run.pid, &run.host, &run.started) == (this.pid, &this.host, &this.started)
        });
        if let Some(run) = mine {
            run.ended = Some(now);
            run.outcome = Some(summary.outcome());
        }
    })?;
    if let Some(note) = set_aside {
        eprintln!("{note}");
    }
    Ok(summary)
}

/// The job outcome of a pool result.
fn task_outcome(result: &TaskResult<JobOutcome>) -> JobOutcome {
    match result {
        TaskResult::Finished(o) => o.clone(),
        TaskResult::Panicked(why) => JobOutcome::Failed(format!("panicked: {why}")),
        TaskResult::NotStarted => JobOutcome::NotStarted,
    }
}

/// The closing message of `study run`: counts, failed jobs with reasons, and how to go on.
pub fn describe_summary(summary: &RunSummary, manifest: &Path) -> String {
    let count = |f: fn(&JobOutcome) -> bool| summary.jobs.iter().filter(|(_, o)| f(o)).count();
    let now = count(|o| matches!(o, JobOutcome::Done { .. }));
    let before = count(|o| matches!(o, JobOutcome::AlreadyDone));
    let reanalysed = count(|o| matches!(o, JobOutcome::Reanalysed { .. }));
    let busy = count(|o| matches!(o, JobOutcome::Busy(_)));
    let failed = summary.failed();
    let mut text = format!(
        "{} jobs: {now} done now, {before} done before, {} failed, {} unfinished; output {}",
        summary.jobs.len(),
        failed.len(),
        summary.unfinished() - failed.len(),
        summary.output.display()
    );
    if reanalysed > 0 {
        text.push_str(&format!(
            "\n{reanalysed} done jobs were re-analysed with the manifest's analysis settings \
             (their simulations did not run again)"
        ));
    }
    let again = format!("study run {}", manifest.display());
    if !failed.is_empty() {
        text.push_str("\nfailed jobs:");
        for (id, why) in &failed {
            text.push_str(&format!("\n  {id}: {why}"));
        }
        text.push_str(&format!("\n(details in each jobs/<id>/job.json; `{again}` retries them)"));
    }
    if busy > 0 {
        text.push_str(&format!("\n{busy} jobs are being run by another process"));
    }
    if summary.cancelled {
        text.push_str(&format!(
            "\ninterrupted: unfinished jobs wrote a checkpoint; run `{again}` again to resume"
        ));
    }
    text
}
