//! The simulation engine: one time step of the polygon DEM, and the per-step scratch it needs.
//!
//! Stage order of a step (written down once, here):
//! 0. **sort** — at step counts that are multiples of the row-sort interval (jobs:
//!    [`ROW_SORT_EVERY`]), the rows are put in spatial order, so that touching particles sit
//!    close in memory (see [`Simulation::set_row_sort`]);
//! 1. **predict** — Gear predictor for every movable particle (x, y, φ and their derivatives);
//! 2. **world vertices** — body-frame polygons placed at the predicted positions;
//! 3. **broad phase** — rebuild the Verlet list only if a particle moved more than half the
//!    skin (or particles were added/removed); also where non-finite or escaped particles are
//!    caught;
//! 4. **narrow phase + contact law** — overlap polygon and forces for every candidate pair, in
//!    parallel, each pair writing only its own slots (history and result);
//! 5. **correct** — per particle, forces and torques gathered from its pairs in pair order
//!    (fixed order ⇒ the same bits for any thread count; on one thread the narrow phase has
//!    already summed them per row, in that same order), plus gravity, then the Gear
//!    corrector with those accelerations at the predicted state.
//!
//! Every per-particle and per-pair loop is cut into one run of rows (or pairs) per thread, each
//! writing only its own slots ([`runs`]); with one thread there is a single run on the calling
//! thread.
//!
//! Protocols (pouring, gravity ramps, rest detection) act between steps through
//! [`Simulation`]'s methods; they are not special cases in here.

pub mod broad_phase;
pub mod contact_law;
pub mod floor;
pub mod gear;
pub mod isa;
pub mod runs;
pub mod team;

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

pub use isa::Isa;
use isa::Kernel;

use crate::geometry::{self, Overlap, SupportHint};
use crate::math::{perp, vec2, Vec2};
use crate::model::params::{IntegratorParams, Material};
use crate::model::particles::{pair_key, ContactMemory, Coords, Particles, GEAR_ORDER};
use crate::model::snapshot::{ContactTable, ParticleTable, StateSnapshot};
use crate::model::state::SimState;
use broad_phase::NeighbourList;
use contact_law::{ContactBodies, ContactForce, ContactLaw};
use runs::{for_each_run, split_at_cuts, RunSplit};
use team::Team;

/// Everything the engine needs besides the state.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EngineParams {
    pub material: Material,
    pub integrator: IntegratorParams,
    /// Artificial viscous drag rate in 1/s (force −rate·m·v, torque −rate·I·ω). Zero for all
    /// physics; only used to settle benchmark packings quickly.
    pub drag_rate: f64,
}

/// A failure that ends a job: the simulation can no longer be trusted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EngineError {
    #[error(
        "particle {inner} lies completely inside particle {outer} at t = {time} s: the time step \
         is too large or the overlap too deep"
    )]
    Contained { inner: u32, outer: u32, time: f64 },
    #[error("particle {id} has a non-finite position at t = {time} s (the integration diverged)")]
    NonFinite { id: u32, time: f64 },
    #[error(
        "particle {id} escaped upwards (y = {y} m above the ceiling {ceiling} m) at t = {time} s"
    )]
    Escaped { id: u32, y: f64, ceiling: f64, time: f64 },
    #[error(
        "time step dt = {dt:e} s is too large for the smallest particle (mass {mass:e} kg): \
         the limit is T_min/10 = {limit:e} s with T_min = 2π·sqrt(m/(2Y)); use dt ≤ {warn:e} s (T_min/20)"
    )]
    UnstableTimeStep { dt: f64, limit: f64, warn: f64, mass: f64 },
}

/// Wall time spent in each stage of the step (not part of the physics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// The predictor's own passes: inside [`Simulation::steps`] every step but the first of a
    /// call is predicted in the corrector's pass of the step before, and counted in `correct`.
    pub predict: Duration,
    pub broad_phase: Duration,
    pub narrow_phase: Duration,
    /// Force gathering and the Gear corrector (one pass over the particles; inside
    /// [`Simulation::steps`] also the next step's predictor).
    pub correct: Duration,
}

impl StageTimes {
    /// Sum over stages.
    pub fn total(&self) -> Duration {
        self.predict + self.broad_phase + self.narrow_phase + self.correct
    }
}

/// Time inside the parallel runs of one stage, summed over steps (not part of the physics):
/// with [`StageTimes`], where two threads lose time (waiting for the slower run, or handing
/// the runs out).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RunTimes {
    /// Seconds of every run, summed over the runs.
    pub busy: f64,
    /// Seconds of the slowest run of each step.
    pub slowest: f64,
}

impl RunTimes {
    fn add(&mut self, seconds: &[f64]) {
        self.busy += seconds.iter().sum::<f64>();
        self.slowest += seconds.iter().cloned().fold(0.0, f64::max);
    }
}

/// [`RunTimes`] of the three parallel stages (zero on one thread: a single run is not timed).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ParallelTimes {
    pub predict: RunTimes,
    pub narrow_phase: RunTimes,
    pub correct: RunTimes,
}

/// What the narrow phase applied to one end of a pair this step: force (N/m) and torque about
/// the particle's centre (N·m/m) on i (end 2·pair) or on j (end 2·pair + 1); zero unless the
/// pair touches, so the corrector's gather adds every end without a test (adding +0.0 to a sum
/// that starts at +0.0 never changes its bits).
type EndLoad = Coords;

/// The rest of a touching pair's outcome, only read by snapshots (contact table).
#[derive(Debug, Clone, Copy, Default)]
struct PairRecord {
    point: Vec2,
    normal: Vec2,
    area: f64,
    char_length: f64,
    fn_total: f64,
    fn_elastic: f64,
    ft: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
enum PairStatus {
    #[default]
    Apart,
    Touching,
    /// j inside i (`Contained`), or i inside j: the job has failed.
    Contained,
}

/// Per-pair slot, parallel to the neighbour list: the history (a scratch view of
/// `SimState::contacts`), the pair's normal damping coefficient (a constant of the pair) and the
/// warm start of its support searches (speed only, never part of the state).
#[derive(Debug, Clone, Copy, Default)]
struct PairMemory {
    area: f64,
    spring: f64,
    damping: f64,
    hint: SupportHint,
}

/// Buffers the step reuses; all can be rebuilt from the state at will.
#[derive(Debug, Default)]
struct Scratch {
    list: NeighbourList,
    /// Per-pair history while the list is valid; `SimState::contacts` is written from it
    /// before the list changes and whenever the state is read.
    memory: Vec<PairMemory>,
    /// Per-pair outcome of the last narrow phase, parallel to the neighbour list.
    status: Vec<PairStatus>,
    /// How many of `status` are `Touching` (counted by the narrow phase as it goes).
    touching: usize,
    /// Per-end loads of the last narrow phase (2 per pair, see [`EndLoad`]) on two or more
    /// threads, written only for the ends on `shared_rows`; empty on one thread.
    end_load: Vec<EndLoad>,
    /// Each row's force and torque of the last narrow phase, summed in pair order as the
    /// pairs are evaluated (the order in which the corrector's gather over `ends` sums them,
    /// so the same bits): all rows on one thread; on more, all rows but `shared_rows`.
    row_load: Vec<Coords>,
    /// Rows whose pairs fell in more than one run of the last narrow phase (row ranges, in
    /// increasing order; two or more threads): their loads are gathered from `end_load`.
    shared_rows: Vec<std::ops::Range<usize>>,
    /// `reach[p]`: one past the highest row of pairs `0..p` (0 for p = 0), rebuilt with the
    /// list on two or more threads: no row from `reach[p]` on occurs before pair p.
    reach: Vec<u32>,
    /// Where the predictor and the corrector cut their rows (T + 1 cuts from 0 to the row
    /// count): the middle of each band of `shared_rows` of the last narrow phase. So each
    /// thread moves the rows whose pairs it evaluates, and their cache lines stay in its
    /// core; any cuts give the same bits. Empty before the first narrow phase on two threads.
    row_cuts: Vec<usize>,
    record: Vec<PairRecord>,
    /// Pair ends per particle row (CSR, rebuilt with the list; two or more threads, empty on
    /// one): row k's entries are `ends[ends_start[k]..ends_start[k + 1]]`, each
    /// `2·pair + side` (side 1: k is j), in increasing pair order.
    ends_start: Vec<u32>,
    ends: Vec<u32>,
    /// World-frame vertices, `world_stride` slots per row (row k's corners first, from
    /// `world[k·stride]`; the slots past them are filled but never read): one loop of fixed
    /// length per row places them, with no branch on the corner count.
    world: Vec<Vec2>,
    /// Slots per row of `world` and `padded_local`: the most corners of any polygon.
    world_stride: usize,
    /// The body-frame vertices laid out as `world` (zeros past each row's corners), from
    /// `padded_local[padded_shift]` on; valid while `padded_valid` (rows unchanged since it
    /// was built) and `world` has not moved since (`padded_for`, its address then).
    padded_local: Vec<[f64; 2]>,
    padded_shift: usize,
    padded_for: usize,
    padded_valid: bool,
    /// Velocities (vx, vy, ω) at the predicted state.
    velocity: Vec<Coords>,
    /// The old list's pairs and narrow-phase hints during a rebuild.
    kept_hints: Vec<((u32, u32), SupportHint)>,
}

/// A running simulation: the state, the parameters and the scratch of the step.
pub struct Simulation {
    state: SimState,
    params: EngineParams,
    law: ContactLaw,
    scratch: Scratch,
    /// Worker threads of the force loop; `None` runs everything on the calling thread.
    team: Option<std::sync::Arc<Team>>,
    /// Where the narrow phase's runs of pairs are cut, moved after every step towards equal
    /// time per thread (speed only, see [`runs`]); the predictor and the corrector follow it
    /// (`Scratch::row_cuts`).
    pair_split: RunSplit,
    /// True while `scratch.memory` is authoritative (not yet written to `state.contacts`).
    memory_live: bool,
    /// Inside [`Simulation::steps`] only: the Gear rows already hold the next step's
    /// prediction (made by the last corrector in the same pass), and whether it makes the
    /// neighbour list stale.
    predicted: Option<bool>,
    /// Touching pairs summed over the steps so far (see [`Simulation::touching_pair_steps`]).
    touching_pair_steps: u64,
    /// Steps between spatial sorts of the rows (see [`Simulation::set_row_sort`]); `None`
    /// keeps the rows in id order.
    row_sort_every: Option<u64>,
    /// False when the rows are not in id order (after a spatial sort, or a state saved so).
    rows_in_id_order: bool,
    /// The compiled copy the hot loops run (the best this processor has; same bits).
    isa: Isa,
    /// Wall time per stage so far.
    pub times: StageTimes,
    /// Time inside the parallel runs so far (two or more threads).
    pub parallel: ParallelTimes,
    /// Warnings raised so far (e.g. a time step close to the stability limit).
    pub warnings: Vec<String>,
}

/// The six Gear arrays cut at `cuts` (row indices, see [`RunSplit::cuts`]): (first row, the
/// six row slices) per run.
fn gear_runs<'a>(
    gear: &'a mut [Vec<Coords>; GEAR_ORDER],
    cuts: &[usize],
) -> Vec<(usize, [&'a mut [Coords]; GEAR_ORDER])> {
    let mut rows = gear.each_mut().map(|r| split_at_cuts(r, cuts, 1).into_iter());
    cuts.windows(2)
        .map(|w| (w[0], rows.each_mut().map(|r| r.next().expect("one slice per run"))))
        .collect()
}

/// The Gear arrays, the world vertices (`stride` slots per row) and the velocities cut at
/// `cuts`: (first row, six Gear slices, world slots, velocities) per run of the predictor.
/// Each row writes only its own slots, so any cuts give the same bits.
#[allow(clippy::type_complexity)]
fn predict_runs<'a>(
    gear: &'a mut [Vec<Coords>; GEAR_ORDER],
    world: &'a mut [Vec2],
    velocity: &'a mut [Coords],
    cuts: &[usize],
    stride: usize,
) -> Vec<(usize, [&'a mut [Coords]; GEAR_ORDER], &'a mut [Vec2], &'a mut [Coords])> {
    gear_runs(gear, cuts)
        .into_iter()
        .zip(split_at_cuts(world, cuts, stride))
        .zip(split_at_cuts(velocity, cuts, 1))
        .map(|(((k0, rows), w), v)| (k0, rows, w, v))
        .collect()
}

/// Rows per block of the Gear loops: a block's six derivative arrays (and its accelerations)
/// stay in the first-level cache between the Gear pass and the per-particle pass.
const GEAR_BLOCK: usize = 64;

/// Rows `b0..b1` of each of the six Gear slices as plain numbers (x, y, φ per row), for
/// [`gear::predict_flat`] and [`gear::correct_flat`] (written out: `each_mut().map` is not
/// always inlined).
#[inline(always)]
fn flat_rows<'a>(
    rows: &'a mut [&mut [Coords]; GEAR_ORDER],
    b0: usize,
    b1: usize,
) -> [&'a mut [f64]; GEAR_ORDER] {
    let [r0, r1, r2, r3, r4, r5] = rows;
    [
        r0[b0..b1].as_flattened_mut(),
        r1[b0..b1].as_flattened_mut(),
        r2[b0..b1].as_flattened_mut(),
        r3[b0..b1].as_flattened_mut(),
        r4[b0..b1].as_flattened_mut(),
        r5[b0..b1].as_flattened_mut(),
    ]
}

