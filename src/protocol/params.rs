//! Parameters of a job's protocol (SPEC §5–6): pouring, rest detection, gravity relaxation.
//! Lengths given "in mean diameters" scale with `ShapeParams::mean_diameter`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How particles are poured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProtocolKind {
    /// Point source above the pile axis ("wedge sequence").
    PointSource,
    /// Line source raining over the whole floor ("layered sequence").
    LineSource,
}

/// When pouring stops (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PourUntil {
    /// Once the target number of particles is present (the point source's default).
    TargetCount,
    /// Once the heap is complete: over two consecutive windows of 4·W/d insertion attempts
    /// (W the floor width) the apex rose by less than one mean diameter, less than 10 % of the
    /// inserted particles stayed, and particles spilled off both floor edges. The count that
    /// remains is the pile's (the line source's default).
    CompleteHeap,
}

/// Pouring (SPEC §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PourParams {
    /// Floor width in m; `null` picks the protocol's default (point source: wide enough that
    /// nothing falls off; line source: the width whose triangular heap holds the target).
    pub floor_width: Option<f64>,
    /// Insertion attempts per second of simulated time (1/s). The default, 20/s, stays below
    /// the ≈25/s at which a particle dropped from rest clears a source of width d (SPEC §5);
    /// a faster point source needs a wider source or an initial speed (a funnel's outflow).
    pub insertion_rate: f64,
    /// Drop height above the local surface, in mean diameters (SPEC default 2).
    pub drop_height: f64,
    /// Initial downward speed of an inserted particle, m/s.
    pub initial_speed: f64,
    /// Width of the point source, in mean diameters (SPEC default 1).
    pub source_width: f64,
    /// Particles whose centre falls this many mean diameters below the floor top are removed.
    pub removal_depth: f64,
    /// Longest simulated pouring time in s before the job fails.
    pub max_time: f64,
    /// When pouring stops; `null` picks the protocol's default: `target_count` for the point
    /// source, `complete_heap` for the line source (a study's plan writes the line source's
    /// choice into the job's parameters, so its job ids say which rule made the pile).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub until: Option<PourUntil>,
}

impl Default for PourParams {
    fn default() -> Self {
        Self {
            floor_width: None,
            insertion_rate: 20.0,
            drop_height: 2.0,
            initial_speed: 0.0,
            source_width: 1.0,
            removal_depth: 2.0,
            max_time: 600.0,
            until: None,
        }
    }
}

/// Rest detection (SPEC §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RestParams {
    /// Static when the mean kinetic energy per particle is below this factor × m̄·g·d.
    pub kinetic_energy_factor: f64,
    /// ... for this long without interruption, s.
    pub hold_time: f64,
    /// Longest simulated time one relaxation to rest may take, s, before the job fails.
    pub max_time: f64,
    /// How many of the most energetic particles the mean leaves out (default 0: every movable
    /// particle counts, as SPEC says). A lone particle balanced on a single contact at the toe
    /// of a pile can rock for ever (a self-sustained mode of the overlap-area contact law that
    /// Δt does not change) and keep a pile that is otherwise static from ever counting as at
    /// rest; 1 or 2 here lets such a pile finish.
    #[serde(skip_serializing_if = "is_zero")]
    pub ignore_most_energetic: u32,
    /// Static balance as part of the criterion (default `null`: not required): at rest also
    /// needs the 95th percentile over movable particles of |net force|/weight (net force =
    /// contact forces + weight; PFC's unbalanced-force ratio per particle) below this
    /// tolerance, e.g. 0.1. The measure is reported per state in `job.json` either way.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub balance_tolerance: Option<f64>,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

impl Default for RestParams {
    fn default() -> Self {
        Self {
            kinetic_energy_factor: 1e-7,
            hold_time: 0.05,
            max_time: 30.0,
            ignore_most_energetic: 0,
            balance_tolerance: None,
        }
    }
}

/// One relaxation target: the post state reached from the pre state by a gravity ramp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GravityTarget {
    /// Name of the recorded state (a folder name: letters, digits, `_`, `-`).
    pub name: String,
    /// Target gravity as a factor of the construction gravity (paper: 0.9).
    #[serde(default)]
    pub factor: Option<f64>,
    /// Target gravity in m/s² (gravity study: 5 and 20). Give exactly one of factor, gravity.
    #[serde(default)]
    pub gravity: Option<f64>,
}

/// Gravity relaxation (SPEC §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RelaxationParams {
    /// Duration of the linear gravity ramp, s.
    pub ramp_time: f64,
    /// Targets, each started from the pre state.
    pub targets: Vec<GravityTarget>,
}

impl Default for RelaxationParams {
    fn default() -> Self {
        Self {
            ramp_time: 0.5,
            targets: vec![GravityTarget { name: "post".into(), factor: Some(0.9), gravity: None }],
        }
    }
}

/// What a job writes besides its states (the `output` section of a manifest's `defaults` or
/// of a group; not the study's output directory, which is the manifest's top-level `output`).
///
/// Left at its default (everything off), the section is absent from the job's parameters as
/// they are hashed and stored, so job ids of manifests without it do not change.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct OutputParams {
    /// Simulated seconds between the light history frames (positions, orientations and
    /// velocities of every particle, no contacts) recorded during pouring, settling, ramping
    /// and relaxation into `frames.parquet`; rounded to a whole number of time steps (at least
    /// one). `null` (the default): no frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_every: Option<f64>,
}

impl OutputParams {
    /// True when nothing is switched on (the section is then left out of the job's JSON).
    pub fn is_default(&self) -> bool {
        *self == OutputParams::default()
    }
}
