//! File helpers: whole-file reads with typed errors, and atomic writes.

use std::borrow::Cow;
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

/// Writes `bytes` to `path` atomically: into a temporary file of a unique name in the same
/// directory (two threads or processes writing one path do not share it), flushed and synced,
/// then renamed over `path`. A reader never sees a half-written file, and a crash leaves the
/// old file intact. Creates missing parent directories.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    fs::create_dir_all(parent).map_err(|e| DataError::io(parent, "output directory", e))?;
    let file_name = path
        .file_name()
        .ok_or_else(|| DataError::invalid(path, "output path has no file name"))?;
    let mut prefix = std::ffi::OsString::from(".");
    prefix.push(file_name);
    prefix.push(".");
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    // tempfile creates 0600 files; an output gets the mode `fs::write` gives (0666 less the
    // umask), as it had before the atomic writer.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder.tempfile_in(parent).map_err(io)?;
    tmp.write_all(bytes).map_err(io)?;
    tmp.as_file().sync_all().map_err(io)?;
    // Dropping an unpersisted temporary file removes it.
    tmp.persist(path).map_err(|e| io(e.error))?;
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
    if !bytes.len().is_multiple_of(unit) {
        return Err(DataError::WrongSize {
            path: path.to_path_buf(),
            what,
            expected: format!("a multiple of {unit} bytes ({unit_desc}); the file looks truncated"),
            found: bytes.len() as u64,
        });
    }
    Ok(())
}

/// The little-endian bytes of `values`, the byte order of every f32 file this workspace
/// writes (checkpoints, caches, scans): a view of the same memory on a little-endian target.
pub fn f32_le_bytes(values: &[f32]) -> Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        Cow::Borrowed(bytemuck::cast_slice(values))
    } else {
        Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

/// f32 values from little-endian bytes; `None` when the length is not a multiple of 4.
pub fn f32s_from_le_bytes(bytes: &[u8]) -> Option<Vec<f32>> {
    if !bytes.len().is_multiple_of(4) {
        return None;
    }
    // pod_collect_to_vec copies into an f32-aligned vector (the bytes need not be aligned).
    let mut v: Vec<f32> = bytemuck::pod_collect_to_vec(bytes);
    if cfg!(target_endian = "big") {
        for x in &mut v {
            *x = f32::from_bits(x.to_bits().swap_bytes());
        }
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_bytes_are_little_endian_and_round_trip() {
        let v = [1.0f32, -2.5, f32::MAX, 0.1];
        let bytes = f32_le_bytes(&v);
        let expected: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        assert_eq!(&bytes[..], &expected[..]);
        // An odd offset: the bytes need not be aligned.
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        assert_eq!(f32s_from_le_bytes(&shifted[1..]).unwrap(), v);
        assert_eq!(f32s_from_le_bytes(&shifted[..7]), None);
        assert_eq!(f32s_from_le_bytes(&[]), Some(vec![]));
    }

    #[test]
    fn threads_writing_one_path_each_leave_a_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let contents: Vec<Vec<u8>> = (0..8u8).map(|t| vec![t; 1 << 18]).collect();
        std::thread::scope(|s| {
            for c in &contents {
                let path = &path;
                s.spawn(move || {
                    for _ in 0..10 {
                        write_atomic(path, c).unwrap();
                    }
                });
            }
        });
        let got = fs::read(&path).unwrap();
        assert!(
            contents.contains(&got),
            "the file is not one writer's whole content"
        );
        let left: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(
            left,
            vec![std::ffi::OsString::from("out.bin")],
            "temporary files left behind"
        );
    }

    #[cfg(unix)]
    #[test]
    fn an_atomic_write_gets_the_mode_of_a_plain_write() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let (atomic, plain) = (dir.path().join("atomic.bin"), dir.path().join("plain.bin"));
        write_atomic(&atomic, b"x").unwrap();
        fs::write(&plain, b"x").unwrap();
        let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o777;
        // tempfile alone gives 0600: under the usual umask 022 a plain write gives 0644.
        assert_eq!(mode(&atomic), mode(&plain));
    }

    #[test]
    fn a_path_without_a_file_name_is_an_error() {
        let err = write_atomic(Path::new("/"), b"x").unwrap_err();
        assert!(err.to_string().contains("no file name"), "{err}");
    }
}
