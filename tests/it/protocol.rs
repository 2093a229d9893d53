//! Protocol tests on small piles (a few hundred particles, Δt = 1e-5 s): pouring, rest, the
//! gravity relaxation, the angle of repose, and bit-identical resume from checkpoints.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;
use std::time::Duration;

use sandpile::engine::EngineError;
use sandpile::model::snapshot::StateSnapshot;
use sandpile::protocol::params::{PourUntil, ProtocolKind};
use sandpile::protocol::{
    run_job, JobControl, JobError, JobSpec, Phase, Progress, RecordedState, SinkError, StateSink,
};
use sandpile::store::CheckpointStore;

/// A small pile: Δt = 5e-6 s (see the README on the rotational stability limit), fast pouring.
pub fn small_spec(protocol: ProtocolKind, particles: u32) -> JobSpec {
    let mut spec = JobSpec { protocol, particles, seed: 7, ..Default::default() };
    spec.integrator.dt = 5e-6;
    // A funnel three diameters wide with a slight outflow speed sustains 100 particles/s.
    spec.pour.insertion_rate = 100.0;
    spec.pour.source_width = 3.0;
    spec.pour.initial_speed = 0.2;
    spec.relaxation.ramp_time = 0.2;
    spec.rest.max_time = 5.0;
    // As the study manifests do: a pile this small often keeps one or two polygons rocking on
    // the floor or on a single neighbour for seconds (the contact law has no rolling
    // resistance), which says nothing about the rest of the pile.
    spec.rest.ignore_most_energetic = 2;
    spec
}

#[derive(Default)]
pub struct Collect(pub Vec<RecordedState>);

impl StateSink for Collect {
    fn record(&mut self, state: &RecordedState) -> Result<(), SinkError> {
        self.0.push(state.clone());
        Ok(())
    }
}

pub fn run(
    spec: &JobSpec,
    store: Option<&CheckpointStore>,
    abort: Option<u64>,
) -> Result<Vec<RecordedState>, JobError> {
    run_with_interval(spec, store, abort, Duration::from_millis(200)).map(|(states, _)| states)
}

/// Runs a job; returns its recorded states and warnings.
pub fn run_with_interval(
    spec: &JobSpec,
    store: Option<&CheckpointStore>,
    abort: Option<u64>,
    interval: Duration,
) -> Result<(Vec<RecordedState>, Vec<String>), JobError> {
    let cancel = AtomicBool::new(false);
    let mut sink = Collect::default();
    let verbose = std::env::var_os("SANDPILE_TEST_PROGRESS").is_some();
    let mut progress = |p: &sandpile::protocol::Progress| {
        if verbose {
            eprintln!("{} t={:.3} n={} steps={}", p.phase, p.time, p.particles, p.steps);
        }
    };
    // Every warning reaches the callback as it arises, not only the job's summary.
    let mut told = Vec::new();
    let mut warn = |w: &str| told.push(w.to_owned());
    let out = run_job(
        spec,
        JobControl {
            threads: 1,
            checkpoints: store,
            checkpoint_interval: interval,
            cancel: &cancel,
            progress: &mut progress,
            warn: &mut warn,
            sink: &mut sink,
            abort_at_step: abort,
        },
    )?;
    assert_eq!(told, out.warnings, "warnings told as they arose vs the job's summary");
    Ok((sink.0, out.warnings))
}

pub fn point_pile() -> &'static Vec<RecordedState> {
    static PILE: OnceLock<Vec<RecordedState>> = OnceLock::new();
    PILE.get_or_init(|| run(&small_spec(ProtocolKind::PointSource, 300), None, None).unwrap())
}

/// A line-source pile raining a fixed count (cheap; a flat-topped mound at this size).
fn line_pile() -> &'static Vec<RecordedState> {
    static PILE: OnceLock<Vec<RecordedState>> = OnceLock::new();
    PILE.get_or_init(|| {
        let mut spec = small_spec(ProtocolKind::LineSource, 300);
        spec.pour.until = Some(PourUntil::TargetCount);
        run(&spec, None, None).unwrap()
    })
}

