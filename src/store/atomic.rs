//! Atomic file replacement: write a temporary, fsync it, rename it over the target, fsync the
//! directory.
//!
//! Temporaries live in the target's directory (a rename is only atomic within one file system)
//! and are named `.<target name>.tmp-<pid>-<n>`. The leading dot matters: pyarrow, polars
//! (`pl.scan_parquet(dir)`) and most globbing tools skip hidden files, so a temporary left by a
//! killed process never poisons a directory scan. [`remove_stale_temporaries`] sweeps them.
//!
//! After a crash a reader sees either the complete old file or the complete new file:
//! `rename(2)` replaces the directory entry atomically, the data was fsynced before the rename,
//! and the directory is fsynced after it so the rename itself survives a power cut.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::{Result, StoreError};

/// Marker between the target name and the pid in a temporary's name.
const TEMP_MARKER: &str = ".tmp-";

/// Makes temporaries of one process unique.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// A dot-prefixed temporary file next to its future target. Dropped without
/// [`commit`](Self::commit), it removes itself, so a failed write leaves nothing behind.
#[derive(Debug)]
pub struct TempFile {
    path: PathBuf,
    file: Option<File>,
    synced: bool,
}

impl TempFile {
    /// Creates (exclusively) a new temporary in the directory of `target`.
    pub fn new_for(target: &Path) -> Result<Self> {
        let dir = parent_dir(target);
        let name = target
            .file_name()
            .ok_or_else(|| StoreError::inconsistent(target, "target path has no file name"))?;
        let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp_name =
            format!(".{}{TEMP_MARKER}{}-{n}", name.to_string_lossy(), std::process::id());
        let path = dir.join(temp_name);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| StoreError::io("creating temporary", &path, e))?;
        Ok(TempFile { path, file: Some(file), synced: false })
    }

    /// Where the temporary lives.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open temporary, for writing.
    pub fn file(&mut self) -> &mut File {
        self.synced = false;
        self.file.as_mut().expect("TempFile used after commit")
    }

    /// Flushes the temporary's data to stable storage (idempotent until the next write).
    pub fn sync(&mut self) -> Result<()> {
        if !self.synced {
            let file = self.file.as_mut().expect("TempFile used after commit");
            file.flush().map_err(|e| StoreError::io("flushing", &self.path, e))?;
            file.sync_all().map_err(|e| StoreError::io("fsyncing", &self.path, e))?;
            self.synced = true;
        }
        Ok(())
    }

    /// Fsyncs the temporary, renames it over `target` and fsyncs the directory. On error the
    /// temporary is removed and `target` is untouched (or already replaced, if only the final
    /// directory fsync failed).
    pub fn commit(mut self, target: &Path) -> Result<()> {
        self.sync()?;
        drop(self.file.take());
        rename_durable(&self.path, target)?;
        // Renamed: nothing left to clean up.
        self.path = PathBuf::new();
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        drop(self.file.take());
        if !self.path.as_os_str().is_empty() {
            // Best effort: a leftover dot-file is harmless and swept by
            // `remove_stale_temporaries`.
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// Atomically replaces `path` with `bytes`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |file| {
        file.write_all(bytes).map_err(|e| StoreError::io("writing", path, e))
    })
}

/// Atomically replaces `path` with whatever `write` writes into the (empty, temporary) file.
///
/// `write` must flush any buffering it adds (e.g. `BufWriter::into_inner`); the file itself is
/// fsynced here. If `write` fails, the temporary is removed, `path` is untouched, and the
/// closure's error is returned.
pub fn write_atomic_with<T, E, F>(path: &Path, write: F) -> Result<T, E>
where
    F: FnOnce(&mut File) -> Result<T, E>,
    E: From<StoreError>,
{
    let mut temp = TempFile::new_for(path)?;
    let value = write(temp.file())?;
    temp.commit(path)?;
    Ok(value)
}

/// Removes dot-temporaries (`.<name>.tmp-…`) left in `dir` by killed writers; returns what was
/// removed, sorted. Only call this when no writer is active in `dir` (e.g. at job start, under
/// the job's lock): it cannot tell a live writer's temporary from a dead one's.
pub fn remove_stale_temporaries(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = fs::read_dir(dir).map_err(|e| StoreError::io("listing", dir, e))?;
    let mut removed = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| StoreError::io("listing", dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !is_temporary_name(&name) {
            continue;
        }
        let file_type = entry.file_type().map_err(|e| StoreError::io("stat", entry.path(), e))?;
        if file_type.is_file() {
            let path = entry.path();
            match fs::remove_file(&path) {
                Ok(()) => removed.push(path),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(StoreError::io("removing stale temporary", path, e)),
            }
        }
    }
    removed.sort();
    Ok(removed)
}

/// True for names this module gives its temporaries.
pub fn is_temporary_name(name: &str) -> bool {
    name.starts_with('.') && name.contains(TEMP_MARKER)
}

/// Renames `from` to `to` (replacing `to`) and fsyncs the directory of `to`.
pub(crate) fn rename_durable(from: &Path, to: &Path) -> Result<()> {
    fs::rename(from, to).map_err(|e| StoreError::io("renaming into place", to, e))?;
    sync_dir(parent_dir(to))
}

/// Fsyncs a directory so that renames and removals in it are durable. A no-op where
/// directories cannot be opened (non-Unix).
pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| StoreError::io("fsyncing directory", dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// The directory a path lives in (`.` for a bare file name).
pub(crate) fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}
