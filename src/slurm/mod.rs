//! Slurm batch scripts for a study, and the parsers for what `sbatch` and `squeue` print.
//!
//! Pure text in, text out: nothing here runs a process or touches the file system, except
//! [`find_executable`], which looks on a `PATH` value. The `study slurm` subcommand plans the
//! study, calls [`array_script`] and [`reducer_script`], writes them under
//! [`slurm_dir`]`(output)`, creates [`logs_dir`]`(output)` (Slurm does not create the directory
//! of `--output`: a task whose log directory is missing fails without a trace), then runs
//! `sbatch` with [`sbatch_args`] and reads the job id back with [`parse_sbatch_job_id`].
//!
//! # The array
//! One array task per job to run: `--array=0-(n-1)` (with `%limit` if
//! [`SlurmOptions::array_limit`] is set). Task `t` runs job `job_indices[t]` of the manifest,
//! through a bash array in the script, so a second submission that reruns only jobs 3 and 17
//! is `--array=0-1` over `(3 17)`: the task ids stay small (Slurm refuses ids at or above its
//! `MaxArraySize`, 1001 by default) and `--job-index` is always the manifest's own index.
//! The task `exec`s `study run`, so the study process is the batch shell itself and receives
//! `--signal=B:USR1@<lead>` directly: it checkpoints and exits non-zero (not done).
//!
//! # The reducer
//! Submitted with `--dependency=afterany:<array id>` (never `afterok`: one failed task would
//! leave an `afterok` reducer pending forever). It runs `study status`, then `study reduce`, and
//! exits non-zero if `study status` did (some job's recorded outcome is failed or missing) or
//! `study reduce` did. Outcomes come from the output directory, not from Slurm.
//!
//! # Environment
//! Both scripts carry `--export=ALL`: `SLURM_CONF`, `PATH` and the rest of the submitting
//! environment reach the tasks unchanged.

use std::collections::BTreeMap;
use std::ffi::{OsStr, OsString};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// What can go wrong between the study and Slurm.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// `sbatch` printed no job id.
    #[error("sbatch printed no job id (stdout: {0:?})")]
    NoJobId(String),
    /// A program (`sbatch`, `squeue`) is not on `PATH`.
    #[error("`{0}` not found on PATH: is Slurm's client (slurm-client) installed, and PATH set?")]
    NotOnPath(String),
    /// An option that cannot go into a batch script as given.
    #[error("invalid Slurm option {option}: {reason}")]
    InvalidOption {
        /// The option, as the user wrote it (`--time`, `--extra`, ...).
        option: String,
        /// Why it is refused.
        reason: String,
    },
    /// A path that cannot go into a batch script.
    #[error("{what} path {path:?} cannot be used in a batch script: {reason}")]
    InvalidPath {
        /// Which path (manifest, study executable, output).
        what: &'static str,
        /// The path, lossily printed.
        path: String,
        /// Why it is refused.
        reason: &'static str,
    },
}

/// Result with [`SlurmError`].
pub type Result<T> = std::result::Result<T, SlurmError>;

/// The resources and accounting asked of Slurm; every field is optional, as on the command line
/// of `study slurm`. Check with [`SlurmOptions::validate`] before generating scripts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmOptions {
    /// `--job-name`; the reducer gets `<job_name>-reduce`.
    pub job_name: String,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time`, in any of Slurm's forms (`MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM:SS`, ...).
    pub time: Option<String>,
    /// `--cpus-per-task`.
    pub cpus_per_task: Option<u32>,
    /// `--mem`, e.g. `4G`, `1500M`.
    pub mem: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// Further `sbatch` options, one token per element (see [`split_extra`] for `--extra '...'`);
    /// written as `#SBATCH` lines after the ones above, so they win over them.
    pub extra: Vec<String>,
    /// At most this many array tasks at once: the `%limit` of `--array`.
    pub array_limit: Option<usize>,
    /// Seconds before the time limit at which Slurm sends SIGUSR1 to the task
    /// (`--signal=B:USR1@<lead>`); 0 leaves `--signal` out.
    pub signal_lead_secs: u32,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        SlurmOptions {
            job_name: "sandpile".to_owned(),
            partition: None,
            time: None,
            cpus_per_task: None,
            mem: None,
            account: None,
            extra: Vec::new(),
            array_limit: None,
            signal_lead_secs: 120,
        }
    }
}

/// `sbatch` options that the generated scripts set themselves: `extra` may not override them.
const RESERVED: &[&str] = &[
    "--array",
    "-a",
    "--dependency",
    "-d",
    "--wrap",
    "--parsable",
    "--output",
    "-o",
    "--error",
    "-e",
];

