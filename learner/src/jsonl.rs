//! The run's JSONL logs: reading them back and cutting them back on resume.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

/// Rewrites the JSONL file at `path` (if it exists) keeping the lines `keep` accepts,
/// atomically. A last line cut short by the interruption is dropped; a malformed line elsewhere
/// is an error naming the file and line.
pub(crate) fn keep_lines(path: &Path, keep: impl Fn(&serde_json::Value) -> bool) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let mut out = Vec::with_capacity(text.len());
    for (i, line) in lines.iter().enumerate() {
        let value: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(_) if i + 1 == lines.len() && !text.ends_with('\n') => break,
            Err(e) => anyhow::bail!("{} line {}: {e}", path.display(), i + 1),
        };
        if keep(&value) {
            out.extend_from_slice(line.as_bytes());
            out.push(b'\n');
        }
    }
    let tmp = path.with_extension("jsonl.tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    f.write_all(&out)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

/// `value`'s unsigned field `key`, or `u64::MAX` when missing (so a cut keeps no such line).
pub(crate) fn field_u64(value: &serde_json::Value, key: &str) -> u64 {
    value.get(key).and_then(|v| v.as_u64()).unwrap_or(u64::MAX)
}

/// The lines of a JSONL file, parsed.
pub(crate) fn read_lines<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{} line {}", path.display(), i + 1))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_lines_cuts_back_and_drops_a_torn_last_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        std::fs::write(
            &path,
            "{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":3}\n{\"itera",
        )
        .unwrap();
        keep_lines(&path, |v| field_u64(v, "iteration") <= 2).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "{\"iteration\":1}\n{\"iteration\":2}\n"
        );
        // A missing file is nothing to cut.
        keep_lines(&dir.path().join("none.jsonl"), |_| true).unwrap();
    }

    #[test]
    fn keep_lines_refuses_a_malformed_line_in_the_middle() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        std::fs::write(&path, "{\"iteration\":1}\nnot json\n{\"iteration\":3}\n").unwrap();
        let err = keep_lines(&path, |_| true).unwrap_err().to_string();
        assert!(err.contains("log.jsonl line 2"), "{err}");
    }
}
