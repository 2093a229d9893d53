//! Two-generation checkpoints around an opaque payload (the caller serialises with postcard).
//!
//! # File format (all integers little-endian)
//!
//! | offset | size | content                                   |
//! |-------:|-----:|-------------------------------------------|
//! |      0 |    8 | magic `SANDCKPT`                          |
//! |      8 |    4 | format version, u32 ([`FORMAT_VERSION`])  |
//! |     12 |    8 | payload length in bytes, u64              |
//! |     20 |    4 | CRC-32 (IEEE, crc32fast) of the payload   |
//! |     24 |    n | payload                                   |
//!
//! A file is valid only if it is exactly `24 + n` bytes long, magic and version match and the
//! CRC matches: a truncated, extended or bit-flipped file is never taken for a complete one.
//!
//! # Saving, and a SIGKILL at every point
//!
//! [`CheckpointStore::save`] keeps `checkpoint.bin` (latest) and `checkpoint.prev.bin`
//! (previous):
//!
//! 1. write the new checkpoint to `.checkpoint.bin.tmp-<pid>-<n>` and fsync it. A kill here
//!    leaves a dot-temporary that [`CheckpointStore::load`] never looks at; both generations
//!    are untouched.
//! 2. rename `checkpoint.bin` → `checkpoint.prev.bin`, fsync the directory. A kill after this
//!    leaves only `checkpoint.prev.bin` (a valid checkpoint); `load` falls back to it with a
//!    warning. The rename is skipped when `checkpoint.bin` is absent (first save, or a save that
//!    was killed here before), so the older good generation stays; it is also skipped when
//!    `checkpoint.bin` fails the cheap header/length check, so a damaged file never displaces a
//!    good previous one.
//! 3. rename the temporary → `checkpoint.bin`, fsync the directory. Both generations valid.
//!
//! Renames are atomic, so at every instant each name holds a complete file or nothing, and once
//! one save has finished at least one valid checkpoint exists. A store has one writer (the
//! job); concurrent saves to one directory are not supported.

use std::fs;
use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};

use super::atomic::{is_temporary_name, rename_durable, sync_dir, TempFile};
use super::{Result, StoreError};

/// First eight bytes of every checkpoint file.
pub const MAGIC: [u8; 8] = *b"SANDCKPT";
/// Version of the container format (not of the payload, which the caller versions).
pub const FORMAT_VERSION: u32 = 1;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 24;
/// File name of the latest generation.
pub const LATEST_FILE: &str = "checkpoint.bin";
/// File name of the previous generation.
pub const PREVIOUS_FILE: &str = "checkpoint.prev.bin";

/// Which generation a loaded checkpoint came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    Latest,
    Previous,
}

/// A checkpoint that passed validation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoadedCheckpoint {
    pub payload: Vec<u8>,
    pub which: Which,
    /// Why the latest generation was not used, if it was not (for the user).
    pub warnings: Vec<String>,
}

/// What is wrong with a checkpoint file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CheckpointDefect {
    #[error("file is missing")]
    Missing,
    #[error("cannot be read: {0}")]
    Unreadable(String),
    #[error("truncated header: {0} bytes, need {HEADER_LEN}")]
    ShortHeader(usize),
    #[error("bad magic {0:02x?}, expected \"SANDCKPT\"")]
    BadMagic([u8; 8]),
    #[error("unsupported format version {0} (this build reads {FORMAT_VERSION})")]
    UnsupportedVersion(u32),
    #[error("length mismatch: header says {HEADER_LEN} + {declared} bytes, file has {actual}")]
    LengthMismatch { declared: u64, actual: u64 },
    #[error("crc mismatch: stored {stored:08x}, payload has {computed:08x}")]
    CrcMismatch { stored: u32, computed: u32 },
}

