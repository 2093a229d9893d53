//! The complete dynamical state of one simulation: everything a checkpoint must hold for the
//! engine part of a job (protocol state is saved beside it by the protocol).

use serde::{Deserialize, Serialize};

use super::particles::{ContactMemory, Particles};

/// Complete dynamical state of a simulation. Restoring it and stepping on gives the same bits
/// as never having stopped; neighbour lists and other scratch are rebuilt from it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    pub particles: Particles,
    /// Open contacts' history, sorted by key (ids i < j).
    pub contacts: Vec<ContactMemory>,
    /// Simulated time in s.
    pub time: f64,
    /// Steps taken.
    pub steps: u64,
    /// Magnitude of gravity in m/s², acting along −y.
    pub gravity: f64,
    /// Time step the Gear derivatives are scaled with, s.
    pub gear_dt: f64,
    /// Id the next inserted particle gets.
    pub next_id: u32,
    /// Particles removed so far because they fell below the floor.
    pub removed: u64,
    /// Height of the floor top in m (the RVE grid's origin).
    pub floor_top: f64,
}
