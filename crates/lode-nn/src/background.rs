//! A disk cache of a model's background field ([`Lode::background_field`]): the MLP's value
//! where no shape embedding is read depends on the parameters only, so computing it once per
//! checkpoint and resolution makes every later completion with that checkpoint skip most of
//! the grid.
//!
//! Files: `DIR/background-<key>-r<R>.f32` (little-endian f32, z fastest), DIR is
//! `$LODE_CACHE_DIR`, else `$XDG_CACHE_HOME/lode`, else `$HOME/.cache/lode`; the key hashes the
//! checkpoint's bytes and this crate's version. Written to a temporary file and renamed; a
//! cache that cannot be read or written is skipped (and reported), never an error.

use std::hash::Hasher;
use std::path::{Path, PathBuf};

use crate::error::NnResult;
use crate::lode::{Lode, QueryRegion};

/// Where [`prepare_background`] found the background field.
#[derive(Debug)]
pub enum BackgroundSource {
    /// The query region reads no background field.
    NotNeeded,
    /// Read from this cache file.
    Cached(PathBuf),
    /// Computed in `seconds`, then written to the cache (`Ok(file)`) or not (`Err(why)`).
    Computed {
        /// The lattice resolution.
        resolution: usize,
        /// Seconds the computation took.
        seconds: f64,
        /// The cache file written, or why none was.
        cached: Result<PathBuf, String>,
    },
}

impl std::fmt::Display for BackgroundSource {
    /// A line for the user (empty for a cache hit and for regions that need no field).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotNeeded | Self::Cached(_) => Ok(()),
            Self::Computed {
                resolution,
                seconds,
                cached: Ok(file),
            } => write!(
                f,
                "computed the model's background field at resolution {resolution} in {seconds:.1} s, cached in {}",
                file.display()
            ),
            Self::Computed { cached: Err(why), .. } => {
                write!(f, "warning: the background field is not cached: {why}")
            }
        }
    }
}

/// The cache directory: `$LODE_CACHE_DIR`, else `$XDG_CACHE_HOME/lode`, else
/// `$HOME/.cache/lode`.
pub fn cache_dir() -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("LODE_CACHE_DIR") {
        return Some(PathBuf::from(d));
    }
    if let Some(d) = std::env::var_os("XDG_CACHE_HOME") {
        return Some(PathBuf::from(d).join("lode"));
    }
    std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/lode"))
}

fn cache_file(dir: &Path, checkpoint: &Path, resolution: usize) -> Option<PathBuf> {
    let bytes = std::fs::read(checkpoint).ok()?;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    h.write(env!("CARGO_PKG_VERSION").as_bytes());
    h.write_usize(bytes.len());
    h.write(&bytes);
    Some(dir.join(format!("background-{:016x}-r{resolution}.f32", h.finish())))
}

/// Makes `model`'s background field at `resolution` available for the support query region
/// (`checkpoint` is the file it was loaded from): from the cache in `dir` when there, else
/// computed (and cached). Does nothing for other regions.
pub fn prepare_background(
    model: &Lode,
    checkpoint: &Path,
    resolution: usize,
    region: QueryRegion,
    dir: Option<&Path>,
) -> NnResult<BackgroundSource> {
    if region != QueryRegion::Support {
        return Ok(BackgroundSource::NotNeeded);
    }
    let file = dir.and_then(|d| cache_file(d, checkpoint, resolution));
    if let Some(f) = &file
        && let Ok(bytes) = std::fs::read(f)
        && bytes.len() % 4 == 0
        && model
            .set_background_field(resolution, bytemuck::pod_collect_to_vec(&bytes))
            .is_ok()
    {
        return Ok(BackgroundSource::Cached(f.clone()));
    }
    let t = std::time::Instant::now();
    let field = model.background_field(resolution)?;
    let seconds = t.elapsed().as_secs_f64();
    let cached = match file {
        None => Err("no cache directory (set LODE_CACHE_DIR)".to_string()),
        Some(f) => lode_data::write_atomic(&f, bytemuck::cast_slice(&field[..]))
            .map(|()| f)
            .map_err(|e| e.to_string()),
    };
    Ok(BackgroundSource::Computed {
        resolution,
        seconds,
        cached,
    })
}