/// The header of a checkpoint holding `payload`.
pub fn encode_header(payload: &[u8]) -> [u8; HEADER_LEN] {
    let mut header = [0u8; HEADER_LEN];
    header[0..8].copy_from_slice(&MAGIC);
    header[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    header[12..20].copy_from_slice(&(payload.len() as u64).to_le_bytes());
    header[20..24].copy_from_slice(&crc32fast::hash(payload).to_le_bytes());
    header
}

/// A complete checkpoint file's bytes.
pub fn encode(payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(HEADER_LEN + payload.len());
    bytes.extend_from_slice(&encode_header(payload));
    bytes.extend_from_slice(payload);
    bytes
}

/// Checks magic, version and that the file is exactly as long as the header says; returns the
/// stored CRC. `file_len` is the length of the whole file.
fn check_header(header: &[u8], file_len: u64) -> Result<u32, CheckpointDefect> {
    if header.len() < HEADER_LEN {
        return Err(CheckpointDefect::ShortHeader(header.len()));
    }
    let magic: [u8; 8] = header[0..8].try_into().expect("8 bytes");
    if magic != MAGIC {
        return Err(CheckpointDefect::BadMagic(magic));
    }
    let version = u32::from_le_bytes(header[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(CheckpointDefect::UnsupportedVersion(version));
    }
    let declared = u64::from_le_bytes(header[12..20].try_into().expect("8 bytes"));
    if Some(file_len) != declared.checked_add(HEADER_LEN as u64) {
        return Err(CheckpointDefect::LengthMismatch { declared, actual: file_len });
    }
    Ok(u32::from_le_bytes(header[20..24].try_into().expect("4 bytes")))
}

/// Validates a complete checkpoint file and returns its payload.
pub fn decode(bytes: &[u8]) -> Result<&[u8], CheckpointDefect> {
    let stored = check_header(bytes, bytes.len() as u64)?;
    let payload = &bytes[HEADER_LEN..];
    let computed = crc32fast::hash(payload);
    if computed != stored {
        return Err(CheckpointDefect::CrcMismatch { stored, computed });
    }
    Ok(payload)
}

/// The two checkpoint generations of one job directory.
#[derive(Debug, Clone)]
pub struct CheckpointStore {
    dir: PathBuf,
}

impl CheckpointStore {
    /// A store in `job_dir` (created on the first save).
    pub fn new(job_dir: impl Into<PathBuf>) -> Self {
        CheckpointStore { dir: job_dir.into() }
    }

    /// The job directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Path of the latest generation.
    pub fn latest_path(&self) -> PathBuf {
        self.dir.join(LATEST_FILE)
    }

    /// Path of the previous generation.
    pub fn previous_path(&self) -> PathBuf {
        self.dir.join(PREVIOUS_FILE)
    }

    /// Saves `payload` as the latest generation; the old latest becomes the previous one. See
    /// the module docs for why a kill at any point leaves a valid checkpoint.
    pub fn save(&self, payload: &[u8]) -> Result<()> {
        fs::create_dir_all(&self.dir).map_err(|e| StoreError::io("creating", &self.dir, e))?;
        let (latest, previous) = (self.latest_path(), self.previous_path());

        // 1. The new generation, complete and on disk, under a name nobody reads.
        let mut temp = TempFile::new_for(&latest)?;
        {
            use std::io::Write;
            let file = temp.file();
            file.write_all(&encode_header(payload))
                .and_then(|()| file.write_all(payload))
                .map_err(|e| StoreError::io("writing", &latest, e))?;
        }
        temp.sync()?;

        // 2. Rotate, unless there is nothing (sound) to keep.
        if self.latest_looks_complete()? {
            rename_durable(&latest, &previous)?;
        }

        // 3. Publish.
        temp.commit(&latest)
    }

    /// Cheap check of the current latest generation (header and length, not the CRC): is it
    /// worth keeping as the previous generation?
    fn latest_looks_complete(&self) -> Result<bool> {
        let path = self.latest_path();
        let mut file = match fs::File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(StoreError::io("opening", &path, e)),
        };
        let len = file.metadata().map_err(|e| StoreError::io("stat", &path, e))?.len();
        let mut header = Vec::with_capacity(HEADER_LEN);
        (&mut file)
            .take(HEADER_LEN as u64)
            .read_to_end(&mut header)
            .map_err(|e| StoreError::io("reading", &path, e))?;
        Ok(check_header(&header, len).is_ok())
    }

    /// Loads the newest valid checkpoint: the latest, or the previous one (with a warning naming
    /// the latest file and its defect) if the latest is missing or damaged. `Ok(None)` when no
    /// checkpoint exists; an error when files exist but none is valid.
    pub fn load(&self) -> Result<Option<LoadedCheckpoint>> {
        let (latest, previous) = (self.latest_path(), self.previous_path());
        let latest_defect = match read_checkpoint(&latest) {
            Ok(payload) => {
                return Ok(Some(LoadedCheckpoint {
                    payload,
                    which: Which::Latest,
                    warnings: vec![],
                }))
            }
            Err(defect) => defect,
        };
        match read_checkpoint(&previous) {
            Ok(payload) => {
                let warning = format!(
                    "{}: {latest_defect}; resumed from the previous checkpoint {}",
                    latest.display(),
                    previous.display()
                );
                Ok(Some(LoadedCheckpoint {
                    payload,
                    which: Which::Previous,
                    warnings: vec![warning],
                }))
            }
            Err(CheckpointDefect::Missing) if latest_defect == CheckpointDefect::Missing => {
                Ok(None)
            }
            Err(previous_defect) => Err(StoreError::NoUsableCheckpoint {
                dir: self.dir.clone(),
                latest: format!("{}: {latest_defect}", latest.display()),
                previous: format!("{}: {previous_defect}", previous.display()),
            }),
        }
    }

    /// Removes both generations (and stray checkpoint temporaries) once the job is complete.
    pub fn clear(&self) -> Result<()> {
        // Previous first: a kill in between leaves the latest, still a valid state.
        for path in [self.previous_path(), self.latest_path()] {
            remove_if_present(&path)?;
        }
        if let Ok(entries) = fs::read_dir(&self.dir) {
            let prefix = format!(".{LATEST_FILE}");
            for entry in entries.flatten() {
                let name = entry.file_name();
                let name = name.to_string_lossy();
                if name.starts_with(&prefix) && is_temporary_name(&name) {
                    remove_if_present(&entry.path())?;
                }
            }
        }
        if self.dir.exists() {
            sync_dir(&self.dir)?;
        }
        Ok(())
    }
}

fn remove_if_present(path: &Path) -> Result<()> {
    match fs::remove_file(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::NotFound => Ok(()),
        Err(e) => Err(StoreError::io("removing", path, e)),
    }
}

/// Reads and validates one checkpoint file.
fn read_checkpoint(path: &Path) -> Result<Vec<u8>, CheckpointDefect> {
    let mut bytes = match fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == ErrorKind::NotFound => return Err(CheckpointDefect::Missing),
        Err(e) => return Err(CheckpointDefect::Unreadable(e.to_string())),
    };
    decode(&bytes)?;
    bytes.drain(..HEADER_LEN);
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_decode_names_every_defect() {
        let good = encode(b"payload");
        assert_eq!(decode(&good).unwrap(), b"payload");
        assert_eq!(decode(&good[..10]), Err(CheckpointDefect::ShortHeader(10)));
        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(decode(&bad), Err(CheckpointDefect::BadMagic(_))));
        let mut bad = good.clone();
        bad[8] = 2;
        assert_eq!(decode(&bad), Err(CheckpointDefect::UnsupportedVersion(2)));
        assert_eq!(
            decode(&good[..good.len() - 1]),
            Err(CheckpointDefect::LengthMismatch { declared: 7, actual: 30 })
        );
        let mut bad = good.clone();
        bad[HEADER_LEN] ^= 1;
        assert!(matches!(decode(&bad), Err(CheckpointDefect::CrcMismatch { .. })));
        // A length field near u64::MAX must not overflow.
        let mut bad = good;
        bad[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(decode(&bad), Err(CheckpointDefect::LengthMismatch { .. })));
    }
}
