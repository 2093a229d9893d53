//! The command lines of `sbatch` and `squeue`, and the parsers for what they print.

use std::ffi::OsString;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Result, SlurmError};

/// The arguments of `sbatch` for one script: `--parsable` (so stdout is just `<id>[;cluster]`),
/// `--dependency=afterany:<id>` for the reducer, then the script. Every other option is in the
/// script's `#SBATCH` lines. Run it with the caller's environment unchanged (`SLURM_CONF`...).
pub fn sbatch_args(script: &Path, after_any: Option<u64>) -> Vec<OsString> {
    let mut args = vec![OsString::from("--parsable")];
    if let Some(id) = after_any {
        args.push(format!("--dependency=afterany:{id}").into());
    }
    args.push(script.as_os_str().to_owned());
    args
}

/// The job id in what `sbatch` printed on stdout: `123` or `123;cluster` (`--parsable`), or
/// `Submitted batch job 123`. Other lines (warnings) are skipped.
pub fn parse_sbatch_job_id(stdout: &str) -> Result<u64> {
    for line in stdout.lines().map(str::trim) {
        let id = line.strip_prefix("Submitted batch job ").unwrap_or(line);
        let id = id.split([';', ' ']).next().unwrap_or_default();
        if !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()) {
            if let Ok(n) = id.parse() {
                return Ok(n);
            }
        }
    }
    Err(SlurmError::NoJobId(stdout.to_owned()))
}

/// Field separator of [`SQUEUE_FORMAT`].
const SEP: char = '|';

/// The `--format` that [`parse_squeue`] reads: job id, array job id, array task id (or
/// `N/A`), long state, reason.
pub const SQUEUE_FORMAT: &str = "%A|%F|%K|%T|%r";

/// Arguments of `squeue` listing the caller's jobs, one line per array task (`--array`, so
/// pending tasks are not folded into `1_[3-9]`), in [`SQUEUE_FORMAT`]. Filter by
/// [`TaskState::array_job_id`] afterwards: `--jobs=<id>` would make `squeue` fail once
/// Slurm has forgotten the id (`Invalid job id specified`, exit 1), which is the normal case
/// for a finished study.
pub fn squeue_args() -> Vec<String> {
    ["--noheader", "--array", "--me", &format!("--format={SQUEUE_FORMAT}")]
        .map(str::to_owned)
        .to_vec()
}

/// A job's state as `squeue` prints it (`%T`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum JobState {
    /// PENDING
    Pending,
    /// RUNNING
    Running,
    /// SUSPENDED
    Suspended,
    /// COMPLETING
    Completing,
    /// COMPLETED
    Completed,
    /// CANCELLED
    Cancelled,
    /// FAILED
    Failed,
    /// TIMEOUT
    Timeout,
    /// PREEMPTED
    Preempted,
    /// NODE_FAIL
    NodeFail,
    /// OUT_OF_MEMORY
    OutOfMemory,
    /// REQUEUED, REQUEUE_HOLD, REQUEUE_FED
    Requeued,
    /// Any other state, as printed.
    Other(String),
}

impl JobState {
    /// From `squeue`'s `%T` (long) or `%t` (short) form.
    pub fn parse(s: &str) -> JobState {
        match s.trim() {
            "PENDING" | "PD" => JobState::Pending,
            "RUNNING" | "R" => JobState::Running,
            "SUSPENDED" | "S" => JobState::Suspended,
            "COMPLETING" | "CG" => JobState::Completing,
            "COMPLETED" | "CD" => JobState::Completed,
            "CANCELLED" | "CA" => JobState::Cancelled,
            "FAILED" | "F" => JobState::Failed,
            "TIMEOUT" | "TO" => JobState::Timeout,
            "PREEMPTED" | "PR" => JobState::Preempted,
            "NODE_FAIL" | "NF" => JobState::NodeFail,
            "OUT_OF_MEMORY" | "OOM" => JobState::OutOfMemory,
            "REQUEUED" | "RQ" | "REQUEUE_HOLD" | "REQUEUE_FED" => JobState::Requeued,
            other => JobState::Other(other.to_owned()),
        }
    }

