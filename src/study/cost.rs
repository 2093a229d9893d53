//! What a study will cost before it runs: planned particle-steps per job (one particle
//! advanced by one time step) and the core-hours they take at the engine's measured rate.
//!
//! The estimates are deliberately simple models of the protocol (SPEC §5–6), good to a factor
//! of about two; they say whether a study is a coffee break or a cluster allocation.

use crate::protocol::params::{PourUntil, ProtocolKind};
use crate::protocol::{default_floor_width, JobSpec, Phase, Progress};
use crate::study::Plan;

/// Particle-steps per second per core of the engine, rounded down from what it was measured to
/// do (README "Performance" and "Progress and cost"): `study bench --threads 1` on the settled
/// heaps of 6500 and 16000 particles gave 4.4e6 and 4.2e6, and real jobs of the quick study
/// (two at once on two cores, `phases` in job.json) 4.4–5.3e6 settling and relaxing, 5–7.5e6
/// pouring (fewer contacts per particle).
pub const ENGINE_RATE_PER_CORE: f64 = 4.0e6;

/// Simulated time, s, that a relaxation to rest is assumed to take before the rest criterion's
/// hold time starts counting (a typical pile settles within about a second; the limit is
/// `rest.max_time`).
pub const SETTLE_TIME_ESTIMATE: f64 = 1.0;

/// Planned particle-steps of one job, by phase.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobCost {
    /// Pouring: a pile growing to N particles at `rate` insertions per second takes
    /// N²/(2·rate·Δt) particle-steps (point source, or any pour stopping at the target count).
    /// A line source raining until its heap is complete inserts about 2N particles (its flat
    /// top rises by the same amount per insertion until the triangle closes, while the share
    /// that stays falls linearly from 1 to 0), holding N − (N − k/2)²/N after k insertions:
    /// (4/3)·N²/(rate·Δt), plus the two closing windows of 4·W/d attempts on N particles.
    pub pouring: f64,
    /// Settling to the pre state: N·(settle estimate + hold time)/Δt.
    pub settling: f64,
    /// Every relaxation target: N·(ramp + settle estimate + hold time)/Δt.
    pub relaxation: f64,
}

impl JobCost {
    /// All phases, particle-steps.
    pub fn total(&self) -> f64 {
        self.pouring + self.settling + self.relaxation
    }
}

/// Planned particle-steps of the job `spec` on a floor `floor_width` m wide.
pub fn job_cost(spec: &JobSpec, floor_width: f64) -> JobCost {
    let n = spec.particles as f64;
    let dt = spec.integrator.dt;
    let step_per_attempt = 1.0 / (spec.pour.insertion_rate * dt);
    let pouring = match (spec.protocol, spec.pour_until()) {
        (ProtocolKind::LineSource, PourUntil::CompleteHeap) => {
            let window = crate::protocol::heap_window_attempts(floor_width, spec);
            (4.0 / 3.0 * n * n + 2.0 * window as f64 * n) * step_per_attempt
        }
        _ => 0.5 * n * n * step_per_attempt,
    };
    let rest = SETTLE_TIME_ESTIMATE + spec.rest.hold_time;
    let targets = spec.relaxation.targets.len() as f64;
    JobCost {
        pouring,
        settling: n * rest / dt,
        relaxation: targets * n * (spec.relaxation.ramp_time + rest) / dt,
    }
}

/// Above this many core-hours `study validate` and `study run` point to `study slurm`.
pub const LONG_STUDY_CORE_HOURS: f64 = 8.0;

/// Planned particle-steps of the job `spec` on its floor (the given or the default width).
pub fn planned_cost(spec: &JobSpec) -> JobCost {
    job_cost(spec, spec.pour.floor_width.unwrap_or_else(|| default_floor_width(spec)))
}

/// The study's cost, per group and in total, for `study validate` and `study run`.
pub fn describe_cost(plan: &Plan) -> String {
    let mut text = format!(
        "planned cost (at {ENGINE_RATE_PER_CORE:.1e} particle-steps/s per core, README \
         \"Progress and cost\"):"
    );
    let mut total = 0.0;
    for group in &plan.manifest.groups {
        let jobs: Vec<_> = plan.jobs.iter().filter(|j| j.group == group.name).collect();
        let Some(first) = jobs.first() else { continue };
        let c = planned_cost(&first.spec);
        let sum: f64 = jobs.iter().map(|j| planned_cost(&j.spec).total()).sum();
        total += sum;
        text.push_str(&format!(
            "\n  group {}: {:.2e} particle-steps per job (pouring {:.2e}, settling {:.2e}, \
             relaxation {:.2e}), {:.2} core-hours per job, {:.1} for the group",
            group.name,
            c.total(),
            c.pouring,
            c.settling,
            c.relaxation,
            core_hours(c.total()),
            core_hours(sum)
        ));
    }
    let hours = core_hours(total);
    text.push_str(&format!("\n  study: {total:.2e} particle-steps, {hours:.1} core-hours"));
    if hours > LONG_STUDY_CORE_HOURS {
        text.push_str(
            "\n  that is long for one machine: `study slurm` submits the jobs as a Slurm array",
        );
    }
    text
}

