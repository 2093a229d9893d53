//! The job runner: pour → settle → record "pre" → for each gravity target: ramp → relax →
//! record; with checkpoints at phase boundaries and at a wall-time interval.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::balance::{balance, Balance};
use super::frames::{Frame, FramePosition};
use super::params::PourUntil;
use super::pour::{attempt_insertion, attempt_interval, default_floor_width, HeapWatch, PourState};
use super::repose::{angle_of_repose, AngleOfRepose};
use super::JobSpec;
use crate::engine::floor::add_floor;
use crate::engine::{EngineError, EngineParams, Simulation, StageTimes};
use crate::model::rng::{RngState, SimRng};
use crate::model::snapshot::StateSnapshot;
use crate::model::state::SimState;
use crate::store::{CheckpointStore, StoreError};

/// Version of the checkpoint payload layout.
const CHECKPOINT_VERSION: u32 = 1;
/// Steps between checks of the rest criterion, the cancel flag and the checkpoint clock. Rest
/// is sampled: SPEC §5's "below the threshold for a continuous hold time" means at every
/// sample over the hold time, so motion that starts and dies out between two samples is not
/// seen (see the README, *Model choices*).
const CHECK_EVERY: u64 = 100;
/// Steps between removals of particles that fell off the floor.
const REMOVE_EVERY: u64 = 1000;
/// Steps between progress reports.
const REPORT_EVERY: u64 = 5000;

/// Why a [`StateSink`] could not take a state or a frame: the sink's own error (the protocol
/// does not know how it stores them), shown as [`JobError::Sink`].
pub type SinkError = Box<dyn std::error::Error + Send + Sync>;

/// Receives each recorded state as soon as it is complete, and the history frames when the
/// job records them (`output.frames_every`; see [`super::frames`]).
pub trait StateSink {
    fn record(&mut self, state: &RecordedState) -> Result<(), SinkError>;

    /// Called once before the job (re)starts at `from` when it records frames: frames stored
    /// at or after `from` are to be dropped (they will be taken again).
    fn frames_begin(&mut self, _from: FramePosition) -> Result<(), SinkError> {
        Ok(())
    }

    /// A history frame.
    fn frame(&mut self, _frame: &Frame<'_>) -> Result<(), SinkError> {
        Ok(())
    }

    /// Makes the frames received so far durable; called before every checkpoint is written.
    fn frames_flush(&mut self) -> Result<(), SinkError> {
        Ok(())
    }

    /// The job is over: no frame follows.
    fn frames_finish(&mut self) -> Result<(), SinkError> {
        Ok(())
    }
}

/// A recorded state with what the job measured on it.
#[derive(Debug, Clone)]
pub struct RecordedState {
    /// "pre", or the relaxation target's name.
    pub name: String,
    pub snapshot: StateSnapshot,
    pub angle: AngleOfRepose,
    /// Unbalanced forces of the movable particles.
    pub balance: Balance,
    /// Height of the floor top, m (the RVE grid's origin).
    pub floor_top: f64,
    /// Particles removed so far because they fell off the floor.
    pub removed: u64,
}

/// What a job is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    Pouring,
    Settling,
    Ramping,
    Relaxing,
    Done,
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Phase::Pouring => "pouring",
            Phase::Settling => "settling",
            Phase::Ramping => "ramping",
            Phase::Relaxing => "relaxing",
            Phase::Done => "done",
        })
    }
}

/// What one phase of a job cost in one process: steps, particle-steps (movable particles
/// advanced one step, summed over the steps) and wall time. A phase is "pouring", "settling",
/// or "ramping <target>" / "relaxing <target>" for each relaxation target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseCost {
    pub phase: String,
    pub steps: u64,
    pub particle_steps: u64,
    /// Steps × Δt, s.
    pub simulated_seconds: f64,
    /// Wall time of the steps and the protocol's hooks between them (checkpoints, recorded
    /// states), s.
    pub wall_seconds: f64,
}

impl PhaseCost {
    fn new(phase: String) -> Self {
        Self { phase, steps: 0, particle_steps: 0, simulated_seconds: 0.0, wall_seconds: 0.0 }
    }

    /// Adds `other`'s figures to these (same phase).
    pub fn add(&mut self, other: &PhaseCost) {
        self.steps += other.steps;
        self.particle_steps += other.particle_steps;
        self.simulated_seconds += other.simulated_seconds;
        self.wall_seconds += other.wall_seconds;
    }
}

/// Sums lists of phase costs phase by phase, in the order the phases first appear.
pub fn sum_phase_costs<'a>(lists: impl IntoIterator<Item = &'a [PhaseCost]>) -> Vec<PhaseCost> {
    let mut total: Vec<PhaseCost> = Vec::new();
    for c in lists.into_iter().flatten() {
        match total.iter_mut().find(|t| t.phase == c.phase) {
            Some(t) => t.add(c),
            None => total.push(c.clone()),
        }
    }
    total
}

/// The running tally of [`PhaseCost`]s of one process: a step is counted under the phase the
/// protocol was in when it was taken; wall time is charged to the current phase when the phase
/// changes and whenever the tally is read.
#[derive(Debug)]
struct PhaseTally {
    costs: Vec<PhaseCost>,
    /// (phase, target) of `costs[current]`.
    key: Option<(Phase, Option<usize>)>,
    current: usize,
    since: Instant,
    dt: f64,
}

