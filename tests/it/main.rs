//! Integration tests: one binary, one module per area.
mod analysis;
mod engine;
mod export;
mod geometry;
mod protocol;
mod report;
mod store;
mod study;
