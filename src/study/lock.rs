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
//! 2. **Busy or stale, this host**: if the file exists and names *this* host, it is stale when
//!    its advisory lock can be taken (its holder is dead), and the holder line is complete (or
//!    the file is older than [`INCOMPLETE_GRACE`]: a holder killed between steps 1a and 1b). The
//!    process that got the advisory lock then owns the file: it checks that the path still names
//!    the inode it locked (a holder may have released it meanwhile) and rewrites the holder line.
//!    Two processes recovering the same stale lock race for the advisory lock, which only one
//!    gets.
//! 3. **Lease** (any host): the holder rewrites its line every lease period ([`lease_period`],
//!    30 s, or `SANDPILE_LOCK_LEASE_SECS`) from a background thread, which updates the file's
//!    modification time. A pid means nothing on another host, so a lock of another host is
//!    busy while its file was modified less than [`LEASE_PERIODS`] periods ago; after that its
//!    holder is taken to be dead (a failed node, an out-of-memory kill) and the lock is taken
//!    over as in 2 (advisory lock, same inode, holder line rewritten), and the taker says so
//!    ([`JobLock::recovery_message`]). The comparison is of the file's modification time (set
//!    by the file server on shared file systems) with this host's clock: the lease of 4 × 30 s
//!    is far longer than the clock skew of a cluster's nodes.
//! 4. **Release** (drop): stop the refresher, remove the file while still holding the advisory
//!    lock, then close it.
//!
//! The host name is the system's, or `SANDPILE_HOST_NAME` when set (see
//! [`super::provenance::host_name`]; tests simulate a second host with it).

use std::fs::{self, File, OpenOptions};
use std::io::{ErrorKind, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

use super::provenance::{host_name, now_rfc3339};

/// File name of a job's lock.
pub const LOCK_FILE: &str = "job.lock";

/// How long a lock file without a complete holder line counts as being set up.
pub const INCOMPLETE_GRACE: Duration = Duration::from_secs(30);

/// Environment variable: the lease period in seconds (default 30).
pub const LEASE_PERIOD_ENV: &str = "SANDPILE_LOCK_LEASE_SECS";

/// Default time between refreshes of a held lock.
pub const DEFAULT_LEASE_PERIOD: Duration = Duration::from_secs(30);

/// A lock of another host not refreshed for this many lease periods may be taken over.
pub const LEASE_PERIODS: u32 = 4;

/// Time between refreshes of a held lock: `SANDPILE_LOCK_LEASE_SECS` (seconds > 0) if set and
/// valid, else [`DEFAULT_LEASE_PERIOD`]. Every process sharing an output must use the same.
pub fn lease_period() -> Duration {
    std::env::var(LEASE_PERIOD_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .and_then(|s| Duration::try_from_secs_f64(s).ok())
        .unwrap_or(DEFAULT_LEASE_PERIOD)
}

/// Age after which a lock of another host counts as abandoned.
pub fn lease_expiry() -> Duration {
    lease_period() * LEASE_PERIODS
}

/// Who holds a lock.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Holder {
    pub pid: u32,
    pub host: String,
    /// RFC 3339.
    pub started: String,
    /// Last refresh of the lease (RFC 3339, the holder's clock); absent in locks written
    /// before leases.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refreshed: Option<String>,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "pid {} on {} since {}", self.pid, self.host, self.started)
    }
}

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// A live process holds it (or a process of another host whose lease is current).
    #[error("{}", describe_busy(path, holder.as_ref(), *lease_age))]
    Busy {
        path: PathBuf,
        holder: Option<Holder>,
        other_host: bool,
        /// Another host's lock: time since its last refresh.
        lease_age: Option<Duration>,
    },
    #[error("lock {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

fn describe_busy(path: &Path, holder: Option<&Holder>, lease_age: Option<Duration>) -> String {
    let who =
        holder.map_or_else(|| "a process that is still writing it".to_owned(), |h| h.to_string());
    let mut text = format!("{} is held by {who}", path.display());
    if let Some(age) = lease_age {
        text.push_str(&format!(
            " (another host; its lease was refreshed {:.0} s ago, and it is taken over once \
             not refreshed for {:.0} s)",
            age.as_secs_f64(),
            lease_expiry().as_secs_f64()
        ));
    }
    text
}

/// A held job lock; dropping it releases it. While held, a background thread refreshes its
/// lease every [`lease_period`].
#[derive(Debug)]
pub struct JobLock {
    path: PathBuf,
    file: Option<File>,
    /// Set when the lock was taken over from a dead holder.
    pub recovered_from: Option<Holder>,
    /// Set when the dead holder was of another host: how long its lease had gone without a
    /// refresh.
    pub lease_unrefreshed: Option<Duration>,
    refresher: Option<Refresher>,
}

/// The thread that refreshes a held lock; it stops when the sender is dropped.
#[derive(Debug)]
struct Refresher {
    stop: mpsc::Sender<()>,
    thread: JoinHandle<()>,
}

impl Refresher {
    fn start(file: &File, path: &Path, holder: Holder) -> Result<Refresher, LockError> {
        let mut file = file.try_clone().map_err(io(path))?;
        let path = path.to_owned();
        let period = lease_period();
        let (stop, rx) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name("job-lock-lease".into())
            .spawn(move || {
                let mut holder = holder;
                while let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(period) {
                    holder.refreshed = Some(now_rfc3339());
                    // A failed refresh is retried next period; the lease allows for several.
                    let _ = write_line(&mut file, &path, &holder);
                }
            })
            .map_err(|source| LockError::Io { path: PathBuf::from(LEASE_THREAD), source })?;
        Ok(Refresher { stop, thread })
    }

    fn stop(self) {
        drop(self.stop);
        let _ = self.thread.join();
    }
}