/// Body-frame `corners` turned by the angle with `sin` and `cos` and moved to the centre
/// (q[0], q[1]), into `world`.
#[inline(always)]
fn place_corners(world: &mut [Vec2], corners: &[[f64; 2]], q: Coords, sin: f64, cos: f64) {
    for (w, l) in world.iter_mut().zip(corners) {
        *w = vec2(q[0] + cos * l[0] - sin * l[1], q[1] + sin * l[0] + cos * l[1]);
    }
}

/// The most corners of any row (rows' vertices at `offsets`).
fn most_corners(offsets: &[u32]) -> usize {
    offsets.windows(2).map(|w| (w[1] - w[0]) as usize).max().unwrap_or(0)
}

/// Bytes in a page as the processor's load–store disambiguation sees it.
const PAGE: usize = 4096;

/// Lays the body-frame vertices (rows at `offsets`) out `stride` slots per row, zeros past
/// each row's corners, into `padded` from the returned slot on. That first slot lies half a
/// page (modulo 4 KiB) away from `world_at`, where the world vertices start: the predictor
/// reads one array and writes the other at the same offsets, and with the two at the same
/// address modulo 4 KiB the processor takes the loads for dependent on the stores before them
/// (4K aliasing). That happened with the two large arrays at page offsets alike, and cost 4 %
/// of a step on two threads at N = 6500 (and 3.5 % at 1000) on 2026-12-18.
fn pad_vertices(
    offsets: &[u32],
    local: &[[f64; 2]],
    stride: usize,
    world_at: usize,
    padded: &mut Vec<[f64; 2]>,
) -> usize {
    let slot = std::mem::size_of::<[f64; 2]>();
    padded.clear();
    padded.resize(stride * offsets.len().saturating_sub(1) + PAGE / slot, [0.0; 2]);
    let base = padded.as_ptr() as usize;
    let shift = (world_at + PAGE / 2).wrapping_sub(base) % PAGE / slot;
    for (k, w) in offsets.windows(2).enumerate() {
        let corners = &local[w[0] as usize..w[1] as usize];
        let at = shift + k * stride;
        padded[at..at + corners.len()].copy_from_slice(corners);
    }
    shift
}

/// Pair ends per row of `rows` rows, by counting sort (see `Scratch::ends`): filling in pair
/// order keeps each row's ends in increasing pair order.
fn build_ends(pairs: &[(u32, u32)], rows: usize, ends_start: &mut Vec<u32>, ends: &mut Vec<u32>) {
    ends_start.clear();
    ends_start.resize(rows + 1, 0);
    for &(i, j) in pairs {
        ends_start[i as usize + 1] += 1;
        ends_start[j as usize + 1] += 1;
    }
    for k in 0..rows {
        ends_start[k + 1] += ends_start[k];
    }
    ends.clear();
    ends.resize(2 * pairs.len(), 0);
    let mut next: Vec<u32> = ends_start[..rows].to_vec();
    for (pair, &(i, j)) in pairs.iter().enumerate() {
        for (row, side) in [(i, 0), (j, 1)] {
            let slot = &mut next[row as usize];
            ends[*slot as usize] = 2 * pair as u32 + side;
            *slot += 1;
        }
    }
}

/// Force and torque on row `k` (N/m, N·m/m): its touching pairs summed in pair order, the
/// same order (and so the same bits) as a serial loop over the pairs.
#[inline]
fn load_on(k: usize, ends_start: &[u32], ends: &[u32], end_load: &[EndLoad]) -> Coords {
    let mut load = [0.0; 3];
    for &end in &ends[ends_start[k] as usize..ends_start[k + 1] as usize] {
        let l = end_load[end as usize];
        load[0] += l[0];
        load[1] += l[1];
        load[2] += l[2];
    }
    load
}

/// Rows each run of the narrow phase sums on its own (one range per run, increasing and
/// disjoint): those that no pair of another run reaches. Run t's pairs are `cuts[t]..cuts[t +
/// 1]` of `pairs` (sorted, i < j), `reach` as `Scratch::reach`. Pairs of later runs start at
/// their first pair's row i, and no row from `reach[cuts[t]]` on occurs in earlier runs.
fn owned_rows(
    pairs: &[(u32, u32)],
    reach: &[u32],
    cuts: &[usize],
    rows: usize,
) -> Vec<std::ops::Range<usize>> {
    let mut owned = Vec::with_capacity(cuts.len().saturating_sub(1));
    let mut below = 0;
    for w in cuts.windows(2) {
        let end = pairs.get(w[1]).map_or(rows, |&(i, _)| i as usize).max(below);
        let start = (reach.get(w[0]).copied().unwrap_or(0) as usize).clamp(below, end);
        owned.push(start..end);
        below = end;
    }
    owned
}

/// Share of an even run's candidate pairs, around each cut between two runs of the narrow
/// phase, that either run may take, a chunk at a time: what evens out a thread that its host
/// slowed down within a step (the cuts themselves follow the time over many steps). On two
/// threads 10 % of the pairs; their rows are shared (gathered by the corrector), which costs
/// 0.2 % more instructions per step than 3 % did, and a host that slows one virtual CPU for
/// 10–40 µs at a time needs the width (paired on such a host, 1.03–1.05 against 3 %; on a
/// calm host the same as 3 %).
const CONTESTED_SHARE: f64 = 0.2;

/// Pairs per claim in a contested part: about 2 µs of work.
const CHUNK: usize = 32;

/// `cuts` (T + 1, from 0 to `len`) with a contested part around each inner cut: 2·T cuts,
/// own part of run 0, contested part, own part of run 1, …, own part of run T − 1.
fn contested_cuts(cuts: &[usize], len: usize) -> Vec<usize> {
    let runs = (cuts.len() - 1).max(1) as f64;
    let half = ((len as f64 / runs * CONTESTED_SHARE) / 2.0).round() as usize;
    let mut ext = vec![0];
    for &c in &cuts[1..cuts.len() - 1] {
        let below = *ext.last().expect("starts at 0");
        let start = c.saturating_sub(half).clamp(below, len);
        ext.push(start);
        ext.push((c + half).clamp(start, len));
    }
    ext.push(len);
    ext
}

/// One part of the narrow phase's pairs with the slots it writes.
struct PairSlices<'a> {
    /// Index of the first pair in the whole list.
    start: usize,
    pairs: &'a [(u32, u32)],
    memory: &'a mut [PairMemory],
    status: &'a mut [PairStatus],
    /// Two per pair.
    ends: &'a mut [EndLoad],
    record: &'a mut [PairRecord],
}

impl<'a> PairSlices<'a> {
    /// The parts between consecutive `cuts`.
    fn split(
        pairs: &'a [(u32, u32)],
        memory: &'a mut [PairMemory],
        status: &'a mut [PairStatus],
        ends: &'a mut [EndLoad],
        record: &'a mut [PairRecord],
        cuts: &[usize],
    ) -> Vec<Self> {
        let memory = split_at_cuts(memory, cuts, 1);
        let status = split_at_cuts(status, cuts, 1);
        let ends = split_at_cuts(ends, cuts, 2);
        let record = split_at_cuts(record, cuts, 1);
        cuts.windows(2)
            .zip(memory.into_iter().zip(status).zip(ends.into_iter().zip(record)))
            .map(|(w, ((memory, status), (ends, record)))| Self {
                start: w[0],
                pairs: &pairs[w[0]..w[1]],
                memory,
                status,
                ends,
                record,
            })
            .collect()
    }
}

/// The pairs between two runs, in chunks that the run before claims from the front and the
/// run after from the back, until the claims meet.
struct Contested<'a> {
    start: usize,
    len: usize,
    chunk: usize,
    chunks: Vec<Mutex<Option<PairSlices<'a>>>>,
    /// Chunks claimed from the front (low 32 bits) and from the back (high 32 bits).
    claimed: AtomicU64,
}

impl<'a> Contested<'a> {
    fn new(part: PairSlices<'a>, chunk: usize) -> Self {
        let (start, len) = (part.start, part.pairs.len());
        // An empty part gives the single cut [0]: no chunks.
        let cuts: Vec<usize> = (0..len).step_by(chunk).chain([len]).collect();
        let PairSlices { pairs, memory, status, ends, record, .. } = part;
        let mut parts = PairSlices::split(pairs, memory, status, ends, record, &cuts);
        for p in &mut parts {
            p.start += start;
        }
        let chunks = parts.into_iter().map(|p| Mutex::new(Some(p))).collect();
        Self { start, len, chunk, chunks, claimed: AtomicU64::new(0) }
    }

