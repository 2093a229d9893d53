//! Everything that touches disk: every Arrow schema in one place, Parquet writing and reading
//! through one writer, atomic files, and two-generation checkpoints.
//!
//! # Guarantees
//!
//! - **Atomic files.** Every file is written to a dot-prefixed temporary in the target's
//!   directory (`.name.tmp-<pid>-<n>`, skipped by pyarrow/polars directory globs), fsynced,
//!   renamed over the target, and the directory is fsynced. A reader sees either the old file or
//!   the complete new one, never a partial one. See [`atomic`].
//! - **One Parquet writer.** All tables go through [`write_batches_atomic`]: zstd compression,
//!   an explicit row-group row limit, no dictionary encoding, provenance both in the Arrow schema
//!   metadata (what pyarrow shows) and in the file-level key-value metadata (what polars'
//!   `read_parquet_metadata` shows). Output is byte-for-byte deterministic.
//! - **Validated reading.** Readers check column names, types and nullability against the
//!   schemas in [`schema`] and name the file and the column on any mismatch.
//! - **Checkpoints** are a checksummed container around an opaque payload, kept in two
//!   generations so that a kill at any instant leaves at least one valid checkpoint. See
//!   [`checkpoint`].
//!
//! # Layout of a state directory
//!
//! `particles.parquet` (one row per particle, vertices as list columns) and `contacts.parquet`
//! (one row per touching pair); both carry the same `sandpile.*` provenance keys; the contacts
//! file also records the BLAKE3 digest of the particles file it belongs to, so a state torn by a
//! kill between the two writes is detected on reading instead of silently mixing two states.

pub mod atomic;
pub mod checkpoint;
pub mod frames;
pub mod schema;
pub mod state;
pub mod table;

use std::path::PathBuf;

pub use atomic::{remove_stale_temporaries, write_atomic, write_atomic_with, TempFile};
pub use checkpoint::{CheckpointDefect, CheckpointStore, LoadedCheckpoint, Which};
pub use frames::{FrameRecorder, FRAMES_FILE, FRAME_PARTS_DIR};
pub use schema::{contacts_schema, particles_schema, SCHEMA_VERSION};
pub use state::{
    read_state, write_state, write_state_with_columns, ExtraColumn, StateMeta, CONTACTS_FILE,
    PARTICLES_FILE,
};
pub use table::{read_table, read_table_checked, write_batches_atomic, write_table_atomic, Table};

/// Errors of the storage layer. Every variant names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// An operating-system error while doing `op` on `path`.
    #[error("{op} {}: {source}", path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The Parquet library failed on `path`.
    #[error("parquet error in {}: {source}", path.display())]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// The Arrow library failed on `path`.
    #[error("arrow error in {}: {source}", path.display())]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A required column is absent.
    #[error("{}: missing column `{column}`", path.display())]
    MissingColumn { path: PathBuf, column: String },
    /// A column has the wrong Arrow type or nullability.
    #[error("{}: column `{column}` has type {found}, expected {expected}", path.display())]
    ColumnType { path: PathBuf, column: String, expected: String, found: String },
    /// A non-nullable column holds nulls.
    #[error("{}: column `{column}` contains {count} null value(s)", path.display())]
    NullValues { path: PathBuf, column: String, count: usize },
    /// A metadata key is missing or unparsable.
    #[error("{}: metadata key `{key}`: {problem}", path.display())]
    Metadata { path: PathBuf, key: String, problem: String },
    /// The data contradicts itself (column lengths, offsets, files of one state).
    #[error("{}: {problem}", path.display())]
    Inconsistent { path: PathBuf, problem: String },
    /// Neither checkpoint generation is usable (the job must restart from scratch).
    #[error(
        "no usable checkpoint in {}: latest: {latest}; previous: {previous}",
        dir.display()
    )]
    NoUsableCheckpoint { dir: PathBuf, latest: String, previous: String },
}

/// Result of the storage layer.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;

impl StoreError {
    pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StoreError::Io { op, path: path.into(), source }
    }

    pub(crate) fn parquet(path: impl Into<PathBuf>, source: parquet::errors::ParquetError) -> Self {
        StoreError::Parquet { path: path.into(), source }
    }

    pub(crate) fn arrow(path: impl Into<PathBuf>, source: arrow::error::ArrowError) -> Self {
        StoreError::Arrow { path: path.into(), source }
    }

    pub(crate) fn inconsistent(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        StoreError::Inconsistent { path: path.into(), problem: problem.into() }
    }

    pub(crate) fn metadata(
        path: impl Into<PathBuf>,
        key: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        StoreError::Metadata { path: path.into(), key: key.into(), problem: problem.into() }
    }
}