impl SlurmOptions {
    /// Refuses values that Slurm would reject or that would break the scripts: empty or
    /// multi-line values, malformed `--time`/`--mem`, a zero CPU count or array limit, `extra`
    /// tokens that do not start with an option or that set what the scripts own (`--array`,
    /// `--dependency`, `--output`, `--error`, `--wrap`, `--parsable`).
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &str, reason: String| {
            Err(SlurmError::InvalidOption { option: option.to_owned(), reason })
        };
        let single_line = [
            ("--job-name", Some(&self.job_name)),
            ("--partition", self.partition.as_ref()),
            ("--time", self.time.as_ref()),
            ("--mem", self.mem.as_ref()),
            ("--account", self.account.as_ref()),
        ];
        for (option, value) in single_line {
            if let Some(v) = value {
                if v.is_empty() || v.chars().any(|c| c.is_whitespace() || c.is_control()) {
                    return bad(option, format!("{v:?} is empty or holds white space"));
                }
            }
        }
        if let Some(t) = &self.time {
            if !is_slurm_time(t) {
                return bad(
                    "--time",
                    format!("{t:?} is not a Slurm time (HH:MM:SS, D-HH:MM, ...)"),
                );
            }
        }
        if let Some(m) = &self.mem {
            if !is_slurm_mem(m) {
                return bad("--mem", format!("{m:?} is not a memory size (e.g. 4G, 1500M)"));
            }
        }
        if self.cpus_per_task == Some(0) {
            return bad("--cpus-per-task", "must be at least 1".to_owned());
        }
        if self.array_limit == Some(0) {
            return bad("array limit", "must be at least 1".to_owned());
        }
        if let Some(first) = self.extra.first() {
            if !first.starts_with('-') {
                return bad("--extra", format!("{first:?} does not start with an option"));
            }
        }
        for token in &self.extra {
            if token.chars().any(|c| c == '\n' || c == '\r' || c == '\0') {
                return bad("--extra", format!("{token:?} holds a line break"));
            }
            if !token.starts_with('-') {
                continue; // the value of the option before it
            }
            let name = token.split('=').next().unwrap_or_default();
            let short =
                !token.starts_with("--") && token.get(..2).is_some_and(|s| RESERVED.contains(&s));
            if RESERVED.contains(&name) || short {
                return bad("--extra", format!("{name} is set by the generated scripts"));
            }
        }
        Ok(())
    }
}

/// `HH:MM:SS`-like forms Slurm accepts for `--time`: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`,
/// `D-H:M:S`, plus `INFINITE`/`UNLIMITED`.
fn is_slurm_time(t: &str) -> bool {
    if t.eq_ignore_ascii_case("infinite") || t.eq_ignore_ascii_case("unlimited") {
        return true;
    }
    let digits = |s: &str| !s.is_empty() && s.len() <= 9 && s.bytes().all(|b| b.is_ascii_digit());
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, t),
    };
    if let Some(d) = days {
        if !digits(d) {
            return false;
        }
    }
    let parts: Vec<&str> = rest.split(':').collect();
    let max_parts = 3;
    !parts.is_empty() && parts.len() <= max_parts && parts.iter().all(|p| digits(p))
}

/// A number with an optional `K`/`M`/`G`/`T` suffix, as `--mem` takes.
fn is_slurm_mem(m: &str) -> bool {
    let num = m.strip_suffix(['K', 'M', 'G', 'T', 'k', 'm', 'g', 't']).unwrap_or(m);
    !num.is_empty() && num.bytes().all(|b| b.is_ascii_digit())
}

/// Splits an `--extra '...'` string into tokens the way a POSIX shell would for plain words:
/// white space separates, single quotes keep everything literal, double quotes keep white space
/// (with `\"` and `\\` escapes), a backslash outside quotes escapes the next character. No
/// expansion of any kind.
pub fn split_extra(s: &str) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        match c {
            c if c.is_whitespace() => {
                if in_word {
                    out.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => cur.push(c),
                        None => return Err(unterminated("'")),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c @ ('"' | '\\' | '$' | '`')) => cur.push(c),
                            Some(c) => {
                                cur.push('\\');
                                cur.push(c);
                            }
                            None => return Err(unterminated("\"")),
                        },
                        Some(c) => cur.push(c),
                        None => return Err(unterminated("\"")),
                    }
                }
            }
            '\\' => {
                in_word = true;
                match chars.next() {
                    Some(c) => cur.push(c),
                    None => return Err(unterminated("\\")),
                }
            }
            c => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        out.push(cur);
    }
    Ok(out)
}

fn unterminated(what: &str) -> SlurmError {
    SlurmError::InvalidOption {
        option: "--extra".to_owned(),
        reason: format!("unterminated {what}"),
    }
}

/// `<output>/slurm`: where the scripts and the submission record go.
pub fn slurm_dir(output: &Path) -> PathBuf {
    output.join("slurm")
}

/// `<output>/slurm/logs`: every task's and the reducer's `--output`/`--error`. Create it before
/// submitting.
pub fn logs_dir(output: &Path) -> PathBuf {
    slurm_dir(output).join("logs")
}

/// `<output>/slurm/array.sh`.
pub fn array_script_path(output: &Path) -> PathBuf {
    slurm_dir(output).join("array.sh")
}

/// `<output>/slurm/reduce.sh`.
pub fn reducer_script_path(output: &Path) -> PathBuf {
    slurm_dir(output).join("reduce.sh")
}

/// `<output>/slurm/submission.json`: the [`Submission`] record.
pub fn submission_path(output: &Path) -> PathBuf {
    slurm_dir(output).join("submission.json")
}

/// Refuses a path that the scripts cannot carry: not absolute (tasks may start in another
/// directory, on another node), not UTF-8, or holding a line break, a NUL or a backslash (a
/// backslash turns off Slurm's `%A`/`%a` substitution in `--output`). Call it on the manifest,
/// the study executable and the output directory before generating scripts.
pub fn check_path(what: &'static str, path: &Path) -> Result<()> {
    let refuse = |reason| {
        Err(SlurmError::InvalidPath { what, path: path.to_string_lossy().into_owned(), reason })
    };
    let Some(s) = path.to_str() else { return refuse("not UTF-8") };
    if !path.is_absolute() {
        return refuse("not absolute");
    }
    if s.chars().any(|c| c == '\n' || c == '\r' || c == '\0') {
        return refuse("holds a line break or NUL");
    }
    if s.contains('\\') {
        return refuse("holds a backslash");
    }
    Ok(())
}

