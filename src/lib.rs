//! sandpile: a 2D discrete-element (DEM) engine for soft convex polygons, the protocols that
//! pour and relax sand piles with it, the analysis of their stress and strain fields, and the
//! batch-study orchestrator around them. `../shared/SPEC.md` is the physics contract.
//!
//! Data flows one way: manifest → jobs → simulation → stored states → reducer → results.

pub mod analysis;
pub mod bench;
pub mod engine;
pub mod error;
pub mod export;
pub mod geometry;
pub mod math;
pub mod model;
pub mod protocol;
pub mod report;
pub mod slurm;
pub mod store;
pub mod study;
