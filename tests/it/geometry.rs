//! geometry tests.
