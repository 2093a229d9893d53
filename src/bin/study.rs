//! `study`: the command-line front of sandpile. Parses arguments, calls the library, prints the
//! error chain once and maps the result to an exit code.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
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
    },
    /// Print the state of every job of a study.
    Status {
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
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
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
        } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            let opts = RunOptions {
                workers,
                threads_per_job,
                force,
                checkpoint_interval: seconds(checkpoint_interval, "checkpoint-interval")?,
                progress,
                summary_interval: seconds(summary_interval, "summary-interval")?,
                abort_at_step: None,
            };
            let cancel = study::cancel_on_signals()?;
            let summary = study::run_study(&plan, &opts, &cancel)?;
            eprintln!("{}", study::run::describe_summary(&summary, &manifest));
            Ok(summary.exit_code())
        }
        Command::Status { manifest, output } => {
            let plan = Plan::load(&manifest, output.as_deref())?;
            println!("{}", study::study_status(&plan)?);
            Ok(0)
        }
        Command::Analyze { target, output, box_size, from } => {
            analyze(&target, output, box_size, from)
        }
        Command::Bench { particles, steps, threads, seed, cache_dir, no_cache } => {
            let cache_dir = if no_cache {
                None
            } else {
                cache_dir.or_else(|| {
                    std::env::current_exe()
                        .ok()
                        .and_then(|exe| exe.parent().map(|d| d.join("bench-cache")))
                })
            };
            let cfg = sandpile::bench::BenchConfig { particles, steps, threads, seed, cache_dir };
            let report = sandpile::bench::run(&cfg, &mut |line| eprintln!("{line}"))?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(0)
        }
    }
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