    /// Still queued or running: the task may yet run or finish its job.
    pub fn is_active(&self) -> bool {
        matches!(
            self,
            JobState::Pending
                | JobState::Running
                | JobState::Suspended
                | JobState::Completing
                | JobState::Requeued
        )
    }
}

impl std::fmt::Display for JobState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            JobState::Pending => "PENDING",
            JobState::Running => "RUNNING",
            JobState::Suspended => "SUSPENDED",
            JobState::Completing => "COMPLETING",
            JobState::Completed => "COMPLETED",
            JobState::Cancelled => "CANCELLED",
            JobState::Failed => "FAILED",
            JobState::Timeout => "TIMEOUT",
            JobState::Preempted => "PREEMPTED",
            JobState::NodeFail => "NODE_FAIL",
            JobState::OutOfMemory => "OUT_OF_MEMORY",
            JobState::Requeued => "REQUEUED",
            JobState::Other(s) => s,
        };
        f.write_str(s)
    }
}

/// One line of `squeue` in [`SQUEUE_FORMAT`]: one array task, or a job outside any array.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskState {
    /// `%A`: the task's own job id once it has started; a pending task shows the array's id.
    pub job_id: u64,
    /// `%F`: the array's job id (the id `sbatch` returned); a plain job's own id.
    pub array_job_id: u64,
    /// `%K`: the array task id, `None` for a job outside any array.
    pub array_task_id: Option<u32>,
    /// `%T`.
    pub state: JobState,
    /// `%r`: why it is pending (`Dependency`, `Resources`, `JobArrayTaskLimit`...), `None`.
    pub reason: String,
}

/// Most array tasks one folded line (`1_[0-99999]`) is expanded into; beyond, it is cut.
const MAX_EXPANDED: usize = 1 << 20;

/// Reads `squeue` output in [`SQUEUE_FORMAT`]. Lines that do not parse (headers, messages) are
/// skipped. A folded pending line (`5-9%2`, `[1,3]`, as without `--array`) is expanded into one
/// [`TaskState`] per task id.
pub fn parse_squeue(stdout: &str) -> Vec<TaskState> {
    let mut out = Vec::new();
    for line in stdout.lines() {
        let f: Vec<&str> = line.trim().splitn(5, SEP).collect();
        if f.len() < 4 {
            continue;
        }
        let (Ok(job_id), Ok(array_job_id)) = (f[0].trim().parse(), f[1].trim().parse()) else {
            continue;
        };
        let state = JobState::parse(f[3]);
        let reason = f.get(4).map_or("", |r| r.trim()).to_owned();
        let task = f[2].trim();
        let ids: Vec<Option<u32>> = if task == "N/A" || task.is_empty() {
            vec![None]
        } else {
            match parse_task_ids(task) {
                Some(ids) => ids.into_iter().map(Some).collect(),
                None => continue,
            }
        };
        for array_task_id in ids {
            let (state, reason) = (state.clone(), reason.clone());
            out.push(TaskState { job_id, array_job_id, array_task_id, state, reason });
        }
    }
    out
}

