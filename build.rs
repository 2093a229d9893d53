//! Records the git commit of the source tree at build time (`SANDPILE_BUILD_COMMIT`), so that a
//! binary names the commit it was built from wherever it runs and whatever the checkout does
//! later (`study::provenance`). `-dirty` is appended when the files the binary is built from
//! (src, build.rs, Cargo.toml, Cargo.lock) differ from that commit.

use std::process::Command;

/// What `git ARGS` prints in the package directory, if git runs and succeeds.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

const SOURCES: [&str; 4] = ["src", "build.rs", "Cargo.toml", "Cargo.lock"];

fn main() {
    println!("cargo:rerun-if-env-changed=SANDPILE_GIT_COMMIT");
    for path in SOURCES {
        println!("cargo:rerun-if-changed={path}");
    }
    // A new commit or a branch switch moves HEAD or the branch's ref.
    let mut refs = vec!["HEAD".to_owned(), "packed-refs".to_owned()];
    refs.extend(git(&["symbolic-ref", "-q", "HEAD"]));
    for r in &refs {
        if let Some(path) = git(&["rev-parse", "--git-path", r]) {
            if std::path::Path::new(&path).exists() {
                println!("cargo:rerun-if-changed={path}");
            }
        }
    }
    let Some(commit) = git(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty()) else { return };
    let mut status = vec!["status", "--porcelain", "--untracked-files=no", "--"];
    status.extend(SOURCES);
    let dirty = git(&status).is_some_and(|s| !s.is_empty());
    let suffix = if dirty { "-dirty" } else { "" };
    println!("cargo:rustc-env=SANDPILE_BUILD_COMMIT={commit}{suffix}");
}