impl PhaseTally {
    fn new(dt: f64) -> Self {
        Self { costs: Vec::new(), key: None, current: 0, since: Instant::now(), dt }
    }

    /// Charges the wall time since the last charge to the current phase.
    fn charge_wall(&mut self) {
        let now = Instant::now();
        if let Some(c) = self.costs.get_mut(self.current) {
            c.wall_seconds += (now - self.since).as_secs_f64();
        }
        self.since = now;
    }

    /// Counts one step of `movable` particles in `phase` (of relaxation target `target`, named
    /// by `name`).
    #[inline]
    fn step(
        &mut self,
        phase: Phase,
        target: Option<usize>,
        movable: usize,
        name: impl Fn() -> String,
    ) {
        if self.key != Some((phase, target)) {
            self.charge_wall();
            let label = match target {
                Some(_) => format!("{phase} {}", name()),
                None => phase.to_string(),
            };
            self.current = match self.costs.iter().position(|c| c.phase == label) {
                Some(k) => k,
                None => {
                    self.costs.push(PhaseCost::new(label));
                    self.costs.len() - 1
                }
            };
            self.key = Some((phase, target));
        }
        let c = &mut self.costs[self.current];
        c.steps += 1;
        c.particle_steps += movable as u64;
    }

    /// The costs so far, wall time included up to now.
    fn read(&mut self) -> Vec<PhaseCost> {
        self.charge_wall();
        let mut costs = self.costs.clone();
        for c in &mut costs {
            c.simulated_seconds = c.steps as f64 * self.dt;
        }
        costs
    }
}

/// Gravity `elapsed` steps into a ramp of `ramp_steps` steps from `g0` to `g1`, m/s².
fn ramp_gravity(g0: f64, g1: f64, elapsed: u64, ramp_steps: u64) -> f64 {
    g0 + (g1 - g0) * (elapsed as f64 / ramp_steps as f64)
}

/// The first step whose time `step · dt` exceeds `limit` (the pouring time limit's check), s.
fn first_step_after(limit: f64, dt: f64) -> u64 {
    let mut k = (limit / dt).max(0.0).floor() as u64;
    while k > 0 && (k - 1) as f64 * dt > limit {
        k -= 1;
    }
    while k as f64 * dt <= limit {
        k += 1;
    }
    k
}

/// A progress report.
#[derive(Debug, Clone)]
pub struct Progress {
    pub phase: Phase,
    /// Relaxation target while ramping or relaxing.
    pub target_name: Option<String>,
    /// Its index in `relaxation.targets`.
    pub target_index: Option<usize>,
    /// Simulated time, s.
    pub time: f64,
    /// Movable particles present.
    pub particles: usize,
    pub target_particles: u32,
    pub steps: u64,
    /// What each phase has cost this process so far.
    pub phases: Vec<PhaseCost>,
}

/// How the caller drives a job.
pub struct JobControl<'a> {
    /// Force-loop threads.
    pub threads: usize,
    /// Where checkpoints are read from (resume) and written; `None` disables them.
    pub checkpoints: Option<&'a CheckpointStore>,
    /// Wall time between checkpoints.
    pub checkpoint_interval: Duration,
    /// When set, the job writes a checkpoint and returns [`JobError::Cancelled`].
    pub cancel: &'a AtomicBool,
    pub progress: &'a mut dyn FnMut(&Progress),
    /// Receives each warning as soon as it arises (all of them are also in
    /// [`JobOutput::warnings`]): a damaged checkpoint replaced by the previous one, a time
    /// step close to the stability limit.
    pub warn: &'a mut dyn FnMut(&str),
    pub sink: &'a mut dyn StateSink,
    /// Tests only: stop with [`JobError::Aborted`] at this step without a checkpoint, as a
    /// SIGKILL would.
    pub abort_at_step: Option<u64>,
}

/// Summary of a finished job.
#[derive(Debug, Clone)]
pub struct JobOutput {
    /// Simulated time of the checkpoint the job resumed from, if it did.
    pub resumed_from: Option<f64>,
    pub warnings: Vec<String>,
    /// Wall time per engine stage in this process.
    pub stage_times: StageTimes,
    /// Steps taken in this process.
    pub steps: u64,
    /// Steps, particle-steps and wall time per phase in this process.
    pub phases: Vec<PhaseCost>,
    pub wall_seconds: f64,
}

/// Why a job did not finish.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{phase} did not finish within its limit of {limit} s of simulated time{detail}")]
    Timeout {
        phase: String,
        limit: f64,
        /// What was still going on (starts with ": "), or empty.
        detail: String,
    },
    #[error("cancelled at t = {time} s; a checkpoint was written, run again to resume")]
    Cancelled { time: f64 },
    #[error("aborted by the test hook")]
    Aborted,
    #[error("invalid job: {0}")]
    Invalid(String),
    /// The sink could not store a state or a frame.
    #[error("{0}")]
    Sink(#[from] SinkError),
    /// Writing or clearing the checkpoints failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The job's parameters could not be encoded (to compare them with a checkpoint's).
    #[error("encoding the job's parameters: {0}")]
    EncodeSpec(#[source] serde_json::Error),
    /// A checkpoint could not be encoded.
    #[error("encoding a checkpoint: {0}")]
    EncodeCheckpoint(#[source] postcard::Error),
}

/// Where the protocol is, saved in checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Stage {
    Pouring(PourState),
    Settling {
        since_step: u64,
        calm_steps: u64,
    },
    Relaxing {
        target: usize,
        since_step: u64,
        calm_steps: u64,
    },
    Done,
    /// Pouring until the heap is complete (after `Done`, so that the variants before it keep
    /// their encoding in checkpoints).
    Raining(PourState, HeapWatch),
}

/// The complete checkpoint payload.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    version: u32,
    /// The job's spec as JSON: a checkpoint of other parameters is refused.
    spec_json: String,
    floor_width: f64,
    stage: Stage,
    sim: SimState,
    rng: RngState,
    /// The static pre state every relaxation starts from, once reached.
    pre: Option<SimState>,
}