/// `7`, `1-4%1`, `[0-2,5]`, `3-11:4` → the task ids.
fn parse_task_ids(s: &str) -> Option<Vec<u32>> {
    let s = s.trim_start_matches('[').trim_end_matches(']');
    let s = s.split('%').next()?;
    let mut ids = Vec::new();
    for part in s.split(',') {
        let (range, step) = match part.split_once(':') {
            Some((r, st)) => (r, st.parse::<u32>().ok().filter(|&x| x > 0)?),
            None => (part, 1),
        };
        let (lo, hi) = match range.split_once('-') {
            Some((a, b)) => (a.parse::<u32>().ok()?, b.parse::<u32>().ok()?),
            None => {
                let x = range.parse::<u32>().ok()?;
                (x, x)
            }
        };
        if lo > hi {
            return None;
        }
        for id in (lo..=hi).step_by(step as usize) {
            if ids.len() >= MAX_EXPANDED {
                return Some(ids);
            }
            ids.push(id);
        }
    }
    Some(ids)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slurm::tests::{p, SQUEUE_ARRAY};

    #[test]
    fn sbatch_args_forms() {
        assert_eq!(sbatch_args(p("/o/slurm/array.sh"), None), ["--parsable", "/o/slurm/array.sh"]);
        assert_eq!(
            sbatch_args(p("/o/slurm/reduce.sh"), Some(7)),
            ["--parsable", "--dependency=afterany:7", "/o/slurm/reduce.sh"]
        );
    }

    #[test]
    fn sbatch_job_id() {
        assert_eq!(parse_sbatch_job_id("123\n").unwrap(), 123);
        assert_eq!(parse_sbatch_job_id("4567;cluster-a\n").unwrap(), 4567);
        assert_eq!(parse_sbatch_job_id("Submitted batch job 89\n").unwrap(), 89);
        assert_eq!(
            parse_sbatch_job_id(
                "sbatch: warning: something\nSubmitted batch job 90 on cluster c\n"
            )
            .unwrap(),
            90
        );
        for bad in ["", "\n", "error", "12a", "Submitted batch job\n", "99999999999999999999999"] {
            assert!(matches!(parse_sbatch_job_id(bad), Err(SlurmError::NoJobId(_))), "{bad:?}");
        }
    }

    #[test]
    fn squeue_lines() {
        let t = parse_squeue(SQUEUE_ARRAY);
        assert_eq!(t.len(), 6);
        assert_eq!(
            t[0],
            TaskState {
                job_id: 1,
                array_job_id: 1,
                array_task_id: Some(1),
                state: JobState::Pending,
                reason: "JobArrayTaskLimit".into()
            }
        );
        assert_eq!(t[2].array_task_id, None);
        assert_eq!(t[2].reason, "Dependency");
        assert_eq!((t[3].job_id, t[3].array_job_id, t[3].array_task_id), (4, 1, Some(0)));
        assert_eq!(t[3].state, JobState::Running);
        assert!(t.iter().all(|x| x.state.is_active()));
    }

    #[test]
    fn squeue_folded_and_odd_lines() {
        // Without --array, pending tasks come folded; headers and messages are skipped.
        let out = "JOBID|ARRAY_JOB_ID|ARRAY_TASK_ID|STATE|REASON\n\
                   1|1|1-4%1|PENDING|JobArrayTaskLimit\n\
                   3|3|[7,12]|PENDING|None\n\
                   8|8|0-6:3|PENDING|None\n\
                   slurm_load_jobs error: Invalid job id specified\n\
                   \n\
                   9|9|N/A|OUT_OF_MEMORY|OutOfMemory\n\
                   10|10|N/A|BOOT_FAIL|x|y\n\
                   11|11|5-2|PENDING|None\n";
        let t = parse_squeue(out);
        let ids = |a: u64| -> Vec<u32> {
            t.iter().filter(|x| x.array_job_id == a).filter_map(|x| x.array_task_id).collect()
        };
        assert_eq!(ids(1), [1, 2, 3, 4]);
        assert_eq!(ids(3), [7, 12]);
        assert_eq!(ids(8), [0, 3, 6]);
        let oom = t.iter().find(|x| x.job_id == 9).unwrap();
        assert_eq!(oom.state, JobState::OutOfMemory);
        assert!(!oom.state.is_active());
        let other = t.iter().find(|x| x.job_id == 10).unwrap();
        assert_eq!(other.state, JobState::Other("BOOT_FAIL".into()));
        assert_eq!(other.reason, "x|y");
        assert!(t.iter().all(|x| x.job_id != 11), "an inverted range is skipped");
        assert_eq!(t.len(), 4 + 2 + 3 + 2);
        assert!(parse_squeue("").is_empty());
    }

    #[test]
    fn job_state_round_trip() {
        for s in ["PENDING", "RUNNING", "COMPLETED", "FAILED", "TIMEOUT", "CANCELLED", "NODE_FAIL"]
        {
            assert_eq!(JobState::parse(s).to_string(), s);
        }
        assert_eq!(JobState::parse("PD"), JobState::Pending);
        assert_eq!(JobState::parse("CG"), JobState::Completing);
    }
}
