//! Simulation jobs: pour a pile, let it come to rest ("pre"), ramp gravity to each target and
//! let it come to rest again ("post" states) — SPEC §5–6 — with checkpoints and progress.
//!
//! A job is a deterministic function of its [`JobSpec`]: the same spec gives the same bits
//! whatever the thread count and however often it was interrupted and resumed from a
//! checkpoint.

mod balance;
mod frames;
mod job;
pub mod params;
mod pour;
mod repose;

pub use balance::{balance, unbalanced_ratios, Balance, BALANCE_PERCENTILE};
pub use frames::{Frame, FramePosition};
pub use job::{
    check_time_step, checkpointed_state, run_job, sum_phase_costs, JobControl, JobError, JobOutput,
    Phase, PhaseCost, Progress, RecordedState, SinkError, StateSink,
};
pub use pour::default_floor_width;
pub use repose::{angle_of_repose, AngleOfRepose};

/// Insertion attempts per completeness window of a line source raining until its heap is
/// complete, on a floor `floor_width` m wide (see [`params::PourUntil::CompleteHeap`]).
pub fn heap_window_attempts(floor_width: f64, spec: &JobSpec) -> u64 {
    pour::HeapWatch::window_attempts(floor_width, spec.shapes.mean_diameter)
}

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::model::params::{IntegratorParams, Material, ShapeParams, STANDARD_GRAVITY};
use params::{OutputParams, PourParams, PourUntil, ProtocolKind, RelaxationParams, RestParams};

/// Everything that defines one job (one replica of one group), fully resolved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Pouring protocol.
    pub protocol: ProtocolKind,
    /// Target number of particles resting on the floor.
    pub particles: u32,
    /// Construction gravity in m/s².
    pub gravity: f64,
    /// Seed of the job's random numbers (shapes, insertion positions, floor).
    pub seed: u64,
    pub material: Material,
    pub shapes: ShapeParams,
    pub integrator: IntegratorParams,
    pub pour: PourParams,
    pub rest: RestParams,
    pub relaxation: RelaxationParams,
    /// Extra outputs (history frames); absent from the JSON when all off.
    #[serde(default, skip_serializing_if = "OutputParams::is_default")]
    pub output: OutputParams,
}

impl JobSpec {
    /// When pouring stops: `pour.until`, or the protocol's default.
    pub fn pour_until(&self) -> PourUntil {
        self.pour.until.unwrap_or(match self.protocol {
            ProtocolKind::PointSource => PourUntil::TargetCount,
            ProtocolKind::LineSource => PourUntil::CompleteHeap,
        })
    }

    /// Writes the protocol-dependent defaults that changed the meaning of an unset field into
    /// the spec, so that the job id (a hash of the spec) tells the piles apart: a line source
    /// without `pour.until` gets `complete_heap`. The point source's default, `target_count`,
    /// stays unset, as it always was.
    pub fn resolve_protocol_defaults(&mut self) {
        if self.protocol == ProtocolKind::LineSource && self.pour.until.is_none() {
            self.pour.until = Some(PourUntil::CompleteHeap);
        }
    }
}

impl Default for JobSpec {
    fn default() -> Self {
        Self {
            protocol: ProtocolKind::PointSource,
            particles: 6500,
            gravity: STANDARD_GRAVITY,
            seed: 1,
            material: Material::default(),
            shapes: ShapeParams::default(),
            integrator: IntegratorParams::default(),
            pour: PourParams::default(),
            rest: RestParams::default(),
            relaxation: RelaxationParams::default(),
            output: OutputParams::default(),
        }
    }
}