/// A line-source pile raining until its heap is complete (the protocol's default; several
/// minutes of CPU, so only the ignored test below builds it).
fn complete_line_heap() -> Vec<RecordedState> {
    run(&small_spec(ProtocolKind::LineSource, 300), None, None).unwrap()
}

fn floor_reaction(s: &StateSnapshot) -> f64 {
    let p = &s.particles;
    let fixed: std::collections::BTreeSet<u32> =
        (0..p.len()).filter(|&k| p.fixed[k]).map(|k| p.id[k]).collect();
    let c = &s.contacts;
    (0..c.len())
        .map(|k| {
            if fixed.contains(&c.i[k]) {
                c.fy[k]
            } else if fixed.contains(&c.j[k]) {
                -c.fy[k]
            } else {
                0.0
            }
        })
        .sum()
}

fn check_pile(states: &[RecordedState], label: &str) {
    assert_eq!(states.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["pre", "post"]);
    let pre = &states[0];
    let p = &pre.snapshot.particles;
    let movable = p.fixed.iter().filter(|f| !**f).count();
    // The point source stops at the target; the line source rains until its heap is complete
    // on a floor sized for 300 particles at 33° (the 1500-particle flank angle), so it holds
    // about that many: 378 for this seed, 26 % over, since the floor's size is a
    // triangle's and a small heap is not quite one (README, "Complete line-source heaps").
    eprintln!("{label}: {movable} particles in the pile");
    assert!((240..=400).contains(&movable), "{label}: {movable} particles in the pile");
    let a = pre.angle;
    eprintln!(
        "{label}: angle of repose left {:.1}° right {:.1}° mean {:.1}°; triangle {:.1}° \
         ({:.3} m high, {:.3} m base); {} removed; balance p95 {:.3}",
        a.left_deg,
        a.right_deg,
        a.mean_deg,
        a.triangle_mean_deg,
        a.apex_height,
        a.base_width,
        pre.removed,
        pre.balance.p95
    );
    assert!(a.triangle_mean_deg > 10.0 && a.triangle_mean_deg < 45.0, "{label}: angle {a:?}");
    assert!(pre.balance.p95.is_finite(), "{label}: {:?}", pre.balance);
    assert!(a.mean_deg > 15.0 && a.mean_deg < 40.0, "{label}: angle {a:?}");
    // No deep overlaps: every overlap is below a few percent of the smaller particle's area.
    let area: std::collections::BTreeMap<u32, f64> =
        (0..p.len()).map(|k| (p.id[k], p.area[k])).collect();
    let c = &pre.snapshot.contacts;
    let worst = (0..c.len())
        .map(|k| c.overlap_area[k] / area[&c.i[k]].min(area[&c.j[k]]))
        .fold(0.0, f64::max);
    assert!(worst < 0.03, "{label}: an overlap is {:.1} % of a particle", 100.0 * worst);
}

#[test]
fn a_point_source_pile_comes_to_rest_with_a_plausible_angle() {
    check_pile(point_pile(), "point source");
}

#[test]
#[ignore = "long physics run (a complete 300-particle line heap, about 10 min of CPU): \
            cargo test --release --test it -- --ignored"]
fn a_line_source_pile_comes_to_rest_with_a_plausible_angle() {
    let states = complete_line_heap();
    check_pile(&states, "line source");
    // A complete heap: particles spilled off the floor edges, and the triangle from apex to
    // feet is not shallower than the flanks (a flat-topped mound's triangle is far shallower:
    // flanks 32°, triangle 19°). Only that side is bounded: a 300-particle heap's flanks
    // scatter by several degrees from one realization to the next, and a peaked top makes the
    // triangle the steeper. Seeds 7, 8, 9 with the engine of e81bd9c: flanks 27.4°, 32.1°,
    // 33.2° (single flanks 24.4°–39.9°), triangle 37.7°, 36.2°, 36.0°; seed 7 broke the
    // two-sided bound of 5° it had before, after a change of round-off alone.
    let pre = &states[0];
    assert!(pre.removed > 0, "nothing spilled off the edges");
    let a = pre.angle;
    assert!(a.triangle_mean_deg > a.mean_deg - 5.0, "not a complete heap: {a:?}");
}

