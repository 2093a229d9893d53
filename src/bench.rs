//! `study bench`: the engine's throughput on a dense, settled heap.
//!
//! The packing is built once per (N, seed) — polygons on rows of touching bounding circles in
//! a heap shape, dropped and settled at a larger Δt with artificial drag — and cached as a
//! serialised [`SimState`] so repeated runs start timing at once.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::engine::floor::add_floor;
use crate::engine::{EngineError, EngineParams, NarrowPhaseCensus, Simulation, StageTimes};
use crate::geometry::random_polygon;
use crate::math::{vec2, Vec2};
use crate::model::params::{ShapeParams, STANDARD_GRAVITY};
use crate::model::rng::SimRng;
use crate::model::state::SimState;

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Building the heap or a timed step failed.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The packing cache cannot be written (`op`: creating, writing, renaming).
    #[error("{op} the packing cache {}: {source}", path.display())]
    Cache {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The packing cannot be encoded for the cache.
    #[error("encoding the packing for the cache: {0}")]
    Encode(#[source] postcard::Error),
    /// The directory for the state after the timed steps cannot be made.
    #[error("creating the directory {}: {source}", path.display())]
    StateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The state after the timed steps cannot be stored.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The job checkpoint to time cannot be read.
    #[error(transparent)]
    Checkpoint(#[from] crate::protocol::JobError),
}

/// Bump when the packing recipe changes, so stale caches are not reused.
const PACKING_VERSION: u32 = 1;

/// What to benchmark.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    pub particles: usize,
    pub steps: u64,
    pub threads: usize,
    pub seed: u64,
    /// Directory for cached packings; `None` disables the cache.
    pub cache_dir: Option<PathBuf>,
    /// Put the heap's rows (particles) in a random order drawn from this seed before timing:
    /// the worst case of memory locality. The bench heap is built row by row, so touching
    /// partners sit close in memory; a poured pile's rows are in insertion order, between the
    /// two (see [`shuffled`]).
    pub shuffle: Option<u64>,
    /// Put the rows in spatial order every this many steps during the run
    /// ([`Simulation::set_row_sort`]; the first sort comes with the untimed first step).
    pub sort_every: Option<u64>,
    /// Where to store the heap's state after the timed steps (particles and the contacts of
    /// the last step, as a job's recorded state), e.g. to compare two builds' forces.
    pub state_dir: Option<PathBuf>,
    /// Time this job directory's checkpoint (a real pile, with its rows in the order the job
    /// left them, its own material and Δt) instead of the built heap; `particles` and `seed`
    /// are then unused.
    pub checkpoint: Option<PathBuf>,
    /// Run the hot loops as built for any x86-64 even where the processor has AVX2
    /// ([`crate::engine::Isa`]; the same bits), to time what the AVX2 copy gains.
    pub baseline_isa: bool,
    /// Also time a second simulation of the same heap on this many threads, the two in
    /// alternating blocks of `block_steps` steps, so that the host's drift (a virtual CPU
    /// slowed for seconds) hits both alike: a paired speed-up within one process.
    pub versus_threads: Option<usize>,
    /// Also time the same simulation advanced one [`Simulation::step`] at a time (its
    /// predictor a pass of its own) in blocks alternating with the bench's own
    /// [`Simulation::steps`] (each corrector predicting the next step): what that saves, paired
    /// within one process. Not with `versus_threads`.
    pub versus_single_steps: bool,
    /// Steps per block with `versus_threads` or `versus_single_steps` (otherwise unused).
    pub block_steps: u64,
    /// Untimed steps after the first one and before the timed ones, on every simulation of
    /// the bench, so that the timing is of the steady state a job runs in: the run cuts of
    /// two or more threads settle within a few windows of 64 steps, and until then two
    /// threads at N = 6500 ran 7 % slower (one thread about the same). None with `steps` 0.
    pub warmup_steps: u64,
}

/// [`BenchConfig::warmup_steps`] by default: eight windows of the run balancing.
pub const WARMUP_STEPS: u64 = 500;

/// The benchmark's result, printed as one JSON line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BenchReport {
    pub particles: usize,
    pub steps: u64,
    pub threads: usize,
    pub dt: f64,
    pub seconds: f64,
    pub particle_steps_per_second: f64,
    /// Mean number of contacts per movable particle (2·contacts/N, floor contacts counted once).
    pub contacts_per_particle: f64,
    /// Candidate pairs in the Verlet list per movable particle.
    pub pairs_per_particle: f64,
    pub neighbor_rebuilds: u64,
    /// Wall time per touching contact per step, ns.
    pub ns_per_contact: f64,
    /// Share of the step's wall time per stage.
    pub stage_fraction: StageFractions,
    /// Candidate pairs by narrow-phase outcome at the end of the run, with the time each
    /// outcome costs (ns per pair, measured separately, serially).
    pub narrow_phase: NarrowPhaseCensus,
    /// Seconds spent building (or loading) the packing.
    pub setup_seconds: f64,
    pub packing_cached: bool,
    /// The instruction set the hot loops ran with ("avx2" or "baseline").
    pub isa: String,
    /// On two or more threads, per parallel stage: how much of the stage's wall time its
    /// threads were busy (`busy`: summed run time / (threads × stage wall time)) and how even
    /// its runs were (`balance`: mean run / slowest run); `None` on one thread.
    pub parallel: Option<ParallelEfficiency>,
    /// With `--versus-threads`: the second simulation's rate and the paired speed-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub versus: Option<VersusReport>,
    /// With `--versus-single-steps`: the rate of single steps and the paired speed-up of the
    /// bench's batched steps over them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub single_steps: Option<SingleStepsReport>,
    /// Untimed steps taken before the timed ones (after the first untimed step).
    #[serde(default)]
    pub warmup_steps: u64,
}