/// The job array's batch script: task `t` runs `study run <manifest> --output <output>
/// --job-index <job_indices[t]>` by `exec`, with the directives of `opts`. See the module doc.
///
/// # Panics
/// If `job_indices` is empty: there is nothing to submit.
pub fn array_script(
    opts: &SlurmOptions,
    manifest: &Path,
    study_exe: &Path,
    output: &Path,
    job_indices: &[usize],
) -> String {
    assert!(!job_indices.is_empty(), "array_script: no job to run");
    let n = job_indices.len();
    let logs = logs_dir(output);
    let mut array = format!("0-{}", n - 1);
    if let Some(limit) = opts.array_limit {
        write!(array, "%{limit}").unwrap();
    }

    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    directive(&mut s, &format!("--job-name={}", opts.job_name));
    directive(&mut s, &format!("--array={array}"));
    directive(&mut s, &format!("--output={}", log_pattern(&logs, "%A_%a.out")));
    directive(&mut s, &format!("--error={}", log_pattern(&logs, "%A_%a.err")));
    directive(&mut s, "--open-mode=append");
    directive(&mut s, "--export=ALL");
    if opts.signal_lead_secs > 0 {
        directive(&mut s, &format!("--signal=B:USR1@{}", opts.signal_lead_secs));
    }
    resource_directives(&mut s, opts);
    writeln!(
        s,
        "#\n# Written by sandpile for `study slurm`: {n} task(s); task T runs manifest job JOBS[T].\n\
         # Submit with: sbatch --parsable {}\n\
         # The study process replaces this shell (exec), so it receives the batch shell's\n\
         # signals itself (SIGUSR1 before the time limit, SIGTERM on pre-emption or scancel):\n\
         # it checkpoints and exits non-zero, and its job is left for the next submission.",
        sh_quote(&array_script_path(output).to_string_lossy())
    )
    .unwrap();
    s.push_str("set -eu\n\nJOBS=(");
    for (k, j) in job_indices.iter().enumerate() {
        s.push_str(if k % 16 == 0 { "\n   " } else { "" });
        write!(s, " {j}").unwrap();
    }
    s.push_str("\n)\n");
    s.push_str(
        "task=${SLURM_ARRAY_TASK_ID:?not running as a Slurm array task}\n\
         if [ \"$task\" -ge \"${#JOBS[@]}\" ]; then\n\
         \x20   echo \"sandpile: array task $task beyond the ${#JOBS[@]} job(s) of this script\" >&2\n\
         \x20   exit 2\n\
         fi\n\
         job=${JOBS[$task]}\n\
         echo \"sandpile: task ${SLURM_ARRAY_JOB_ID:-?}_${task} runs job $job on $(hostname) \
         at $(date -u +%Y-%m-%dT%H:%M:%SZ)\"\n",
    );
    writeln!(
        s,
        "exec {} run {} --output {} --job-index \"$job\"",
        sh_quote(&study_exe.to_string_lossy()),
        sh_quote(&manifest.to_string_lossy()),
        sh_quote(&output.to_string_lossy()),
    )
    .unwrap();
    s
}

/// The reducer's batch script: `study status`, then `study reduce`, on the output directory;
/// exits non-zero if either did (see the module doc). With `after_array`, the dependency
/// `afterany:<id>` is written into the script as well; [`sbatch_args`] adds it on the command
/// line in any case, so a script written before the array was submitted works too.
pub fn reducer_script(
    opts: &SlurmOptions,
    manifest: &Path,
    study_exe: &Path,
    output: &Path,
    after_array: Option<u64>,
) -> String {
    let logs = logs_dir(output);
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    directive(&mut s, &format!("--job-name={}-reduce", opts.job_name));
    directive(&mut s, &format!("--output={}", log_pattern(&logs, "reduce_%j.out")));
    directive(&mut s, &format!("--error={}", log_pattern(&logs, "reduce_%j.err")));
    directive(&mut s, "--open-mode=append");
    directive(&mut s, "--export=ALL");
    if let Some(id) = after_array {
        directive(&mut s, &format!("--dependency=afterany:{id}"));
    }
    resource_directives(&mut s, opts);
    let script = sh_quote(&reducer_script_path(output).to_string_lossy());
    let exe = sh_quote(&study_exe.to_string_lossy());
    let manifest = sh_quote(&manifest.to_string_lossy());
    let output = sh_quote(&output.to_string_lossy());
    writeln!(
        s,
        "#\n# Written by sandpile for `study slurm`: runs after every task of the array has ended,\n\
         # whatever its outcome (afterany), and reads the outcomes from the output directory.\n\
         # Submit with: sbatch --parsable --dependency=afterany:<array job id> {script}\n\
         set -u\n\
         \n\
         echo \"sandpile: reducer ${{SLURM_JOB_ID:-?}} on $(hostname) at $(date -u +%Y-%m-%dT%H:%M:%SZ)\"\n\
         {exe} status {manifest} --output {output}\n\
         status_rc=$?\n\
         {exe} reduce {manifest} --output {output}\n\
         reduce_rc=$?\n\
         # 2: some job is not done (the done ones are reduced; study status says which).\n\
         if [ \"$reduce_rc\" -ne 0 ] && [ \"$reduce_rc\" -ne 2 ]; then\n\
         \x20   echo \"sandpile: study reduce failed (exit $reduce_rc)\" >&2\n\
         \x20   exit \"$reduce_rc\"\n\
         fi\n\
         if [ \"$status_rc\" -ne 0 ]; then\n\
         \x20   echo \"sandpile: some job is failed or not done (study status exit $status_rc); \
         run study slurm again to resubmit it\" >&2\n\
         \x20   exit \"$status_rc\"\n\
         fi\n\
         echo \"sandpile: every job done, results reduced\""
    )
    .unwrap();
    s
}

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