    /// Claims the next chunk from the front (`step` 1) or from the back (`step` 2³²), if any is
    /// left.
    fn claim(&self, step: u64) -> Option<PairSlices<'a>> {
        let mut now = self.claimed.load(Ordering::Relaxed);
        loop {
            let (front, back) = ((now & 0xFFFF_FFFF) as usize, (now >> 32) as usize);
            if front + back >= self.chunks.len() {
                return None;
            }
            match self.claimed.compare_exchange_weak(
                now,
                now + step,
                Ordering::AcqRel,
                Ordering::Relaxed,
            ) {
                Ok(_) => {
                    let k = if step == 1 { front } else { self.chunks.len() - 1 - back };
                    return self.chunks[k].lock().expect("not poisoned").take();
                }
                Err(seen) => now = seen,
            }
        }
    }

    /// The next chunk from the front, for the run before.
    fn claim_front(&self) -> Option<PairSlices<'a>> {
        self.claim(1)
    }

    /// The next chunk from the back, for the run after.
    fn claim_back(&self) -> Option<PairSlices<'a>> {
        self.claim(1 << 32)
    }

    /// Pair index (in the whole list) where the front's claims ended.
    fn met(&self) -> usize {
        let front = (self.claimed.load(Ordering::Relaxed) & 0xFFFF_FFFF) as usize;
        self.start + (front * self.chunk).min(self.len)
    }
}

/// Disjoint increasing `ranges` of `items` as mutable slices, with their first index.
fn split_at_ranges<'a, T>(
    mut items: &'a mut [T],
    ranges: &[std::ops::Range<usize>],
) -> Vec<(usize, &'a mut [T])> {
    let mut at = 0;
    let mut out = Vec::with_capacity(ranges.len());
    for r in ranges {
        let rest = std::mem::take(&mut items).split_at_mut(r.start - at).1;
        let (run, rest) = rest.split_at_mut(r.end - r.start);
        out.push((r.start, run));
        (items, at) = (rest, r.end);
    }
    out
}

impl Simulation {
    /// A simulation of `state` with `threads` worker threads for the force loop (1 = serial).
    pub fn new(mut state: SimState, params: EngineParams, threads: usize) -> Self {
        let rows_in_id_order = state.particles.in_id_order();
        let dt = params.integrator.dt;
        if state.gear_dt == 0.0 {
            state.gear_dt = dt;
        }
        let team = (threads > 1).then(|| std::sync::Arc::new(Team::new(threads)));
        Self {
            law: ContactLaw::new(&params.material, dt),
            state,
            params,
            scratch: Scratch::default(),
            team,
            pair_split: RunSplit::even(threads.max(1)),
            memory_live: false,
            predicted: None,
            touching_pair_steps: 0,
            row_sort_every: None,
            rows_in_id_order,
            isa: Isa::detect(),
            times: StageTimes::default(),
            parallel: ParallelTimes::default(),
            warnings: Vec::new(),
        }
    }

    /// The instruction set the hot loops run with ([`Isa::detect`] unless set).
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Runs the hot loops with `isa` (e.g. [`Isa::BASELINE`], to compare; the same bits).
    pub fn set_isa(&mut self, isa: Isa) {
        self.isa = isa;
    }

    /// The parameters.
    pub fn params(&self) -> &EngineParams {
        &self.params
    }

    /// The complete state, with the contact history brought up to date.
    pub fn state(&mut self) -> &SimState {
        self.sync_memory();
        &self.state
    }

    /// Consumes the simulation and returns its complete state.
    pub fn into_state(mut self) -> SimState {
        self.sync_memory();
        self.state
    }

    /// Read-only access to state fields that the step keeps current (everything but
    /// `contacts`, which [`Simulation::state`] syncs).
    pub fn state_view(&self) -> &SimState {
        &self.state
    }

    /// Sets the magnitude of gravity (m/s², acting along −y) for the following steps.
    pub fn set_gravity(&mut self, g: f64) {
        self.state.gravity = g;
    }

    /// Number of neighbour-list rebuilds so far (in this process).
    pub fn neighbour_rebuilds(&self) -> u64 {
        self.scratch.list.rebuilds
    }

    /// Number of touching pairs found by the last step.
    pub fn touching_pairs(&self) -> usize {
        self.scratch.touching
    }

    /// Number of candidate pairs in the current neighbour list.
    pub fn candidate_pairs(&self) -> usize {
        self.scratch.list.pairs.len()
    }

    /// Changes the time step (rescaling the Gear derivatives).
    pub fn set_dt(&mut self, dt: f64) {
        gear::rescale(&mut self.state.particles.gear, self.state.gear_dt, dt);
        self.state.gear_dt = dt;
        self.params.integrator.dt = dt;
        self.law = ContactLaw::new(&self.params.material, dt);
    }

    /// Puts the rows in spatial order every `every` steps (at steps that are multiples of it,
    /// so a resumed run sorts where the uninterrupted one did), or never (`None`, the default).
    /// Touching particles then sit close in memory, which a poured pile's insertion order does
    /// not give (`study bench --shuffle`). Results stay deterministic and independent of the
    /// thread count, but differ in round-off from those in id order (the pair loads are summed
    /// in another order). Snapshots and the contact history are in id order either way.
    pub fn set_row_sort(&mut self, every: Option<u64>) {
        self.row_sort_every = every.filter(|&k| k > 0);
    }

    /// Sorts the rows by the Z-order (Morton) index of the broad phase's cell that holds each
    /// centre, then by id; the history and the neighbour list are detached first.
    fn sort_rows(&mut self) {
        let p = &self.state.particles;
        let n = p.len();
        if n < 2 {
            return;
        }
        let r_max = p.radius.iter().cloned().fold(0.0, f64::max);
        let cell = 2.0 * r_max + self.params.integrator.verlet_skin;
        let (xmin, ymin) =
            p.gear[0].iter().fold((f64::MAX, f64::MAX), |(x, y), q| (x.min(q[0]), y.min(q[1])));
        // Cell coordinates saturate at 0 and 2¹⁶ − 1 (a float-to-int cast does, and takes
        // NaN to 0): far-off or broken particles only lose their place in the order.
        let mut keys: Vec<(u32, u32, usize)> = (0..n)
            .map(|k| {
                let q = p.gear[0][k];
                let cx = (((q[0] - xmin) / cell) as u32).min(0xFFFF);
                let cy = (((q[1] - ymin) / cell) as u32).min(0xFFFF);
                (morton(cx, cy), p.id[k], k)
            })
            .collect();
        keys.sort_unstable();
        if keys.iter().enumerate().all(|(r, key)| key.2 == r) {
            return;
        }
        self.detach_memory();
        let order: Vec<usize> = keys.iter().map(|key| key.2).collect();
        self.state.particles.permute(&order);
        self.rows_in_id_order = self.state.particles.in_id_order();
    }

