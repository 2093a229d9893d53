//! analysis tests.