/// What an error of spawning the refresher names instead of a file.
const LEASE_THREAD: &str = "(the thread refreshing the lock's lease)";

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

/// Writes this process's holder line; returns it.
fn write_holder(file: &mut File, path: &Path) -> Result<Holder, LockError> {
    let now = now_rfc3339();
    let holder = Holder {
        pid: std::process::id(),
        host: host_name(),
        started: now.clone(),
        refreshed: Some(now),
    };
    write_line(file, path, &holder)?;
    Ok(holder)
}

/// Replaces the file's content by the holder line (written over the old one, then cut to
/// length, so that the file is never empty), which also updates its modification time.
fn write_line(file: &mut File, path: &Path, holder: &Holder) -> Result<(), LockError> {
    let mut line = serde_json::to_string(holder).expect("serialises");
    line.push('\n');
    file.rewind().map_err(io(path))?;
    file.write_all(line.as_bytes()).map_err(io(path))?;
    file.set_len(line.len() as u64).map_err(io(path))?;
    file.sync_all().map_err(io(path))
}

/// Time since the file was last modified (zero if in the future; `None` if unknown).
fn age(file: &File) -> Option<Duration> {
    let modified = file.metadata().and_then(|m| m.modified()).ok()?;
    Some(SystemTime::now().duration_since(modified).unwrap_or(Duration::ZERO))
}

/// For a lock of another host: how long its lease has been expired for, if it has.
fn expired_lease(file: &File) -> Option<Duration> {
    age(file).filter(|a| *a > lease_expiry())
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
        let busy = |holder, other_host, lease_age| LockError::Busy {
            path: path.clone(),
            holder,
            other_host,
            lease_age,
        };
        // A few rounds: a holder may release between our looking and our locking.
        for _ in 0..8 {
            match OpenOptions::new().read(true).write(true).create_new(true).open(&path) {
                Ok(mut file) => {
                    // Blocking: others only hold a fresh file's advisory lock for an instant
                    // (a probe, or a recovery attempt that sees an incomplete, young file).
                    fs4::FileExt::lock(&file).map_err(io(&path))?;
                    let me = write_holder(&mut file, &path)?;
                    return JobLock::held(path.clone(), file, me, None, None);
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
            let other_host = holder.as_ref().is_some_and(|h| h.host != host_name());
            if other_host && expired_lease(&file).is_none() {
                return Err(busy(holder, true, age(&file)));
            }
            if !try_flock(&file, &path)? {
                return Err(busy(holder, other_host, other_host.then(|| age(&file)).flatten()));
            }
            // The holder is dead (or is between create and lock, if the line is incomplete).
            let holder = read_holder(&mut file);
            if holder.is_none() && !older_than(&file, INCOMPLETE_GRACE) {
                let _ = fs4::FileExt::unlock(&file);
                return Err(busy(None, false, None));
            }
            let other_host = holder.as_ref().is_some_and(|h| h.host != host_name());
            // For another host's lock, checked again under the advisory lock (its holder may
            // have refreshed meanwhile): how long its lease went without a refresh.
            let unrefreshed = match (other_host, expired_lease(&file)) {
                (false, _) => None,
                (true, Some(age)) => Some(age),
                (true, None) => {
                    let _ = fs4::FileExt::unlock(&file);
                    return Err(busy(holder, true, age(&file)));
                }
            };
            if !same_file(&file, &path) {
                continue; // released and maybe re-created meanwhile: look again
            }
            let me = write_holder(&mut file, &path)?;
            return JobLock::held(path.clone(), file, me, holder, unrefreshed);
        }
        Err(busy(None, false, None))
    }

    /// The lock, held: starts the lease refresher.
    fn held(
        path: PathBuf,
        file: File,
        me: Holder,
        recovered_from: Option<Holder>,
        lease_unrefreshed: Option<Duration>,
    ) -> Result<JobLock, LockError> {
        let refresher = Some(Refresher::start(&file, &path, me)?);
        Ok(JobLock { path, file: Some(file), recovered_from, lease_unrefreshed, refresher })
    }

    /// What to tell the user when the lock was taken over from a dead holder: `None` if it
    /// was free.
    pub fn recovery_message(&self) -> Option<String> {
        let holder = self.recovered_from.as_ref()?;
        Some(match self.lease_unrefreshed {
            None => format!("recovered the stale lock of {holder} (that process is dead)"),
            Some(age) => format!(
                "took over the lock of {holder}: another host, whose lease was not refreshed \
                 for {:.0} s (more than {LEASE_PERIODS} periods of {:.0} s), so that process \
                 is taken to be dead (node failure or kill)",
                age.as_secs_f64(),
                lease_period().as_secs_f64()
            ),
        })
    }

    /// The holder of the lock of `dir` if a live process holds it (`Some(None)`: held, holder
    /// line unreadable), without taking it over. A lock of another host counts as held.
    pub fn probe(dir: &Path) -> Option<Option<Holder>> {
        let path = dir.join(LOCK_FILE);
        let mut file = OpenOptions::new().read(true).write(true).open(&path).ok()?;
        let holder = read_holder(&mut file);
        if holder.as_ref().is_some_and(|h| h.host != host_name()) {
            // Another host's: held while its lease is current.
            return expired_lease(&file).is_none().then_some(holder);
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

    /// Stops refreshing and closes the lock without removing its file, as a killed process
    /// would (tests of stale-lock recovery and of resume after SIGKILL).
    pub fn abandon(mut self) {
        if let Some(r) = self.refresher.take() {
            r.stop();
        }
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
        if let Some(r) = self.refresher.take() {
            r.stop();
        }
        if let Some(file) = self.file.take() {
            // Remove while still holding the advisory lock, then close.
            let _ = fs::remove_file(&self.path);
            drop(file);
        }
    }
}
