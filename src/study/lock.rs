//! Per-job lock files: two `study run` processes on one output (on one host, or on several
//! hosts sharing the file system) never run the same job at once.
//!
//! # Protocol
//!
//! The lock is the file `<job dir>/job.lock`, holding one JSON line `{pid, host, started}`.
//!
//! 1. **Acquire**: create it with `create_new` (`O_CREAT|O_EXCL`, atomic also on NFS), then take
//!    an advisory exclusive lock (`flock`, via fs4) on the open file and write the holder line.
//!    The advisory lock is what tells a live holder from a dead one: the kernel drops it when the
//!    holder's process dies, however it dies.
//! 2. **Busy or stale**: if the file exists, it is stale only when it names *this* host and its
//!    advisory lock can be taken (its holder is dead), and the holder line is complete (or the
//!    file is older than [`INCOMPLETE_GRACE`]: a holder killed between steps 1a and 1b). The
//!    process that got the advisory lock then owns the file: it checks that the path still names
//!    the inode it locked (a holder may have released it meanwhile) and rewrites the holder line.
//!    Two processes recovering the same stale lock race for the advisory lock, which only one
//!    gets. A lock of another host is never taken over (its pid means nothing here): the error
//!    says which file to remove once that process is known to be dead.
//! 3. **Release** (drop): remove the file while still holding the advisory lock, then close it.

use std::fs::{self, File, OpenOptions};
use std::io::{ErrorKind, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

use super::provenance::{host_name, now_rfc3339};

/// File name of a job's lock.
pub const LOCK_FILE: &str = "job.lock";

/// How long a lock file without a complete holder line counts as being set up.
pub const INCOMPLETE_GRACE: Duration = Duration::from_secs(30);

/// Who holds a lock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Holder {
    pub pid: u32,
    pub host: String,
    /// RFC 3339.
    pub started: String,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} on {} since {}", self.pid, self.host, self.started)
    }
}

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// A live process holds it (or a process of another host, alive or not).
    #[error("{} is held by {}", path.display(), holder.as_ref().map_or_else(|| "a process that is still writing it".to_owned(), |h| h.to_string()))]
    Busy { path: PathBuf, holder: Option<Holder>, other_host: bool },
    #[error("lock {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// A held job lock; dropping it releases it.
#[derive(Debug)]
pub struct JobLock {
    path: PathBuf,
    file: Option<File>,
    /// Set when the lock was taken over from a dead holder.
    pub recovered_from: Option<Holder>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LockError + '_ {
    move |source| LockError::Io { path: path.to_owned(), source }
}

/// Takes the advisory lock without blocking: `Ok(true)` if taken.
fn try_flock(file: &File, path: &Path) -> Result<bool, LockError> {
    match fs4::FileExt::try_lock(file) {
        Ok(()) => Ok(true),
        Err(fs4::TryLockError::WouldBlock) => Ok(false),
        Err(fs4::TryLockError::Error(e)) => Err(io(path)(e)),
    }
}

/// The holder line of a lock file, if complete.
fn read_holder(file: &mut File) -> Option<Holder> {
    let mut text = String::new();
    file.rewind().ok()?;
    file.read_to_string(&mut text).ok()?;
    serde_json::from_str(text.trim()).ok()
}

fn write_holder(file: &mut File, path: &Path) -> Result<(), LockError> {
    let holder = Holder { pid: std::process::id(), host: host_name(), started: now_rfc3339() };
    let mut line = serde_json::to_string(&holder).expect("serialises");
    line.push('\n');
    file.set_len(0).map_err(io(path))?;
    file.rewind().map_err(io(path))?;
    file.write_all(line.as_bytes()).map_err(io(path))?;
    file.sync_all().map_err(io(path))
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

impl JobLock {
    /// Takes the lock of the job directory `dir` (which must exist), recovering a stale lock
    /// of a dead local process.
    pub fn acquire(dir: &Path) -> Result<JobLock, LockError> {
        let path = dir.join(LOCK_FILE);
        // A few rounds: a holder may release between our looking and our locking.
        for _ in 0..8 {
            match OpenOptions::new().read(true).write(true).create_new(true).open(&path) {
                Ok(mut file) => {
                    // Blocking: others only hold a fresh file's advisory lock for an instant
                    // (a probe, or a recovery attempt that sees an incomplete, young file).
                    fs4::FileExt::lock(&file).map_err(io(&path))?;
                    write_holder(&mut file, &path)?;
                    return Ok(JobLock { path, file: Some(file), recovered_from: None });
                }
                Err(e) if e.kind() == ErrorKind::AlreadyExists => {}
                Err(e) => return Err(io(&path)(e)),
            }
            let mut file = match OpenOptions::new().read(true).write(true).open(&path) {
                Ok(f) => f,
                Err(e) if e.kind() == ErrorKind::NotFound => continue, // released meanwhile
                Err(e) => return Err(io(&path)(e)),
            };
            let holder = read_holder(&mut file);
            if let Some(h) = holder.as_ref().filter(|h| h.host != host_name()) {
                return Err(LockError::Busy { path, holder: Some(h.clone()), other_host: true });
            }
            if !try_flock(&file, &path)? {
                return Err(LockError::Busy { path, holder, other_host: false });
            }
            // The holder is dead (or is between create and lock, if the line is incomplete).
            let holder = read_holder(&mut file);
            if holder.is_none() && !older_than(&file, INCOMPLETE_GRACE) {
                return Err(LockError::Busy { path, holder: None, other_host: false });
            }
            if !same_file(&file, &path) {
                continue; // released and maybe re-created meanwhile: look again
            }
            write_holder(&mut file, &path)?;
            return Ok(JobLock { path, file: Some(file), recovered_from: holder });
        }
        Err(LockError::Busy { path, holder: None, other_host: false })
    }

    /// The holder of the lock of `dir` if a live process holds it (`Some(None)`: held, holder
    /// line unreadable), without taking it over. A lock of another host counts as held.
    pub fn probe(dir: &Path) -> Option<Option<Holder>> {
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new().read(true).write(true).open(&path).ok()?;
        let holder = read_holder(&mut file);
        if holder.as_ref().is_some_and(|h| h.host != host_name()) {
            return Some(holder);
        }
        match try_flock(&file, &path) {
            Ok(false) => Some(holder),
            Ok(true) => {
                let _ = fs4::FileExt::unlock(&file);
                None
            }
            Err(_) => Some(holder),
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes the lock without removing its file, as a killed process would (tests of stale-lock
    /// recovery and of resume after SIGKILL).
    pub fn abandon(mut self) {
        drop(self.file.take());
    }
}

fn older_than(file: &File, age: Duration) -> bool {
    file.metadata()
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| SystemTime::now().duration_since(t).ok())
        .is_some_and(|a| a > age)
}

impl Drop for JobLock {
    fn drop(&mut self) {
        if let Some(file) = self.file.take() {
            // Remove while still holding the advisory lock, then close.
            let _ = fs::remove_file(&self.path);
            drop(file);
        }
    }
}
