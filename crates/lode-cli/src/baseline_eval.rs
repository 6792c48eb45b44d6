//! `lode eval --method siren|ff|bacon|digs`: every frame of a split fitted and scored, frames
//! in parallel, each fitted SDF cached so that an interrupted run resumes where it stopped.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use indicatif::ProgressBar;
use lode_data::{VOLUME_VOXELS, VoxelFrame, write_atomic};
use lode_geom::VoxelGrid;
use lode_nn::{
    BaselineConfig, EvalReport, PREDICT_CHUNK, ScanPoints, ThresholdEvaluator, fit_scan, predict_grid,
};

/// What the baseline evaluation needs from `lode eval`'s arguments.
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
    Some(
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    )
}

/// The configuration (and seed) a cache was made with must be this one: a cache of other
/// hyperparameters would silently mix two experiments.
fn check_cache_config(out: &Path, config: &BaselineConfig, seed: u64) -> Result<()> {
    let path = out.join("config.toml");
    let text = format!("# the seed of every fit: {seed}\n{}", toml::to_string(config)?);
    match std::fs::read_to_string(&path) {
        Ok(old) if old == text => Ok(()),
        Ok(_) => bail!(
            "{}: the cached fits there were made with another configuration; pass another --out or delete it",
            out.display()
        ),
        Err(_) => {
            write_atomic(&path, text.as_bytes())?;
            Ok(())
        }
    }
}

/// A frame's SDF kept for its prediction file: (sequence directory, frame, SDF).
pub type KeptSdf = (PathBuf, u32, Vec<f32>);

/// Fits (or loads) every frame and accumulates one confusion matrix per threshold. Returns the
/// report, the kept SDFs (with `keep`) and how many frames were fitted (not cached).
pub fn evaluate(
    e: &BaselineEval<'_>,
    frames: &[(PathBuf, u32)],
    map: &lode_data::LabelMap,
    bar: &ProgressBar,
) -> Result<(EvalReport, Vec<KeptSdf>, usize)> {
    std::fs::create_dir_all(&e.out).with_context(|| format!("creating {}", e.out.display()))?;
    check_cache_config(&e.out, &e.config, e.seed)?;
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let evaluator = Mutex::new(ThresholdEvaluator::new(e.thresholds, map));
    let kept: Mutex<Vec<Option<Vec<f32>>>> = Mutex::new(vec![None; frames.len()]);
    let next = AtomicUsize::new(0);
    let fitted = AtomicUsize::new(0);
    let first_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let work = || -> Result<()> {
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
                        bail!("{} frame {f}: the input has no occupied voxel", dir.display());
                    }
                    let net = fit_scan(&scan, &e.config, e.seed, &device, |_| {})?;
                    let sdf = predict_grid(&net, &grid, PREDICT_CHUNK, &device)?;
                    let bytes: Vec<u8> = sdf.iter().flat_map(|v| v.to_le_bytes()).collect();
                    write_atomic(&cache, &bytes)?;
                    fitted.fetch_add(1, Ordering::SeqCst);
                    sdf
                }
            };
            if let Some(c) = &e.carving {
                lode_nn::carve_seen_free(&mut sdf, &frame.input, 1, c);
            }
            // Confusion matrices are integer counts: the order frames are added in does not
            // change the result.
            evaluator.lock().expect("lock").add(&sdf, &frame)?;
            if e.keep {
                kept.lock().expect("lock")[i] = Some(sdf);
            }
            bar.inc(1);
        }
    };
    std::thread::scope(|s| {
        for _ in 0..e.jobs.max(1) {
            s.spawn(|| {
                if let Err(err) = work() {
                    first_error.lock().expect("lock").get_or_insert(err);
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
