//! `study reduce`: the step after every job has run (the Slurm reducer job runs it once the
//! whole array has ended, whatever the tasks' outcomes).
//!
//! It checks, from the output directory, that every job of the plan recorded the outcome
//! `done`, and lists the jobs that did not (failed, interrupted, running, or without a record at
//! all). The study-level results (tables, figures and report over the done jobs) come from
//! [`crate::report`], which knows nothing of plans or ledgers: [`job_records`] hands it one
//! plain [`report::JobRecord`] per job, built from the jobs' `job.json`, and
//! [`reduce_results`] is the single place it is called.

use std::fmt;

use super::ledger::{JobRecord, JobStatus};
use super::lock::JobLock;
use super::plan::Plan;
use crate::report::{self, JobStateRecord, ReportOutcome};

/// A job of the plan that is not done.
#[derive(Debug, Clone, PartialEq)]
pub struct NotDone {
    /// Index in plan order (`--job-index`).
    pub index: usize,
    pub id: String,
    /// `failed`, `interrupted`, `running`, `pending` (no record), or `unreadable`.
    pub state: String,
    /// The failure reason, or what else is known.
    pub note: String,
}

/// What `study reduce` found.
#[derive(Debug, Clone, PartialEq)]
pub struct ReduceReport {
    pub name: String,
    pub jobs: usize,
    /// Jobs not done, in plan order.
    pub not_done: Vec<NotDone>,
    /// What the study-level reduction produced, when every job is done.
    pub results: Option<String>,
}

/// Exit status of `study reduce` when some job is not done (the done ones are reduced all the
/// same); 1 is left to errors, so that a caller (the Slurm reducer) can tell the two apart.
pub const EXIT_INCOMPLETE: u8 = 2;

impl ReduceReport {
    /// 0 when every job is done (and the results reduced), [`EXIT_INCOMPLETE`] otherwise.
    pub fn exit_code(&self) -> u8 {
        if self.not_done.is_empty() {
            0
        } else {
            EXIT_INCOMPLETE
        }
    }
}

/// The recorded outcome of every job of the plan.
pub fn check_outcomes(plan: &Plan) -> Vec<NotDone> {
    let mut out = Vec::new();
    for (index, job) in plan.jobs.iter().enumerate() {
        let dir = plan.job_dir(&job.id);
        let (state, note) = match JobRecord::read(&dir) {
            Ok(Some(r)) if r.status == JobStatus::Done => continue,
            Ok(Some(r)) => {
                let state = match (r.status, JobLock::probe(&dir)) {
                    (JobStatus::Running, None) => JobStatus::Interrupted,
                    (s, _) => s,
                };
                let note = match state {
                    JobStatus::Failed => r.failure.clone().unwrap_or_default(),
                    _ => r.attempts.last().and_then(|a| a.outcome.clone()).unwrap_or_default(),
                };
                (state.to_string(), note)
            }
            Ok(None) => ("pending".to_owned(), "no job.json: never run".to_owned()),
            Err(e) => ("unreadable".to_owned(), format!("{e:#}")),
        };
        out.push(NotDone { index, id: job.id.clone(), state, note });
    }
    out
}

/// What the report needs of each planned job, in plan order: one [`report::JobRecord`] per
/// job, from its `job.json`. A job without `job.json` is unfinished; a job whose `job.json`
/// cannot be read counts as failed, with the reason.
pub fn job_records(plan: &Plan) -> Vec<report::JobRecord> {
    plan.jobs
        .iter()
        .map(|job| {
            let dir = plan.job_dir(&job.id);
            let (done, failure, states) = match JobRecord::read(&dir) {
                Ok(Some(r)) => {
                    let failure = match r.status {
                        JobStatus::Failed => {
                            Some(r.failure.clone().unwrap_or_else(|| "failed".to_owned()))
                        }
                        _ => None,
                    };
                    let states = r
                        .states
                        .iter()
                        .map(|s| JobStateRecord {
                            name: s.name.clone(),
                            gravity: Some(s.gravity),
                            particles: Some(s.particles as u64),
                            left_deg: s.angle_of_repose.left_deg,
                            right_deg: s.angle_of_repose.right_deg,
                            mean_deg: s.angle_of_repose.mean_deg,
                            triangle_mean_deg: s.angle_of_repose.triangle_mean_deg,
                        })
                        .collect();
                    (r.status == JobStatus::Done, failure, states)
                }
                Ok(None) => (false, None, Vec::new()),
                Err(e) => (false, Some(format!("job record unreadable: {e}")), Vec::new()),
            };
            report::JobRecord {
                job_id: job.id.clone(),
                group: job.group.clone(),
                protocol: job.spec.protocol,
                replica: job.replica,
                dir,
                done,
                failure,
                states,
                seed: job.spec.seed,
                analysis: Some(job.analysis.clone()),
            }
        })
        .collect()
}

/// [`report::run`] on the plan's output directory with the jobs' records ([`job_records`]):
/// the ensemble tables, figures and report.
pub fn report_plan(plan: &Plan) -> report::Result<ReportOutcome> {
    report::run(&plan.output, &job_records(plan))
}

/// The study-level reduction over the done jobs of `plan` ([`report_plan`]); returns a
/// one-line description of what it wrote.
pub fn reduce_results(plan: &Plan) -> report::Result<String> {
    let outcome = report_plan(plan)?;
    Ok(format!(
        "wrote {}/reduced/ (fields, profiles, summary), {} figures and {}",
        plan.output.display(),
        outcome.figures.len(),
        outcome.report.display()
    ))
}

/// `study reduce`: checks the outcomes, and reduces the results if every job is done.
pub fn reduce_study(plan: &Plan) -> report::Result<ReduceReport> {
    let not_done = check_outcomes(plan);
    // Reduce over the jobs that are done, even when some are not (the report says how many
    // are missing); the exit status still says whether the study is complete.
    let any_done = not_done.len() < plan.jobs.len();
    let results = if any_done { Some(reduce_results(plan)?) } else { None };
    Ok(ReduceReport { name: plan.name().to_owned(), jobs: plan.jobs.len(), not_done, results })
}

impl fmt::Display for ReduceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.not_done.is_empty() {
            write!(f, "study {}: all {} jobs done", self.name, self.jobs)?;
            if let Some(r) = &self.results {
                write!(f, "; {r}")?;
            }
            return Ok(());
        }
        let done = self.jobs - self.not_done.len();
        match &self.results {
            Some(r) => write!(
                f,
                "study {}: {} of {} jobs not done; reduced the {done} done jobs: {r}; not done:",
                self.name,
                self.not_done.len(),
                self.jobs
            )?,
            None => write!(
                f,
                "study {}: {} of {} jobs not done, none done, nothing reduced:",
                self.name,
                self.not_done.len(),
                self.jobs
            )?,
        }
        for j in &self.not_done {
            write!(f, "\n  job {} {}: {}", j.index, j.id, j.state)?;
            if !j.note.is_empty() {
                write!(f, " ({})", j.note)?;
            }
        }
        write!(f, "\n(`study run` or `study slurm` on the same manifest and output runs them)")
    }
}
