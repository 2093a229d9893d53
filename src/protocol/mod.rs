//! Simulation jobs: pour a pile, let it come to rest ("pre"), ramp gravity to each target and
//! let it come to rest again ("post" states) — SPEC §5–6 — with checkpoints and progress.
//!
//! A job is a deterministic function of its [`JobSpec`]: the same spec gives the same bits
//! whatever the thread count and however often it was interrupted and resumed from a
//! checkpoint.

mod frames;
mod job;
pub mod params;
mod pour;
mod repose;

pub use frames::{Frame, FramePosition};
pub use job::{
    check_time_step, run_job, JobControl, JobError, JobOutput, Phase, Progress, RecordedState,
    StateSink,
};
pub use repose::{angle_of_repose, AngleOfRepose};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::model::params::{IntegratorParams, Material, ShapeParams, STANDARD_GRAVITY};
use params::{OutputParams, PourParams, ProtocolKind, RelaxationParams, RestParams};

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