/// [`BenchReport::versus`]: the same heap on `threads` threads, timed in alternating blocks
/// with the main configuration (the first of each pair of blocks alternates too).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VersusReport {
    pub threads: usize,
    pub particle_steps_per_second: f64,
    /// Its wall time over the main configuration's for the same steps: how much faster the
    /// main configuration is (e.g. two threads against one).
    pub speedup: f64,
    /// The same ratio per block: median, smallest and largest.
    pub speedup_median: f64,
    pub speedup_min: f64,
    pub speedup_max: f64,
    pub blocks: usize,
    pub block_steps: u64,
    /// Whether both simulations ended with the same bits (positions, orientations and their
    /// derivatives): they must, whatever their thread counts.
    pub same_state: bool,
}

/// [`BenchReport::single_steps`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SingleStepsReport {
    pub particle_steps_per_second: f64,
    /// Wall time of the single steps over that of the batched ones, whole and per block.
    pub speedup: f64,
    pub speedup_median: f64,
    pub speedup_min: f64,
    pub speedup_max: f64,
    pub blocks: usize,
    pub block_steps: u64,
}

/// [`BenchReport::parallel`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ParallelEfficiency {
    pub predict: StageEfficiency,
    pub narrow_phase: StageEfficiency,
    pub correct: StageEfficiency,
}

/// One stage's share of busy threads and evenness of runs (both 1 when perfect).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageEfficiency {
    pub busy: f64,
    pub balance: f64,
}

impl ParallelEfficiency {
    fn new(runs: &crate::engine::ParallelTimes, wall: &StageTimes, threads: usize) -> Self {
        let stage = |r: &crate::engine::RunTimes, wall: std::time::Duration| StageEfficiency {
            busy: r.busy / (threads as f64 * wall.as_secs_f64()).max(1e-300),
            balance: r.busy / (threads as f64 * r.slowest).max(1e-300),
        };
        Self {
            predict: stage(&runs.predict, wall.predict),
            narrow_phase: stage(&runs.narrow_phase, wall.narrow_phase),
            correct: stage(&runs.correct, wall.correct),
        }
    }
}

/// Fractions of the step time per stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageFractions {
    pub predict: f64,
    pub broad_phase: f64,
    pub narrow_phase: f64,
    pub correct: f64,
}

impl From<&StageTimes> for StageFractions {
    fn from(t: &StageTimes) -> Self {
        let total = t.total().as_secs_f64().max(1e-300);
        Self {
            predict: t.predict.as_secs_f64() / total,
            broad_phase: t.broad_phase.as_secs_f64() / total,
            narrow_phase: t.narrow_phase.as_secs_f64() / total,
            correct: t.correct.as_secs_f64() / total,
        }
    }
}

