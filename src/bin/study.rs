//! `study`: the command-line front of sandpile. Parses arguments, calls the library, prints the
//! error chain once and maps the result to an exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "study", version, about = "2D polygon DEM sand-pile studies")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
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
            Ok(())
        }
    }
}
