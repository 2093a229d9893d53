//! The two batch scripts of a study (the job array and the reducer), and where they, their logs
//! and the submission record go under the output directory.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::quote::{sbatch_quote, sh_quote};
use super::SlurmOptions;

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

/// `<output>/slurm/submission.json`: the [`Submission`](super::Submission) record.
pub fn submission_path(output: &Path) -> PathBuf {
    slurm_dir(output).join("submission.json")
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
/// `afterany:<id>` is written into the script as well; [`sbatch_args`](super::sbatch_args) adds it on the command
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slurm::split_extra;
    use crate::slurm::tests::{fake_study, opts, p};
    use std::process::Command;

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
    fn paths() {
        assert_eq!(logs_dir(p("/o")), p("/o/slurm/logs"));
        assert_eq!(array_script_path(p("/o")), p("/o/slurm/array.sh"));
        assert_eq!(reducer_script_path(p("/o")), p("/o/slurm/reduce.sh"));
        assert_eq!(submission_path(p("/o")), p("/o/slurm/submission.json"));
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
}
