//! The resources and accounting asked of Slurm ([`SlurmOptions`]), their checks, and the check
//! on paths that go into a batch script ([`check_path`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Result, SlurmError};

/// The resources and accounting asked of Slurm; every field is optional, as on the command line
/// of `study slurm`. Check with [`SlurmOptions::validate`] before generating scripts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmOptions {
    /// `--job-name`; the reducer gets `<job_name>-reduce`.
    pub job_name: String,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time`, in any of Slurm's forms (`MM`, `MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM:SS`, ...).
    pub time: Option<String>,
    /// `--cpus-per-task`.
    pub cpus_per_task: Option<u32>,
    /// `--mem`, e.g. `4G`, `1500M`.
    pub mem: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// Further `sbatch` options, one token per element (see [`split_extra`] for `--extra '...'`);
    /// written as `#SBATCH` lines after the ones above, so they win over them.
    pub extra: Vec<String>,
    /// At most this many array tasks at once: the `%limit` of `--array`.
    pub array_limit: Option<usize>,
    /// Seconds before the time limit at which Slurm sends SIGUSR1 to the task
    /// (`--signal=B:USR1@<lead>`); 0 leaves `--signal` out.
    pub signal_lead_secs: u32,
}

impl Default for SlurmOptions {
    fn default() -> Self {
        SlurmOptions {
            job_name: "sandpile".to_owned(),
            partition: None,
            time: None,
            cpus_per_task: None,
            mem: None,
            account: None,
            extra: Vec::new(),
            array_limit: None,
            signal_lead_secs: 120,
        }
    }
}

/// `sbatch` options that the generated scripts set themselves: `extra` may not override them.
const RESERVED: &[&str] = &[
    "--array",
    "-a",
    "--dependency",
    "-d",
    "--wrap",
    "--parsable",
    "--output",
    "-o",
    "--error",
    "-e",
];

impl SlurmOptions {
    /// Refuses values that Slurm would reject or that would break the scripts: empty or
    /// multi-line values, malformed `--time`/`--mem`, a zero CPU count or array limit, `extra`
    /// tokens that do not start with an option or that set what the scripts own (`--array`,
    /// `--dependency`, `--output`, `--error`, `--wrap`, `--parsable`).
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &str, reason: String| {
            Err(SlurmError::InvalidOption { option: option.to_owned(), reason })
        };
        let single_line = [
            ("--job-name", Some(&self.job_name)),
            ("--partition", self.partition.as_ref()),
            ("--time", self.time.as_ref()),
            ("--mem", self.mem.as_ref()),
            ("--account", self.account.as_ref()),
        ];
        for (option, value) in single_line {
            if let Some(v) = value {
                if v.is_empty() || v.chars().any(|c| c.is_whitespace() || c.is_control()) {
                    return bad(option, format!("{v:?} is empty or holds white space"));
                }
            }
        }
        if let Some(t) = &self.time {
            if !is_slurm_time(t) {
                return bad(
                    "--time",
                    format!("{t:?} is not a Slurm time (HH:MM:SS, D-HH:MM, ...)"),
                );
            }
        }
        if let Some(m) = &self.mem {
            if !is_slurm_mem(m) {
                return bad("--mem", format!("{m:?} is not a memory size (e.g. 4G, 1500M)"));
            }
        }
        if self.cpus_per_task == Some(0) {
            return bad("--cpus-per-task", "must be at least 1".to_owned());
        }
        if self.array_limit == Some(0) {
            return bad("array limit", "must be at least 1".to_owned());
        }
        if let Some(first) = self.extra.first() {
            if !first.starts_with('-') {
                return bad("--extra", format!("{first:?} does not start with an option"));
            }
        }
        for token in &self.extra {
            if token.chars().any(|c| c == '\n' || c == '\r' || c == '\0') {
                return bad("--extra", format!("{token:?} holds a line break"));
            }
            if !token.starts_with('-') {
                continue; // the value of the option before it
            }
            let name = token.split('=').next().unwrap_or_default();
            let short =
                !token.starts_with("--") && token.get(..2).is_some_and(|s| RESERVED.contains(&s));
            if RESERVED.contains(&name) || short {
                return bad("--extra", format!("{name} is set by the generated scripts"));
            }
        }
        Ok(())
    }
}

/// `HH:MM:SS`-like forms Slurm accepts for `--time`: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`,
/// `D-H:M:S`, plus `INFINITE`/`UNLIMITED`.
fn is_slurm_time(t: &str) -> bool {
    if t.eq_ignore_ascii_case("infinite") || t.eq_ignore_ascii_case("unlimited") {
        return true;
    }
    let digits = |s: &str| !s.is_empty() && s.len() <= 9 && s.bytes().all(|b| b.is_ascii_digit());
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, t),
    };
    if let Some(d) = days {
        if !digits(d) {
            return false;
        }
    }
    let parts: Vec<&str> = rest.split(':').collect();
    let max_parts = 3;
    !parts.is_empty() && parts.len() <= max_parts && parts.iter().all(|p| digits(p))
}

/// A number with an optional `K`/`M`/`G`/`T` suffix, as `--mem` takes.
fn is_slurm_mem(m: &str) -> bool {
    let num = m.strip_suffix(['K', 'M', 'G', 'T', 'k', 'm', 'g', 't']).unwrap_or(m);
    !num.is_empty() && num.bytes().all(|b| b.is_ascii_digit())
}

