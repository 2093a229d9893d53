//! `study slurm`: submit the jobs of a study not yet done to Slurm, as one job array plus a
//! reducer that runs after it (`afterany`), and Slurm's view of them for `study status`.
//!
//! The scripts come from [`crate::slurm`]; this module picks the jobs, writes the scripts under
//! `<output>/slurm/`, runs `sbatch` (found on `PATH`, with the caller's environment unchanged,
//! `SLURM_CONF` included) and records the [`Submission`]. Array tasks run
//! `study run <manifest> --output <output> --job-index K`: they coordinate only through the
//! output directory (per-job locks, atomic writes, checkpoints), exactly as local runs do.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use super::error::{Error, Result};
use super::ledger::{JobRecord, JobStatus};
use super::plan::Plan;
use super::run::{find_superseded, SupersededResults};
use crate::error::chain;
use crate::slurm::{self, JobState, SlurmOptions, Submission, TaskState};

/// Indices (plan order) of the jobs whose recorded outcome is not `done`: never run, failed,
/// interrupted (or unreadable).
pub fn jobs_to_run(plan: &Plan) -> Vec<usize> {
    plan.jobs
        .iter()
        .enumerate()
        .filter(|(_, job)| {
            !matches!(JobRecord::read(&plan.job_dir(&job.id)),
                      Ok(Some(r)) if r.status == JobStatus::Done)
        })
        .map(|(k, _)| k)
        .collect()
}

/// The last submission recorded in `output`, if any.
pub fn read_submission(output: &Path) -> Result<Option<Submission>> {
    let path = slurm::submission_path(output);
    match fs::read_to_string(&path) {
        Ok(text) => match serde_json::from_str(&text) {
            Ok(submission) => Ok(Some(submission)),
            Err(source) => Err(Error::ParseJson { path, source }),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Error::io("reading", path, e)),
    }
}

/// What `squeue` lists of the caller's jobs, one entry per array task; an error if `squeue` is
/// not on `PATH` or fails.
pub fn squeue_states() -> Result<Vec<TaskState>> {
    let squeue = slurm::find_executable("squeue", std::env::var_os("PATH").as_deref())?;
    let stdout = run_command(&squeue, slurm::squeue_args(), || "squeue".to_owned())?;
    Ok(slurm::parse_squeue(&stdout))
}

