//! The serialisable simulation state and its parameters.
pub mod params;
pub mod particles;
pub mod rng;
pub mod snapshot;
pub mod state;