#[test]
fn a_ten_percent_gravity_reduction_unloads_the_floor_and_expands_the_pile() {
    for (label, states) in [("point", point_pile()), ("line", line_pile())] {
        let (pre, post) = (&states[0].snapshot, &states[1].snapshot);
        assert!((post.gravity - 0.9 * pre.gravity).abs() < 1e-12);
        let ratio = floor_reaction(post) / floor_reaction(pre);
        assert!((ratio - 0.9).abs() < 0.01, "{label}: floor reaction ratio {ratio}");
        let (p0, p1) = (&pre.particles, &post.particles);
        assert_eq!(p0.id, p1.id, "{label}: particles changed");
        let rise: f64 =
            (0..p0.len()).filter(|&k| !p0.fixed[k]).map(|k| p1.y[k] - p0.y[k]).sum::<f64>()
                / p0.len() as f64;
        assert!(rise > 0.0, "{label}: mean vertical displacement {rise:e} m");
    }
}

fn bits(s: &StateSnapshot) -> Vec<u64> {
    let p = &s.particles;
    let c = &s.contacts;
    [&p.x, &p.y, &p.theta, &p.vx, &p.vy, &p.omega, &c.fx, &c.fy, &c.overlap_area]
        .iter()
        .flat_map(|v| v.iter().map(|x| x.to_bits()))
        .collect()
}

/// First step at which each phase was reported, from an uninterrupted run.
fn phase_starts(spec: &JobSpec) -> (Vec<RecordedState>, Vec<(Phase, u64)>) {
    let cancel = AtomicBool::new(false);
    let mut sink = Collect::default();
    let mut starts: Vec<(Phase, u64)> = Vec::new();
    let mut progress = |p: &Progress| {
        if starts.last().is_none_or(|(phase, _)| *phase != p.phase) {
            starts.push((p.phase, p.steps));
        }
    };
    let ctl = JobControl {
        threads: 1,
        checkpoints: None,
        checkpoint_interval: Duration::from_secs(3600),
        cancel: &cancel,
        progress: &mut progress,
        warn: &mut |_: &str| {},
        sink: &mut sink,
        abort_at_step: None,
    };
    run_job(spec, ctl).unwrap();
    (sink.0, starts)
}

/// Also the regression test for a resume bug: checkpoints were taken after a step's protocol
/// hooks, so a resumed run ran those hooks twice (a second insertion attempt, a doubled rest
/// counter) and the pre state differed.
#[test]
fn a_job_killed_and_resumed_ends_bit_identical() {
    let mut spec = small_spec(ProtocolKind::PointSource, 120);
    // Bit identity, not rest, is under test here: a loose rest criterion keeps it short.
    spec.rest.kinetic_energy_factor = 1e-5;
    let (reference, starts) = phase_starts(&spec);
    let start_of =
        |phase: Phase| starts.iter().find(|(p, _)| *p == phase).map(|(_, s)| *s).unwrap();
    let (settle, ramp, relax) =
        (start_of(Phase::Settling), start_of(Phase::Ramping), start_of(Phase::Relaxing));
    // Kill it mid-pour, mid-settling, mid-ramp and mid-relaxation, each time resuming from the
    // last checkpoint (written every 100 steps here, so each kill loses some steps).
    let kills = [settle / 2 + 37, (settle + ramp) / 2 + 11, (ramp + relax) / 2 + 3, relax + 1_234];
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    // One sink across all processes: a state recorded before a kill stays recorded (as its
    // files would on disk) and may be recorded again after resuming from an earlier checkpoint.
    let mut sink = Collect::default();
    let cancel = AtomicBool::new(false);
    for kill in kills.iter().copied().map(Some).chain([None]) {
        let mut progress = |_: &Progress| {};
        let ctl = JobControl {
            // The reference ran on one thread: the same bits on two, across kills.
            threads: 2,
            checkpoints: Some(&store),
            checkpoint_interval: Duration::from_millis(1),
            cancel: &cancel,
            progress: &mut progress,
            warn: &mut |_: &str| {},
            sink: &mut sink,
            abort_at_step: kill,
        };
        match (run_job(&spec, ctl), kill) {
            (Err(JobError::Aborted), Some(_)) | (Ok(_), None) => {}
            (other, _) => panic!("kill at {kill:?}: unexpected outcome {:?}", other.map(|_| ())),
        }
    }
    for a in &reference {
        let copies: Vec<&RecordedState> = sink.0.iter().filter(|b| b.name == a.name).collect();
        assert!(!copies.is_empty(), "state {} never recorded", a.name);
        for b in copies {
            assert!(
                bits(&a.snapshot) == bits(&b.snapshot),
                "state {} differs after resuming",
                a.name
            );
        }
    }
}

