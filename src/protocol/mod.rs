//! protocol (to be built).