/// The engine state and engine parameters of the newest usable checkpoint of a job (in
/// `job_dir`), as it was when written: e.g. to time the engine on a real pile
/// (`study bench --checkpoint`). Errors name the directory when it holds none.
pub fn checkpointed_state(job_dir: &std::path::Path) -> Result<(SimState, EngineParams), JobError> {
    let store = CheckpointStore::new(job_dir);
    let loaded = store.load()?.ok_or_else(|| {
        JobError::Invalid(format!(
            "{} holds no checkpoint (checkpoint.bin or checkpoint.prev.bin); a job keeps one \
             only while it runs",
            job_dir.display()
        ))
    })?;
    let c = postcard::from_bytes::<Checkpoint>(&loaded.payload)
        .ok()
        .filter(|c| c.version == CHECKPOINT_VERSION)
        .ok_or_else(|| {
            JobError::Invalid(format!(
                "the checkpoint in {} was written by another version of sandpile",
                job_dir.display()
            ))
        })?;
    let spec: JobSpec = serde_json::from_str(&c.spec_json).map_err(|e| {
        JobError::Invalid(format!(
            "the checkpoint in {} has an unreadable job spec: {e}",
            job_dir.display()
        ))
    })?;
    let params =
        EngineParams { material: spec.material, integrator: spec.integrator, drag_rate: 0.0 };
    Ok((c.sim, params))
}

/// The engine of a job: its rows are kept in spatial order ([`crate::engine::ROW_SORT_EVERY`]).
fn job_simulation(state: SimState, params: &EngineParams, threads: usize) -> Simulation {
    let mut sim = Simulation::new(state, params.clone(), threads);
    sim.set_row_sort(Some(crate::engine::ROW_SORT_EVERY));
    sim
}

/// Runs (or resumes) a job to the end.
pub fn run_job(spec: &JobSpec, ctl: JobControl<'_>) -> Result<JobOutput, JobError> {
    run_job_stepping(spec, ctl, true)
}

/// [`run_job`], stepping in batches of quiet steps (`batched`, see [`Runner::quiet_steps`])
/// or one step at a time (the tests' reference).
fn run_job_stepping(
    spec: &JobSpec,
    ctl: JobControl<'_>,
    batched: bool,
) -> Result<JobOutput, JobError> {
    let wall = Instant::now();
    let spec_json = serde_json::to_string(spec).map_err(JobError::EncodeSpec)?;
    let params = EngineParams {
        material: spec.material.clone(),
        integrator: spec.integrator.clone(),
        drag_rate: 0.0,
    };
    let mut warnings: Vec<String> = check_time_step(spec)?.into_iter().collect();

    let resumed = match ctl.checkpoints {
        Some(store) => match store.load() {
            Ok(Some(loaded)) => {
                warnings.extend(loaded.warnings);
                match postcard::from_bytes::<Checkpoint>(&loaded.payload) {
                    Ok(c) if c.version == CHECKPOINT_VERSION && c.spec_json == spec_json => Some(c),
                    Ok(_) => {
                        return Err(JobError::Invalid(format!(
                            "the checkpoint in {} was written for other parameters or by another \
                             version; remove it (or the job directory) to start afresh",
                            store.dir().display()
                        )))
                    }
                    Err(e) => {
                        warnings.push(format!("checkpoint unreadable ({e}); restarting the job"));
                        None
                    }
                }
            }
            Ok(None) => None,
            Err(e) => {
                warnings.push(format!("{e}; restarting the job from the beginning"));
                None
            }
        },
        None => None,
    };
    let resumed_from = resumed.as_ref().map(|c| c.sim.time);
    let mut run = match resumed {
        Some(c) => Runner {
            sim: job_simulation(c.sim, &params, ctl.threads),
            retired: Retired::default(),
            rng: SimRng::from_state(&c.rng),
            stage: c.stage,
            pre: c.pre,
            floor_width: c.floor_width,
            params,
            spec,
            spec_json,
            tally: PhaseTally::new(spec.integrator.dt),
            movable_cache: None,
            batched,
        },
        None => {
            let state = SimState { gravity: spec.gravity, ..Default::default() };
            let mut sim = job_simulation(state, &params, ctl.threads);
            let mut rng = SimRng::from_seed_u64(spec.seed);
            let floor_width = spec.pour.floor_width.unwrap_or_else(|| default_floor_width(spec));
            add_floor(&mut sim, &mut rng, &spec.shapes, floor_width)?;
            Runner {
                sim,
                retired: Retired::default(),
                rng,
                stage: match spec.pour_until() {
                    PourUntil::TargetCount => Stage::Pouring(PourState::default()),
                    PourUntil::CompleteHeap => {
                        Stage::Raining(PourState::default(), HeapWatch::default())
                    }
                },
                pre: None,
                floor_width,
                params,
                spec,
                spec_json,
                tally: PhaseTally::new(spec.integrator.dt),
                movable_cache: None,
                batched,
            }
        }
    };
    run.retired.segment_start = run.sim.state_view().steps;
    for w in &warnings {
        (ctl.warn)(w);
    }
    let mut ctl = ctl;
    let result = run.drive(&mut ctl);
    // The simulation of the last target (or of the whole job, with one target) is counted
    // like those before it, so the totals cover every simulation of this process.
    let told = run.retired.warnings.len();
    run.retired.absorb(&run.sim, 0);
    for w in &run.retired.warnings[told..] {
        (ctl.warn)(w);
    }
    result?;
    warnings.append(&mut run.retired.warnings);
    Ok(JobOutput {
        resumed_from,
        warnings,
        stage_times: run.retired.times,
        steps: run.retired.steps,
        phases: run.tally.read(),
        wall_seconds: wall.elapsed().as_secs_f64(),
    })
}