    /// The particles with their rows in id order: the state's own when they are, else a sorted
    /// copy (for output that follows particles by row, e.g. history frames).
    pub fn particles_in_id_order(&self) -> std::borrow::Cow<'_, Particles> {
        let p = &self.state.particles;
        if self.rows_in_id_order {
            return std::borrow::Cow::Borrowed(p);
        }
        let mut sorted = p.clone();
        sorted.permute(&self.rows_by_id());
        std::borrow::Cow::Owned(sorted)
    }

    /// The rows in increasing id order (0, 1, … while the rows are in id order).
    fn rows_by_id(&self) -> Vec<usize> {
        let p = &self.state.particles;
        let mut rows: Vec<usize> = (0..p.len()).collect();
        if !self.rows_in_id_order {
            rows.sort_unstable_by_key(|&k| p.id[k]);
        }
        rows
    }

    /// Sets the artificial drag rate (1/s); see [`EngineParams::drag_rate`].
    pub fn set_drag_rate(&mut self, rate: f64) {
        self.params.drag_rate = rate;
    }

    /// Adds a particle with body-frame vertices `local` (CCW, centroid at the origin), centre
    /// `position` (m), angle `angle` (rad), velocity `velocity` (m/s) and angular velocity
    /// `omega` (rad/s). Returns its id. Fails if the time step is unstable for its mass.
    pub fn add_particle(
        &mut self,
        local: &[Vec2],
        position: Vec2,
        angle: f64,
        velocity: Vec2,
        omega: f64,
        fixed: bool,
    ) -> Result<u32, EngineError> {
        let props = geometry::mass_properties_polygon(local);
        let rho = self.params.material.density;
        let mass = rho * props.area;
        let inertia = rho * props.polar_moment;
        if !fixed {
            self.check_time_step(mass)?;
        }
        self.detach_memory();
        let dt = self.state.gear_dt;
        let verts: Vec<[f64; 2]> =
            local.iter().map(|v| [v.x - props.centroid.x, v.y - props.centroid.y]).collect();
        let id = self.state.next_id;
        self.state.next_id += 1;
        self.state.particles.push(
            id,
            fixed,
            props.area,
            mass,
            inertia,
            &verts,
            [position.x, position.y, angle],
            if fixed { [0.0; 3] } else { [velocity.x * dt, velocity.y * dt, omega * dt] },
        );
        if !fixed {
            // A new particle starts in free fall: its scaled acceleration is −g·Δt²/2, so that
            // free flight is integrated exactly from the first step.
            let last = self.state.particles.len() - 1;
            self.state.particles.gear[2][last] = [0.0, 0.5 * dt * dt * -self.state.gravity, 0.0];
        }
        Ok(id)
    }

    fn check_time_step(&mut self, mass: f64) -> Result<(), EngineError> {
        let period = 2.0
            * std::f64::consts::PI
            * (mass / (2.0 * self.params.material.youngs_modulus)).sqrt();
        let dt = self.params.integrator.dt;
        let (warn, limit) = (period / 20.0, period / 10.0);
        if dt > limit {
            return Err(EngineError::UnstableTimeStep { dt, limit, warn, mass });
        }
        if dt > warn && self.warnings.is_empty() {
            let msg = format!(
                "time step dt = {dt:e} s exceeds T_min/20 = {warn:e} s for a particle of mass {mass:e} kg; results may be inaccurate"
            );
            self.warnings.push(msg);
        }
        Ok(())
    }

    /// Removes every movable particle whose centre lies below `y_min` (m); returns how many.
    pub fn remove_below(&mut self, y_min: f64) -> usize {
        let p = &self.state.particles;
        let remove: Vec<bool> =
            (0..p.len()).map(|k| !p.fixed[k] && p.gear[0][k][1] < y_min).collect();
        let count = remove.iter().filter(|&&r| r).count();
        if count == 0 {
            return 0;
        }
        let gone: std::collections::BTreeSet<u32> =
            (0..p.len()).filter(|&k| remove[k]).map(|k| p.id[k]).collect();
        self.detach_memory();
        self.state
            .contacts
            .retain(|c| !gone.contains(&((c.key >> 32) as u32)) && !gone.contains(&(c.key as u32)));
        self.state.particles.retain_rows(&remove);
        self.state.removed += count as u64;
        count
    }

    /// Runs `f` with this simulation's threads held awake (a [`Team`] session), so that the
    /// steps inside hand their stages out without waking a sleeping thread or going through
    /// the calling thread: a loop of many steps pays one hand-over to the pool and back
    /// instead of one per step. Without a pool (one thread), `f` runs here.
    pub fn with_pool<R: Send>(&mut self, f: impl FnOnce(&mut Self) -> R + Send) -> R {
        match self.team.clone() {
            Some(team) => team.session(|| f(self)),
            None => f(self),
        }
    }

    /// Advances the simulation by one time step.
    pub fn step(&mut self) -> Result<(), EngineError> {
        self.with_pool(|sim| sim.step_stages(false))
    }

    /// Advances the simulation by `count` time steps, setting the gravity to `before(k)`
    /// (m/s², `None` keeps it) ahead of the k-th of them (from 0). The same bits as `count`
    /// calls of [`Simulation::step`], in less time: nothing reads the state between these steps,
    /// so each corrector also predicts the next step, row block by row block, and the rows
    /// pass through the cache once per step instead of twice. An error ends the steps where
    /// `step` would have.
    pub fn steps(
        &mut self,
        count: u64,
        mut before: impl FnMut(u64) -> Option<f64> + Send,
    ) -> Result<(), EngineError> {
        self.with_pool(|sim| {
            let done = (0..count).try_for_each(|k| {
                if let Some(g) = before(k) {
                    sim.set_gravity(g);
                }
                sim.step_stages(k + 1 < count)
            });
            sim.predicted = None;
            done
        })
    }

    /// Touching pairs summed over every step so far (a bench divides the difference over its
    /// timed steps by their count).
    pub fn touching_pair_steps(&self) -> u64 {
        self.touching_pair_steps
    }

    /// One step; with `predict_next` its corrector also predicts the next step (unless the
    /// rows are sorted before it), which must then follow with no change to the state between.
    fn step_stages(&mut self, predict_next: bool) -> Result<(), EngineError> {
        let dt = self.params.integrator.dt;
        debug_assert_eq!(dt, self.state.gear_dt);
        let clock = Instant::now();
        let sorts = |steps: u64| self.row_sort_every.is_some_and(|k| steps % k == 0);
        let (sort_now, sort_next) = (sorts(self.state.steps), sorts(self.state.steps + 1));
        let predicted = self.predicted.take();
        if sort_now {
            assert!(predicted.is_none(), "the rows of a sorting step are predicted after it");
            self.sort_rows();
        }
        let stale = match predicted {
            Some(stale) => stale,
            None => self.predict(),
        };
        if cfg!(any(test, debug_assertions)) {
            let full = self.scratch.list.needs_rebuild(&self.state.particles.gear[0]);
            assert_eq!(stale, full, "the predictor's displacement check disagrees");
        }
        let after_predict = Instant::now();
        if stale {
            self.check_positions()?;
            self.rebuild_neighbours();
        }
        let after_broad = Instant::now();
        let contained = self.evaluate_pairs();
        let after_narrow = Instant::now();
        self.check_contained(contained)?;
        self.touching_pair_steps += self.scratch.touching as u64;
        self.predicted = self.correct(predict_next && !sort_next);
        self.state.steps += 1;
        self.state.time = self.state.steps as f64 * dt;
        let end = Instant::now();
        let t = &mut self.times;
        t.predict += after_predict - clock;
        t.broad_phase += after_broad - after_predict;
        t.narrow_phase += after_narrow - after_broad;
        t.correct += end - after_narrow;
        Ok(())
    }

    /// Gear predictor for every movable particle, then its predicted velocity and world-frame
    /// vertices (one pass, so each row is still in cache); returns whether the neighbour list
    /// must be rebuilt ([`NeighbourList::needs_rebuild`] of the predicted positions).
    fn predict(&mut self) -> bool {
        self.prepare_predict();
        let n = self.state.particles.len();
        let cuts = self.row_cuts(n);
        let inv_dt = 1.0 / self.state.gear_dt;
        let p = &mut self.state.particles;
        let s = &mut self.scratch;
        let stride = s.world_stride;
        let padded = &s.padded_local[s.padded_shift..];
        let pieces = predict_runs(&mut p.gear, &mut s.world, &mut s.velocity, &cuts, stride);
        // A fixed particle is predicted too: its derivatives are zero, so it keeps its bits.
        // Each run also checks its rows' displacements for the broad phase, so that no serial
        // pass over the particles separates this stage from the narrow phase (on two threads
        // the other thread would fall asleep in it).
        let check = s.list.displacement_check(n);
        let moved = AtomicBool::new(check.is_none());
        let isa = self.isa;
        let seconds = for_each_run(self.team.as_deref(), pieces, |(k0, rows, world, velocity)| {
            let out = PredictOut { world, velocity, padded, stride, inv_dt, check };
            let run = PredictRun { k0, rows, out };
            if isa.run(run) {
                moved.store(true, Ordering::Relaxed);
            }
        });
        self.parallel.predict.add(&seconds);
        moved.into_inner()
    }

    /// Sizes the arrays the predictor writes (world vertices, velocities) for the rows, and
    /// lays out the body-frame vertices it reads if the rows or the world array changed.
    fn prepare_predict(&mut self) {
        let p = &self.state.particles;
        let n = p.len();
        let s = &mut self.scratch;
        if !s.padded_valid {
            s.world_stride = most_corners(&p.vertex_offsets);
        }
        let stride = s.world_stride;
        s.world.resize(stride * n, Vec2::zeros());
        let world_at = s.world.as_ptr() as usize;
        if !s.padded_valid || s.padded_for != world_at {
            let (offsets, local) = (&p.vertex_offsets[..], &p.local_vertices[..]);
            s.padded_shift = pad_vertices(offsets, local, stride, world_at, &mut s.padded_local);
            (s.padded_for, s.padded_valid) = (world_at, true);
        }
        s.velocity.resize(n, [0.0; 3]);
    }

    /// The predictor's and corrector's cuts of `n` rows: `Scratch::row_cuts` while they are
    /// cuts of `n` rows, else even ones.
    fn row_cuts(&self, n: usize) -> Vec<usize> {
        let cuts = &self.scratch.row_cuts;
        if cuts.len() == self.pair_split.runs() + 1 && cuts.last() == Some(&n) {
            cuts.clone()
        } else {
            RunSplit::even(self.pair_split.runs()).cuts(n)
        }
    }

    fn check_positions(&self) -> Result<(), EngineError> {
        let p = &self.state.particles;
        let ceiling = self.params.integrator.ceiling;
        for k in 0..p.len() {
            let q = p.gear[0][k];
            if !(q[0].is_finite() && q[1].is_finite() && q[2].is_finite()) {
                return Err(EngineError::NonFinite { id: p.id[k], time: self.state.time });
            }
            if q[1] > ceiling {
                return Err(EngineError::Escaped {
                    id: p.id[k],
                    y: q[1],
                    ceiling,
                    time: self.state.time,
                });
            }
        }
        Ok(())
    }

    /// Copies the live per-pair history into `state.contacts` (sorted by id pair); the slots
    /// stay authoritative while the neighbour list lives.
    fn sync_memory(&mut self) {
        if !self.memory_live {
            return;
        }
        let ids = &self.state.particles.id;
        let contacts = &mut self.state.contacts;
        contacts.clear();
        for (&(i, j), m) in self.scratch.list.pairs.iter().zip(&self.scratch.memory) {
            if m.area > 0.0 {
                contacts.push(ContactMemory {
                    key: pair_key(ids[i as usize], ids[j as usize]),
                    area: m.area,
                    spring: m.spring,
                });
            }
        }
        // In id order the pairs come sorted by key already; in spatial order they do not. (A
        // spring needs no change of sign where the two ends of a pair are the other way round:
        // normal, tangent and which body is j all turn over together.)
        if !self.rows_in_id_order {
            contacts.sort_unstable_by_key(|c| c.key);
        }
    }

    /// Writes the history into the state and detaches it from the neighbour list, before
    /// particles are added or removed (row indices change).
    fn detach_memory(&mut self) {
        self.scratch.padded_valid = false;
        self.sync_memory();
        self.memory_live = false;
        self.scratch.list.invalidate();
        // The last step's contact outcomes refer to old rows: forget them.
        self.scratch.status.clear();
        self.scratch.touching = 0;
        self.scratch.end_load.clear();
        self.scratch.shared_rows.clear();
        self.scratch.row_cuts.clear();
        self.scratch.record.clear();
    }

    fn rebuild_neighbours(&mut self) {
        self.sync_memory();
        // The narrow-phase hints of the pairs that stay in the list (speed only): while the
        // memory is live the rows are those of the old list, and both lists are sorted by rows.
        let s = &mut self.scratch;
        s.kept_hints.clear();
        if self.memory_live {
            s.kept_hints.extend(s.list.pairs.iter().zip(&s.memory).map(|(&ij, m)| (ij, m.hint)));
        }
        let p = &self.state.particles;
        let skin = self.params.integrator.verlet_skin;
        s.list.rebuild(&p.gear[0], &p.radius, &p.fixed, skin);
        // Load the history into the new pair slots (both sequences are sorted by id pair).
        let pairs = &s.list.pairs;
        let memory = &mut s.memory;
        memory.clear();
        memory.resize(pairs.len(), PairMemory::default());
        let mut c = 0;
        let mut h = 0;
        let kept = &s.kept_hints;
        let contacts = &self.state.contacts;
        for (slot, &(i, j)) in memory.iter_mut().zip(pairs) {
            while h < kept.len() && kept[h].0 < (i, j) {
                h += 1;
            }
            if h < kept.len() && kept[h].0 == (i, j) {
                slot.hint = kept[h].1;
            }
            let (i, j) = (i as usize, j as usize);
            slot.damping = self.law.normal_damping_coefficient(p.inv_mass[i], p.inv_mass[j]);
            let key = pair_key(p.id[i], p.id[j]);
            if self.rows_in_id_order {
                // Both sequences are sorted by key: one merge walk.
                while c < contacts.len() && contacts[c].key < key {
                    c += 1;
                }
            } else {
                c = contacts.partition_point(|m| m.key < key);
            }
            if c < contacts.len() && contacts[c].key == key {
                (slot.area, slot.spring) = (contacts[c].area, contacts[c].spring);
            }
        }
        s.status.clear();
        s.touching = 0;
        s.status.resize(pairs.len(), PairStatus::default());
        s.record.resize(pairs.len(), PairRecord::default());
        s.end_load.clear();
        s.ends_start.clear();
        s.ends.clear();
        s.reach.clear();
        if self.team.is_some() {
            s.end_load.resize(2 * pairs.len(), [0.0; 3]);
            build_ends(pairs, p.len(), &mut s.ends_start, &mut s.ends);
            s.reach.push(0);
            let mut top = 0;
            s.reach.extend(pairs.iter().map(|&(_, j)| {
                top = top.max(j + 1);
                top
            }));
        }
        self.memory_live = true;
    }
    /// Narrow phase and contact law for every candidate pair; returns the index of the first
    /// pair where one polygon contains the other, if any.
    fn evaluate_pairs(&mut self) -> Option<usize> {
        let p = &self.state.particles;
        let s = &mut self.scratch;
        let ctx = PairContext::new(
            p,
            &s.velocity,
            &s.world,
            s.world_stride,
            &self.law,
            &self.params.material,
        );
        let isa = self.isa;
        if self.team.is_none() {
            // One thread: the loads go straight into the rows' sums.
            s.row_load.clear();
            s.row_load.resize(p.len(), [0.0; 3]);
            let run = PairRun {
                ctx: &ctx,
                pairs: &s.list.pairs,
                memory: &mut s.memory,
                status: &mut s.status,
                loads: Loads::Rows(&mut s.row_load),
                record: &mut s.record,
            };
            let (touching, contained) = isa.run(run);
            s.touching = touching;
            return contained;
        }
        let n_pairs = s.list.pairs.len();
        let cuts = self.pair_split.cuts(n_pairs);
        let ext = contested_cuts(&cuts, n_pairs);
        // Rows are owned by the runs' own parts only; those of the contested parts are shared.
        let owned: Vec<_> =
            owned_rows(&s.list.pairs, &s.reach, &ext, p.len()).into_iter().step_by(2).collect();
        s.shared_rows.clear();
        s.shared_rows
            .extend(owned.windows(2).map(|w| w[0].end..w[1].start).filter(|r| !r.is_empty()));
        s.row_cuts.clear();
        s.row_cuts.push(0);
        s.row_cuts.extend(owned.windows(2).map(|w| w[0].end.midpoint(w[1].start)));
        s.row_cuts.push(p.len());
        s.row_load.resize(p.len(), [0.0; 3]);
        let mut parts = PairSlices::split(
            &s.list.pairs,
            &mut s.memory,
            &mut s.status,
            &mut s.end_load,
            &mut s.record,
            &ext,
        )
        .into_iter();
        let mut own_parts = Vec::with_capacity(cuts.len() - 1);
        let mut contested = Vec::with_capacity(cuts.len() - 2);
        for (k, rows) in split_at_ranges(&mut s.row_load, &owned).into_iter().enumerate() {
            own_parts.push((parts.next().expect("one part per run"), rows));
            if k + 2 < cuts.len() {
                contested.push(Contested::new(parts.next().expect("between runs"), CHUNK));
            }
        }
        let runs: Vec<_> = own_parts
            .into_iter()
            .enumerate()
            .map(|(t, part)| (part, contested.get(t), t.checked_sub(1).map(|b| &contested[b])))
            .collect();
        // The minimum is the same whatever order the runs finish in.
        let first_contained = AtomicUsize::new(usize::MAX);
        let touching = AtomicUsize::new(0);
        let evaluate = |part: PairSlices, first: usize, rows: &mut [Coords]| {
            let PairSlices { start, pairs, memory, status, ends, record } = part;
            let loads = Loads::Owned { ends, first, rows };
            let run = PairRun { ctx: &ctx, pairs, memory, status, loads, record };
            let (run_touching, contained) = isa.run(run);
            if let Some(k) = contained {
                first_contained.fetch_min(start + k, Ordering::Relaxed);
            }
            touching.fetch_add(run_touching, Ordering::Relaxed);
        };
        let seconds =
            for_each_run(self.team.as_deref(), runs, |((own, (first, rows)), ahead, behind)| {
                evaluate(own, first, rows);
                // Then the contested pairs next to the run, a chunk at a time, until the
                // neighbour's claims meet this run's (their rows are shared: no row sums).
                if let Some(ahead) = ahead {
                    while let Some(chunk) = ahead.claim_front() {
                        evaluate(chunk, 0, &mut []);
                    }
                }
                if let Some(behind) = behind {
                    while let Some(chunk) = behind.claim_back() {
                        evaluate(chunk, 0, &mut []);
                    }
                }
            });
        s.touching = touching.into_inner();
        // Where the runs met is where they took the same time this step.
        let mut met = vec![0];
        met.extend(contested.iter().map(Contested::met));
        met.push(n_pairs);
        self.pair_split.update(&met, &seconds);
        self.parallel.narrow_phase.add(&seconds);
        Some(first_contained.into_inner()).filter(|&k| k != usize::MAX)
    }

    fn check_contained(&self, first: Option<usize>) -> Result<(), EngineError> {
        let Some(k) = first else { return Ok(()) };
        let (i, j) = self.scratch.list.pairs[k];
        let p = &self.state.particles;
        let (inner, outer) = if p.area[i as usize] < p.area[j as usize] { (i, j) } else { (j, i) };
        Err(EngineError::Contained {
            inner: p.id[inner as usize],
            outer: p.id[outer as usize],
            time: self.state.time,
        })
    }

    /// Gathers each movable particle's force and torque and applies the Gear corrector. With
    /// `predict_next`, predicts the next step in the same pass (as [`Simulation::predict`]
    /// would, the same bits) and returns whether that makes the neighbour list stale.
    fn correct(&mut self, predict_next: bool) -> Option<bool> {
        if predict_next {
            self.prepare_predict();
        }
        let n = self.state.particles.len();
        let cuts = self.row_cuts(n);
        let dt = self.state.gear_dt;
        let (half_dt2, inv_dt) = (0.5 * dt * dt, 1.0 / dt);
        let g = self.state.gravity;
        let drag = self.params.drag_rate;
        let p = &mut self.state.particles;
        let s = &mut self.scratch;
        let (end_load, ends_start, ends) = (&s.end_load[..], &s.ends_start[..], &s.ends[..]);
        let (inv_mass, inv_inertia, fixed) = (&p.inv_mass, &p.inv_inertia, &p.fixed);
        // Elementwise per particle: any split gives the same bits.
        // A fixed particle gets zero acceleration: with its zero derivatives it keeps its bits.
        let isa = self.isa;
        let inputs = CorrectInputs {
            row_load: &s.row_load,
            shared_rows: &s.shared_rows,
            end_load,
            ends_start,
            ends,
            inv_mass,
            inv_inertia,
            fixed,
            drag,
            gravity: g,
            half_dt2,
        };
        if !predict_next {
            let velocity = &s.velocity;
            let pieces = gear_runs(&mut p.gear, &cuts);
            let seconds = for_each_run(self.team.as_deref(), pieces, |(k0, rows)| {
                let velocity = &velocity[k0..k0 + rows[0].len()];
                isa.run(CorrectRun { k0, rows, velocity, inputs: &inputs })
            });
            self.parallel.correct.add(&seconds);
            return None;
        }
        let (stride, padded) = (s.world_stride, &s.padded_local[s.padded_shift..]);
        let check = s.list.displacement_check(n);
        let pieces = predict_runs(&mut p.gear, &mut s.world, &mut s.velocity, &cuts, stride);
        let moved = AtomicBool::new(check.is_none());
        let seconds = for_each_run(self.team.as_deref(), pieces, |(k0, rows, world, velocity)| {
            let out = PredictOut { world, velocity, padded, stride, inv_dt, check };
            if isa.run(CorrectPredictRun { k0, rows, inputs: &inputs, out }) {
                moved.store(true, Ordering::Relaxed);
            }
        });
        self.parallel.correct.add(&seconds);
        Some(moved.into_inner())
    }

    /// Kinetic energy (translation and rotation) of the particle in row `k`, J/m.
    pub fn kinetic_energy_of(&self, k: usize) -> f64 {
        let p = &self.state.particles;
        let inv_dt = 1.0 / self.state.gear_dt;
        let v = p.gear[1][k];
        let (vx, vy, w) = (v[0] * inv_dt, v[1] * inv_dt, v[2] * inv_dt);
        0.5 * p.mass[k] * (vx * vx + vy * vy) + 0.5 * p.inertia[k] * w * w
    }

    /// Total kinetic energy of the movable particles, J/m.
    pub fn kinetic_energy(&self) -> f64 {
        let p = &self.state.particles;
        (0..p.len()).filter(|&k| !p.fixed[k]).map(|k| self.kinetic_energy_of(k)).sum()
    }

    /// Recorded snapshot of the current state: particles (corrected positions and velocities,
    /// world vertices) and every touching contact with the geometry and forces that the last
    /// step applied (evaluated at that step's predicted state, which differs from the corrected
    /// one by the corrector's update: round-off for a pile at rest). Before the first step
    /// there are no contacts.
    pub fn snapshot(&mut self) -> StateSnapshot {
        self.sync_memory();
        let st = &self.state;
        let p = &st.particles;
        let inv_dt = 1.0 / st.gear_dt;
        let mut world = Vec::with_capacity(p.local_vertices.len());
        let mut velocity = Vec::with_capacity(p.len());
        let mut table = ParticleTable { vertex_offsets: vec![0], ..Default::default() };
        // Rows in id order, whatever order the engine keeps them in.
        for k in self.rows_by_id() {
            let q = p.gear[0][k];
            let v = p.gear[1][k];
            velocity.push([v[0] * inv_dt, v[1] * inv_dt, v[2] * inv_dt]);
            // Placed as the predictor places them.
            let (sin, cos) = crate::math::sin_cos_fast(q[2]);
            let (corners, start) = (p.local_vertices_of(k), world.len());
            world.resize(start + corners.len(), Vec2::zeros());
            place_corners(&mut world[start..], corners, q, sin, cos);
            for w in &world[start..] {
                table.vertices_x.push(w.x);
                table.vertices_y.push(w.y);
            }
            table.vertex_offsets.push(world.len() as u32);
            table.id.push(p.id[k]);
            table.fixed.push(p.fixed[k]);
            table.x.push(q[0]);
            table.y.push(q[1]);
            table.theta.push(q[2]);
            let v = velocity.last().expect("just pushed");
            table.vx.push(v[0]);
            table.vy.push(v[1]);
            table.omega.push(v[2]);
            table.area.push(p.area[k]);
            table.mass.push(p.mass[k]);
            table.inertia.push(p.inertia[k]);
        }
        // Contacts as the last step applied them (evaluated at its predicted state).
        let mut contacts = ContactTable::default();
        let s = &self.scratch;
        // In id order with the lower id as i: a pair whose rows are the other way round (rows in
        // spatial order) is turned over: normal and force on j change sign, the scalar
        // tangential force does not (the tangent turns over with the normal).
        let mut touching: Vec<(u32, u32, usize)> = (0..s.list.pairs.len())
            .filter(|&pair| s.status[pair] == PairStatus::Touching)
            .map(|pair| {
                let (i, j) = s.list.pairs[pair];
                (p.id[i as usize], p.id[j as usize], pair)
            })
            .collect();
        if !self.rows_in_id_order {
            touching.sort_unstable_by_key(|&(a, b, _)| pair_key(a, b));
        }
        for (id_i, id_j, pair) in touching {
            let o = &s.record[pair];
            // The law's force on j, fn_total·n + ft·t with t = ẑ × n, recomputed from the
            // record by the same operations (the same bits as the law's).
            let on_j = o.fn_total * o.normal + o.ft * perp(o.normal);
            let turn = if id_i < id_j { 1.0 } else { -1.0 };
            let on_j = [turn * on_j[0], turn * on_j[1]];
            contacts.i.push(id_i.min(id_j));
            contacts.j.push(id_i.max(id_j));
            contacts.sx.push(o.point.x);
            contacts.sy.push(o.point.y);
            contacts.nx.push(turn * o.normal.x);
            contacts.ny.push(turn * o.normal.y);
            contacts.overlap_area.push(o.area);
            contacts.char_length.push(o.char_length);
            contacts.fn_total.push(o.fn_total);
            contacts.fn_elastic.push(o.fn_elastic);
            contacts.ft.push(o.ft);
            contacts.fx.push(on_j[0]);
            contacts.fy.push(on_j[1]);
            contacts.mu_eff.push(if o.fn_elastic > 0.0 { o.ft.abs() / o.fn_elastic } else { 0.0 });
        }
        StateSnapshot { time: st.time, gravity: st.gravity, particles: table, contacts }
    }
}

