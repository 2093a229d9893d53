//! `study`: the command-line front of sandpile. Parses arguments, calls the library, prints the
//! error chain once and maps the result to an exit code.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use sandpile::slurm::SlurmOptions;
use sandpile::study::{self, Plan, ProgressMode, RunOptions};

#[derive(Parser)]
#[command(name = "study", version, about = "2D polygon DEM sand-pile studies")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a study manifest and print its plan; nothing is run.
    Validate {
        manifest: PathBuf,
        /// Output directory (overrides the manifest's).
        #[arg(long)]
        output: Option<PathBuf>,
        /// List every job id and seed.
        #[arg(long)]
        jobs: bool,
    },
    /// Print the JSON Schema of study manifests.
    Schema,
    /// Run every job of a study not yet done (resuming interrupted ones, retrying failed ones).
    Run {
        manifest: PathBuf,
        /// Output directory (overrides the manifest's).
        #[arg(long)]
        output: Option<PathBuf>,
        /// Jobs run at once (default: the machine's cores).
        #[arg(long)]
        workers: Option<usize>,
        /// Force-loop threads per job (default: cores / running jobs).
        #[arg(long)]
        threads_per_job: Option<usize>,
        /// Move job directories of other parameters to <output>/superseded/ and go on.
        #[arg(long)]
        force: bool,
        /// Wall-clock seconds between checkpoints of a job.
        #[arg(long, default_value_t = 60.0)]
        checkpoint_interval: f64,
        /// How progress is shown on stderr.
        #[arg(long, value_enum, default_value_t = ProgressMode::Auto)]
        progress: ProgressMode,
        /// Seconds between summaries when progress is shown as lines.
        #[arg(long, default_value_t = 30.0)]
        summary_interval: f64,
        /// Run only the K-th job of the plan (plan order, as `validate --jobs` lists them), as a
        /// Slurm array task does; exits non-zero unless that job is done at the end. Force-loop
        /// threads default to SLURM_CPUS_PER_TASK (or SLURM_CPUS_ON_NODE) when set.
        #[arg(long, value_name = "K")]
        job_index: Option<usize>,
    },
    /// Print the state of every job of a study (and, if it was submitted with `study slurm`,
    /// Slurm's view of its tasks); exits 1 unless every job is done.
    Status {
        manifest: PathBuf,
        /// Output directory (overrides the manifest's).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Submit the jobs not yet done (pending, failed, interrupted) to Slurm: one job array and
    /// a reducer job that runs `study reduce` after it (afterany). Scripts and logs go to
    /// <output>/slurm/.
    Slurm {
        manifest: PathBuf,
        /// Output directory (overrides the manifest's); must be on a filesystem every node sees.
        #[arg(long)]
        output: Option<PathBuf>,
        /// sbatch --partition.
        #[arg(long)]
        partition: Option<String>,
        /// sbatch --time of each task, e.g. 12:00:00 (the task checkpoints 120 s before it).
        #[arg(long)]
        time: Option<String>,
        /// sbatch --cpus-per-task: the force-loop threads of each job.
        #[arg(long)]
        cpus_per_task: Option<u32>,
        /// sbatch --mem, e.g. 4G.
        #[arg(long)]
        mem: Option<String>,
        /// sbatch --account.
        #[arg(long)]
        account: Option<String>,
        /// At most L array tasks run at once (--array=0-N%L).
        #[arg(long)]
        limit: Option<usize>,
        /// Further sbatch options, as one shell-quoted string: --extra '--qos=high --exclusive'.
        #[arg(long, allow_hyphen_values = true)]
        extra: Option<String>,
        /// sbatch --job-name (default: sandpile).
        #[arg(long)]
        job_name: Option<String>,
        /// Write the scripts and print what would be submitted; submit nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Check that every job of a study is done (exit 1 listing those that are not), then reduce
    /// the study's results. Run by the Slurm reducer job.
    Reduce {
        manifest: PathBuf,
        /// Output directory (overrides the manifest's).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Recompute the analysis from stored states, without simulating: of every done job of a
    /// manifest, or of a directory holding states (particles.parquet + contacts.parquet, in it
    /// or in its subdirectories).
    Analyze {
        /// A study manifest (.json) or a directory of states.
        target: PathBuf,
        /// Output directory of a manifest (overrides the manifest's).
        #[arg(long)]
        output: Option<PathBuf>,
        /// RVE box side in mean particle diameters (default: the manifest's, 12).
        #[arg(long)]
        box_size: Option<f64>,
        /// State the strains start from (directories only; default: pre).
        #[arg(long)]
        from: Option<String>,
    },
    /// Export stored states (and a job's history frames) for ParaView or OVITO: of a job
    /// directory (or any directory of states), or of every done job of a manifest.
    Export {
        /// A job directory (runs/<study>/jobs/<id>) or a study manifest (.json).
        target: PathBuf,
        /// File format.
        #[arg(long, value_enum, default_value_t = ExportFormat::Vtk)]
        format: ExportFormat,
        /// Where the files go (default: <job dir>/vtk; for a manifest, DIR/<job id>/).
        #[arg(long, value_name = "DIR")]
        output: Option<PathBuf>,
        /// The study's output directory, for a manifest (overrides the manifest's).
        #[arg(long, value_name = "DIR")]
        study_output: Option<PathBuf>,
        /// States to export, comma-separated (default: all, pre first).
        #[arg(long, value_delimiter = ',', value_name = "STATES")]
        states: Option<Vec<String>>,
        /// Leave out the history frames even where the job recorded them.
        #[arg(long)]
        no_history: bool,
    },
    /// Time the engine on a dense, settled heap and print one JSON line of figures.
    Bench {
        /// Number of movable polygons.
        #[arg(long, default_value_t = 6500)]
        particles: usize,
        /// Time steps to time (at Δt = 2e-6 s).
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Worker threads for the force loop.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Seed of the packing.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where packings are cached (default: a `bench-cache` folder beside the executable,
        /// i.e. under `target/`).
        #[arg(long)]
        cache_dir: Option<PathBuf>,
        /// Do not read or write the packing cache.
        #[arg(long)]
        no_cache: bool,
        /// Put the heap's particles in a random order (from this seed) before timing: the worst
        /// case of memory locality (a poured pile's insertion order lies between that and the
        /// bench heap's row-by-row order).
        #[arg(long, value_name = "SEED")]
        shuffle: Option<u64>,
        /// Put the particles in spatial order every this many steps (the first time before
        /// the timed steps), as the engine can for poured piles.
        #[arg(long, value_name = "STEPS")]
        sort_every: Option<u64>,
        /// Store the heap's state after the timed steps here (particles.parquet and
        /// contacts.parquet, as a job's state; `--steps 0`: the forces of the untimed first step
        /// on the cached packing, the same input for any build).
        #[arg(long, value_name = "DIR")]
        state: Option<PathBuf>,
        /// Time a running job's checkpoint instead of the built heap: a real pile, with its
        /// rows in the order the job left them and its own material and Δt (the job
        /// directory, e.g. OUTPUT/jobs/JOB_ID; --particles and --seed are then unused).
        #[arg(long, value_name = "JOB_DIR")]
        checkpoint: Option<PathBuf>,
        /// Run the hot loops as built for any x86-64 even where the processor has AVX2 (the
        /// same bits), to time what the AVX2 copy gains.
        #[arg(long)]
        baseline_isa: bool,
        /// Also time the same heap on this many threads, the two simulations in alternating
        /// blocks of --block-steps steps (paired against the host's drift); the JSON line's
        /// `versus` gives its rate and the speed-up of --threads over it, whole and per block.
        #[arg(long, value_name = "THREADS", value_parser = clap::value_parser!(u64).range(1..))]
        versus_threads: Option<u64>,
        /// Also time the same simulation advanced one step at a time (the predictor in a pass
        /// of its own, as before 2026-12-22), in blocks of --block-steps alternating with the
        /// bench's batched steps; the JSON line's `single_steps` gives that rate and the
        /// speed-up of the batched steps over it.
        #[arg(long, conflicts_with = "versus_threads")]
        versus_single_steps: bool,
        /// Steps per block with --versus-threads or --versus-single-steps.
        #[arg(long, default_value_t = 250, value_parser = clap::value_parser!(u64).range(1..))]
        block_steps: u64,
        /// Untimed steps before the timed ones (after the first untimed step), on every
        /// simulation of the bench, so that the run cuts of two or more threads have settled
        /// (none with --steps 0; 0 to time from the first step, as versions before 2026-12-21
        /// did).
        #[arg(long, value_name = "STEPS", default_value_t = sandpile::bench::WARMUP_STEPS)]
        warmup_steps: u64,
    },
}

/// Formats of `study export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ExportFormat {
    /// VTK XML PolyData (.vtp) and ParaView collections (.pvd).
    Vtk,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if !matches!(cli.command, Command::Run { .. }) {
        quiet_on_closed_pipe();
    }
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            eprintln!("error: {}", sandpile::error::chain(err.as_ref()));
            ExitCode::FAILURE
        }
    }
}