/// What a running job is planned to cost, to tell how far it is from its progress reports.
#[derive(Debug, Clone, PartialEq)]
pub struct JobPlan {
    pub cost: JobCost,
    particles: f64,
    attempts_per_second: f64,
    dt: f64,
    complete_heap: bool,
    targets: usize,
}

impl JobPlan {
    pub fn of(spec: &JobSpec) -> Self {
        JobPlan {
            cost: planned_cost(spec),
            particles: spec.particles as f64,
            attempts_per_second: spec.pour.insertion_rate,
            dt: spec.integrator.dt,
            complete_heap: spec.protocol == ProtocolKind::LineSource
                && spec.pour_until() == PourUntil::CompleteHeap,
            targets: spec.relaxation.targets.len(),
        }
    }

    /// Planned particle-steps done when `p` was reported, as a fraction of the job's total in
    /// [0, 1]: pouring by the cost model at the present count (or, for a heap raining until
    /// complete, at the attempts made by its simulated time), then whole phases.
    pub fn fraction_done(&self, p: &Progress) -> f64 {
        let c = &self.cost;
        let per_target = c.relaxation / self.targets.max(1) as f64;
        let done = match p.phase {
            Phase::Pouring if self.complete_heap => {
                let k = (p.time * self.attempts_per_second).min(2.0 * self.particles);
                let model = 0.5 * k * k - k * k * k / (12.0 * self.particles);
                (model / (self.attempts_per_second * self.dt)).min(c.pouring)
            }
            Phase::Pouring => {
                let n = p.particles as f64;
                (0.5 * n * n / (self.attempts_per_second * self.dt)).min(c.pouring)
            }
            Phase::Settling => c.pouring,
            Phase::Ramping | Phase::Relaxing => {
                let t = p.target_index.unwrap_or(0) as f64;
                c.pouring + c.settling + t * per_target
            }
            Phase::Done => c.total(),
        };
        (done / c.total()).clamp(0.0, 1.0)
    }
}

/// Core-hours that `particle_steps` take at [`ENGINE_RATE_PER_CORE`].
pub fn core_hours(particle_steps: f64) -> f64 {
    particle_steps / ENGINE_RATE_PER_CORE / 3600.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_source_pours_n_squared_over_two_rate_dt_particle_steps() {
        let mut spec = JobSpec { particles: 100, ..Default::default() };
        spec.integrator.dt = 1e-3;
        spec.pour.insertion_rate = 10.0;
        spec.relaxation.ramp_time = 0.5;
        // Direct sum: one particle more every 1/(rate·dt) = 100 steps, 100 particles.
        let direct: f64 = (0..100).map(|k| k as f64 * 100.0).sum::<f64>();
        let c = job_cost(&spec, 1.0);
        assert!((c.pouring / direct - 1.0).abs() < 0.011, "{} vs {direct}", c.pouring);
        // Settling and one target: 100 particles × (1 + 0.05) s and × (0.5 + 1 + 0.05) s.
        assert!((c.settling - 100.0 * 1.05 / 1e-3).abs() < 1e-6);
        assert!((c.relaxation - 100.0 * 1.55 / 1e-3).abs() < 1e-6);
        assert!((core_hours(ENGINE_RATE_PER_CORE * 3600.0) - 1.0).abs() < 1e-12);
        assert!((core_hours(4.0e6 * 3600.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_fraction_done_follows_the_phases() {
        let mut spec = JobSpec { particles: 100, ..Default::default() };
        spec.integrator.dt = 1e-3;
        spec.pour.insertion_rate = 10.0;
        let plan = JobPlan::of(&spec);
        let at = |phase, particles, target_index| Progress {
            phase,
            target_name: None,
            target_index,
            time: 0.0,
            particles,
            target_particles: 100,
            steps: 0,
            phases: Vec::new(),
        };
        let c = plan.cost;
        let f = |p: &Progress| plan.fraction_done(p);
        assert_eq!(f(&at(Phase::Pouring, 0, None)), 0.0);
        // Half the particles: a quarter of the pouring's particle-steps.
        let quarter = 0.25 * c.pouring / c.total();
        assert!((f(&at(Phase::Pouring, 50, None)) - quarter).abs() < 1e-12);
        assert!((f(&at(Phase::Settling, 100, None)) - c.pouring / c.total()).abs() < 1e-12);
        let relax = (c.pouring + c.settling) / c.total();
        assert!((f(&at(Phase::Relaxing, 100, Some(0))) - relax).abs() < 1e-12);
        assert_eq!(f(&at(Phase::Done, 100, None)), 1.0);
    }

    #[test]
    fn a_complete_line_heap_costs_the_model_of_a_closing_trapezoid() {
        // Numerically integrate the model: after k insertions n = k − k²/(4N) are present.
        let mut spec =
            JobSpec { protocol: ProtocolKind::LineSource, particles: 1000, ..Default::default() };
        spec.integrator.dt = 1e-3;
        spec.pour.insertion_rate = 1.0;
        let n = 1000.0;
        let direct: f64 = (0..2000).map(|k| k as f64 - (k * k) as f64 / (4.0 * n)).sum::<f64>();
        let window = crate::protocol::heap_window_attempts(0.5, &spec) as f64;
        let c = job_cost(&spec, 0.5);
        let expected = (direct + 2.0 * window * n) * 1000.0;
        assert!((c.pouring / expected - 1.0).abs() < 1e-3, "{} vs {expected}", c.pouring);
    }
}