/// Where the narrow phase spends its time, by the outcome of a candidate pair (for `study
/// bench`; not part of the physics). Times are per pair, ns, measured serially on the current
/// neighbour list and state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct NarrowPhaseCensus {
    /// Candidate pairs whose bounding circles do not overlap.
    pub circle_rejected: usize,
    /// Pairs whose circles overlap but whose polygons do not.
    pub polygon_rejected: usize,
    /// Touching pairs (overlap, contact frame and contact law evaluated).
    pub touching: usize,
    pub ns_per_circle_rejected: f64,
    pub ns_per_polygon_rejected: f64,
    pub ns_per_touching: f64,
}

impl Simulation {
    /// Classifies every candidate pair of the current list by its narrow-phase outcome and
    /// times the evaluation of each class separately over `repeats` passes (no state changes).
    pub fn narrow_phase_census(&self, repeats: usize) -> NarrowPhaseCensus {
        let p = &self.state.particles;
        let s = &self.scratch;
        let ctx = PairContext::new(
            p,
            &s.velocity,
            &s.world,
            s.world_stride,
            &self.law,
            &self.params.material,
        );
        let mut classes: [Vec<(usize, usize, PairMemory)>; 3] = Default::default();
        for (&(i, j), m) in s.list.pairs.iter().zip(&s.memory) {
            let (i, j) = (i as usize, j as usize);
            let (qi, qj) = (p.gear[0][i], p.gear[0][j]);
            let (dx, dy) = (qj[0] - qi[0], qj[1] - qi[1]);
            let reach = p.radius[i] + p.radius[j];
            let class = if dx * dx + dy * dy >= reach * reach {
                0
            } else {
                let (mut loads, mut record) = ([[0.0; 3]; 2], PairRecord::default());
                match ctx.evaluate(i, j, &mut m.clone(), &mut loads, &mut record) {
                    PairStatus::Touching => 2,
                    _ => 1,
                }
            };
            classes[class].push((i, j, *m));
        }
        // Timed with the instruction set the step runs with.
        let time = |pairs: &[(usize, usize, PairMemory)]| {
            if pairs.is_empty() {
                return 0.0;
            }
            let start = Instant::now();
            self.isa.run(CensusRun { ctx: &ctx, pairs, repeats: repeats.max(1) });
            start.elapsed().as_secs_f64() * 1e9 / (pairs.len() * repeats.max(1)) as f64
        };
        NarrowPhaseCensus {
            circle_rejected: classes[0].len(),
            polygon_rejected: classes[1].len(),
            touching: classes[2].len(),
            ns_per_circle_rejected: time(&classes[0]),
            ns_per_polygon_rejected: time(&classes[1]),
            ns_per_touching: time(&classes[2]),
        }
    }
}