/// Runs the benchmark; `progress` receives human-readable lines.
pub fn run(cfg: &BenchConfig, progress: &mut dyn FnMut(&str)) -> Result<BenchReport, BenchError> {
    let setup = Instant::now();
    let (state, params, cached) = match &cfg.checkpoint {
        Some(dir) => {
            let (state, params) = crate::protocol::checkpointed_state(dir)?;
            progress(&format!(
                "timing the checkpoint of {} ({} particles at t = {:.3} s)",
                dir.display(),
                state.particles.len(),
                state.time
            ));
            (state, params, false)
        }
        None => {
            let (state, cached) = settled_heap(cfg, progress)?;
            (state, EngineParams::default(), cached)
        }
    };
    let state = match cfg.shuffle {
        Some(seed) => shuffled(state, seed),
        None => state,
    };
    time_state(cfg, state, params, cached, setup, progress)
}

/// The bench heap of `cfg`: from the packing cache if there, else built (and cached); true
/// when it came from the cache.
fn settled_heap(
    cfg: &BenchConfig,
    progress: &mut dyn FnMut(&str),
) -> Result<(SimState, bool), BenchError> {
    let cache = cfg.cache_dir.as_ref().map(|d| {
        d.join(format!("packing-v{PACKING_VERSION}-n{}-seed{}.bin", cfg.particles, cfg.seed))
    });
    if let Some(state) = cache.as_deref().and_then(load_cached) {
        return Ok((state, true));
    }
    progress(&format!("building a settled heap of {} polygons (cached afterwards)", cfg.particles));
    let state = build_settled_heap(cfg.particles, cfg.seed, cfg.threads, progress)?;
    if let Some(path) = &cache {
        store_cached(path, &state)?;
    }
    Ok((state, false))
}