/// `study validate … | head` ends quietly when the reader closes the pipe, as command-line
/// tools do, instead of panicking in `println!`. (`run` keeps the handler so that a closed
/// stdout cannot stop a study before its jobs write checkpoints.)
fn quiet_on_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn seconds(s: f64, what: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s)
        .map_err(|_| anyhow::anyhow!("--{what}: expected seconds ≥ 0, found {s}"))
}

fn run(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        Command::Validate { manifest, output, jobs } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            println!("{}", study::describe_plan(&plan, jobs));
            println!("{}", study::cost::describe_cost(&plan));
            Ok(0)
        }
        Command::Schema => {
            print!("{}", study::manifest_schema_json());
            Ok(0)
        }
        Command::Run {
            manifest,
            output,
            workers,
            threads_per_job,
            force,
            checkpoint_interval,
            progress,
            summary_interval,
            job_index,
        } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            let threads_per_job = match (threads_per_job, job_index) {
                (Some(t), _) => Some(t),
                (None, Some(_)) => slurm_cpus(),
                (None, None) => None,
            };
            let opts = RunOptions {
                workers,
                threads_per_job,
                job_index,
                force,
                checkpoint_interval: seconds(checkpoint_interval, "checkpoint-interval")?,
                progress,
                summary_interval: seconds(summary_interval, "summary-interval")?,
                abort_at_step: None,
            };
            eprintln!("{}", study::cost::describe_cost(&plan));
            let cancel = study::cancel_on_signals()?;
            let summary = study::run_study(&plan, &opts, &cancel)?;
            eprintln!("{}", study::run::describe_summary(&summary, &manifest));
            // Once every job of the study is done, reduce it (tables, figures, report).
            if summary.exit_code() == 0 && study::reduce::check_outcomes(&plan).is_empty() {
                eprintln!("{}", study::reduce::reduce_results(&plan)?);
            }
            Ok(summary.exit_code())
        }
        Command::Status { manifest, output } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            let report = study::study_status(&plan)?;
            println!("{report}");
            if let Some(slurm) = study::submit::slurm_status(&plan)? {
                println!("{slurm}");
            }
            let done = report.count(study::ledger::JobStatus::Done);
            Ok(u8::from(done < report.rows.len()))
        }
        Command::Slurm {
            manifest,
            output,
            partition,
            time,
            cpus_per_task,
            mem,
            account,
            limit,
            extra,
            job_name,
            dry_run,
        } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            let defaults = SlurmOptions::default();
            let opts = SlurmOptions {
                job_name: job_name.unwrap_or(defaults.job_name),
                partition,
                time,
                cpus_per_task,
                mem,
                account,
                extra: match extra {
                    Some(e) => sandpile::slurm::split_extra(&e)?,
                    None => Vec::new(),
                },
                array_limit: limit,
                signal_lead_secs: defaults.signal_lead_secs,
            };
            slurm(&plan, &opts, dry_run)
        }
        Command::Reduce { manifest, output } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            let report = study::reduce::reduce_study(&plan)?;
            println!("{report}");
            Ok(report.exit_code())
        }
        Command::Analyze { target, output, box_size, from } => {
            analyze(&target, output, box_size, from)
        }
        Command::Export {
            target,
            format: ExportFormat::Vtk,
            output,
            study_output,
            states,
            no_history,
        } => {
            let opts = sandpile::export::ExportOptions { states, no_history };
            export(&target, output.as_deref(), study_output.as_deref(), &opts)
        }
        Command::Bench {
            particles,
            steps,
            threads,
            seed,
            cache_dir,
            no_cache,
            shuffle,
            sort_every,
            state,
            checkpoint,
            baseline_isa,
            versus_threads,
            versus_single_steps,
            block_steps,
            warmup_steps,
        } => {
            let cache_dir = if no_cache {
                None
            } else {
                cache_dir.or_else(|| {
                    std::env::current_exe()
                        .ok()
                        .and_then(|exe| exe.parent().map(|d| d.join("bench-cache")))
                })
            };
            let cfg = sandpile::bench::BenchConfig {
                particles,
                steps,
                threads,
                seed,
                cache_dir,
                shuffle,
                sort_every,
                state_dir: state,
                checkpoint,
                baseline_isa,
                versus_threads: versus_threads.map(|t| t as usize),
                versus_single_steps,
                block_steps,
                warmup_steps,
            };
            let report = sandpile::bench::run(&cfg, &mut |line| eprintln!("{line}"))?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(0)
        }
    }
}