/// One thread's run of the predictor: rows `k0..` (their six Gear slices), with the world
/// vertices and velocities it writes for them.
struct PredictRun<'a> {
    k0: usize,
    rows: [&'a mut [Coords]; GEAR_ORDER],
    out: PredictOut<'a>,
}

/// What the predictor writes for a run's rows besides their Gear rows, and what it reads for
/// that.
struct PredictOut<'a> {
    world: &'a mut [Vec2],
    velocity: &'a mut [Coords],
    /// Body-frame vertices of all rows, `stride` slots per row (see `Scratch::world`).
    padded: &'a [[f64; 2]],
    stride: usize,
    /// 1/Δt of the Gear derivatives, 1/s.
    inv_dt: f64,
    /// Positions at the last neighbour-list rebuild (all rows) and the squared displacement
    /// that makes the list stale ([`NeighbourList::displacement_check`]).
    check: Option<(&'a [[f64; 2]], f64)>,
}

impl PredictOut<'_> {
    /// Predicts the run's rows `b0..b1` (of its rows from `k0`), their velocities and world
    /// vertices; returns whether one moved far enough to make the neighbour list stale.
    #[inline(always)]
    fn block(
        &mut self,
        rows: &mut [&mut [Coords]; GEAR_ORDER],
        k0: usize,
        b0: usize,
        b1: usize,
    ) -> bool {
        let PredictOut { world, velocity, padded, stride, inv_dt, check } = self;
        let (stride, inv_dt) = (*stride, *inv_dt);
        gear::predict_flat(flat_rows(rows, b0, b1));
        // The block's angles turned into sines and cosines in one loop (it vectorises).
        let (mut angle, mut sines, mut cosines) =
            ([0.0; GEAR_BLOCK], [0.0; GEAR_BLOCK], [0.0; GEAR_BLOCK]);
        for (a, q) in angle.iter_mut().zip(&rows[0][b0..b1]) {
            *a = q[2];
        }
        let m = b1 - b0;
        crate::math::sin_cos_fast_many(&angle[..m], &mut sines[..m], &mut cosines[..m]);
        for dk in b0..b1 {
            let k = k0 + dk;
            let (q, v) = (rows[0][dk], rows[1][dk]);
            velocity[dk] = [v[0] * inv_dt, v[1] * inv_dt, v[2] * inv_dt];
            let (sin, cos) = (sines[dk - b0], cosines[dk - b0]);
            // The paper's polygons have up to eight corners: a loop of known length then.
            if stride == 8 {
                let corners = &padded[k * 8..k * 8 + 8];
                place_corners(&mut world[dk * 8..dk * 8 + 8], corners, q, sin, cos);
            } else {
                let corners = &padded[k * stride..(k + 1) * stride];
                let slots = &mut world[dk * stride..(dk + 1) * stride];
                place_corners(slots, corners, q, sin, cos);
            }
        }
        let mut moved = false;
        if let Some((reference, limit)) = *check {
            let positions = &rows[0][b0..b1];
            let reference = &reference[k0 + b0..k0 + b1];
            for (q, r) in positions.iter().zip(reference) {
                moved |= broad_phase::moved_beyond(q, r, limit);
            }
        }
        moved
    }
}

impl Kernel for PredictRun<'_> {
    /// Whether a row moved far enough to make the neighbour list stale.
    type Output = bool;

    #[inline(always)]
    fn run(self) -> bool {
        let PredictRun { k0, mut rows, mut out } = self;
        let mut moved = false;
        let len = rows[0].len();
        for b0 in (0..len).step_by(GEAR_BLOCK) {
            moved |= out.block(&mut rows, k0, b0, (b0 + GEAR_BLOCK).min(len));
        }
        moved
    }
}

/// What the corrector reads besides the Gear rows (shared by every run).
struct CorrectInputs<'a> {
    /// The rows' summed loads, but for the rows of `shared_rows` (gathered from `end_load`).
    row_load: &'a [Coords],
    shared_rows: &'a [std::ops::Range<usize>],
    end_load: &'a [EndLoad],
    ends_start: &'a [u32],
    ends: &'a [u32],
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    fixed: &'a [bool],
    /// Artificial drag rate, 1/s.
    drag: f64,
    /// Gravity, m/s².
    gravity: f64,
    /// Δt²/2, s².
    half_dt2: f64,
}

/// One thread's run of the corrector: rows `k0..` (their six Gear slices).
struct CorrectRun<'a> {
    k0: usize,
    rows: [&'a mut [Coords]; GEAR_ORDER],
    /// The rows' predicted velocities.
    velocity: &'a [Coords],
    inputs: &'a CorrectInputs<'a>,
}

impl CorrectInputs<'_> {
    /// Row k's acceleration (ẍ, ÿ, φ̈) under `force` (its summed loads), gravity and drag
    /// at its predicted velocity `v`; zero for a fixed row.
    #[inline(always)]
    fn acceleration(&self, k: usize, force: Coords, v: Coords) -> Coords {
        if self.fixed[k] {
            return [0.0; 3];
        }
        [
            force[0] * self.inv_mass[k] - self.drag * v[0],
            force[1] * self.inv_mass[k] - self.gravity - self.drag * v[1],
            force[2] * self.inv_inertia[k] - self.drag * v[2],
        ]
    }

    /// Whether row `k` is one of `shared_rows`, and where (before `end`) that changes.
    #[inline(always)]
    fn segment(&self, k: usize, end: usize) -> (bool, usize) {
        for r in self.shared_rows {
            if r.contains(&k) {
                return (true, r.end.min(end));
            }
            if r.start > k {
                return (false, r.start.min(end));
            }
        }
        (false, end)
    }
}

impl CorrectInputs<'_> {
    /// The accelerations of a run's rows `b0..b1` (of its rows from `k0`, with predicted
    /// velocities `velocity`) into `accel[..b1 - b0]`.
    #[inline(always)]
    fn accelerations(
        &self,
        k0: usize,
        b0: usize,
        b1: usize,
        velocity: &[Coords],
        accel: &mut [Coords],
    ) {
        // The block's rows in segments that take their loads from one place: the rows' sums,
        // or the gather over the ends of the shared rows.
        let (mut k, end) = (k0 + b0, k0 + b1);
        while k < end {
            let (shared, stop) = self.segment(k, end);
            let slots = &mut accel[k - k0 - b0..stop - k0 - b0];
            let v = &velocity[k - k0..stop - k0];
            if shared {
                for ((a, k), &v) in slots.iter_mut().zip(k..stop).zip(v) {
                    let force = load_on(k, self.ends_start, self.ends, self.end_load);
                    *a = self.acceleration(k, force, v);
                }
            } else {
                for ((a, k), &v) in slots.iter_mut().zip(k..stop).zip(v) {
                    *a = self.acceleration(k, self.row_load[k], v);
                }
            }
            k = stop;
        }
    }
}