/// Times `cfg.steps` steps of `state` at the time step of `params` after one untimed step.
fn time_state(
    cfg: &BenchConfig,
    mut state: SimState,
    params: EngineParams,
    cached: bool,
    setup: Instant,
    progress: &mut dyn FnMut(&str),
) -> Result<BenchReport, BenchError> {
    let setup_seconds = setup.elapsed().as_secs_f64();
    // The first sort falls on the untimed first step.
    state.steps = 0;
    let dt = params.integrator.dt;
    let warmup = if cfg.steps > 0 { cfg.warmup_steps } else { 0 };
    let prepared = |state: SimState, threads: usize| -> Result<Simulation, BenchError> {
        let mut sim = Simulation::new(state, params.clone(), threads);
        sim.set_dt(dt);
        sim.set_row_sort(cfg.sort_every);
        if cfg.baseline_isa {
            sim.set_isa(crate::engine::Isa::BASELINE);
        }
        // One step outside the timing builds the neighbour list; the warm-up settles the
        // run cuts.
        sim.step()?;
        sim.steps(warmup, |_| None)?;
        sim.times = StageTimes::default();
        sim.parallel = Default::default();
        Ok(sim)
    };
    let mut other = match cfg.versus_threads {
        Some(threads) => Some((threads, prepared(state.clone(), threads)?)),
        None => None,
    };
    let mut sim = prepared(state, cfg.threads)?;
    let rebuilds_before = sim.neighbour_rebuilds();
    let against = match cfg.versus_threads {
        Some(t) => format!(", against {t} thread(s) in blocks of {} steps", cfg.block_steps.max(1)),
        None => String::new(),
    };
    progress(&format!(
        "timing {} steps at dt = {dt:e} s on {} thread(s){against}, after {warmup} untimed",
        cfg.steps, cfg.threads
    ));
    // Wall seconds and touching pairs seen over `steps` steps.
    let timed = |sim: &mut Simulation, steps: u64| -> Result<(f64, u64), EngineError> {
        let (start, before) = (Instant::now(), sim.touching_pair_steps());
        sim.steps(steps, |_| None)?;
        Ok((start.elapsed().as_secs_f64(), sim.touching_pair_steps() - before))
    };
    let single = |sim: &mut Simulation, steps: u64| -> Result<f64, EngineError> {
        let start = Instant::now();
        sim.with_pool(|sim| (0..steps).try_for_each(|_| sim.step()))?;
        Ok(start.elapsed().as_secs_f64())
    };
    let movable = sim.state_view().particles.fixed.iter().filter(|f| !**f).count();
    let block = cfg.block_steps.max(1);
    let mut single_steps = None;
    let (seconds, contacts_seen, versus) = match other.as_mut() {
        None if cfg.versus_single_steps => {
            let (seconds, seen, blocks) = alternating(&mut sim, cfg.steps, block, timed, single)?;
            let (speedup, speedup_median, speedup_min, speedup_max) = paired(&blocks);
            single_steps = Some(SingleStepsReport {
                particle_steps_per_second: movable as f64 * cfg.steps as f64 / (seconds * speedup),
                speedup,
                speedup_median,
                speedup_min,
                speedup_max,
                blocks: blocks.len(),
                block_steps: block,
            });
            (seconds, seen, None)
        }
        None => {
            let (seconds, seen) = timed(&mut sim, cfg.steps)?;
            (seconds, seen, None)
        }
        Some((threads, other)) => {
            let (seconds, seen, blocks) = alternating(
                &mut (&mut sim, &mut *other),
                cfg.steps,
                block,
                |(sim, _), k| timed(sim, k),
                |(_, other), k| Ok(timed(other, k)?.0),
            )?;
            let versus = versus_report(&sim, other, *threads, &blocks, block, cfg.steps, movable);
            (seconds, seen, Some(versus))
        }
    };
    let contacts = contacts_seen as f64 / cfg.steps.max(1) as f64;
    let narrow_phase = sim.narrow_phase_census(20);
    if let Some(dir) = &cfg.state_dir {
        let snap = sim.snapshot();
        let meta = crate::store::StateMeta::for_snapshot(
            "bench",
            &snap,
            serde_json::json!({ "particles": cfg.particles, "seed": cfg.seed, "steps": cfg.steps })
                .to_string(),
            env!("CARGO_PKG_VERSION"),
        );
        std::fs::create_dir_all(dir)
            .map_err(|source| BenchError::StateDir { path: dir.clone(), source })?;
        crate::store::write_state(dir, &snap, &meta)?;
        progress(&format!("stored the state after the timed steps in {}", dir.display()));
    }
    Ok(BenchReport {
        particles: movable,
        steps: cfg.steps,
        threads: cfg.threads,
        dt,
        seconds,
        particle_steps_per_second: movable as f64 * cfg.steps as f64 / seconds,
        contacts_per_particle: 2.0 * contacts / movable as f64,
        pairs_per_particle: sim.candidate_pairs() as f64 / movable as f64,
        neighbor_rebuilds: sim.neighbour_rebuilds() - rebuilds_before,
        ns_per_contact: seconds * 1e9 / contacts_seen.max(1) as f64,
        stage_fraction: StageFractions::from(&sim.times),
        narrow_phase,
        setup_seconds,
        packing_cached: cached,
        isa: sim.isa().name().to_owned(),
        parallel: (cfg.threads > 1)
            .then(|| ParallelEfficiency::new(&sim.parallel, &sim.times, cfg.threads)),
        versus,
        single_steps,
        warmup_steps: warmup,
    })
}

/// `steps` steps of `state` in blocks of `block`, alternately by `main` (wall seconds and
/// touching pairs) and by `other` (wall seconds), which of the two comes first alternating too,
/// so that the host's drift hits both alike; returns `main`'s seconds and touching pairs
/// summed, and each block's `(main, other)` seconds.
#[allow(clippy::type_complexity)]
fn alternating<S>(
    state: &mut S,
    steps: u64,
    block: u64,
    main: impl Fn(&mut S, u64) -> Result<(f64, u64), EngineError>,
    other: impl Fn(&mut S, u64) -> Result<f64, EngineError>,
) -> Result<(f64, u64, Vec<(f64, f64)>), EngineError> {
    let (mut seconds, mut seen, mut blocks) = (0.0, 0, Vec::new());
    let mut left = steps;
    while left > 0 {
        let k = left.min(block);
        let (mine, theirs) = if blocks.len() % 2 == 0 {
            let mine = main(state, k)?;
            (mine, other(state, k)?)
        } else {
            let theirs = other(state, k)?;
            (main(state, k)?, theirs)
        };
        seconds += mine.0;
        seen += mine.1;
        blocks.push((mine.0, theirs));
        left -= k;
    }
    Ok((seconds, seen, blocks))
}

