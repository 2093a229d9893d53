//! Integration tests: one binary, one module per area.
mod analysis;
mod engine;
mod geometry;
mod store;
mod study;