impl Kernel for CorrectRun<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let CorrectRun { k0, mut rows, velocity, inputs: c } = self;
        let len = rows[0].len();
        let mut accel = [[0.0; 3]; GEAR_BLOCK];
        for b0 in (0..len).step_by(GEAR_BLOCK) {
            let b1 = (b0 + GEAR_BLOCK).min(len);
            c.accelerations(k0, b0, b1, velocity, &mut accel);
            let accel = accel[..b1 - b0].as_flattened();
            gear::correct_flat(flat_rows(&mut rows, b0, b1), accel, c.half_dt2);
        }
    }
}

/// One thread's run of the corrector followed, block by block of rows, by the next step's
/// predictor (inside [`Simulation::steps`]): each block's rows are read and written once for
/// both, while they are in the first-level cache.
struct CorrectPredictRun<'a> {
    k0: usize,
    rows: [&'a mut [Coords]; GEAR_ORDER],
    inputs: &'a CorrectInputs<'a>,
    /// The next prediction's outputs; its velocities are this correction's inputs until a
    /// block is corrected.
    out: PredictOut<'a>,
}

impl Kernel for CorrectPredictRun<'_> {
    /// Whether a row moved far enough to make the neighbour list stale for the next step.
    type Output = bool;

    #[inline(always)]
    fn run(self) -> bool {
        let CorrectPredictRun { k0, mut rows, inputs: c, mut out } = self;
        let len = rows[0].len();
        let mut accel = [[0.0; 3]; GEAR_BLOCK];
        let mut moved = false;
        for b0 in (0..len).step_by(GEAR_BLOCK) {
            let b1 = (b0 + GEAR_BLOCK).min(len);
            c.accelerations(k0, b0, b1, out.velocity, &mut accel);
            let block = accel[..b1 - b0].as_flattened();
            gear::correct_flat(flat_rows(&mut rows, b0, b1), block, c.half_dt2);
            moved |= out.block(&mut rows, k0, b0, b1);
        }
        moved
    }
}

/// One thread's run of the narrow phase: its candidate pairs and the slots it writes, pair by
/// pair.
struct PairRun<'a, 'c> {
    ctx: &'a PairContext<'c>,
    pairs: &'a [(u32, u32)],
    memory: &'a mut [PairMemory],
    status: &'a mut [PairStatus],
    loads: Loads<'a>,
    record: &'a mut [PairRecord],
}

/// Where a run of the narrow phase puts the loads on the pairs' ends.
enum Loads<'a> {
    /// Added to the sums of the rows `first..first + rows.len()`, which no other run's pairs
    /// reach; the loads on other rows go to their end's slot of `ends` (two per pair of the
    /// run, see [`EndLoad`]) for the corrector's gather.
    Owned { ends: &'a mut [EndLoad], first: usize, rows: &'a mut [Coords] },
    /// Added to the rows' sums (all rows; one thread only). `Owned` with every row owned would
    /// do the same, but its per-end test cost 0.8 % more instructions per step on this path,
    /// the one studies pay for.
    Rows(&'a mut [Coords]),
}

impl Kernel for PairRun<'_, '_> {
    /// Touching pairs, and the run's first pair where one polygon contains the other.
    type Output = (usize, Option<usize>);

    #[inline(always)]
    fn run(self) -> (usize, Option<usize>) {
        let PairRun { ctx, pairs, memory, status, loads, record } = self;
        let mut touching = 0;
        let mut contained = None;
        let mut tally = |k: usize, s: PairStatus| {
            touching += usize::from(s == PairStatus::Touching);
            if s == PairStatus::Contained && contained.is_none() {
                contained = Some(k);
            }
        };
        match loads {
            Loads::Owned { ends, first, rows } => {
                rows.fill([0.0; 3]);
                for (k, &(i, j)) in pairs.iter().enumerate() {
                    let mut loads = [[0.0; 3]; 2];
                    let (i, j) = (i as usize, j as usize);
                    status[k] = ctx.evaluate(i, j, &mut memory[k], &mut loads, &mut record[k]);
                    tally(k, status[k]);
                    let touching = status[k] == PairStatus::Touching;
                    for (side, (row, l)) in [(i, loads[0]), (j, loads[1])].into_iter().enumerate() {
                        match rows.get_mut(row.wrapping_sub(first)) {
                            // As on one thread: zero loads would not change a bit of the sum.
                            Some(sum) if touching => {
                                sum[0] += l[0];
                                sum[1] += l[1];
                                sum[2] += l[2];
                            }
                            Some(_) => {}
                            // Written also when zero: the gather reads every end of its rows.
                            None => ends[2 * k + side] = l,
                        }
                    }
                }
            }
            Loads::Rows(row_load) => {
                for (k, &(i, j)) in pairs.iter().enumerate() {
                    let mut loads = [[0.0; 3]; 2];
                    let (i, j) = (i as usize, j as usize);
                    status[k] = ctx.evaluate(i, j, &mut memory[k], &mut loads, &mut record[k]);
                    tally(k, status[k]);
                    // A pair that does not touch has zero loads; adding them would not change
                    // a bit of a sum that starts at +0.0.
                    if status[k] == PairStatus::Touching {
                        for (row, l) in [(i, loads[0]), (j, loads[1])] {
                            let sum = &mut row_load[row];
                            sum[0] += l[0];
                            sum[1] += l[1];
                            sum[2] += l[2];
                        }
                    }
                }
            }
        }
        (touching, contained)
    }
}

/// The census's timing loop: `pairs` (rows and history) evaluated `repeats` times, results
/// discarded.
struct CensusRun<'a, 'c> {
    ctx: &'a PairContext<'c>,
    pairs: &'a [(usize, usize, PairMemory)],
    repeats: usize,
}

impl Kernel for CensusRun<'_, '_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let (mut loads, mut record) = ([[0.0; 3]; 2], PairRecord::default());
        for _ in 0..self.repeats {
            for &(i, j, mut m) in self.pairs {
                std::hint::black_box(self.ctx.evaluate(i, j, &mut m, &mut loads, &mut record));
            }
        }
    }
}

/// Read-only inputs of the narrow phase for one step.
struct PairContext<'a> {
    positions: &'a [Coords],
    velocity: &'a [Coords],
    radius: &'a [f64],
    offsets: &'a [u32],
    /// World vertices, `stride` slots per row (see `Scratch::world`).
    world: &'a [Vec2],
    stride: usize,
    inv_mass: &'a [f64],
    inv_inertia: &'a [f64],
    law: &'a ContactLaw,
    rule: crate::model::params::ContactPointRule,
}

impl<'a> PairContext<'a> {
    /// The narrow phase's view of `particles` with their predicted velocities and world
    /// vertices (scratch arrays borrowed separately from the pair slots the loop writes).
    fn new(
        particles: &'a Particles,
        velocity: &'a [Coords],
        world: &'a [Vec2],
        stride: usize,
        law: &'a ContactLaw,
        material: &Material,
    ) -> Self {
        Self {
            positions: &particles.gear[0],
            velocity,
            radius: &particles.radius,
            offsets: &particles.vertex_offsets,
            world,
            stride,
            inv_mass: &particles.inv_mass,
            inv_inertia: &particles.inv_inertia,
            law,
            rule: material.contact_point,
        }
    }

    /// Row k's world vertices.
    #[inline(always)]
    fn corners(&self, k: usize) -> &'a [Vec2] {
        let count = (self.offsets[k + 1] - self.offsets[k]) as usize;
        &self.world[k * self.stride..k * self.stride + count]
    }

    /// Narrow phase and contact law of pair (i, j): reads the pair's history in `mem` and
    /// writes its new history (and support hint) there, the loads on its two ends and, for a
    /// touching pair, its record; returns the pair's status.
    #[inline(always)]
    fn evaluate(
        &self,
        i: usize,
        j: usize,
        mem: &mut PairMemory,
        loads: &mut [EndLoad],
        record: &mut PairRecord,
    ) -> PairStatus {
        let (qi, qj) = (self.positions[i], self.positions[j]);
        let (dx, dy) = (qj[0] - qi[0], qj[1] - qi[1]);
        let reach = self.radius[i] + self.radius[j];
        let overlap = if dx * dx + dy * dy >= reach * reach {
            Overlap::Separate
        } else {
            let (wi, wj) = (self.corners(i), self.corners(j));
            let (xi, xj) = (vec2(qi[0], qi[1]), vec2(qj[0], qj[1]));
            geometry::overlap_with_hint(wi, wj, xi, xj, &mut mem.hint)
        };
        let g = match overlap {
            Overlap::Overlapping(g) => g,
            other => {
                (mem.area, mem.spring) = (0.0, 0.0);
                loads.fill([0.0; 3]);
                return match other {
                    Overlap::Contained => PairStatus::Contained,
                    _ => PairStatus::Apart,
                };
            }
        };
        let (xi, xj) = (vec2(qi[0], qi[1]), vec2(qj[0], qj[1]));
        let frame = geometry::contact_frame(&g, xi, xj, self.rule);
        let (vi, vj) = (self.velocity[i], self.velocity[j]);
        let bodies = ContactBodies {
            v_i: vec2(vi[0], vi[1]),
            omega_i: vi[2],
            v_j: vec2(vj[0], vj[1]),
            omega_j: vj[2],
            inv_mass_i: self.inv_mass[i],
            inv_mass_j: self.inv_mass[j],
            inv_inertia_i: self.inv_inertia[i],
            inv_inertia_j: self.inv_inertia[j],
        };
        let force: ContactForce = self.law.evaluate_with_damping(
            g.area,
            mem.area,
            mem.spring,
            &frame,
            &bodies,
            mem.damping,
        );
        (mem.area, mem.spring) = (g.area, force.spring);
        let f = force.force_on_j;
        loads[0] = [-f.x, -f.y, force.torque_i];
        loads[1] = [f.x, f.y, force.torque_j];
        *record = PairRecord {
            point: frame.point,
            normal: frame.normal,
            area: g.area,
            char_length: frame.char_length,
            fn_total: force.fn_total,
            fn_elastic: force.fn_elastic,
            ft: force.ft,
        };
        PairStatus::Touching
    }
}

/// The Z-order (Morton) index of cell (x, y): the bits of x and y interleaved, so that cells
/// close in the plane are mostly close in the order.
fn morton(x: u32, y: u32) -> u32 {
    fn spread(v: u32) -> u32 {
        let mut v = v & 0xFFFF;
        v = (v | (v << 8)) & 0x00FF_00FF;
        v = (v | (v << 4)) & 0x0F0F_0F0F;
        v = (v | (v << 2)) & 0x3333_3333;
        (v | (v << 1)) & 0x5555_5555
    }
    spread(x) | (spread(y) << 1)
}