/// Per-block wall seconds `(main, other)`: other over main for all blocks together, and the
/// median, smallest and largest per block.
fn paired(blocks: &[(f64, f64)]) -> (f64, f64, f64, f64) {
    let (main, other): (f64, f64) =
        blocks.iter().fold((0.0, 0.0), |(a, b), &(m, v)| (a + m, b + v));
    let mut ratios: Vec<f64> = blocks.iter().map(|&(m, v)| v / m).collect();
    ratios.sort_by(f64::total_cmp);
    let median = match ratios.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => ratios[n / 2],
        n => 0.5 * (ratios[n / 2 - 1] + ratios[n / 2]),
    };
    let (min, max) = (ratios.first().copied(), ratios.last().copied());
    (other / main, median, min.unwrap_or(f64::NAN), max.unwrap_or(f64::NAN))
}

/// The versus simulation's figures from the per-block wall seconds `(main, versus)`.
fn versus_report(
    sim: &Simulation,
    other: &Simulation,
    threads: usize,
    blocks: &[(f64, f64)],
    block_steps: u64,
    steps: u64,
    movable: usize,
) -> VersusReport {
    let versus: f64 = blocks.iter().map(|&(_, v)| v).sum();
    let (speedup, speedup_median, speedup_min, speedup_max) = paired(blocks);
    let (a, b) = (sim.particles_in_id_order(), other.particles_in_id_order());
    let bits = |g: &[[f64; 3]]| g.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    let same_state =
        a.id == b.id && (0..a.gear.len()).all(|k| bits(&a.gear[k]) == bits(&b.gear[k]));
    VersusReport {
        threads,
        particle_steps_per_second: movable as f64 * steps as f64 / versus,
        speedup,
        speedup_median,
        speedup_min,
        speedup_max,
        blocks: blocks.len(),
        block_steps,
        same_state,
    }
}

/// `state` with its rows in a random order drawn from `seed`: ids are renumbered to the new row
/// order (the engine keeps ids increasing with row) and the contact history follows its pairs.
/// A pair whose two ends change places keeps its spring as it is: the normal and the tangent
/// both turn over, and so does which body is j, so the force on each body is the same.
/// Physics unchanged; only where each particle sits in memory.
///
/// Why it matters: touching partners of the bench heap are about 0.02·N rows apart, those of
/// the quick study's poured piles 0.08–0.12·N (median and mean, id distance of touching
/// movable pairs), and of a random order N/3.
pub fn shuffled(mut state: SimState, seed: u64) -> SimState {
    let n = state.particles.len();
    let mut rng = crate::model::rng::SimRng::from_seed_u64(seed);
    let mut order: Vec<usize> = (0..n).collect();
    for k in (1..n).rev() {
        order.swap(k, rng.integer_in(0, k as u32) as usize);
    }
    let p = &mut state.particles;
    let first_id = p.id.first().copied().unwrap_or(0);
    let new_id: std::collections::HashMap<u32, u32> =
        order.iter().enumerate().map(|(row, &k)| (p.id[k], first_id + row as u32)).collect();
    p.permute(&order);
    for (row, id) in p.id.iter_mut().enumerate() {
        *id = first_id + row as u32;
    }
    for c in &mut state.contacts {
        let (a, b) = (new_id[&((c.key >> 32) as u32)], new_id[&(c.key as u32)]);
        c.key = crate::model::particles::pair_key(a, b);
    }
    state.contacts.sort_by_key(|c| c.key);
    state
}

fn load_cached(path: &Path) -> Option<SimState> {
    let bytes = std::fs::read(path).ok()?;
    postcard::from_bytes(&bytes).ok()
}

fn store_cached(path: &Path, state: &SimState) -> Result<(), BenchError> {
    let cache = |op, path: &Path| {
        let path = path.to_owned();
        move |source| BenchError::Cache { op, path, source }
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(cache("creating the folder of", path))?;
    }
    let tmp = path.with_extension("tmp");
    let bytes = postcard::to_allocvec(state).map_err(BenchError::Encode)?;
    std::fs::write(&tmp, bytes).map_err(cache("writing", &tmp))?;
    std::fs::rename(&tmp, path).map_err(cache("renaming into place", path))?;
    Ok(())
}

