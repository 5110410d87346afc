//! The files of a checkpoint on disk: SHA-256 digests and checks against `meta.json`
//! ([`FileDigest`], [`FileStatus`]), fsynced and atomic writes, and path helpers.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// Size and SHA-256 of one file of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    /// Lower-case hex SHA-256 of the file's bytes.
    pub sha256: String,
    /// File size in bytes.
    pub bytes: u64,
}

/// The outcome of checking one file against `meta.json`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FileStatus {
    /// Size and hash match.
    Ok,
    /// The file does not exist or cannot be read.
    Unreadable(String),
    /// The size differs (truncated or extended).
    WrongSize {
        /// Bytes recorded in meta.json.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// The size matches but the content hash does not.
    WrongHash {
        /// Hash recorded in meta.json.
        expected: String,
        /// Hash of the file on disk.
        actual: String,
    },
}

impl std::fmt::Display for FileStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FileStatus::Ok => f.write_str("ok"),
            FileStatus::Unreadable(e) => write!(f, "unreadable: {e}"),
            FileStatus::WrongSize { expected, actual } => {
                write!(
                    f,
                    "truncated or resized: {actual} bytes, expected {expected}"
                )
            }
            FileStatus::WrongHash { expected, actual } => {
                write!(f, "sha256 mismatch: {actual}, expected {expected}")
            }
        }
    }
}

/// Whether `bytes` have the size and hash `want` records.
pub(super) fn check_file(bytes: &[u8], want: &FileDigest) -> FileStatus {
    if bytes.len() as u64 != want.bytes {
        return FileStatus::WrongSize {
            expected: want.bytes,
            actual: bytes.len() as u64,
        };
    }
    let actual = hex(&Sha256::digest(bytes));
    if actual == want.sha256 {
        FileStatus::Ok
    } else {
        FileStatus::WrongHash {
            expected: want.sha256.clone(),
            actual,
        }
    }
}

/// Size and SHA-256 of `bytes`.
pub(crate) fn digest(bytes: &[u8]) -> FileDigest {
    FileDigest {
        sha256: hex(&Sha256::digest(bytes)),
        bytes: bytes.len() as u64,
    }
}

/// Creates (or truncates) `path`, writes `bytes` and fsyncs the file.
pub(super) fn write_synced(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(path).map_err(|e| io_err(path, e))?;
    f.write_all(bytes).map_err(|e| io_err(path, e))?;
    f.sync_all().map_err(|e| io_err(path, e))
}

/// Fsyncs a directory, so that renames and new entries in it are durable.
pub(super) fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(|e| io_err(dir, e))
}

/// Writes `bytes` to `path` through a fsynced temp file beside it and a rename.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let (parent, name) = split_dir(path)?;
    let tmp = parent.join(format!(".{name}.tmp-{}", unique_suffix()));
    let result = write_synced(&tmp, bytes)
        .and_then(|()| fs::rename(&tmp, path).map_err(|e| io_err(path, e)))
        .and_then(|()| sync_dir(&parent));
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Parent (`.` when none) and file name of `path`.
pub(super) fn split_dir(path: &Path) -> Result<(PathBuf, String)> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::InvalidCheckpoint(format!("{} has no file name", path.display())))?
        .to_string_lossy()
        .into_owned();
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((parent, name))
}

/// Bytes of the regular files directly in `dir` (0 when it cannot be read).
pub(super) fn dir_bytes(dir: &Path) -> u64 {
    fs::read_dir(dir)
        .map(|it| {
            it.filter_map(|e| e.ok()?.metadata().ok())
                .filter(|m| m.is_file())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0)
}

/// `<pid>-<nanoseconds since the epoch>`, for temp names no other writer picks.
pub(super) fn unique_suffix() -> String {
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    format!("{}-{nanos}", std::process::id())
}

/// An I/O error on `path`.
pub(super) fn io_err(path: &Path, error: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// Lower-case hex of `bytes`.
pub(super) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