/// Threads a Slurm task was given, from the environment Slurm sets.
fn slurm_cpus() -> Option<usize> {
    ["SLURM_CPUS_PER_TASK", "SLURM_CPUS_ON_NODE"]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
}

fn slurm(plan: &Plan, opts: &SlurmOptions, dry_run: bool) -> anyhow::Result<u8> {
    use sandpile::study::submit::{submit_study, SlurmOutcome};
    match submit_study(plan, opts, dry_run, &mut |line| eprintln!("{line}"))? {
        SlurmOutcome::NothingToDo { done, active } => {
            if active.is_empty() {
                println!("nothing to submit: all {done} jobs are done");
            } else {
                println!(
                    "nothing to submit: {done} jobs done, {} still queued or running",
                    active.len()
                );
            }
        }
        SlurmOutcome::DryRun { job_indices, array_script, reducer_script } => {
            println!("dry run, nothing submitted; would run:");
            println!(
                "  sbatch --parsable {}    # array of {} tasks: plan jobs {:?}",
                array_script.display(),
                job_indices.len(),
                job_indices
            );
            println!(
                "  sbatch --parsable --dependency=afterany:<array job id> {}",
                reducer_script.display()
            );
        }
        SlurmOutcome::Submitted(sub) => {
            println!(
                "submitted array {} ({} tasks) and reducer {} (afterany:{}); logs in {}",
                sub.array_job_id,
                sub.job_indices.len(),
                sub.reducer_job_id,
                sub.array_job_id,
                sandpile::slurm::logs_dir(&std::path::absolute(&plan.output)?).display()
            );
            println!("array_job_id={}", sub.array_job_id);
            println!("reducer_job_id={}", sub.reducer_job_id);
        }
    }
    Ok(0)
}

