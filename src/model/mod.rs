//! The serialisable simulation state and its parameters.
pub mod params;
pub mod rng;
pub mod snapshot;
