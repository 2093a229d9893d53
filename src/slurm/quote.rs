//! Quoting for the two languages of a batch script: Slurm's `#SBATCH` lines and bash.

/// Quotes one argument for an `#SBATCH` line. Slurm splits those at white space, reads `"` and
/// `'` as quotes, `\` as an escape, and an unquoted `#` as the start of a comment.
pub(super) fn sbatch_quote(arg: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_=.,:/%@+[]{}".contains(c);
    if !arg.is_empty() && arg.chars().all(plain) {
        return arg.to_owned();
    }
    let mut q = String::with_capacity(arg.len() + 2);
    q.push('"');
    for c in arg.chars() {
        if c == '"' || c == '\\' {
            q.push('\\');
        }
        q.push(c);
    }
    q.push('"');
    q
}

/// Quotes one word for bash: single quotes, `'` written as `'\''`.
pub(super) fn sh_quote(word: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "-_=.,:/%@+".contains(c);
    if !word.is_empty() && word.chars().all(plain) {
        return word.to_owned();
    }
    format!("'{}'", word.replace('\'', r"'\''"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoting() {
        assert_eq!(sbatch_quote("--mem=4G"), "--mem=4G");
        assert_eq!(sbatch_quote("--comment=a b"), r#""--comment=a b""#);
        assert_eq!(sbatch_quote(r#"--c=x"y\z#"#), r#""--c=x\"y\\z#""#);
        assert_eq!(sbatch_quote(""), r#""""#);
        assert_eq!(sh_quote("/usr/bin/study"), "/usr/bin/study");
        assert_eq!(sh_quote("/a b/it's"), r"'/a b/it'\''s'");
        assert_eq!(sh_quote("$x"), "'$x'");
    }
}
