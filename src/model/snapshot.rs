//! A recorded state of a simulation ("pre", "post", …): the in-memory form of
//! `particles.parquet` and `contacts.parquet`, columnar so it maps one to one onto Arrow.
//!
//! Units are SI. Angles in radians, counter-clockwise. Vertices are in the world frame,
//! counter-clockwise. Rows are ordered by particle id (particles) and by (i, j) (contacts).

use crate::math::{vec2, Vec2};

/// All particles of a state, one entry per particle in every column.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParticleTable {
    /// Persistent particle id (assigned at creation, never reused).
    pub id: Vec<u32>,
    /// True for immovable floor particles.
    pub fixed: Vec<bool>,
    /// Centre of mass x, y in m.
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Orientation in rad, unwrapped (accumulated since creation).
    pub theta: Vec<f64>,
    /// Velocity in m/s and angular velocity in rad/s.
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub omega: Vec<f64>,
    /// Polygon area in m² (the particle's "volume" V_p in 2D).
    pub area: Vec<f64>,
    /// Mass ρ·A in kg (per unit depth); fixed particles report their polygon's mass too,
    /// although the engine treats them as immovable.
    pub mass: Vec<f64>,
    /// Moment of inertia about the centre of mass in kg·m²; same convention as `mass`.
    pub inertia: Vec<f64>,
    /// Start of particle k's vertices in `vertices_x`/`vertices_y`; length n + 1.
    pub vertex_offsets: Vec<u32>,
    /// World-frame vertex coordinates in m, counter-clockwise, flattened over particles.
    pub vertices_x: Vec<f64>,
    pub vertices_y: Vec<f64>,
}

impl ParticleTable {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when there are no particles.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Centre of mass of particle row k.
    pub fn centre(&self, k: usize) -> Vec2 {
        vec2(self.x[k], self.y[k])
    }

    /// World-frame vertices of particle row k.
    pub fn vertices(&self, k: usize) -> impl Iterator<Item = Vec2> + '_ {
        let (a, b) = (self.vertex_offsets[k] as usize, self.vertex_offsets[k + 1] as usize);
        (a..b).map(move |v| vec2(self.vertices_x[v], self.vertices_y[v]))
    }
}

/// All contacts of a state, one entry per touching pair in every column.
///
/// Sign conventions: `n` is the unit normal pointing from particle i towards particle j;
/// the tangent is t = ẑ × n. The force exerted on j by i is `fn`·n + `ft`·t = (`fx`, `fy`);
/// the force on i is its negative. Both act at the contact point s.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactTable {
    /// Particle ids of the pair, i < j.
    pub i: Vec<u32>,
    pub j: Vec<u32>,
    /// Contact point s in m.
    pub sx: Vec<f64>,
    pub sy: Vec<f64>,
    /// Unit normal from i to j.
    pub nx: Vec<f64>,
    pub ny: Vec<f64>,
    /// Overlap area A in m².
    pub overlap_area: Vec<f64>,
    /// Characteristic length l = |r_i||r_j|/(|r_i| + |r_j|) in m.
    pub char_length: Vec<f64>,
    /// Normal force on j along n in N (per unit depth; elastic plus damping, ≥ 0).
    pub fn_total: Vec<f64>,
    /// Elastic part Y·A/l of the normal force in N.
    pub fn_elastic: Vec<f64>,
    /// Tangential force on j along t in N (signed).
    pub ft: Vec<f64>,
    /// Total force on j by i in N.
    pub fx: Vec<f64>,
    pub fy: Vec<f64>,
    /// Mobilisation |ft| / `fn_elastic`, in [0, μ].
    pub mu_eff: Vec<f64>,
}

impl ContactTable {
    /// Number of contacts.
    pub fn len(&self) -> usize {
        self.i.len()
    }

    /// True when there are no contacts.
    pub fn is_empty(&self) -> bool {
        self.i.is_empty()
    }
}

/// A complete recorded state: particles, contacts, simulated time and gravity.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateSnapshot {
    /// Simulated time in s.
    pub time: f64,
    /// Magnitude of gravity in m/s² (acting along −y).
    pub gravity: f64,
    pub particles: ParticleTable,
    pub contacts: ContactTable,
}