/// What `study slurm` records in [`submission_path`] after submitting, for `study status`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Submission {
    /// The array's job id, as `sbatch` returned it.
    pub array_job_id: u64,
    /// The reducer's job id.
    pub reducer_job_id: u64,
    /// Manifest job index run by each array task: task `t` runs `job_indices[t]`.
    pub job_indices: Vec<usize>,
}

impl Submission {
    /// Slurm's view of each job of this submission that `squeue` still lists, by manifest job
    /// index. Jobs absent from the map are unknown to Slurm (finished and forgotten, or never
    /// started): their outcome is what the output directory records.
    pub fn task_states(&self, states: &[TaskState]) -> BTreeMap<usize, TaskState> {
        states
            .iter()
            .filter(|t| t.array_job_id == self.array_job_id)
            .filter_map(|t| {
                let job = *self.job_indices.get(t.array_task_id? as usize)?;
                Some((job, t.clone()))
            })
            .collect()
    }

    /// The reducer's line in `squeue`, while Slurm still lists it.
    pub fn reducer_state<'a>(&self, states: &'a [TaskState]) -> Option<&'a TaskState> {
        states.iter().find(|t| t.job_id == self.reducer_job_id && t.array_task_id.is_none())
    }
}

/// The first executable file called `name` in the directories of `path_var` (a `PATH` value,
/// e.g. `std::env::var_os("PATH")`), or [`SlurmError::NotOnPath`].
pub fn find_executable(name: &str, path_var: Option<&OsStr>) -> Result<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    for dir in std::env::split_paths(path_var.unwrap_or_default()) {
        let candidate = dir.join(name);
        if let Ok(meta) = std::fs::metadata(&candidate) {
            if meta.is_file() && meta.permissions().mode() & 0o111 != 0 {
                return Ok(candidate);
            }
        }
    }
    Err(SlurmError::NotOnPath(name.to_owned()))
}

/// `#SBATCH <arg>`, the argument quoted as Slurm's directive parser reads it.
fn directive(s: &mut String, arg: &str) {
    writeln!(s, "#SBATCH {}", sbatch_quote(arg)).unwrap();
}

fn resource_directives(s: &mut String, opts: &SlurmOptions) {
    if let Some(p) = &opts.partition {
        directive(s, &format!("--partition={p}"));
    }
    if let Some(t) = &opts.time {
        directive(s, &format!("--time={t}"));
    }
    if let Some(c) = opts.cpus_per_task {
        directive(s, &format!("--cpus-per-task={c}"));
    }
    if let Some(m) = &opts.mem {
        directive(s, &format!("--mem={m}"));
    }
    if let Some(a) = &opts.account {
        directive(s, &format!("--account={a}"));
    }
    // One line per option with the values that follow it (`--qos high` stays together).
    let mut line: Vec<String> = Vec::new();
    for token in &opts.extra {
        if token.starts_with('-') && !line.is_empty() {
            writeln!(s, "#SBATCH {}", line.join(" ")).unwrap();
            line.clear();
        }
        line.push(sbatch_quote(token));
    }
    if !line.is_empty() {
        writeln!(s, "#SBATCH {}", line.join(" ")).unwrap();
    }
}

/// A directory in a Slurm file-name pattern: `%` doubled so it stays literal, then `name`.
fn log_pattern(dir: &Path, name: &str) -> String {
    format!("{}/{name}", dir.to_string_lossy().replace('%', "%%"))
}

/// Quotes one argument for an `#SBATCH` line. Slurm splits those at white space, reads `"` and
/// `'` as quotes, `\` as an escape, and an unquoted `#` as the start of a comment.
fn sbatch_quote(arg: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_=.,:/%@+[]{}".contains(c);
    if !arg.is_empty() && arg.chars().all(plain) {
        return arg.to_owned();
    }
    let mut q = String::with_capacity(arg.len() + 2);
    q.push('"');
    for c in arg.chars() {
        if c == '"' || c == '\\' {
            q.push('\\');
        }
        q.push(c);
    }
    q.push('"');
    q
}

