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

mod options;
mod quote;
mod script;
mod squeue;

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use options::{check_path, split_extra, SlurmOptions};
pub use script::{
    array_script, array_script_path, logs_dir, reducer_script, reducer_script_path, slurm_dir,
    submission_path,
};
pub use squeue::{
    parse_sbatch_job_id, parse_squeue, sbatch_args, squeue_args, JobState, TaskState, SQUEUE_FORMAT,
};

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

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;
    use std::process::Command;

    pub(super) fn p(s: &str) -> &Path {
        Path::new(s)
    }

    pub(super) fn opts() -> SlurmOptions {
        SlurmOptions::default()
    }

    /// Captured from Slurm 22.05 (`squeue --noheader --array --format=%A|%F|%K|%T|%r`): an
    /// array 1 with `%1`, a dependent job 2, a sparse array 3.
    pub(super) const SQUEUE_ARRAY: &str = "\
1|1|1|PENDING|JobArrayTaskLimit
1|1|2|PENDING|JobArrayTaskLimit
2|2|N/A|PENDING|Dependency
4|1|0|RUNNING|None
3|3|7|PENDING|Resources
5|3|3|RUNNING|None
";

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
    pub(super) fn fake_study(dir: &Path) -> PathBuf {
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
