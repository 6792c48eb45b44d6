//! A per-scene baseline evaluated over a split (`lode eval --method siren|ff|bacon|digs`):
//! every frame fitted and scored, frames in parallel, each fitted SDF cached so that an
//! interrupted run resumes where it stopped.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use lode_data::{VOLUME_VOXELS, VoxelFrame, f32_le_bytes, f32s_from_le_bytes, write_atomic};
use lode_geom::VoxelGrid;

use super::{BaselineConfig, PREDICT_CHUNK, ScanPoints, fit_scan, predict_grid};
use crate::error::{NnError, NnResult};
use crate::eval::{EvalReport, ThresholdEvaluator, carve_seen_free};

/// A baseline evaluation: the method's configuration, the cache and how to score.
#[derive(Debug)]
pub struct BaselineEval<'a> {
    /// Its configuration.
    pub config: BaselineConfig,
    /// The cache directory (`<out>/<sequence>/NNNNNN.sdf`).
    pub out: PathBuf,
    /// Frames fitted at the same time.
    pub jobs: usize,
    /// Seed of every fit.
    pub seed: u64,
    /// The thresholds.
    pub thresholds: &'a [f32],
    /// Keep each frame's SDF (to write predictions).
    pub keep: bool,
    /// Carve the space each scan saw empty out of the fitted SDF (not in the cache).
    pub carving: Option<lode_geom::Carving>,
}

/// The cached SDF of a frame: `DIR/<sequence>/NNNNNN.sdf`, 2,097,152 little-endian f32.
fn cache_path(out: &Path, seq_dir: &Path, frame: u32) -> PathBuf {
    let seq = seq_dir.file_name().and_then(|n| n.to_str()).unwrap_or("00");
    out.join(seq).join(format!("{frame:06}.sdf"))
}

fn read_cached(path: &Path) -> Option<Vec<f32>> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.len() != 4 * VOLUME_VOXELS {
        return None;
    }
    f32s_from_le_bytes(&bytes)
}

/// The configuration (and seed) a cache was made with must be this one: a cache of other
/// hyperparameters would silently mix two experiments.
fn check_cache_config(out: &Path, config: &BaselineConfig, seed: u64) -> NnResult<()> {
    let path = out.join("config.toml");
    let toml = toml::to_string(config).map_err(|e| NnError::config(&path, e.to_string()))?;
    let text = format!("# the seed of every fit: {seed}\n{toml}");
    match std::fs::read_to_string(&path) {
        Ok(old) if old == text => Ok(()),
        Ok(_) => Err(NnError::config(
            out,
            "the cached fits there were made with another configuration; pass another --out or delete it",
        )),
        Err(_) => {
            write_atomic(&path, text.as_bytes())?;
            Ok(())
        }
    }
}

/// A frame's SDF kept for its prediction file: (sequence directory, frame, SDF).
pub type KeptSdf = (PathBuf, u32, Vec<f32>);

/// Fits (or loads) every frame and accumulates one confusion matrix per threshold, calling
/// `on_frame` after each frame. Returns the report, the kept SDFs (with `keep`) and how many
/// frames were fitted (not cached).
pub fn evaluate_baseline(
    e: &BaselineEval<'_>,
    frames: &[(PathBuf, u32)],
    map: &lode_data::LabelMap,
    on_frame: &(dyn Fn() + Sync),
) -> NnResult<(EvalReport, Vec<KeptSdf>, usize)> {
    std::fs::create_dir_all(&e.out).map_err(|err| NnError::io(&e.out, err))?;
    check_cache_config(&e.out, &e.config, e.seed)?;
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let evaluator = Mutex::new(ThresholdEvaluator::new(e.thresholds, map));
    let kept: Mutex<Vec<Option<Vec<f32>>>> = Mutex::new(vec![None; frames.len()]);
    let next = AtomicUsize::new(0);
    let fitted = AtomicUsize::new(0);
    let first_error: Mutex<Option<NnError>> = Mutex::new(None);
    let work = || -> NnResult<()> {
        let device = candle_core::Device::Cpu;
        loop {
            let i = next.fetch_add(1, Ordering::SeqCst);
            if i >= frames.len() || first_error.lock().expect("lock").is_some() {
                return Ok(());
            }
            let (dir, f) = &frames[i];
            let frame = VoxelFrame::read(dir, *f)?;
            let cache = cache_path(&e.out, dir, *f);
            let mut sdf = match read_cached(&cache) {
                Some(sdf) => sdf,
                None => {
                    let scan = ScanPoints::from_voxels(&frame.input, &grid, &e.config.fit);
                    if scan.points.is_empty() {
                        return Err(NnError::dataset(
                            dir,
                            format!("frame {f:06}: the input has no occupied voxel"),
                        ));
                    }
                    let net = fit_scan(&scan, &e.config, e.seed, &device, |_| {})?;
                    let sdf = predict_grid(&net, &grid, PREDICT_CHUNK, &device)?;
                    write_atomic(&cache, &f32_le_bytes(&sdf))?;
                    fitted.fetch_add(1, Ordering::SeqCst);
                    sdf
                }
            };
            if let Some(c) = &e.carving {
                carve_seen_free(&mut sdf, &frame.input, 1, c);
            }
            // Confusion matrices are integer counts: the order frames are added in does not
            // change the result.
            evaluator.lock().expect("lock").add(&sdf, &frame)?;
            if e.keep {
                kept.lock().expect("lock")[i] = Some(sdf);
            }
            on_frame();
        }
    };
    // Each job runs in a rayon pool of its own, with its share of the current pool's threads:
    // the fits parallelise their blocks with rayon, and jobs that shared one pool would queue
    // their blocks on the same workers (with one thread, one frame at a time whatever `jobs`
    // says). A fit's result does not depend on its thread count.
    let jobs = e.jobs.max(1);
    let threads = (rayon::current_num_threads() / jobs).max(1);
    let (work, first_error_ref) = (&work, &first_error);
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(move || {
                let run = || {
                    if let Err(err) = work() {
                        first_error_ref.lock().expect("lock").get_or_insert(err);
                    }
                };
                match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
                    Ok(pool) => pool.install(run),
                    Err(_) => run(),
                }
            });
        }
    });
    if let Some(err) = first_error.into_inner().expect("lock") {
        return Err(err);
    }
    let report = evaluator.into_inner().expect("lock").report();
    let kept = kept
        .into_inner()
        .expect("lock")
        .into_iter()
        .zip(frames)
        .filter_map(|(sdf, (dir, f))| sdf.map(|s| (dir.clone(), *f, s)))
        .collect();
    Ok((report, kept, fitted.into_inner()))
}
