//! A disk cache of a model's background field (`Lode::background_field`): the MLP's value
//! where no shape embedding is read depends on the parameters only, so computing it once per
//! checkpoint and resolution makes every later `lode complete` / `eval` / `demo` with that
//! checkpoint skip most of the grid.
//!
//! Files: `DIR/background-<key>-r<R>.f32` (little-endian f32, z fastest), DIR is
//! `$LODE_CACHE_DIR`, else `$XDG_CACHE_HOME/lode`, else `$HOME/.cache/lode`; the key hashes the
//! checkpoint's bytes and this binary's version. Written to a temporary file and renamed;
//! a cache that cannot be read or written is skipped with a warning, never an error.

use std::hash::Hasher;
use std::path::{Path, PathBuf};

use lode_nn::{Lode, QueryRegion};

fn cache_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("LODE_CACHE_DIR") {
        return Some(PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return Some(PathBuf::from(d).join("lode"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/lode"))
}

fn cache_file(checkpoint: &Path, resolution: usize) -> Option<PathBuf> {
    let bytes = std::fs::read(checkpoint).ok()?;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    h.write(env!("CARGO_PKG_VERSION").as_bytes());
    h.write_usize(bytes.len());
    h.write(&bytes);
    Some(cache_dir()?.join(format!("background-{:016x}-r{resolution}.f32", h.finish())))
}

fn read_field(path: &Path) -> Option<Vec<f32>> {
    let bytes = std::fs::read(path).ok()?;
    (bytes.len() % 4 == 0).then(|| {
        bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    })
}

fn write_field(path: &Path, field: &[f32]) -> lode_data::Result<()> {
    let bytes: Vec<u8> = field.iter().flat_map(|v| v.to_le_bytes()).collect();
    lode_data::write_atomic(path, &bytes)
}

/// Makes `model`'s background field at `resolution` available for the support query region:
/// from the cache when there, else computed (and cached). Does nothing for other regions.
pub fn prepare(
    model: &Lode,
    checkpoint: &Path,
    resolution: usize,
    region: QueryRegion,
) -> anyhow::Result<()> {
    if region != QueryRegion::Support {
        return Ok(());
    }
    let file = cache_file(checkpoint, resolution);
    if let Some(field) = file.as_deref().and_then(read_field)
        && model.set_background_field(resolution, field).is_ok()
    {
        return Ok(());
    }
    let t = std::time::Instant::now();
    let field = model.background_field(resolution)?;
    match &file {
        Some(f) => match write_field(f, &field) {
            Ok(()) => eprintln!(
                "computed the model's background field at resolution {resolution} in {:.1} s, cached in {}",
                t.elapsed().as_secs_f64(),
                f.display()
            ),
            Err(e) => eprintln!(
                "warning: cannot cache the background field in {}: {e}",
                f.display()
            ),
        },
        None => {
            eprintln!("warning: no cache directory (set LODE_CACHE_DIR); the background field is not kept")
        }
    }
    Ok(())
}