/// Runs `program` with `args`; its standard output, or an error naming `command()` with the
/// exit status and the standard error.
fn run_command<I, S>(program: &Path, args: I, command: impl FnOnce() -> String) -> Result<String>
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let out =
        Command::new(program).args(args).output().map_err(Error::io_at("running", program))?;
    if !out.status.success() {
        return Err(Error::CommandFailed {
            command: command(),
            status: out.status,
            stderr: String::from_utf8_lossy(&out.stderr).trim().to_owned(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Writes `text` to `path` through a temporary file and a rename, with mode `mode`.
fn write_atomic(path: &Path, text: &str, mode: u32) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let name = path.file_name().expect("a file name").to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    fs::write(&tmp, text).map_err(Error::io_at("writing", &tmp))?;
    fs::set_permissions(&tmp, fs::Permissions::from_mode(mode))
        .map_err(Error::io_at("setting the mode of", &tmp))?;
    fs::rename(&tmp, path).map_err(Error::io_at("writing", path))
}

fn absolute(what: &'static str, path: &Path) -> Result<PathBuf> {
    let abs = std::path::absolute(path).map_err(|source| Error::Absolute {
        what,
        path: path.to_owned(),
        source,
    })?;
    slurm::check_path(what, &abs)?;
    Ok(abs)
}

/// Runs `sbatch` on `script` and returns the job id it printed.
fn sbatch(sbatch: &Path, script: &Path, after_any: Option<u64>) -> Result<u64> {
    let stdout = run_command(sbatch, slurm::sbatch_args(script, after_any), || {
        format!("sbatch {}", script.display())
    })?;
    Ok(slurm::parse_sbatch_job_id(&stdout)?)
}

/// What `study slurm` did.
#[derive(Debug, Clone, PartialEq)]
pub enum SlurmOutcome {
    /// No job to run: every job is done, or the rest are still queued or running in the last
    /// submission.
    NothingToDo { done: usize, active: Vec<usize> },
    /// `--dry-run`: the scripts are written, nothing submitted.
    DryRun { job_indices: Vec<usize>, array_script: PathBuf, reducer_script: PathBuf },
    /// Submitted and recorded.
    Submitted(Submission),
}

/// `study slurm`: plans, picks the jobs not done (leaving out those that the last submission
/// still has queued or running), writes the scripts under `<output>/slurm/`, creates the log
/// directory, submits the array and the `afterany` reducer (unless `dry_run`) and records the
/// [`Submission`]. `say` receives progress lines.
pub fn submit_study(
    plan: &Plan,
    opts: &SlurmOptions,
    dry_run: bool,
    say: &mut dyn FnMut(&str),
) -> Result<SlurmOutcome> {
    opts.validate()?;
    let superseded = find_superseded(plan)?;
    if !superseded.is_empty() {
        return Err(SupersededResults {
            output: plan.output.clone(),
            manifest: plan.manifest_path.clone(),
            found: superseded,
        }
        .into());
    }
    let manifest = absolute("manifest", &plan.manifest_path)?;
    let output = absolute("output", &plan.output)?;
    let exe = std::env::current_exe().map_err(Error::CurrentExe)?;
    slurm::check_path("study executable", &exe)?;
    let sbatch_exe = if dry_run {
        None
    } else {
        Some(slurm::find_executable("sbatch", std::env::var_os("PATH").as_deref())?)
    };

    let mut job_indices = jobs_to_run(plan);
    let done = plan.jobs.len() - job_indices.len();
    // Jobs the last submission still has queued or running are left to it.
    let mut active = Vec::new();
    if let Some(previous) = read_submission(&output)? {
        match squeue_states() {
            Ok(states) => {
                for (job, t) in previous.task_states(&states) {
                    if t.state.is_active() && job_indices.contains(&job) {
                        active.push(job);
                    }
                }
            }
            Err(e) => say(&format!(
                "warning: cannot ask Slurm about the last submission (array {}): {}",
                previous.array_job_id,
                chain(&e)
            )),
        }
        job_indices.retain(|j| !active.contains(j));
        if !active.is_empty() {
            say(&format!(
                "{} jobs are still queued or running in array {}: left to it ({})",
                active.len(),
                previous.array_job_id,
                active.iter().map(usize::to_string).collect::<Vec<_>>().join(" ")
            ));
        }
    }
    if job_indices.is_empty() {
        return Ok(SlurmOutcome::NothingToDo { done, active });
    }

    let dir = slurm::slurm_dir(&output);
    let logs = slurm::logs_dir(&output);
    fs::create_dir_all(&logs).map_err(Error::io_at("creating", &logs))?;
    let array_path = slurm::array_script_path(&output);
    let reducer_path = slurm::reducer_script_path(&output);
    write_atomic(
        &array_path,
        &slurm::array_script(opts, &manifest, &exe, &output, &job_indices),
        0o755,
    )?;
    write_atomic(
        &reducer_path,
        &slurm::reducer_script(opts, &manifest, &exe, &output, None),
        0o755,
    )?;
    say(&format!(
        "study {}: {} jobs, {done} done, {} to submit (plan indices {}); scripts in {}",
        plan.name(),
        plan.jobs.len(),
        job_indices.len(),
        job_indices.iter().map(usize::to_string).collect::<Vec<_>>().join(" "),
        dir.display()
    ));
    let Some(sbatch_exe) = sbatch_exe else {
        return Ok(SlurmOutcome::DryRun {
            job_indices,
            array_script: array_path,
            reducer_script: reducer_path,
        });
    };

    let array_job_id = sbatch(&sbatch_exe, &array_path, None)?;
    let reducer_job_id = match sbatch(&sbatch_exe, &reducer_path, Some(array_job_id)) {
        Ok(id) => id,
        Err(e) => return Err(Error::ReducerNotSubmitted { array_job_id, source: Box::new(e) }),
    };
    let submission = Submission { array_job_id, reducer_job_id, job_indices };
    let json = serde_json::to_string_pretty(&submission)
        .map_err(|source| Error::EncodeJson { what: "the submission", source })?
        + "\n";
    write_atomic(&dir.join(format!("submission-{array_job_id}.json")), &json, 0o644)?;
    write_atomic(&slurm::submission_path(&output), &json, 0o644)?;
    Ok(SlurmOutcome::Submitted(submission))
}

/// The lines `study status` adds for a study submitted to Slurm: the array and reducer ids and
/// the Slurm state of each task `squeue` still lists. `None` if the study was never submitted.
/// Outcomes are not read from here: Slurm forgets finished jobs.
pub fn slurm_status(plan: &Plan) -> Result<Option<String>> {
    let Some(sub) = read_submission(&plan.output)? else { return Ok(None) };
    let mut text = format!(
        "slurm: array {} ({} tasks), reducer {} (afterany)",
        sub.array_job_id,
        sub.job_indices.len(),
        sub.reducer_job_id
    );
    let states = match squeue_states() {
        Ok(s) => s,
        Err(e) => {
            text.push_str(&format!("\n  Slurm states unknown: {}", chain(&e)));
            return Ok(Some(text));
        }
    };
    let tasks = sub.task_states(&states);
    for (t, job) in sub.job_indices.iter().enumerate() {
        let id = plan.jobs.get(*job).map_or("?", |j| j.id.as_str());
        match tasks.get(job) {
            Some(s) => text.push_str(&format!(
                "\n  task {}_{t}: job {job} {id}: {}{}",
                sub.array_job_id,
                s.state,
                show_reason(s)
            )),
            None => text.push_str(&format!(
                "\n  task {}_{t}: job {job} {id}: not in squeue (ended; outcome above)",
                sub.array_job_id
            )),
        }
    }
    match sub.reducer_state(&states) {
        Some(s) => text.push_str(&format!(
            "\n  reducer {}: {}{}",
            sub.reducer_job_id,
            s.state,
            show_reason(s)
        )),
        None => text.push_str(&format!(
            "\n  reducer {}: not in squeue (ended; log in {})",
            sub.reducer_job_id,
            slurm::logs_dir(&plan.output).display()
        )),
    }
    Ok(Some(text))
}

fn show_reason(s: &TaskState) -> String {
    if s.state == JobState::Pending && !s.reason.is_empty() && s.reason != "None" {
        format!(" ({})", s.reason)
    } else {
        String::new()
    }
}
