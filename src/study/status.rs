//! `study status`: one row per job of the plan, from the job records and locks on disk.

use std::fmt;

use super::error::Result;
use super::ledger::{JobRecord, JobStatus};
use super::lock::JobLock;
use super::plan::Plan;
use super::run::{find_superseded, Superseded};

/// One job's row.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusRow {
    pub id: String,
    /// pending, running, interrupted, done, failed.
    pub state: JobStatus,
    /// Phase of the last progress report ("" if none).
    pub phase: String,
    /// Particles poured / target, or the relaxation target, or "".
    pub progress: String,
    /// Simulated time of the last report, s.
    pub sim_time: Option<f64>,
    /// Wall time over attempts (plus the current one's, if running), s.
    pub wall_seconds: f64,
    pub attempts: usize,
    /// Failure reason, lock holder, or why the job counts as interrupted.
    pub note: String,
}

/// The status of every job.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusReport {
    pub name: String,
    pub output: String,
    pub rows: Vec<StatusRow>,
    /// Job directories of other parameters.
    pub superseded: Vec<Superseded>,
}

impl StatusReport {
    /// How many jobs are in `state`.
    pub fn count(&self, state: JobStatus) -> usize {
        self.rows.iter().filter(|r| r.state == state).count()
    }
}

/// Reads the state of every job of the plan (read-only: no lock is taken over).
pub fn study_status(plan: &Plan) -> Result<StatusReport> {
    let mut rows = Vec::new();
    for job in &plan.jobs {
        let dir = plan.job_dir(&job.id);
        let record = JobRecord::read(&dir);
        let holder = JobLock::probe(&dir);
        let row = match record {
            Err(e) => StatusRow {
                id: job.id.clone(),
                state: JobStatus::Failed,
                phase: String::new(),
                progress: String::new(),
                sim_time: None,
                wall_seconds: 0.0,
                attempts: 0,
                note: crate::error::chain(&e),
            },
            Ok(None) => StatusRow {
                id: job.id.clone(),
                state: if holder.is_some() { JobStatus::Running } else { JobStatus::Pending },
                phase: String::new(),
                progress: String::new(),
                sim_time: None,
                wall_seconds: 0.0,
                attempts: 0,
                note: String::new(),
            },
            Ok(Some(r)) => {
                let (state, note) = match (r.status, &holder) {
                    (JobStatus::Running, Some(h)) => (
                        JobStatus::Running,
                        h.as_ref().map_or_else(String::new, |h| format!("by {h}")),
                    ),
                    (JobStatus::Running, None) => (
                        JobStatus::Interrupted,
                        "its process died; `study run` resumes it from the last checkpoint"
                            .to_owned(),
                    ),
                    (JobStatus::Failed, _) => {
                        (JobStatus::Failed, r.failure.clone().unwrap_or_default())
                    }
                    (JobStatus::Interrupted, _) => (
                        JobStatus::Interrupted,
                        r.attempts.last().and_then(|a| a.outcome.clone()).unwrap_or_default(),
                    ),
                    (s, _) => (s, String::new()),
                };
                let p = r.progress.as_ref();
                let progress = match p {
                    Some(p) if p.phase == "pouring" => {
                        format!("{}/{} particles", p.particles, p.target_particles)
                    }
                    Some(p) => p.target.clone().map_or_else(String::new, |t| format!("to {t}")),
                    None => String::new(),
                };
                let current = match (state, p) {
                    (JobStatus::Running, Some(p)) => p.attempt_seconds,
                    _ => 0.0,
                };
                StatusRow {
                    id: job.id.clone(),
                    state,
                    phase: p.map_or_else(String::new, |p| p.phase.clone()),
                    progress,
                    sim_time: p.map(|p| p.time),
                    wall_seconds: r.wall_seconds + current,
                    attempts: r.attempts.len(),
                    note,
                }
            }
        };
        rows.push(row);
    }
    Ok(StatusReport {
        name: plan.name().to_owned(),
        output: plan.output.display().to_string(),
        rows,
        superseded: find_superseded(plan)?,
    })
}

/// `12.3 s`, `4.5 min`, `2.1 h`.
pub fn format_seconds(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.1} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

impl fmt::Display for StatusReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let header = ["JOB", "STATE", "PHASE", "PROGRESS", "SIM TIME", "WALL", "RUNS", "NOTE"];
        let cells: Vec<[String; 8]> = self
            .rows
            .iter()
            .map(|r| {
                [
                    r.id.clone(),
                    r.state.to_string(),
                    r.phase.clone(),
                    r.progress.clone(),
                    r.sim_time.map_or_else(String::new, |t| format!("{t:.3} s")),
                    if r.wall_seconds > 0.0 {
                        format_seconds(r.wall_seconds)
                    } else {
                        String::new()
                    },
                    r.attempts.to_string(),
                    r.note.clone(),
                ]
            })
            .collect();
        let mut widths = header.map(str::len);
        for row in &cells {
            for (w, c) in widths.iter_mut().zip(row) {
                *w = (*w).max(c.chars().count());
            }
        }
        let line = |f: &mut fmt::Formatter<'_>, row: &[String]| -> fmt::Result {
            let mut text = String::new();
            for (k, (c, w)) in row.iter().zip(widths).enumerate() {
                if k + 1 == row.len() {
                    text.push_str(c);
                } else {
                    text.push_str(&format!("{c:<w$}  "));
                }
            }
            writeln!(f, "{}", text.trim_end())
        };
        writeln!(f, "study {} ({})", self.name, self.output)?;
        line(f, &header.map(str::to_owned))?;
        for row in &cells {
            line(f, row)?;
        }
        let counts: Vec<String> = [
            JobStatus::Done,
            JobStatus::Running,
            JobStatus::Interrupted,
            JobStatus::Failed,
            JobStatus::Pending,
        ]
        .iter()
        .map(|s| format!("{} {s}", self.count(*s)))
        .collect();
        write!(f, "{} jobs: {}", self.rows.len(), counts.join(", "))?;
        if !self.superseded.is_empty() {
            write!(
                f,
                "\nwarning: {} job directories hold results of other parameters (`study run` \
                 refuses to run until they are moved aside with --force):",
                self.superseded.len()
            )?;
            for s in &self.superseded {
                write!(f, "\n  {}: {}", s.dir.display(), s.why)?;
            }
        }
        Ok(())
    }
}