#[test]
fn a_truncated_checkpoint_is_detected_and_reported() {
    let mut spec = small_spec(ProtocolKind::PointSource, 40);
    spec.rest.kinetic_energy_factor = 1e-5;
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    // A zero interval checkpoints at every check (each 100 steps), so two generations exist.
    let every = Duration::ZERO;
    assert!(matches!(
        run_with_interval(&spec, Some(&store), Some(5_000), every),
        Err(JobError::Aborted)
    ));
    let latest = store.latest_path();
    let bytes = std::fs::read(&latest).unwrap();
    std::fs::write(&latest, &bytes[..bytes.len() / 2]).unwrap();
    // The job notices, says so, resumes from the previous checkpoint and finishes.
    let (states, warnings) = run_with_interval(&spec, Some(&store), None, every).unwrap();
    assert_eq!(states.last().unwrap().name, "post");
    assert!(
        warnings.iter().any(|w| w.contains("checkpoint.bin")),
        "no warning names the truncated checkpoint: {warnings:?}"
    );
}

#[test]
fn a_job_with_too_large_a_time_step_fails_naming_the_step_and_the_limit() {
    let mut spec = small_spec(ProtocolKind::PointSource, 40);
    spec.integrator.dt = 2e-4;
    let err = run(&spec, None, None).unwrap_err();
    assert!(matches!(err, JobError::Engine(EngineError::UnstableTimeStep { .. })), "{err}");
    let msg = err.to_string();
    assert!(msg.contains("2e-4") && msg.contains("limit"), "{msg}");
}

#[test]
fn a_pile_that_does_not_settle_in_time_fails_saying_what_still_moves() {
    // 20 particles poured, then 0.01 s to settle: not enough, so the job must fail and say how
    // far from rest the pile is and where the most energetic particle is.
    let mut spec = small_spec(ProtocolKind::PointSource, 20);
    spec.rest.max_time = 0.01;
    let err = run(&spec, None, None).unwrap_err();
    assert!(matches!(err, JobError::Timeout { .. }), "{err}");
    let msg = err.to_string();
    assert!(msg.starts_with("settling to the pre state did not finish within its limit of 0.01 s"));
    for part in ["mean kinetic energy", "threshold", "most energetic particle, id", "m/s"] {
        assert!(msg.contains(part), "{part:?} missing in: {msg}");
    }
}

#[test]
fn particles_left_out_of_the_rest_criterion_do_not_hold_the_pile_up() {
    // Leaving out every particle makes the freshly poured pile count as calm at once: the pre
    // state comes one hold time after pouring ends, where the full criterion would time out.
    let mut spec = small_spec(ProtocolKind::PointSource, 20);
    spec.rest.max_time = 0.1;
    spec.relaxation.targets.clear();
    spec.rest.ignore_most_energetic = 20;
    let states = run(&spec, None, None).unwrap();
    assert_eq!(states.len(), 1);
    spec.rest.ignore_most_energetic = 0;
    assert!(matches!(run(&spec, None, None), Err(JobError::Timeout { .. })));
}

