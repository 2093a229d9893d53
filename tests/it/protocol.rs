//! Protocol tests on small piles (a few hundred particles, Δt = 1e-5 s): pouring, rest, the
//! gravity relaxation, the angle of repose, and bit-identical resume from checkpoints.

use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;
use std::time::Duration;

use sandpile::engine::EngineError;
use sandpile::model::snapshot::StateSnapshot;
use sandpile::protocol::params::ProtocolKind;
use sandpile::protocol::{run_job, JobControl, JobError, JobSpec, RecordedState, StateSink};
use sandpile::store::CheckpointStore;

/// A small pile: Δt = 5e-6 s (see the README on the rotational stability limit), fast pouring.
pub fn small_spec(protocol: ProtocolKind, particles: u32) -> JobSpec {
    let mut spec = JobSpec { protocol, particles, seed: 7, ..Default::default() };
    spec.integrator.dt = 5e-6;
    spec.pour.insertion_rate = 400.0;
    spec.relaxation.ramp_time = 0.2;
    spec.rest.max_time = 5.0;
    spec
}

#[derive(Default)]
pub struct Collect(pub Vec<RecordedState>);

impl StateSink for Collect {
    fn record(&mut self, state: &RecordedState) -> anyhow::Result<()> {
        self.0.push(state.clone());
        Ok(())
    }
}

pub fn run(
    spec: &JobSpec,
    store: Option<&CheckpointStore>,
    abort: Option<u64>,
) -> Result<Vec<RecordedState>, JobError> {
    let cancel = AtomicBool::new(false);
    let mut sink = Collect::default();
    let verbose = std::env::var_os("SANDPILE_TEST_PROGRESS").is_some();
    let mut progress = |p: &sandpile::protocol::Progress| {
        if verbose {
            eprintln!("{} t={:.3} n={} steps={}", p.phase, p.time, p.particles, p.steps);
        }
    };
    run_job(
        spec,
        JobControl {
            threads: 1,
            checkpoints: store,
            checkpoint_interval: Duration::from_millis(200),
            cancel: &cancel,
            progress: &mut progress,
            sink: &mut sink,
            abort_at_step: abort,
        },
    )?;
    Ok(sink.0)
}

fn point_pile() -> &'static Vec<RecordedState> {
    static PILE: OnceLock<Vec<RecordedState>> = OnceLock::new();
    PILE.get_or_init(|| run(&small_spec(ProtocolKind::PointSource, 300), None, None).unwrap())
}

fn line_pile() -> &'static Vec<RecordedState> {
    static PILE: OnceLock<Vec<RecordedState>> = OnceLock::new();
    PILE.get_or_init(|| run(&small_spec(ProtocolKind::LineSource, 300), None, None).unwrap())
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
    assert!((280..=300).contains(&movable), "{label}: {movable} particles in the pile");
    let a = pre.angle;
    eprintln!(
        "{label}: angle of repose left {:.1}° right {:.1}° mean {:.1}°",
        a.left_deg, a.right_deg, a.mean_deg
    );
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
fn a_line_source_pile_comes_to_rest_with_a_plausible_angle() {
    check_pile(line_pile(), "line source");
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

#[test]
fn a_job_killed_and_resumed_ends_bit_identical() {
    let spec = small_spec(ProtocolKind::PointSource, 120);
    let reference = run(&spec, None, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    // Kill it mid-pour, then mid-settling/relaxation, each time resuming from the last
    // checkpoint (which is written every 0.2 s of wall time and at phase boundaries).
    let mut last = None;
    for abort in [20_000u64, 60_000, 90_000, 120_000, u64::MAX] {
        match run(&spec, Some(&store), Some(abort)) {
            Err(JobError::Aborted) => continue,
            Ok(states) => {
                last = Some(states);
                break;
            }
            Err(e) => panic!("{e}"),
        }
    }
    let resumed = last.expect("the job finished");
    let final_ref = reference.last().unwrap();
    let final_res = resumed.last().unwrap();
    assert_eq!(final_ref.name, final_res.name);
    assert!(bits(&final_ref.snapshot) == bits(&final_res.snapshot), "resumed run differs");
}

#[test]
fn a_truncated_checkpoint_is_detected_and_reported() {
    let spec = small_spec(ProtocolKind::PointSource, 40);
    let dir = tempfile::tempdir().unwrap();
    let store = CheckpointStore::new(dir.path());
    assert!(matches!(run(&spec, Some(&store), Some(5_000)), Err(JobError::Aborted)));
    let latest = store.latest_path();
    let bytes = std::fs::read(&latest).unwrap();
    std::fs::write(&latest, &bytes[..bytes.len() / 2]).unwrap();
    let loaded = store.load().unwrap().expect("falls back to the previous checkpoint");
    assert!(!loaded.warnings.is_empty(), "no warning about the truncated checkpoint");
    assert!(loaded.warnings.iter().any(|w| w.contains("checkpoint")), "{:?}", loaded.warnings);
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
