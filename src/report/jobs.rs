//! The job list of a planned study, built from the jobs' `job.json` records: the glue between
//! the orchestrator's ledger and [`JobRecord`], for `study reduce`, `study report` and the end of
//! `study run`.

use super::{JobRecord, JobStateRecord};
use crate::study::ledger::{JobRecord as LedgerRecord, JobStatus};
use crate::study::Plan;

/// One [`JobRecord`] per planned job, in plan order. A job without `job.json` is unfinished; a
/// job whose `job.json` cannot be read counts as failed, with the reason.
pub fn job_records(plan: &Plan) -> Vec<JobRecord> {
    plan.jobs
        .iter()
        .map(|job| {
            let dir = plan.job_dir(&job.id);
            let (done, failure, states) = match LedgerRecord::read(&dir) {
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
            JobRecord {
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