/// SPEC §7 on a real resting pile: the floor carries the weight; the virial of the particle
/// stresses obeys Σ_p A_p σ^p_yy = Σ_floor contacts s_y F_y − g Σ_p m_p y_p; and the bottom row
/// of boxes carries −(g/L) Σ_p m_p clamp(y_p − floor_top, 0, L) (see
/// `analysis::bottom_row_vertical_force` for why this, not the weight, is the exact statement).
#[test]
fn a_resting_pile_satisfies_the_stress_sum_rules() {
    use sandpile::analysis::{
        bottom_row_vertical_force, box_stress, floor_vertical_force, particle_stress,
        AnalysisParams, NamedState,
    };
    for (label, states) in [("point", point_pile()), ("line", line_pile())] {
        let pre = &states[0];
        let snap = &pre.snapshot;
        let p = &snap.particles;
        let g = snap.gravity;
        let movable: Vec<usize> = (0..p.len()).filter(|&k| !p.fixed[k]).collect();
        let weight: f64 = movable.iter().map(|&k| p.mass[k] * g).sum();
        let floor = floor_vertical_force(snap).unwrap();
        assert!(
            (floor - weight).abs() < 0.01 * weight,
            "{label}: floor {floor} vs weight {weight}"
        );

        let stress = particle_stress(snap).unwrap();
        let virial: f64 = movable.iter().map(|&k| p.area[k] * stress.syy[k]).sum();
        let fixed: std::collections::BTreeSet<u32> =
            (0..p.len()).filter(|&k| p.fixed[k]).map(|k| p.id[k]).collect();
        let c = &snap.contacts;
        let floor_moment: f64 = (0..c.len())
            .map(|k| {
                let on_movable = if fixed.contains(&c.i[k]) {
                    c.fy[k]
                } else if fixed.contains(&c.j[k]) {
                    -c.fy[k]
                } else {
                    0.0
                };
                c.sy[k] * on_movable
            })
            .sum();
        let height_moment: f64 = movable.iter().map(|&k| p.mass[k] * g * p.y[k]).sum();
        let expected = floor_moment - height_moment;
        assert!(
            (virial - expected).abs() < 0.01 * height_moment,
            "{label}: virial {virial} vs {expected}"
        );

        let params = AnalysisParams::default();
        let grid = params.grid(6.8e-3, pre.floor_top);
        let boxes = box_stress(NamedState { name: "pre", state: snap }, &grid).unwrap();
        let bottom = bottom_row_vertical_force(&boxes, &grid);
        let carried: f64 = movable
            .iter()
            .map(|&k| p.mass[k] * g * (p.y[k] - pre.floor_top).clamp(0.0, grid.side))
            .sum::<f64>()
            / grid.side;
        eprintln!(
            "{label}: bottom row {bottom:.4} N/m, expected −{carried:.4}, weight {weight:.4}"
        );
        assert!(
            (bottom + carried).abs() < 0.05 * carried,
            "{label}: bottom row {bottom} vs −{carried}"
        );
    }
}

/// Runs a job to the end (or to `abort`) with the given checkpoint interval; returns the
/// recorded states and the job's summary.
fn run_output(
    spec: &JobSpec,
    store: Option<&CheckpointStore>,
    abort: Option<u64>,
    interval: Duration,
) -> Result<(Vec<RecordedState>, sandpile::protocol::JobOutput), JobError> {
    let cancel = AtomicBool::new(false);
    let mut sink = Collect::default();
    let mut progress = |_: &Progress| {};
    let ctl = JobControl {
        threads: 1,
        checkpoints: store,
        checkpoint_interval: interval,
        cancel: &cancel,
        progress: &mut progress,
        warn: &mut |_: &str| {},
        sink: &mut sink,
        abort_at_step: abort,
    };
    run_job(spec, ctl).map(|out| (sink.0, out))
}

/// A short job with two gravity targets: every state counts as calm (all particles left out
/// of the rest criterion), so each target takes exactly one ramp and one hold time.
fn two_target_spec() -> JobSpec {
    use sandpile::protocol::params::GravityTarget;
    let mut spec = small_spec(ProtocolKind::PointSource, 12);
    spec.rest.ignore_most_energetic = 12;
    spec.rest.hold_time = 0.01;
    spec.relaxation.ramp_time = 0.02;
    spec.relaxation.targets = vec![
        GravityTarget { name: "lighter".into(), factor: Some(0.9), gravity: None },
        GravityTarget { name: "heavier".into(), factor: Some(1.1), gravity: None },
    ];
    spec
}