/// Quotes one word for bash: single quotes, `'` written as `'\''`.
fn sh_quote(word: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_=.,:/%@+".contains(c);
    if !word.is_empty() && word.chars().all(plain) {
        return word.to_owned();
    }
    format!("'{}'", word.replace('\'', r"'\''"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    fn p(s: &str) -> &Path {
        Path::new(s)
    }

    fn opts() -> SlurmOptions {
        SlurmOptions::default()
    }

    fn directives(script: &str) -> Vec<&str> {
        script.lines().filter_map(|l| l.strip_prefix("#SBATCH ")).collect()
    }

    #[test]
    fn array_script_directives_in_order() {
        let s = array_script(&opts(), p("/s/m.json"), p("/bin/study"), p("/s/out"), &[4, 5, 9]);
        assert!(s.starts_with("#!/bin/bash\n#SBATCH "), "{s}");
        assert_eq!(
            directives(&s),
            [
                "--job-name=sandpile",
                "--array=0-2",
                "--output=/s/out/slurm/logs/%A_%a.out",
                "--error=/s/out/slurm/logs/%A_%a.err",
                "--open-mode=append",
                "--export=ALL",
                "--signal=B:USR1@120",
            ]
        );
        assert!(s.contains("\nJOBS=(\n    4 5 9\n)\n"), "{s}");
        assert!(
            s.ends_with("exec /bin/study run /s/m.json --output /s/out --job-index \"$job\"\n"),
            "{s}"
        );
        // Every #SBATCH line comes before the first command: sbatch stops reading at it.
        let first_cmd = s.lines().position(|l| !l.starts_with('#') && !l.is_empty()).unwrap();
        let lines: Vec<&str> = s.lines().collect();
        let last_directive = lines.iter().rposition(|l| l.starts_with("#SBATCH")).unwrap();
        assert!(last_directive < first_cmd);
    }

    #[test]
    fn array_script_resources_limit_extra() {
        let o = SlurmOptions {
            job_name: "pile".into(),
            partition: Some("short".into()),
            time: Some("1-02:03:04".into()),
            cpus_per_task: Some(8),
            mem: Some("16G".into()),
            account: Some("geo".into()),
            extra: split_extra(r#"--qos high --comment="two words # not a comment" -C gpu"#)
                .unwrap(),
            array_limit: Some(4),
            signal_lead_secs: 300,
        };
        o.validate().unwrap();
        let s = array_script(&o, p("/m.json"), p("/study"), p("/out"), &[0, 1, 2, 3, 4]);
        let d = directives(&s);
        assert_eq!(d[0], "--job-name=pile");
        assert_eq!(d[1], "--array=0-4%4");
        assert!(d.contains(&"--signal=B:USR1@300"));
        assert_eq!(
            d[7..],
            [
                "--partition=short",
                "--time=1-02:03:04",
                "--cpus-per-task=8",
                "--mem=16G",
                "--account=geo",
                "--qos high",
                r#""--comment=two words # not a comment""#,
                "-C gpu",
            ]
        );
        let no_signal = SlurmOptions { signal_lead_secs: 0, ..opts() };
        let s = array_script(&no_signal, p("/m"), p("/x"), p("/o"), &[0]);
        assert!(!s.contains("#SBATCH --signal"), "{s}");
        assert!(s.contains("--array=0-0\n"));
    }

    #[test]
    fn long_job_lists_wrap() {
        let jobs: Vec<usize> = (100..140).collect();
        let s = array_script(&opts(), p("/m"), p("/x"), p("/o"), &jobs);
        assert!(s.contains("--array=0-39\n"));
        let body: Vec<&str> = s.lines().skip_while(|l| *l != "JOBS=(").skip(1).collect();
        assert_eq!(body[0].split_whitespace().count(), 16);
        assert_eq!(body[2].split_whitespace().count(), 8);
        assert_eq!(body[3], ")");
    }

    #[test]
    #[should_panic(expected = "no job")]
    fn array_script_needs_a_job() {
        array_script(&opts(), p("/m"), p("/x"), p("/o"), &[]);
    }

    #[test]
    fn percent_in_output_dir_is_literal() {
        let s = array_script(&opts(), p("/m"), p("/x"), p("/data/100%/o"), &[0]);
        assert!(s.contains("#SBATCH --output=/data/100%%/o/slurm/logs/%A_%a.out\n"), "{s}");
        assert!(s.contains("--output /data/100%/o --job-index"), "{s}");
    }

    #[test]
    fn reducer_script_text() {
        let s = reducer_script(&opts(), p("/s/m.json"), p("/bin/study"), p("/s/out"), Some(42));
        assert_eq!(
            directives(&s),
            [
                "--job-name=sandpile-reduce",
                "--output=/s/out/slurm/logs/reduce_%j.out",
                "--error=/s/out/slurm/logs/reduce_%j.err",
                "--open-mode=append",
                "--export=ALL",
                "--dependency=afterany:42",
            ]
        );
        assert!(s.contains("\n/bin/study status /s/m.json --output /s/out\n"), "{s}");
        assert!(s.contains("\n/bin/study reduce /s/m.json --output /s/out\n"), "{s}");
        assert!(!s.contains("afterok"));
        let s = reducer_script(&opts(), p("/m"), p("/x"), p("/o"), None);
        assert!(!s.contains("#SBATCH --dependency"), "{s}");
        assert!(
            s.contains("sbatch --parsable --dependency=afterany:<array job id> /o/slurm/reduce.sh")
        );
    }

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

    /// Captured from Slurm 22.05 (`squeue --noheader --array --format=%A|%F|%K|%T|%r`): an
    /// array 1 with `%1`, a dependent job 2, a sparse array 3.
    const SQUEUE_ARRAY: &str = "\
1|1|1|PENDING|JobArrayTaskLimit
1|1|2|PENDING|JobArrayTaskLimit
2|2|N/A|PENDING|Dependency
4|1|0|RUNNING|None
3|3|7|PENDING|Resources
5|3|3|RUNNING|None
";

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

    #[test]
    fn submission_maps_tasks_to_jobs() {
        let sub = Submission { array_job_id: 1, reducer_job_id: 2, job_indices: vec![10, 11, 12] };
        let t = parse_squeue(SQUEUE_ARRAY);
        let by_job = sub.task_states(&t);
        assert_eq!(by_job.keys().copied().collect::<Vec<_>>(), [10, 11, 12]);
        assert_eq!(by_job[&10].state, JobState::Running);
        assert_eq!(by_job[&10].job_id, 4);
        assert_eq!(by_job[&12].reason, "JobArrayTaskLimit");
        assert_eq!(sub.reducer_state(&t).unwrap().reason, "Dependency");
        let json = serde_json::to_string(&sub).unwrap();
        assert_eq!(serde_json::from_str::<Submission>(&json).unwrap(), sub);
        // Forgotten by Slurm: nothing known, outcomes come from the output directory.
        assert!(sub.task_states(&[]).is_empty());
        assert!(sub.reducer_state(&[]).is_none());
    }

    #[test]
    fn validate_options() {
        opts().validate().unwrap();
        let ok_times = ["30", "30:00", "12:00:00", "2-00", "2-12:30", "2-12:30:00", "INFINITE"];
        for t in ok_times {
            SlurmOptions { time: Some(t.into()), ..opts() }.validate().unwrap();
        }
        for t in ["", "1h", "12:00:00:00", "a-1", "-1", "1:", "12 00"] {
            let o = SlurmOptions { time: Some(t.into()), ..opts() };
            assert!(o.validate().is_err(), "time {t:?}");
        }
        for m in ["4G", "1500M", "100", "2t"] {
            SlurmOptions { mem: Some(m.into()), ..opts() }.validate().unwrap();
        }
        for m in ["", "G", "4GB", "1.5G"] {
            assert!(SlurmOptions { mem: Some(m.into()), ..opts() }.validate().is_err(), "{m:?}");
        }
        assert!(SlurmOptions { cpus_per_task: Some(0), ..opts() }.validate().is_err());
        assert!(SlurmOptions { array_limit: Some(0), ..opts() }.validate().is_err());
        assert!(SlurmOptions { partition: Some("a b".into()), ..opts() }.validate().is_err());
        assert!(SlurmOptions { account: Some("a\nb".into()), ..opts() }.validate().is_err());
        let extra = |e: &str| SlurmOptions { extra: split_extra(e).unwrap(), ..opts() }.validate();
        extra("--qos=high --constraint 'a|b' -C x --exclusive").unwrap();
        for bad in ["high", "--array=0-3", "-a 1", "--dependency=afterok:1", "-d x", "--wrap x"] {
            assert!(extra(bad).is_err(), "{bad:?}");
        }
        assert!(extra("--output=/x").is_err());
        assert!(extra("-o/x").is_err());
        assert!(extra("--error /x").is_err());
        assert!(extra("-é").is_ok());
        let e = SlurmOptions { extra: vec!["--comment=a\nb".into()], ..opts() }.validate();
        assert!(e.unwrap_err().to_string().contains("line break"));
    }

    #[test]
    fn split_extra_like_a_shell() {
        assert_eq!(split_extra("").unwrap(), Vec::<String>::new());
        assert_eq!(split_extra("  --a  b\t--c=d ").unwrap(), ["--a", "b", "--c=d"]);
        assert_eq!(
            split_extra(r#"--x='a b' --y="c \"d\" \\ \n""#).unwrap(),
            ["--x=a b", r#"--y=c "d" \ \n"#]
        );
        assert_eq!(split_extra(r"a\ b ''").unwrap(), ["a b", ""]);
        assert_eq!(split_extra("--q=$HOME").unwrap(), ["--q=$HOME"]);
        for bad in ["'x", "\"x", "x\\", "\"x\\"] {
            assert!(split_extra(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn paths() {
        check_path("output", p("/a b/c'd")).unwrap();
        check_path("output", p("/a/100%")).unwrap();
        for bad in ["rel/x", "/a\nb", "/a\\b"] {
            assert!(check_path("output", p(bad)).is_err(), "{bad:?}");
        }
        let e = check_path("manifest", p("m.json")).unwrap_err().to_string();
        assert!(e.contains("manifest") && e.contains("not absolute"), "{e}");
        assert_eq!(logs_dir(p("/o")), p("/o/slurm/logs"));
        assert_eq!(array_script_path(p("/o")), p("/o/slurm/array.sh"));
        assert_eq!(reducer_script_path(p("/o")), p("/o/slurm/reduce.sh"));
        assert_eq!(submission_path(p("/o")), p("/o/slurm/submission.json"));
    }

    #[test]
    fn quoting() {
        assert_eq!(sbatch_quote("--mem=4G"), "--mem=4G");
        assert_eq!(sbatch_quote("--comment=a b"), r#""--comment=a b""#);
        assert_eq!(sbatch_quote(r#"--c=x"y\z#"#), r#""--c=x\"y\\z#""#);
        assert_eq!(sbatch_quote(""), r#""""#);
        assert_eq!(sh_quote("/usr/bin/study"), "/usr/bin/study");
        assert_eq!(sh_quote("/a b/it's"), r"'/a b/it'\''s'");
        assert_eq!(sh_quote("$x"), "'$x'");
    }

    #[test]
    fn finds_executables_on_path() {
        let d = tempfile::tempdir().unwrap();
        let exe = d.path().join("sbatch");
        std::fs::write(&exe, "#!/bin/sh\n").unwrap();
        let not_exe = d.path().join("squeue");
        std::fs::write(&not_exe, "").unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
        let path = std::env::join_paths(["/nonexistent", d.path().to_str().unwrap()]).unwrap();
        assert_eq!(find_executable("sbatch", Some(&path)).unwrap(), exe);
        let e = find_executable("squeue", Some(&path)).unwrap_err();
        assert!(e.to_string().contains("`squeue` not found on PATH"), "{e}");
        assert!(find_executable("sbatch", None).is_err());
    }

    /// A stand-in for the study executable: logs its arguments to `$FAKE_LOG`, fails the
    /// subcommands listed in `$FAKE_FAIL` (e.g. `status:3 run:7`) with that code.
    fn fake_study(dir: &Path) -> PathBuf {
        let exe = dir.join("fake study's exe");
        std::fs::write(
            &exe,
            "#!/bin/bash\n\
             printf '%s|' \"$@\" >> \"$FAKE_LOG\"; echo >> \"$FAKE_LOG\"\n\
             for f in ${FAKE_FAIL:-}; do\n\
             \x20 if [ \"${f%%:*}\" = \"$1\" ]; then exit \"${f#*:}\"; fi\n\
             done\n",
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
        exe
    }

    fn run_script(script: &str, env: &[(&str, &str)]) -> (i32, String) {
        let d = tempfile::tempdir().unwrap();
        let file = d.path().join("job.sh");
        std::fs::write(&file, script).unwrap();
        let out = Command::new("bash").arg(&file).envs(env.iter().copied()).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned()
            + &String::from_utf8_lossy(&out.stderr);
        (out.status.code().unwrap_or(-1), text)
    }

    #[test]
    fn array_script_runs_the_mapped_job_with_awkward_paths() {
        let d = tempfile::tempdir().unwrap();
        let exe = fake_study(d.path());
        let log = d.path().join("log");
        let manifest = d.path().join("my study/m $x.json");
        let output = d.path().join("out 'q'");
        let s = array_script(&opts(), &manifest, &exe, &output, &[3, 17, 4]);
        let env = |task: &'static str| {
            [("FAKE_LOG", log.to_str().unwrap()), ("SLURM_ARRAY_TASK_ID", task)]
                .map(|(k, v)| (k, v.to_owned()))
        };
        let e = env("1");
        let (rc, text) =
            run_script(&s, &e.iter().map(|(k, v)| (*k, v.as_str())).collect::<Vec<_>>());
        assert_eq!(rc, 0, "{text}");
        assert!(text.contains("runs job 17"), "{text}");
        let logged = std::fs::read_to_string(&log).unwrap();
        let want =
            format!("run|{}|--output|{}|--job-index|17|\n", manifest.display(), output.display());
        assert_eq!(logged, want);
        // The study's exit code is the task's.
        let e = env("2");
        let mut e: Vec<(&str, &str)> = e.iter().map(|(k, v)| (*k, v.as_str())).collect();
        e.push(("FAKE_FAIL", "run:9"));
        assert_eq!(run_script(&s, &e).0, 9);
        // Outside the array, or past its end: a clear failure, no study run.
        let (rc, text) = run_script(&s, &[("FAKE_LOG", log.to_str().unwrap())]);
        assert_ne!(rc, 0);
        assert!(text.contains("not running as a Slurm array task"), "{text}");
        let (rc, text) =
            run_script(&s, &[("FAKE_LOG", log.to_str().unwrap()), ("SLURM_ARRAY_TASK_ID", "3")]);
        assert_eq!(rc, 2);
        assert!(text.contains("beyond the 3 job(s)"), "{text}");
        assert_eq!(std::fs::read_to_string(&log).unwrap().lines().count(), 2);
    }

    #[test]
    fn reducer_script_exit_codes() {
        let d = tempfile::tempdir().unwrap();
        let exe = fake_study(d.path());
        let log = d.path().join("log");
        let s = reducer_script(&opts(), p("/m.json"), &exe, p("/o"), Some(5));
        let log_s = log.to_str().unwrap();
        let cases = [
            ("", 0, "every job done"),
            ("status:1", 1, "failed or not done"),
            ("reduce:4", 4, "study reduce failed"),
            ("status:1 reduce:4", 4, "study reduce failed"),
        ];
        for (fail, want_rc, want_text) in cases {
            std::fs::write(&log, "").unwrap();
            let (rc, text) = run_script(&s, &[("FAKE_LOG", log_s), ("FAKE_FAIL", fail)]);
            assert_eq!(rc, want_rc, "{fail}: {text}");
            assert!(text.contains(want_text), "{fail}: {text}");
            // reduce runs even when status reports a failed job.
            assert_eq!(
                std::fs::read_to_string(&log).unwrap(),
                "status|/m.json|--output|/o|\nreduce|/m.json|--output|/o|\n"
            );
        }
    }

    /// On a real Slurm, slow (up to a minute: Slurm checks time limits every 30 s or so):
    /// `--signal=B:USR1@<lead>` reaches the study process itself through the script's `exec`,
    /// and the task ends with the study's exit code.
    #[test]
    #[ignore = "needs a running Slurm: SLURM_CONF from ci/slurm-up.sh; takes up to a minute"]
    fn signal_reaches_study_on_real_slurm() {
        let path = std::env::var_os("PATH");
        let sbatch = find_executable("sbatch", path.as_deref()).unwrap();
        assert!(std::env::var_os("SLURM_CONF").is_some(), "SLURM_CONF not set");
        let base = std::env::var_os("SLURM_TEST_DIR").map(PathBuf::from);
        let d = tempfile::tempdir_in(base.unwrap_or_else(std::env::temp_dir)).unwrap();
        let exe = d.path().join("study");
        let log = d.path().join("calls");
        // Checkpoints on SIGUSR1 (here: writes a line) and exits non-zero, as the study does.
        std::fs::write(
            &exe,
            "#!/bin/bash\n\
             trap 'echo \"USR1 in pid $$\" >> \"$FAKE_LOG\"; exit 5' USR1\n\
             echo \"started pid $$\" >> \"$FAKE_LOG\"\n\
             while :; do sleep 1 & wait $!; done\n",
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
        let output = d.path().join("out");
        std::fs::create_dir_all(logs_dir(&output)).unwrap();
        // Time limit 2 min, signal 115 s before it: due 5 s after the start.
        let o = SlurmOptions { time: Some("2".into()), signal_lead_secs: 115, ..opts() };
        let script = array_script_path(&output);
        std::fs::write(&script, array_script(&o, p("/m.json"), &exe, &output, &[0])).unwrap();
        let out =
            Command::new(&sbatch).args(sbatch_args(&script, None)).env("FAKE_LOG", &log).output();
        let out = out.unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let array = parse_sbatch_job_id(&String::from_utf8_lossy(&out.stdout)).unwrap();
        let t0 = std::time::Instant::now();
        let calls = loop {
            let calls = std::fs::read_to_string(&log).unwrap_or_default();
            if calls.contains("USR1") {
                break calls;
            }
            assert!(t0.elapsed().as_secs() < 110, "no SIGUSR1 within 110 s: {calls:?}");
            std::thread::sleep(std::time::Duration::from_millis(300));
        };
        let pid = |what: &str| -> String {
            let line = calls.lines().find(|l| l.starts_with(what)).unwrap();
            line.rsplit(' ').next().unwrap().to_owned()
        };
        assert_eq!(pid("started"), pid("USR1"), "{calls}");
        eprintln!("SIGUSR1 after {:.1} s", t0.elapsed().as_secs_f64());
        // The task's state: FAILED with the study's exit code 5, well before the limit.
        let job = format!("{array}_0");
        loop {
            let show = Command::new("scontrol").args(["-o", "show", "job", &job]).output().unwrap();
            let text = String::from_utf8_lossy(&show.stdout).into_owned();
            if text.contains("JobState=FAILED") {
                assert!(text.contains("ExitCode=5:0"), "{text}");
                break;
            }
            assert!(t0.elapsed().as_secs() < 115, "{text}");
            std::thread::sleep(std::time::Duration::from_millis(300));
        }
    }

    /// On a real Slurm: `SLURM_CONF=... cargo test --release --lib slurm -- --ignored` with a
    /// cluster from `ci/slurm-up.sh` (as `ci/slurm-smoke.sh` does). Submits a generated array
    /// (one task failing) and reducer, waits, and checks the logs and the recorded calls.
    #[test]
    #[ignore = "needs a running Slurm: SLURM_CONF from ci/slurm-up.sh"]
    fn on_real_slurm() {
        let path = std::env::var_os("PATH");
        let sbatch = find_executable("sbatch", path.as_deref()).unwrap();
        let squeue = find_executable("squeue", path.as_deref()).unwrap();
        assert!(std::env::var_os("SLURM_CONF").is_some(), "SLURM_CONF not set");
        let base = std::env::var_os("SLURM_TEST_DIR").map(PathBuf::from);
        let d = tempfile::tempdir_in(base.unwrap_or_else(std::env::temp_dir)).unwrap();
        let exe = fake_study(d.path());
        let log = d.path().join("calls");
        let manifest = d.path().join("m.json");
        let output = d.path().join("out dir 50%");
        std::fs::create_dir_all(logs_dir(&output)).unwrap();
        let o = SlurmOptions {
            job_name: "sp-test".into(),
            time: Some("5:00".into()),
            extra: split_extra("--comment='a b #c'").unwrap(),
            array_limit: Some(2),
            ..opts()
        };
        o.validate().unwrap();
        let jobs = [5, 6, 7];
        std::fs::write(
            array_script_path(&output),
            array_script(&o, &manifest, &exe, &output, &jobs),
        )
        .unwrap();
        let submit = |script: PathBuf, after: Option<u64>, fail: &str| {
            let out = Command::new(&sbatch)
                .args(sbatch_args(&script, after))
                .env("FAKE_LOG", &log)
                .env("FAKE_FAIL", fail)
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            parse_sbatch_job_id(&String::from_utf8_lossy(&out.stdout)).unwrap()
        };
        // Every task fails `run` with 3: outcomes are checked in the reducer via status.
        let array = submit(array_script_path(&output), None, "run:3 status:1");
        std::fs::write(
            reducer_script_path(&output),
            reducer_script(&o, &manifest, &exe, &output, None),
        )
        .unwrap();
        let reducer = submit(reducer_script_path(&output), Some(array), "run:3 status:1");
        let sub =
            Submission { array_job_id: array, reducer_job_id: reducer, job_indices: jobs.to_vec() };
        let t0 = std::time::Instant::now();
        loop {
            let out = Command::new(&squeue).args(squeue_args()).output().unwrap();
            assert!(out.status.success());
            let states = parse_squeue(&String::from_utf8_lossy(&out.stdout));
            if sub.task_states(&states).is_empty() && sub.reducer_state(&states).is_none() {
                break;
            }
            assert!(t0.elapsed().as_secs() < 120, "not done in 120 s: {states:?}");
            std::thread::sleep(std::time::Duration::from_millis(300));
        }
        let calls = std::fs::read_to_string(&log).unwrap();
        let mut lines: Vec<&str> = calls.lines().collect();
        lines.sort();
        let m = manifest.display();
        let out = output.display();
        assert_eq!(
            lines,
            [
                format!("reduce|{m}|--output|{out}|"),
                format!("run|{m}|--output|{out}|--job-index|5|"),
                format!("run|{m}|--output|{out}|--job-index|6|"),
                format!("run|{m}|--output|{out}|--job-index|7|"),
                format!("status|{m}|--output|{out}|"),
            ]
        );
        let logs = logs_dir(&output);
        for (t, job) in jobs.iter().enumerate() {
            let text = std::fs::read_to_string(logs.join(format!("{array}_{t}.out"))).unwrap();
            assert!(text.contains(&format!("runs job {job}")), "{text}");
        }
        let err = std::fs::read_to_string(logs.join(format!("reduce_{reducer}.err"))).unwrap();
        assert!(err.contains("some job is failed or not done"), "{err}");
        let show =
            Command::new("scontrol").args(["-o", "show", "job", &reducer.to_string()]).output();
        if let Ok(show) = show {
            let text = String::from_utf8_lossy(&show.stdout);
            assert!(text.contains("JobState=FAILED") && text.contains("ExitCode=1:0"), "{text}");
            assert!(text.contains("Comment=a b #c"), "{text}");
        }
    }
}
