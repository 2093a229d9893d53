//! Physical and numerical parameters of a simulation (SPEC §1–4), with the paper's defaults.
//!
//! These types are part of the study manifest: they derive serde and schemars, reject unknown
//! fields, and every field has a documented default so a manifest only names what it changes.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Contact material (SPEC §3). All particles share one material.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Material {
    /// Areal density ρ in kg/m² (paper: 5000).
    pub density: f64,
    /// 2D Young's modulus Y in N/m; elastic normal force is Y·A/l (paper: 1e7).
    pub youngs_modulus: f64,
    /// Normal damping coefficient γ, dimensionless (paper: 0.75).
    pub normal_damping: f64,
    /// Coulomb friction coefficient μ, static = dynamic (paper: 0.54).
    pub friction: f64,
    /// Tangential damping coefficient c∥, dimensionless (paper: 1; the Matuttis–Chen book code: 0.25).
    pub tangential_damping: f64,
    /// Where contact forces act.
    pub contact_point: ContactPointRule,
}

impl Default for Material {
    fn default() -> Self {
        Self {
            density: 5000.0,
            youngs_modulus: 1e7,
            normal_damping: 0.75,
            friction: 0.54,
            tangential_damping: 1.0,
            contact_point: ContactPointRule::Midpoint,
        }
    }
}

/// Rule for the point at which a contact's forces act.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ContactPointRule {
    /// Midpoint of the two boundary crossing points (the paper).
    Midpoint,
    /// Centroid of the overlap polygon (the Matuttis–Chen book code).
    Centroid,
}

/// Random particle shapes (SPEC §1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ShapeParams {
    /// Mean full axis length d of the circumscribing ellipse, in m (paper: 6.8e-3).
    pub mean_diameter: f64,
    /// Polydispersity p: full axes are drawn from U[(1−p)·d, (1+p)·d] (paper: 0.3); 0 ≤ p < 1.
    pub polydispersity: f64,
    /// Smallest number of corners (paper: 6).
    pub min_corners: u32,
    /// Largest number of corners (paper: 8).
    pub max_corners: u32,
    /// Corner-angle jitter j: corner k sits at φ0 + 2πk/n + ξ, ξ ~ U[−j·π/n, j·π/n] (default 0.3).
    pub corner_jitter: f64,
}

impl Default for ShapeParams {
    fn default() -> Self {
        Self {
            mean_diameter: 6.8e-3,
            polydispersity: 0.3,
            min_corners: 6,
            max_corners: 8,
            corner_jitter: 0.3,
        }
    }
}

/// Time integration and neighbour search (SPEC §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IntegratorParams {
    /// Fixed time step Δt in s (paper: 2e-6).
    pub dt: f64,
    /// Verlet skin in m: pairs whose bounding circles are closer than this are kept as
    /// candidates, and the list is rebuilt once some particle has moved more than half of it.
    pub verlet_skin: f64,
    /// Upper bound of the domain in m: a particle above it has escaped and fails the job.
    pub ceiling: f64,
}

impl Default for IntegratorParams {
    fn default() -> Self {
        Self { dt: 2e-6, verlet_skin: 1.0e-3, ceiling: 10.0 }
    }
}

/// Standard gravitational acceleration in m/s², the default gravity.
pub const STANDARD_GRAVITY: f64 = 9.81;
