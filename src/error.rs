//! What the library's errors share: every error type says what went wrong in its own message,
//! its cause included, and keeps the cause as its [`std::error::Error::source`] too.

use std::error::Error;
use std::path::PathBuf;

/// An operating-system error while doing `op` ("creating", "listing", "writing", …) on `path`.
#[derive(Debug, thiserror::Error)]
#[error("{op} {}: {source}", path.display())]
pub struct IoError {
    pub op: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// `error` and its sources as one line, `outer: inner: …` (as `anyhow`'s `{:#}` prints an
/// error chain), except that a source whose message the line already ends with is not
/// repeated: sandpile's errors show their cause in their own message.
pub fn chain(error: &(dyn Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let cause_text = cause.to_string();
        if !text.ends_with(&cause_text) {
            text.push_str(": ");
            text.push_str(&cause_text);
        }
        source = cause.source();
    }
    text
}