/// Builds a heap of `n` polygons on the floor and settles it: rows of touching bounding
/// circles inside a 20° heap outline, dropped under gravity with drag at Δt = 1.5e-5 s until
/// the mean kinetic energy per particle is below 1e-7·m̄·g·d for 0.02 s (at most 1 s).
pub fn build_settled_heap(
    n: usize,
    seed: u64,
    threads: usize,
    progress: &mut dyn FnMut(&str),
) -> Result<SimState, EngineError> {
    let shape = ShapeParams::default();
    let d = shape.mean_diameter;
    let mut rng = SimRng::from_seed_u64(seed);
    let polygons: Vec<Vec<Vec2>> = (0..n).map(|_| random_polygon(&mut rng, &shape)).collect();
    let radii: Vec<f64> =
        polygons.iter().map(|p| p.iter().map(|v| v.norm()).fold(0.0, f64::max)).collect();
    let slope = crate::math::tan(20f64.to_radians());
    // Half-width of the base row so that the heap holds n polygons: area of a triangle of
    // half-width X and height X·slope is X²·slope, at a packing of about 0.65 circle-lattice.
    let circle_area = std::f64::consts::PI * (0.55 * d).powi(2);
    let mut half_width = (n as f64 * circle_area / (0.80 * slope)).sqrt();
    let positions = loop {
        if let Some(p) = place_in_heap(&radii, half_width, slope) {
            break p;
        }
        half_width *= 1.05;
    };
    let floor_width = 2.0 * half_width + 10.0 * d;
    let mut params = EngineParams::default();
    params.integrator.dt = 1.5e-5;
    params.drag_rate = 20.0;
    let mut state = SimState { gravity: STANDARD_GRAVITY, ..Default::default() };
    state.gear_dt = params.integrator.dt;
    let mut sim = Simulation::new(state, params, threads);
    add_floor(&mut sim, &mut rng, &shape, floor_width)?;
    for (poly, pos) in polygons.iter().zip(&positions) {
        let angle = rng.uniform_in(0.0, std::f64::consts::TAU);
        let rotated: Vec<Vec2> = poly
            .iter()
            .map(|v| crate::math::rotate(*v, crate::math::cos(angle), crate::math::sin(angle)))
            .collect();
        sim.add_particle(&rotated, *pos, 0.0, Vec2::zeros(), 0.0, false)?;
    }
    let mass_mean: f64 = sim
        .state_view()
        .particles
        .mass
        .iter()
        .zip(&sim.state_view().particles.fixed)
        .filter(|(_, f)| !**f)
        .map(|(m, _)| *m)
        .sum::<f64>()
        / n as f64;
    let threshold = 1e-7 * mass_mean * STANDARD_GRAVITY * d;
    let dt = sim.params().integrator.dt;
    let (hold_steps, max_steps) = ((0.02 / dt) as u64, (1.0 / dt) as u64);
    let mut calm = 0;
    for step in 0..max_steps {
        sim.step()?;
        if step % 200 == 0 {
            let ke = sim.kinetic_energy() / n as f64;
            if step % 4000 == 0 {
                progress(&format!(
                    "  settling: t = {:.3} s, mean kinetic energy {:.3e} J/m (threshold {:.3e})",
                    sim.state_view().time,
                    ke,
                    threshold
                ));
            }
            calm = if ke < threshold { calm + 200 } else { 0 };
            if calm >= hold_steps {
                break;
            }
        }
    }
    Ok(sim.into_state())
}

/// Centres for polygons with bounding radii `radii`, row by row from the floor up, bounding
/// circles touching, inside |x| ≤ half_width − y/slope. `None` if they do not fit.
fn place_in_heap(radii: &[f64], half_width: f64, slope: f64) -> Option<Vec<Vec2>> {
    let mut out = Vec::with_capacity(radii.len());
    let mut k = 0;
    let mut y_row = 0.0;
    let mut prev_row_max = 0.0;
    while k < radii.len() {
        let row_max = radii[k..].iter().take(64).cloned().fold(0.0, f64::max);
        y_row += prev_row_max + row_max + 1e-4;
        let half = half_width - y_row / slope;
        if half < 2.0 * row_max {
            return None;
        }
        let mut x = -half;
        let row_start = out.len();
        while k < radii.len() && x + 2.0 * radii[k] <= half {
            out.push(vec2(x + radii[k], y_row));
            x += 2.0 * radii[k] + 1e-4;
            k += 1;
        }
        // Centre the row.
        let shift = 0.5 * (half - x);
        for p in &mut out[row_start..] {
            p.x += shift;
        }
        prev_row_max = row_max;
    }
    Some(out)
}
