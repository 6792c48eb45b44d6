//! File helpers: whole-file reads with typed errors, and atomic writes.

use std::fs;
use std::io::Write;
use std::path::Path;

use crate::error::{DataError, Result};

/// Reads a whole file.
pub(crate) fn read_all(path: &Path, what: &'static str) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| DataError::io(path, what, e))
}

/// Reads a whole file as UTF-8 text.
pub(crate) fn read_text(path: &Path, what: &'static str) -> Result<String> {
    let bytes = read_all(path, what)?;
    String::from_utf8(bytes).map_err(|e| {
        DataError::invalid(
            path,
            format!(
                "{what} is not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// Writes `bytes` to `path` atomically: into a temporary file in the same directory, flushed
/// and synced, then renamed over `path`. A reader never sees a half-written file, and a crash
/// leaves the old file intact. Creates missing parent directories.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    fs::create_dir_all(parent).map_err(|e| DataError::io(parent, "output directory", e))?;
    let file_name = path
        .file_name()
        .ok_or_else(|| DataError::invalid(path, "output path has no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = parent.join(tmp_name);
    let result = (|| -> std::io::Result<()> {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(DataError::Io {
            path: path.to_path_buf(),
            source: e,
        });
    }
    Ok(())
}

/// Checks that a file has exactly `expected` bytes.
pub(crate) fn expect_len(path: &Path, what: &'static str, bytes: &[u8], expected: usize) -> Result<()> {
    if bytes.len() != expected {
        return Err(DataError::WrongSize {
            path: path.to_path_buf(),
            what,
            expected: format!("{expected} bytes"),
            found: bytes.len() as u64,
        });
    }
    Ok(())
}

/// Checks that a file's size is a positive-or-zero multiple of `unit` bytes.
pub(crate) fn expect_multiple(
    path: &Path,
    what: &'static str,
    bytes: &[u8],
    unit: usize,
    unit_desc: &str,
) -> Result<()> {
    if bytes.len() % unit != 0 {
        return Err(DataError::WrongSize {
            path: path.to_path_buf(),
            what,
            expected: format!("a multiple of {unit} bytes ({unit_desc}); the file looks truncated"),
            found: bytes.len() as u64,
        });
    }
    Ok(())
}