/// Steps from the recorded states' times (an oracle independent of the step counters): the
/// steps to the pre state, plus those of each target from the pre state to its own state.
fn steps_from_times(states: &[RecordedState], dt: f64, from_pre: bool) -> u64 {
    let pre = states.iter().find(|s| s.name == "pre").unwrap().snapshot.time;
    let targets: f64 =
        states.iter().filter(|s| s.name != "pre").map(|s| s.snapshot.time - pre).sum();
    ((if from_pre { 0.0 } else { pre } + targets) / dt).round() as u64
}

/// Issue 14, bug 1: each target restarts from the pre state with a new simulation, whose step
/// counter goes back; the job reported only the last simulation's steps (and underflowed when
/// resumed inside the first target).
#[test]
fn a_job_with_two_targets_counts_the_steps_of_every_target() {
    let spec = two_target_spec();
    let dt = spec.integrator.dt;
    let (states, out) = run_output(&spec, None, None, Duration::from_secs(3600)).unwrap();
    let names: Vec<&str> = states.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["pre", "lighter", "heavier"]);
    assert_eq!(out.steps, steps_from_times(&states, dt, false));
    // Stage times cover both targets too: at least the share the steps imply is not lost.
    assert!(out.stage_times.total() > std::time::Duration::ZERO);

    // Killed inside the first target; the only checkpoint after the pre state is the one taken
    // as the first relaxation starts, so the resumed process runs both targets in full.
    let pre_steps = (states[0].snapshot.time / dt).round() as u64;
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    let hour = Duration::from_secs(3600);
    let kill = pre_steps + 1_000;
    assert!(matches!(run_output(&spec, Some(&store), Some(kill), hour), Err(JobError::Aborted)));
    let (resumed, out) = run_output(&spec, Some(&store), None, hour).unwrap();
    assert_eq!(resumed.len(), 2, "the resumed run records the two targets");
    assert_eq!(out.steps, steps_from_times(&states, dt, true));
}

/// `study bench --checkpoint` times a running job's checkpoint: the state and material it
/// reads are the job's own, and a directory without one is refused with its name.
#[test]
fn a_job_checkpoint_can_be_read_back_and_timed() {
    let mut spec = small_spec(ProtocolKind::PointSource, 40);
    spec.material.friction = 0.4;
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    // Checkpoints as often as the job checks its clock; killed while pouring.
    let killed = run_with_interval(&spec, Some(&store), Some(40_000), Duration::ZERO);
    assert!(matches!(killed, Err(JobError::Aborted)));
    let (state, params) = sandpile::protocol::checkpointed_state(dir.path()).unwrap();
    assert_eq!(params.material.friction, 0.4);
    assert_eq!(params.integrator.dt, spec.integrator.dt);
    let movable = state.particles.fixed.iter().filter(|f| !**f).count();
    assert!(movable > 0 && movable < 40, "{movable} movable particles while pouring");
    assert!(state.time > 0.0);

    let cfg = sandpile::bench::BenchConfig {
        particles: 0,
        steps: 20,
        threads: 1,
        seed: 0,
        cache_dir: None,
        shuffle: None,
        sort_every: None,
        state_dir: None,
        checkpoint: Some(dir.path().to_owned()),
        baseline_isa: false,
        versus_threads: None,
        versus_single_steps: false,
        block_steps: 250,
        warmup_steps: 0,
    };
    let report = sandpile::bench::run(&cfg, &mut |_| {}).unwrap();
    assert_eq!(report.particles, movable);
    assert_eq!(report.dt, spec.integrator.dt);

    let empty = tempfile::tempdir().unwrap();
    let err = sandpile::protocol::checkpointed_state(empty.path()).unwrap_err().to_string();
    assert!(
        err.contains(&empty.path().display().to_string()) && err.contains("no checkpoint"),
        "{err}"
    );
}