/// Splits an `--extra '...'` string into tokens the way a POSIX shell would for plain words:
/// white space separates, single quotes keep everything literal, double quotes keep white space
/// (with `\"` and `\\` escapes), a backslash outside quotes escapes the next character. No
/// expansion of any kind.
pub fn split_extra(s: &str) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        match c {
            c if c.is_whitespace() => {
                if in_word {
                    out.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            '\'' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('\'') => break,
                        Some(c) => cur.push(c),
                        None => return Err(unterminated("'")),
                    }
                }
            }
            '"' => {
                in_word = true;
                loop {
                    match chars.next() {
                        Some('"') => break,
                        Some('\\') => match chars.next() {
                            Some(c @ ('"' | '\\' | '$' | '`')) => cur.push(c),
                            Some(c) => {
                                cur.push('\\');
                                cur.push(c);
                            }
                            None => return Err(unterminated("\"")),
                        },
                        Some(c) => cur.push(c),
                        None => return Err(unterminated("\"")),
                    }
                }
            }
            '\\' => {
                in_word = true;
                match chars.next() {
                    Some(c) => cur.push(c),
                    None => return Err(unterminated("\\")),
                }
            }
            c => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        out.push(cur);
    }
    Ok(out)
}

fn unterminated(what: &str) -> SlurmError {
    SlurmError::InvalidOption {
        option: "--extra".to_owned(),
        reason: format!("unterminated {what}"),
    }
}

/// Refuses a path that the scripts cannot carry: not absolute (tasks may start in another
/// directory, on another node), not UTF-8, or holding a line break, a NUL or a backslash (a
/// backslash turns off Slurm's `%A`/`%a` substitution in `--output`). Call it on the manifest,
/// the study executable and the output directory before generating scripts.
pub fn check_path(what: &'static str, path: &Path) -> Result<()> {
    let refuse = |reason| {
        Err(SlurmError::InvalidPath { what, path: path.to_string_lossy().into_owned(), reason })
    };
    let Some(s) = path.to_str() else { return refuse("not UTF-8") };
    if !path.is_absolute() {
        return refuse("not absolute");
    }
    if s.chars().any(|c| c == '\n' || c == '\r' || c == '\0') {
        return refuse("holds a line break or NUL");
    }
    if s.contains('\\') {
        return refuse("holds a backslash");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slurm::tests::{opts, p};

    #[test]
    fn validate_options() {
        opts().validate().unwrap();
        let ok_times = ["30", "30:00", "12:00:00", "2-00", "2-12:30", "2-12:30:00", "INFINITE"];
        for t in ok_times {
            SlurmOptions { time: Some(t.into()), ..opts() }.validate().unwrap();
        }
        for t in ["", "1h", "12:00:00:00", "a-1", "-1", "1:", "12 00"] {
            let o = SlurmOptions { time: Some(t.into()), ..opts() };
            assert!(o.validate().is_err(), "time {t:?}");
        }
        for m in ["4G", "1500M", "100", "2t"] {
            SlurmOptions { mem: Some(m.into()), ..opts() }.validate().unwrap();
        }
        for m in ["", "G", "4GB", "1.5G"] {
            assert!(SlurmOptions { mem: Some(m.into()), ..opts() }.validate().is_err(), "{m:?}");
        }
        assert!(SlurmOptions { cpus_per_task: Some(0), ..opts() }.validate().is_err());
        assert!(SlurmOptions { array_limit: Some(0), ..opts() }.validate().is_err());
        assert!(SlurmOptions { partition: Some("a b".into()), ..opts() }.validate().is_err());
        assert!(SlurmOptions { account: Some("a\nb".into()), ..opts() }.validate().is_err());
        let extra = |e: &str| SlurmOptions { extra: split_extra(e).unwrap(), ..opts() }.validate();
        extra("--qos=high --constraint 'a|b' -C x --exclusive").unwrap();
        for bad in ["high", "--array=0-3", "-a 1", "--dependency=afterok:1", "-d x", "--wrap x"] {
            assert!(extra(bad).is_err(), "{bad:?}");
        }
        assert!(extra("--output=/x").is_err());
        assert!(extra("-o/x").is_err());
        assert!(extra("--error /x").is_err());
        assert!(extra("-é").is_ok());
        let e = SlurmOptions { extra: vec!["--comment=a\nb".into()], ..opts() }.validate();
        assert!(e.unwrap_err().to_string().contains("line break"));
    }

    #[test]
    fn split_extra_like_a_shell() {
        assert_eq!(split_extra("").unwrap(), Vec::<String>::new());
        assert_eq!(split_extra("  --a  b\t--c=d ").unwrap(), ["--a", "b", "--c=d"]);
        assert_eq!(
            split_extra(r#"--x='a b' --y="c \"d\" \\ \n""#).unwrap(),
            ["--x=a b", r#"--y=c "d" \ \n"#]
        );
        assert_eq!(split_extra(r"a\ b ''").unwrap(), ["a b", ""]);
        assert_eq!(split_extra("--q=$HOME").unwrap(), ["--q=$HOME"]);
        for bad in ["'x", "\"x", "x\\", "\"x\\"] {
            assert!(split_extra(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn paths() {
        check_path("output", p("/a b/c'd")).unwrap();
        check_path("output", p("/a/100%")).unwrap();
        for bad in ["rel/x", "/a\nb", "/a\\b"] {
            assert!(check_path("output", p(bad)).is_err(), "{bad:?}");
        }
        let e = check_path("manifest", p("m.json")).unwrap_err().to_string();
        assert!(e.contains("manifest") && e.contains("not absolute"), "{e}");
    }
}