/// What the simulations a job has replaced did in this process: each relaxation target starts
/// afresh from the pre state with a new [`Simulation`], whose step counter goes back to the pre
/// state's, so steps, warnings and stage times are summed here as each one is replaced.
#[derive(Debug, Default)]
struct Retired {
    /// Steps taken by the replaced simulations.
    steps: u64,
    warnings: Vec<String>,
    times: StageTimes,
    /// Step counter of the current simulation when this process started driving it.
    segment_start: u64,
}

impl Retired {
    /// Adds what `sim` did since [`Retired::segment_start`]; the next simulation starts at
    /// `next_start` steps.
    fn absorb(&mut self, sim: &Simulation, next_start: u64) {
        self.steps += sim.state_view().steps.saturating_sub(self.segment_start);
        self.warnings.extend(sim.warnings.iter().cloned());
        let (t, s) = (&mut self.times, &sim.times);
        t.predict += s.predict;
        t.broad_phase += s.broad_phase;
        t.narrow_phase += s.narrow_phase;
        t.correct += s.correct;
        self.segment_start = next_start;
    }
}

/// Fails early when Δt is unstable for the smallest particle the shape distribution can make
/// (a regular polygon with the fewest corners in the smallest circle, less 25 % for jitter);
/// returns a warning when Δt exceeds T_min/20. `study validate` makes the same check, so a
/// manifest that passes it never fails here.
pub fn check_time_step(spec: &JobSpec) -> Result<Option<String>, EngineError> {
    let s = &spec.shapes;
    let r = 0.5 * (1.0 - s.polydispersity) * s.mean_diameter;
    let n = s.min_corners as f64;
    let area = 0.75 * 0.5 * n * r * r * crate::math::sin(std::f64::consts::TAU / n);
    let mass = spec.material.density * area;
    let period = std::f64::consts::TAU * (mass / (2.0 * spec.material.youngs_modulus)).sqrt();
    let dt = spec.integrator.dt;
    // A NaN period (from parameters `study validate` refuses) fails too.
    if dt > period / 10.0 || period.is_nan() {
        return Err(EngineError::UnstableTimeStep {
            dt,
            limit: period / 10.0,
            warn: period / 20.0,
            mass,
        });
    }
    Ok((dt > period / 20.0).then(|| {
        format!(
            "time step {dt:e} s exceeds T_min/20 = {:e} s for the smallest particles",
            period / 20.0
        )
    }))
}

struct Runner<'s> {
    sim: Simulation,
    /// Totals of the simulations replaced so far (one per earlier relaxation target).
    retired: Retired,
    rng: SimRng,
    stage: Stage,
    pre: Option<SimState>,
    floor_width: f64,
    params: EngineParams,
    spec: &'s JobSpec,
    spec_json: String,
    /// Steps, particle-steps and wall time per phase in this process.
    tally: PhaseTally,
    /// (particles present, movable among them) when last counted: particles come and go only
    /// at insertions and removals, so a count is reused while the total is unchanged.
    movable_cache: Option<(usize, usize)>,
    /// Whether quiet steps run in batches ([`Runner::quiet_steps`]); off only in a test.
    batched: bool,
}