/// Steps between spatial sorts of the rows in jobs ([`Simulation::set_row_sort`]): 0.02 s
/// at Δt = 2e-6 s, often enough that particles poured in since and the heap's slow creep stay
/// close to their neighbours in memory, and rarely enough that the sort and the neighbour-list
/// rebuild after it (a few steps' worth at N = 6500) cost under 0.1 %.
pub const ROW_SORT_EVERY: u64 = 10_000;

/// Order of the Gear method's derivative arrays, re-exported for protocol code.
pub const ORDER: usize = GEAR_ORDER;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Sorted candidate pairs (i < j) on `rows` rows, partners at most `span` rows apart.
    fn pairs_and_cuts() -> impl Strategy<Value = (usize, Vec<(u32, u32)>, Vec<usize>)> {
        (2usize..60, 1usize..30, 1usize..5)
            .prop_flat_map(|(rows, span, runs)| {
                let pair = (0..rows as u32 - 1, 1..=span as u32)
                    .prop_map(move |(i, d)| (i, (i + d).min(rows as u32 - 1)));
                let pairs = proptest::collection::btree_set(pair, 0..120);
                (Just(rows), pairs, proptest::collection::vec(0.0f64..1.0, runs - 1))
            })
            .prop_map(|(rows, pairs, fractions)| {
                let pairs: Vec<(u32, u32)> = pairs.into_iter().collect();
                let mut cuts: Vec<usize> =
                    fractions.iter().map(|f| (f * pairs.len() as f64) as usize).collect();
                cuts.sort_unstable();
                cuts.insert(0, 0);
                cuts.push(pairs.len());
                (rows, pairs, cuts)
            })
    }

    #[test]
    fn contested_cuts_put_a_part_around_each_inner_cut() {
        let ext = contested_cuts(&[0, 500, 1000], 1000);
        // 20 % of an even run of 500 pairs: 50 on each side of the cut.
        assert_eq!(ext, [0, 450, 550, 1000]);
        // Three runs: 20 % of 333 pairs, 33 on each side, clamped to the pairs there are.
        let ext = contested_cuts(&[0, 5, 600, 1000], 1000);
        assert_eq!(ext, [0, 0, 38, 567, 633, 1000]);
        assert_eq!(contested_cuts(&[0, 1000], 1000), [0, 1000]);
        assert_eq!(contested_cuts(&[0, 0, 0], 0), [0, 0, 0, 0]);
    }

    #[test]
    fn contested_chunks_are_each_claimed_once_and_split_where_the_claims_met() {
        let n = 1000;
        let pairs: Vec<(u32, u32)> = (0..n as u32).map(|k| (k, k + 1)).collect();
        let mut memory = vec![PairMemory::default(); n];
        let mut status = vec![PairStatus::default(); n];
        let mut ends = vec![[0.0; 3]; 2 * n];
        let mut record = vec![PairRecord::default(); n];
        let cuts = [0, 100, 900, 900, n];
        let mut parts =
            PairSlices::split(&pairs, &mut memory, &mut status, &mut ends, &mut record, &cuts);
        let part = parts.remove(1);
        let contested = Contested::new(part, 7);
        // Both ends claim at once, each noting the pairs it got.
        fn take<'a>(claim: impl Fn() -> Option<PairSlices<'a>>) -> Vec<(usize, (u32, u32))> {
            let mut got = Vec::new();
            while let Some(c) = claim() {
                assert_eq!(c.memory.len(), c.pairs.len());
                assert_eq!(c.ends.len(), 2 * c.pairs.len());
                got.extend((c.start..c.start + c.pairs.len()).zip(c.pairs.iter().copied()));
            }
            got
        }
        let (front, back) = std::thread::scope(|scope| {
            let f = scope.spawn(|| take(|| contested.claim_front()));
            let b = scope.spawn(|| take(|| contested.claim_back()));
            (f.join().unwrap(), b.join().unwrap())
        });
        let met = contested.met();
        // Each pair of the part exactly once, at its own index; the front's below `met`.
        assert!(front.iter().all(|&(k, _)| k < met) && back.iter().all(|&(k, _)| k >= met));
        let mut all: Vec<_> = front.into_iter().chain(back).collect();
        all.sort_unstable();
        let expected: Vec<_> = (100..900).map(|k| (k, pairs[k])).collect();
        assert_eq!(all, expected);
        assert!(contested.claim_front().is_none() && contested.claim_back().is_none());
        // An empty part has nothing to claim and meets at its start.
        let empty = Contested::new(parts.remove(1), 7);
        assert!(empty.claim_front().is_none() && empty.claim_back().is_none());
        assert_eq!(empty.met(), 900);
    }

    proptest! {
        #[test]
        fn owned_rows_are_reached_by_their_own_run_only((rows, pairs, cuts) in pairs_and_cuts()) {
            let mut reach = vec![0u32];
            for &(_, j) in &pairs {
                reach.push((*reach.last().unwrap()).max(j + 1));
            }
            let owned = owned_rows(&pairs, &reach, &cuts, rows);
            prop_assert_eq!(owned.len(), cuts.len() - 1);
            // Increasing, disjoint, inside the rows, and the last ends at the last row.
            let mut below = 0;
            for r in &owned {
                prop_assert!(below <= r.start && r.start <= r.end && r.end <= rows);
                below = r.end;
            }
            prop_assert_eq!(below, rows);
            // No pair of another run touches a row that a run owns.
            for (t, w) in cuts.windows(2).enumerate() {
                for (p, &(i, j)) in pairs.iter().enumerate() {
                    if !(w[0]..w[1]).contains(&p) {
                        prop_assert!(!owned[t].contains(&(i as usize)), "pair {p} row {i}");
                        prop_assert!(!owned[t].contains(&(j as usize)), "pair {p} row {j}");
                    }
                }
            }
            // The slices cover exactly the owned ranges.
            let mut items: Vec<usize> = (0..rows).collect();
            for ((first, slice), r) in split_at_ranges(&mut items, &owned).into_iter().zip(&owned) {
                prop_assert_eq!(first, r.start);
                prop_assert_eq!(slice.to_vec(), r.clone().collect::<Vec<_>>());
            }
        }
    }

    #[test]
    fn padded_vertices_keep_each_rows_corners_half_a_page_from_the_world_array() {
        // Rows of 3, 1 and 2 corners: stride 3, zeros after each row's corners.
        let offsets = [0u32, 3, 4, 6];
        let local: Vec<[f64; 2]> = (0..6).map(|k| [k as f64, -(k as f64)]).collect();
        for world_at in [0usize, 16, 4096 * 7 + 48, 123_456] {
            let mut padded = Vec::new();
            let stride = most_corners(&offsets);
            let shift = pad_vertices(&offsets, &local, stride, world_at, &mut padded);
            assert_eq!(stride, 3);
            let rows = &padded[shift..];
            assert_eq!(&rows[0..3], &local[0..3]);
            assert_eq!(&rows[3..6], &[local[3], [0.0; 2], [0.0; 2]]);
            assert_eq!(&rows[6..9], &[local[4], local[5], [0.0; 2]]);
            let gap = (rows.as_ptr() as usize).wrapping_sub(world_at) % PAGE;
            assert!(gap.abs_diff(PAGE / 2) < 16, "row 0 is {gap} B past the world modulo a page");
        }
    }

    /// Polygons falling through a floor-less column: the list goes stale every few hundred
    /// steps, and the predictor's check of the displacements (asserted in `step_stages`
    /// against the list's own full pass, in test builds) decides every rebuild, on one thread
    /// and on two.
    #[test]
    fn the_predictor_flags_exactly_the_steps_that_need_a_rebuild() {
        for threads in [1, 2] {
            let (mut sim, _) = polygons_in_rows(threads, 5, 40, 5, 0.012, vec2(0.0, 0.5));
            for _ in 0..3000 {
                sim.step().unwrap();
            }
            assert!(sim.neighbour_rebuilds() > 5, "{} rebuilds", sim.neighbour_rebuilds());
        }
    }

    /// `count` random polygons at rest (seed `seed`), `per_row` to a row `spacing` apart from
    /// `origin` up, under gravity at Δt = 1e-5 s on `threads` threads; with the generator for
    /// what the test adds next.
    fn polygons_in_rows(
        threads: usize,
        seed: u64,
        count: usize,
        per_row: usize,
        spacing: f64,
        origin: Vec2,
    ) -> (Simulation, crate::model::rng::SimRng) {
        let mut params = EngineParams::default();
        params.integrator.dt = 1e-5;
        let state = SimState { gravity: 9.81, gear_dt: 1e-5, ..Default::default() };
        let mut sim = Simulation::new(state, params, threads);
        let shape = crate::model::params::ShapeParams::default();
        let mut rng = crate::model::rng::SimRng::from_seed_u64(seed);
        for k in 0..count {
            let poly = crate::geometry::random_polygon(&mut rng, &shape);
            let at = origin + vec2((k % per_row) as f64, (k / per_row) as f64) * spacing;
            sim.add_particle(&poly, at, 0.0, Vec2::zeros(), 0.0, false).unwrap();
        }
        (sim, rng)
    }

    /// A follower that does not come (its virtual CPU taken away by the host) has its runs
    /// taken by the driver: the same bits as one thread, through a stretch where the driver
    /// runs every stage alone and stretches where the followers come back.
    #[test]
    fn runs_taken_from_a_late_follower_give_the_bits_of_one_thread() {
        let drop = |threads: usize| {
            let origin = vec2(-2.5 * 0.0085, 0.006);
            let (mut sim, mut rng) = polygons_in_rows(threads, 8, 60, 6, 0.0085, origin);
            let shape = crate::model::params::ShapeParams::default();
            crate::engine::floor::add_floor(&mut sim, &mut rng, &shape, 0.2).unwrap();
            sim
        };
        let mut one = drop(1);
        let mut three = drop(3);
        for stretch in 0..6 {
            if let Some(team) = &three.team {
                team.hold_followers(stretch % 2 == 1);
            }
            for _ in 0..1000 {
                one.step().unwrap();
                three.step().unwrap();
            }
        }
        assert!(one.touching_pairs() > 20, "{} touching pairs", one.touching_pairs());
        let bits = |s: &Simulation| -> Vec<u64> {
            s.state.particles.gear.iter().flatten().flatten().map(|x| x.to_bits()).collect()
        };
        assert_eq!(bits(&one), bits(&three));
    }

    #[test]
    fn gear_runs_cover_every_row_once() {
        let mut gear: [Vec<Coords>; GEAR_ORDER] = Default::default();
        for (order, rows) in gear.iter_mut().enumerate() {
            rows.extend((0..10).map(|k| [k as f64, order as f64, 0.0]));
        }
        let pieces = gear_runs(&mut gear, &[0, 4, 8, 10]);
        assert_eq!(
            pieces.iter().map(|p| (p.0, p.1[0].len())).collect::<Vec<_>>(),
            [(0, 4), (4, 4), (8, 2)]
        );
        for (k0, rows) in &pieces {
            for (order, r) in rows.iter().enumerate() {
                assert_eq!(r[0], [*k0 as f64, order as f64, 0.0]);
            }
        }
    }
}
