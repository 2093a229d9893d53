//! geometry (to be built).