impl Runner<'_> {
    fn movable(&self) -> usize {
        self.sim.state_view().particles.fixed.iter().filter(|f| !**f).count()
    }

    /// [`Runner::movable`], counted again only when the number of particles changed.
    fn movable_now(&mut self) -> usize {
        let present = self.sim.state_view().particles.len();
        match self.movable_cache {
            Some((n, movable)) if n == present => movable,
            _ => {
                let movable = self.movable();
                self.movable_cache = Some((present, movable));
                movable
            }
        }
    }

    fn checkpoint(&mut self, ctl: &mut JobControl<'_>) -> Result<(), JobError> {
        // Frames before the checkpoint's position must be durable before the checkpoint is.
        if self.frame_steps().is_some() {
            ctl.sink.frames_flush()?;
        }
        let Some(store) = ctl.checkpoints else { return Ok(()) };
        let payload = Checkpoint {
            version: CHECKPOINT_VERSION,
            spec_json: self.spec_json.clone(),
            floor_width: self.floor_width,
            stage: self.stage.clone(),
            sim: self.sim.state().clone(),
            rng: self.rng.state(),
            pre: self.pre.clone(),
        };
        let bytes = postcard::to_allocvec(&payload).map_err(JobError::EncodeCheckpoint)?;
        store.save(&bytes)?;
        Ok(())
    }

    /// The rest threshold on the mean kinetic energy per particle at gravity `g`, J/m.
    fn rest_threshold(&self, g: f64) -> f64 {
        let p = &self.sim.state_view().particles;
        let (sum, n) = (0..p.len())
            .filter(|&k| !p.fixed[k])
            .fold((0.0, 0usize), |(s, n), k| (s + p.mass[k], n + 1));
        self.spec.rest.kinetic_energy_factor
            * (sum / n.max(1) as f64)
            * g
            * self.spec.shapes.mean_diameter
    }

    fn record(&mut self, name: &str, ctl: &mut JobControl<'_>) -> Result<(), JobError> {
        let snapshot = self.sim.snapshot();
        let floor_top = self.sim.state_view().floor_top;
        let angle = angle_of_repose(&snapshot.particles, floor_top, self.spec.shapes.mean_diameter);
        let state = RecordedState {
            name: name.to_string(),
            balance: balance(&snapshot),
            snapshot,
            angle,
            floor_top,
            removed: self.sim.state_view().removed,
        };
        ctl.sink.record(&state)?;
        Ok(())
    }

    fn report(&mut self, ctl: &mut JobControl<'_>, phase: Phase, target: Option<usize>) {
        let phases = self.tally.read();
        let st = self.sim.state_view();
        (ctl.progress)(&Progress {
            phase,
            target_name: target.map(|t| self.spec.relaxation.targets[t].name.clone()),
            target_index: target,
            time: st.time,
            particles: self.movable(),
            target_particles: self.spec.particles,
            steps: st.steps,
            phases,
        });
    }

    fn target_gravity(&self, t: usize) -> f64 {
        let target = &self.spec.relaxation.targets[t];
        match (target.gravity, target.factor) {
            (Some(g), _) => g,
            (None, Some(f)) => f * self.spec.gravity,
            (None, None) => self.spec.gravity,
        }
    }

    fn drive(&mut self, ctl: &mut JobControl<'_>) -> Result<(), JobError> {
        let spec = self.spec;
        let dt = spec.integrator.dt;
        let interval = attempt_interval(spec);
        let removal_level = -spec.pour.removal_depth * spec.shapes.mean_diameter;
        let hold_steps = (spec.rest.hold_time / dt).round() as u64;
        let rest_limit_steps = (spec.rest.max_time / dt).round() as u64;
        let ramp_steps = ((spec.relaxation.ramp_time / dt).round() as u64).max(1);
        let mut last_checkpoint = Instant::now();
        if self.frame_steps().is_some() {
            ctl.sink.frames_begin(self.frame_position())?;
        }
        self.checkpoint(ctl)?;
        loop {
            let step = self.sim.state_view().steps;
            // Checkpoints are taken here, before this step's hooks, so that a resumed run starts
            // the loop at exactly this point and runs each hook once.
            if ctl.abort_at_step == Some(step) {
                return Err(JobError::Aborted);
            }
            if step % CHECK_EVERY == 0 {
                if ctl.cancel.load(Ordering::Relaxed) {
                    // A last report, so the caller has this process's costs up to here.
                    if let Some((phase, target)) = self.tally.key {
                        self.report(ctl, phase, target);
                    }
                    self.checkpoint(ctl)?;
                    return Err(JobError::Cancelled { time: self.sim.state_view().time });
                }
                if last_checkpoint.elapsed() >= ctl.checkpoint_interval {
                    self.checkpoint(ctl)?;
                    last_checkpoint = Instant::now();
                }
            }
            // Between steps: the protocol's hooks, in a fixed order.
            let (phase, target) = match &mut self.stage {
                Stage::Pouring(_) | Stage::Raining(..) => {
                    if step % interval == 0 {
                        if self.pouring_complete() {
                            self.stage = Stage::Settling { since_step: step, calm_steps: 0 };
                            self.checkpoint(ctl)?;
                            last_checkpoint = Instant::now();
                            self.report(ctl, Phase::Settling, None);
                            continue;
                        }
                        let (Stage::Pouring(pour) | Stage::Raining(pour, _)) = &mut self.stage
                        else {
                            unreachable!("pouring")
                        };
                        attempt_insertion(
                            &mut self.sim,
                            &mut self.rng,
                            spec,
                            self.floor_width,
                            pour,
                        )?;
                    }
                    if step as f64 * dt > spec.pour.max_time {
                        let present = self.movable();
                        return Err(JobError::Timeout {
                            phase: "pouring".into(),
                            limit: spec.pour.max_time,
                            detail: format!(
                                ": {present} of {} particles present ({} removed below the floor)",
                                spec.particles,
                                self.sim.state_view().removed
                            ),
                        });
                    }
                    (Phase::Pouring, None)
                }
                Stage::Settling { since_step, calm_steps } => {
                    let (since, calm) = (*since_step, *calm_steps);
                    if step % CHECK_EVERY == 0 && step > since {
                        let calm = self.update_calm(calm, spec.gravity);
                        if calm >= hold_steps {
                            self.record("pre", ctl)?;
                            self.pre = Some(self.sim.state().clone());
                            if spec.relaxation.targets.is_empty() {
                                // A library job without targets ends at the pre state (study
                                // manifests require at least one target).
                                self.stage = Stage::Done;
                            } else {
                                self.start_relaxation(0, step);
                            }
                            self.checkpoint(ctl)?;
                            last_checkpoint = Instant::now();
                            continue;
                        }
                        if step - since > rest_limit_steps {
                            return Err(JobError::Timeout {
                                phase: "settling to the pre state".into(),
                                limit: spec.rest.max_time,
                                detail: self.restlessness(spec.gravity),
                            });
                        }
                        self.stage = Stage::Settling { since_step: since, calm_steps: calm };
                    }
                    (Phase::Settling, None)
                }
                Stage::Relaxing { target, since_step, calm_steps } => {
                    let (t, since, calm) = (*target, *since_step, *calm_steps);
                    let g0 = spec.gravity;
                    let g1 = self.target_gravity(t);
                    let elapsed = step - since;
                    if elapsed <= ramp_steps {
                        self.sim.set_gravity(ramp_gravity(g0, g1, elapsed, ramp_steps));
                        (Phase::Ramping, Some(t))
                    } else {
                        if step % CHECK_EVERY == 0 {
                            let calm = self.update_calm(calm, g1);
                            if calm >= hold_steps {
                                let name = spec.relaxation.targets[t].name.clone();
                                self.record(&name, ctl)?;
                                if t + 1 < spec.relaxation.targets.len() {
                                    let pre = self.pre.clone().expect("pre state recorded");
                                    let pre_step = pre.steps;
                                    let done = std::mem::replace(
                                        &mut self.sim,
                                        job_simulation(pre, &self.params, ctl.threads),
                                    );
                                    let told = self.retired.warnings.len();
                                    self.retired.absorb(&done, pre_step);
                                    for w in &self.retired.warnings[told..] {
                                        (ctl.warn)(w);
                                    }
                                    self.start_relaxation(t + 1, pre_step);
                                } else {
                                    self.stage = Stage::Done;
                                }
                                self.checkpoint(ctl)?;
                                last_checkpoint = Instant::now();
                                continue;
                            }
                            if elapsed - ramp_steps > rest_limit_steps {
                                return Err(JobError::Timeout {
                                    phase: format!(
                                        "relaxing to '{}'",
                                        spec.relaxation.targets[t].name
                                    ),
                                    limit: spec.rest.max_time,
                                    detail: self.restlessness(g1),
                                });
                            }
                            self.stage =
                                Stage::Relaxing { target: t, since_step: since, calm_steps: calm };
                        }
                        (Phase::Relaxing, Some(t))
                    }
                }
                Stage::Done => {
                    self.report(ctl, Phase::Done, None);
                    if self.frame_steps().is_some() {
                        ctl.sink.frames_finish()?;
                    }
                    if let Some(store) = ctl.checkpoints {
                        store.clear()?;
                    }
                    return Ok(());
                }
            };
            if let Some(every) = self.frame_steps() {
                let position = self.frame_position();
                let since = match self.stage {
                    Stage::Relaxing { since_step, .. } => since_step,
                    _ => 0,
                };
                if (step - since) % every == 0 {
                    let st = self.sim.state_view();
                    let state = target.map_or("pre", |t| spec.relaxation.targets[t].name.as_str());
                    // Frames list particles in id order (the recorder writes each particle's
                    // corners once, when its id first appears).
                    let particles = self.sim.particles_in_id_order();
                    ctl.sink.frame(&Frame {
                        position,
                        state,
                        phase,
                        time: st.time,
                        gravity: st.gravity,
                        particles: &particles,
                        gear_dt: st.gear_dt,
                    })?;
                }
            }
            if step % REPORT_EVERY == 0 {
                self.report(ctl, phase, target);
            }
            if step % REMOVE_EVERY == 0 {
                if let Stage::Raining(_, watch) = &mut self.stage {
                    let p = &self.sim.state_view().particles;
                    for k in
                        (0..p.len()).filter(|&k| !p.fixed[k] && p.gear[0][k][1] < removal_level)
                    {
                        watch.spilled(p.gear[0][k][0]);
                    }
                }
                self.sim.remove_below(removal_level);
            }
            // This step, then the following steps at which no hook above would act (only the
            // ramp's gravity changes), in one hand-over to the simulation's threads.
            let quiet = self.quiet_steps(step, ctl.abort_at_step, interval, ramp_steps);
            let ramp = match self.stage {
                Stage::Relaxing { target, since_step, .. } if step - since_step <= ramp_steps => {
                    Some((spec.gravity, self.target_gravity(target), since_step))
                }
                _ => None,
            };
            let movable = self.movable_now();
            let targets = &spec.relaxation.targets;
            let tally = &mut self.tally;
            // Nothing reads the state between these steps, so the simulation may predict each
            // one in the corrector's pass of the one before (`Simulation::steps`).
            self.sim.steps(quiet, |i| {
                let k = step + i;
                tally.step(phase, target, movable, || {
                    target.map(|t| targets[t].name.clone()).unwrap_or_default()
                });
                let (g0, g1, since) = ramp.filter(|_| k > step)?;
                Some(ramp_gravity(g0, g1, k - since, ramp_steps))
            })?;
        }
    }

    /// How many steps from `step` on (at least 1) may run before the next step at which a hook
    /// of [`Runner::drive`] may act: the next check (every [`CHECK_EVERY`] steps, which the
    /// removals and reports fall on too), insertion attempt or pouring time limit, frame, end
    /// of a gravity ramp, or the step a test aborts at.
    fn quiet_steps(&self, step: u64, abort_at: Option<u64>, interval: u64, ramp_steps: u64) -> u64 {
        const { assert!(REMOVE_EVERY % CHECK_EVERY == 0 && REPORT_EVERY % CHECK_EVERY == 0) };
        if !self.batched {
            return 1;
        }
        let until_multiple = |of: u64, from: u64| of - (step - from) % of;
        let mut next = until_multiple(CHECK_EVERY, 0);
        if let Some(a) = abort_at.filter(|&a| a > step) {
            next = next.min(a - step);
        }
        let since = match self.stage {
            Stage::Pouring(_) | Stage::Raining(..) => {
                next = next.min(until_multiple(interval, 0));
                let limit = first_step_after(self.spec.pour.max_time, self.spec.integrator.dt);
                if limit > step {
                    next = next.min(limit - step);
                }
                0
            }
            Stage::Relaxing { since_step, .. } => {
                let ramp_end = since_step + ramp_steps + 1;
                if ramp_end > step {
                    next = next.min(ramp_end - step);
                }
                since_step
            }
            Stage::Settling { .. } | Stage::Done => 0,
        };
        if let Some(every) = self.frame_steps() {
            next = next.min(until_multiple(every, since));
        }
        next
    }

    /// Whether pouring is over (checked before each insertion attempt): the target count is
    /// present, or the raining heap is complete at the end of a window (see [`HeapWatch`]).
    fn pouring_complete(&mut self) -> bool {
        let present = self.movable() as u64;
        let d = self.spec.shapes.mean_diameter;
        let window = HeapWatch::window_attempts(self.floor_width, d);
        match &self.stage {
            Stage::Pouring(_) => present >= self.spec.particles as u64,
            Stage::Raining(pour, watch) => {
                let attempts = pour.inserted + pour.waits;
                if attempts < watch.window_start + window {
                    return false;
                }
                let inserted = pour.inserted;
                let apex = self.apex_height();
                let Stage::Raining(_, watch) = &mut self.stage else { unreachable!("raining") };
                watch.close_window(attempts, inserted, present, apex, d)
            }
            _ => false,
        }
    }

    /// Height above the floor top of the highest vertex of a movable particle that touches
    /// another particle (falling particles do not count), m; 0 without one.
    fn apex_height(&mut self) -> f64 {
        let floor_top = self.sim.state_view().floor_top;
        let snapshot = self.sim.snapshot();
        let c = &snapshot.contacts;
        let touching: std::collections::BTreeSet<u32> = c.i.iter().chain(&c.j).copied().collect();
        let p = &snapshot.particles;
        (0..p.len())
            .filter(|&k| !p.fixed[k] && touching.contains(&p.id[k]))
            .flat_map(|k| p.vertices(k))
            .map(|v| v.y - floor_top)
            .fold(0.0, f64::max)
    }

    /// Steps between history frames, if the job records them.
    fn frame_steps(&self) -> Option<u64> {
        let every = self.spec.output.frames_every?;
        Some(((every / self.spec.integrator.dt).round() as u64).max(1))
    }

    /// Where the job is, as a frame position (see [`super::frames`]).
    fn frame_position(&self) -> FramePosition {
        let step = self.sim.state_view().steps;
        match self.stage {
            Stage::Pouring(_) | Stage::Raining(..) | Stage::Settling { .. } => {
                FramePosition { segment: 0, step }
            }
            Stage::Relaxing { target, .. } => FramePosition { segment: target as u32 + 1, step },
            Stage::Done => FramePosition::END,
        }
    }

    /// Updates the count of consecutive calm steps (checked every [`CHECK_EVERY`] steps).
    /// With `rest.balance_tolerance` set, a step is calm only when the pile is also in static
    /// balance: the 95th percentile of |net force|/weight below the tolerance (checked only
    /// once the kinetic energy is below its threshold).
    fn update_calm(&mut self, calm: u64, g: f64) -> u64 {
        if self.mean_kinetic_energy() >= self.rest_threshold(g) {
            return 0;
        }
        match self.spec.rest.balance_tolerance {
            Some(tol)
                if balance(&self.sim.snapshot()).p95.partial_cmp(&tol)
                    != Some(std::cmp::Ordering::Less) =>
            {
                0
            }
            _ => calm + CHECK_EVERY,
        }
    }

    /// Mean kinetic energy per movable particle, J/m, leaving out the
    /// `rest.ignore_most_energetic` most energetic ones.
    fn mean_kinetic_energy(&self) -> f64 {
        let skip = self.spec.rest.ignore_most_energetic as usize;
        let n = self.movable();
        if skip == 0 {
            return self.sim.kinetic_energy() / n.max(1) as f64;
        }
        let p = &self.sim.state_view().particles;
        let mut energies: Vec<f64> =
            (0..p.len()).filter(|&k| !p.fixed[k]).map(|k| self.sim.kinetic_energy_of(k)).collect();
        if energies.len() <= skip {
            return 0.0;
        }
        let keep = energies.len() - skip;
        energies.select_nth_unstable_by(keep - 1, f64::total_cmp);
        // Sorted before summing, so the sum does not depend on the selection's order.
        let kept = &mut energies[..keep];
        kept.sort_unstable_by(f64::total_cmp);
        kept.iter().sum::<f64>() / keep as f64
    }

    /// Why the pile is not at rest, for a timeout's message: the mean kinetic energy against the
    /// threshold, and where the most energetic particle is and how fast it moves.
    fn restlessness(&mut self, g: f64) -> String {
        let unbalanced = match self.spec.rest.balance_tolerance {
            Some(tol) => format!(
                "; the 95th percentile of |net force|/weight is {:.3} against the tolerance {tol} \
                 (`rest.balance_tolerance`)",
                balance(&self.sim.snapshot()).p95
            ),
            None => String::new(),
        };
        let st = self.sim.state_view();
        let p = &st.particles;
        let movable: Vec<usize> = (0..p.len()).filter(|&k| !p.fixed[k]).collect();
        let energy = |k: usize| self.sim.kinetic_energy_of(k);
        let total: f64 = movable.iter().map(|&k| energy(k)).sum();
        let Some(&k) = movable.iter().max_by(|&&a, &&b| energy(a).total_cmp(&energy(b))) else {
            return String::new();
        };
        let (q, v, inv_dt) = (p.gear[0][k], p.gear[1][k], 1.0 / st.gear_dt);
        format!(
            ": mean kinetic energy {:.2e} J/m per particle against the threshold {:.2e}; the most \
             energetic particle, id {}, at x = {:.4} m, y = {:.4} m, moves at {:.2e} m/s and \
             turns at {:.2e} rad/s, {:.0} % of the total (see `rest.ignore_most_energetic`){}",
            self.mean_kinetic_energy(),
            self.rest_threshold(g),
            p.id[k],
            q[0],
            q[1],
            crate::math::hypot(v[0], v[1]) * inv_dt,
            v[2].abs() * inv_dt,
            100.0 * energy(k) / total.max(f64::MIN_POSITIVE),
            unbalanced,
        )
    }

    fn start_relaxation(&mut self, target: usize, since_step: u64) {
        self.sim.set_gravity(self.spec.gravity);
        self.stage = Stage::Relaxing { target, since_step, calm_steps: 0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Batches of quiet steps must run exactly the steps and hooks of one step at a time:
    /// every gravity of a ramp, every frame, insertion and check at its own step.
    #[test]
    fn batched_steps_give_the_bits_of_single_steps() {
        #[derive(Default)]
        struct Seen(Vec<String>);
        impl StateSink for Seen {
            fn record(&mut self, state: &RecordedState) -> Result<(), SinkError> {
                self.0.push(format!("{} {:?}", state.name, state.snapshot));
                Ok(())
            }
            fn frame(&mut self, frame: &Frame<'_>) -> Result<(), SinkError> {
                let (p, g) = (frame.position, frame.gravity);
                self.0.push(format!("{p:?} {g:?} {:?}", frame.particles.gear));
                Ok(())
            }
        }
        let mut spec = JobSpec { particles: 40, seed: 3, ..Default::default() };
        spec.integrator.dt = 5e-6;
        spec.pour.insertion_rate = 100.0;
        spec.pour.source_width = 3.0;
        spec.relaxation.ramp_time = 0.02;
        spec.rest.kinetic_energy_factor = 1e-5;
        spec.rest.ignore_most_energetic = 2;
        // Frames every 333 steps: off the checks' and insertions' multiples.
        spec.output.frames_every = Some(333.0 * spec.integrator.dt);
        let run = |threads: usize, batched: bool| {
            let cancel = AtomicBool::new(false);
            let mut sink = Seen::default();
            let ctl = JobControl {
                threads,
                checkpoints: None,
                checkpoint_interval: Duration::from_secs(3600),
                cancel: &cancel,
                progress: &mut |_: &Progress| {},
                warn: &mut |_: &str| {},
                sink: &mut sink,
                abort_at_step: None,
            };
            run_job_stepping(&spec, ctl, batched).expect("the job runs");
            sink.0
        };
        let single = run(1, false);
        assert!(single.iter().filter(|s| s.starts_with("FramePosition")).count() > 10);
        assert!(single.iter().any(|s| s.starts_with("post ")));
        let batched = run(2, true);
        assert_eq!(single.len(), batched.len(), "as many frames and states");
        for (a, b) in single.iter().zip(&batched) {
            assert!(a == b, "differs: {}", &a[..a.len().min(80)]);
        }
    }

    #[test]
    fn the_pouring_limit_step_is_the_first_whose_time_exceeds_the_limit() {
        for (limit, dt) in [(0.1, 1e-3), (0.3, 1e-4), (1.0, 5e-6), (0.0, 1e-3), (2.5e-5, 5e-6)] {
            let brute = (0..).find(|&k| k as f64 * dt > limit).expect("some step");
            assert_eq!(first_step_after(limit, dt), brute, "limit {limit} s, dt {dt} s");
        }
    }

    #[test]
    fn a_ramp_reaches_its_end_gravity() {
        assert_eq!(ramp_gravity(9.81, 8.829, 0, 100), 9.81);
        assert_eq!(ramp_gravity(9.81, 8.829, 100, 100), 8.829);
        assert!((ramp_gravity(9.81, 8.829, 50, 100) - 9.3195).abs() < 1e-12);
    }
}
