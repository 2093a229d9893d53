//! Where results come from: code version and git commit, host, wall-clock times.

use std::sync::OnceLock;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

/// The code that produced a result.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CodeVersion {
    /// The crate version (`CARGO_PKG_VERSION`).
    pub version: String,
    /// Git commit the binary was built from (`-dirty` appended when its sources had
    /// uncommitted changes), if known: `SANDPILE_GIT_COMMIT` at build time, else what the
    /// build script read from git (`build.rs`). Never read at run time: a binary copied away
    /// or run from a checkout that has moved on would name the wrong commit.
    pub git_commit: Option<String>,
}

impl CodeVersion {
    /// The version of this build (computed once per process).
    pub fn current() -> &'static CodeVersion {
        static CURRENT: OnceLock<CodeVersion> = OnceLock::new();
        CURRENT.get_or_init(|| CodeVersion {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            git_commit: option_env!("SANDPILE_GIT_COMMIT")
                .or(option_env!("SANDPILE_BUILD_COMMIT"))
                .map(str::to_owned),
        })
    }

    /// One-line form, `sandpile 0.1.0 (git 0123abcd…)`, stored in Parquet metadata.
    pub fn label(&self) -> String {
        match &self.git_commit {
            Some(commit) => format!("sandpile {} (git {commit})", self.version),
            None => format!("sandpile {}", self.version),
        }
    }
}

/// Environment variable that replaces the system's host name in locks and records (tests that
/// simulate a second host; nodes that all report one name).
pub const HOST_NAME_ENV: &str = "SANDPILE_HOST_NAME";

/// Name of this host: `SANDPILE_HOST_NAME` if set and not empty, else the system's.
pub fn host_name() -> String {
    match std::env::var(HOST_NAME_ENV) {
        Ok(name) if !name.trim().is_empty() => name.trim().to_owned(),
        _ => gethostname::gethostname().to_string_lossy().into_owned(),
    }
}

/// The current time as RFC 3339 UTC with milliseconds.
pub fn now_rfc3339() -> String {
    rfc3339(SystemTime::now())
}

/// `t` as RFC 3339 UTC with milliseconds, e.g. `2026-03-01T12:34:56.789Z`.
pub fn rfc3339(t: SystemTime) -> String {
    let (secs, millis) = match t.duration_since(UNIX_EPOCH) {
        Ok(d) => (d.as_secs() as i64, d.subsec_millis()),
        Err(e) => {
            // Before 1970: floor to the second below.
            let d = e.duration();
            let (s, ms) = (d.as_secs() as i64, d.subsec_millis());
            if ms == 0 {
                (-s, 0)
            } else {
                (-s - 1, 1000 - ms)
            }
        }
    };
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Proleptic Gregorian (year, month, day) of the day `days` after 1970-01-01.
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    // Shift the epoch to 0000-03-01 so that leap days end a (400-year) era's year.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097); // day of era, [0, 146096]
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365; // [0, 399]
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // day of year from March 1st, [0, 365]
    let mp = (5 * doy + 2) / 153; // month from March, [0, 11]
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn rfc3339_known_instants() {
        let at = |s: u64, ms: u64| rfc3339(UNIX_EPOCH + Duration::from_millis(s * 1000 + ms));
        assert_eq!(at(0, 0), "1970-01-01T00:00:00.000Z");
        assert_eq!(at(951_782_400, 5), "2000-02-29T00:00:00.005Z");
        assert_eq!(at(1_709_210_096, 789), "2024-02-29T12:34:56.789Z");
        assert_eq!(at(4_102_444_799, 999), "2099-12-31T23:59:59.999Z");
        assert_eq!(rfc3339(UNIX_EPOCH - Duration::from_millis(1)), "1969-12-31T23:59:59.999Z");
    }

    /// Built from a git checkout, the binary names the commit it was built from (the build
    /// script's reading, not the checkout's state when it runs). Outside a checkout (a source
    /// archive) there is nothing to compare.
    #[test]
    fn the_commit_is_the_one_built_from() {
        let head = std::process::Command::new("git")
            .args(["-C", env!("CARGO_MANIFEST_DIR"), "rev-parse", "HEAD"])
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
        let Some(head) = head else { return };
        if option_env!("SANDPILE_GIT_COMMIT").is_some() {
            return;
        }
        let commit = CodeVersion::current().git_commit.clone().expect("a commit");
        assert!(commit == head || commit == format!("{head}-dirty"), "{commit} vs HEAD {head}");
        assert!(CodeVersion::current().label().contains(&commit[..12]));
    }
}