fn analyze(
    target: &Path,
    output: Option<PathBuf>,
    box_size: Option<f64>,
    from: Option<String>,
) -> anyhow::Result<u8> {
    if target.is_dir() {
        let summary = study::analyze_directory(target, box_size, from.as_deref())?;
        println!("{}", study::analyze::describe_summary(&summary));
        return Ok(0);
    }
    let plan = Plan::load(target, output.as_deref())?;
    let results = study::analyze_study(&plan, box_size, |job, result| {
        eprintln!("{} {}", job.id, study::analyze::describe_job_analysis(result));
    });
    let failed = results.iter().filter(|(_, r)| matches!(r, study::JobAnalysis::Failed(_))).count();
    let done = results.iter().filter(|(_, r)| matches!(r, study::JobAnalysis::Done(_))).count();
    println!("analysed {done} of {} jobs, {failed} failed", results.len());
    Ok(u8::from(failed > 0))
}

fn export(
    target: &Path,
    output: Option<&Path>,
    study_output: Option<&Path>,
    opts: &sandpile::export::ExportOptions,
) -> anyhow::Result<u8> {
    use sandpile::export::{export_job_dir, export_study, JobExport, EXPORT_DIR};
    if target.is_dir() {
        let out = output.map_or_else(|| target.join(EXPORT_DIR), Path::to_owned);
        let summary = export_job_dir(target, &out, opts)?;
        println!("{}", summary.describe());
        return Ok(0);
    }
    if !target.exists() {
        anyhow::bail!(
            "{}: no such job directory or manifest (expected runs/<study>/jobs/<id> or a \
             study manifest .json)",
            target.display()
        );
    }
    let plan = Plan::load(target, study_output)?;
    let results = export_study(&plan, output, opts, |id, result| match result {
        JobExport::Done(s) => eprintln!("{id} exported: {}", s.describe()),
        JobExport::Skipped(why) => eprintln!("{id} skipped: {why}"),
        JobExport::Failed(e) => eprintln!("{id} FAILED: {e}"),
    });
    let done = results.iter().filter(|(_, r)| matches!(r, JobExport::Done(_))).count();
    let failed = results.iter().filter(|(_, r)| matches!(r, JobExport::Failed(_))).count();
    println!("exported {done} of {} jobs, {failed} failed", results.len());
    Ok(u8::from(failed > 0 || done == 0))
}
