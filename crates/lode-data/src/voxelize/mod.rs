//! `lode voxelize`: SemanticKITTI's completion ground truth from labelled scans, an exact
//! port of the tool that made it (jbehley/voxelizer's `gen_data`, current revision).
//!
//! For frame t the target grid accumulates scan t and the `past_scans` scans AFTER it (the
//! original's "past" is the future), every point under its raw label; `.label` is each
//! voxel's majority label, `.occluded` marks the voxels whose walk towards the frame's own
//! sensor meets an occupied voxel (occupied voxels included), `.invalid` those that stay
//! occluded from every following scan's origin too and are not occupied. `.bin` is the
//! majority label of scan t alone, > 0. docs/FORMATS.md describes each step (the original: jbehley/voxelizer,
//! `src/gen_data.cpp`); `float.rs` reproduces its float32 rounding, and
//! `grid.rs` its walks, whose cache and visiting order the output depends on.
//!
//! Frames are independent: [`voxelize_sequence`] runs them in parallel on the current rayon
//! pool, and the bytes do not depend on the number of threads. [`voxelize_frame_in_memory`]
//! makes a frame from scans held in memory (a [`ScanSource`]) and the [`SequencePoses`] of the
//! same `poses.txt` / `calib.txt` text, with the same code and the same bytes: `lode synth`
//! voxelizes its simulated scans that way, written or not.
//!
//! ```no_run
//! use lode_data::voxelize::{VoxelizeConfig, voxelize_sequence};
//!
//! # fn main() -> lode_data::Result<()> {
//! let summary = voxelize_sequence("kitti/sequences/00", "out/00", &VoxelizeConfig::default(), &|_, _| {})?;
//! println!("{} frames written", summary.frames.len());
//! # Ok(())
//! # }
//! ```

mod config;
mod float;
mod grid;

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

pub use config::VoxelizeConfig;

use crate::error::{DataError, Result};
use crate::fsutil::read_text;
use crate::fsutil::write_atomic;
use crate::poses::{missing_tr, parse_calib_rows, parse_pose_rows};
use crate::scan::{read_point_labels, read_scan_xyz};
use crate::voxels::pack_bits;
use float::Mat4;
use grid::{Geometry, Histogram, OCCLUDED, Occlusion, Occupancy};

/// The lidar-frame poses of a sequence as the voxelizer computes them: every line of
/// `poses.txt` (camera frame) turned into `inv(Tr) * P * Tr` in float32, `Tr` from
/// `calib.txt`.
#[derive(Debug, Clone)]
pub struct SequencePoses {
    poses: Vec<Mat4>,
}

impl SequencePoses {
    /// Reads `calib.txt` (its `Tr` line) and `poses.txt` of a sequence directory.
    pub fn read(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let (calib, poses) = (dir.join("calib.txt"), dir.join("poses.txt"));
        Self::parse(
            &calib,
            &read_text(&calib, "calibration")?,
            &poses,
            &read_text(&poses, "poses")?,
        )
    }

    /// The same from the texts of the two files (`calib_path` and `poses_path` name them in
    /// errors): what [`SequencePoses::read`] gives for files holding these texts.
    pub fn parse(calib_path: &Path, calib: &str, poses_path: &Path, poses: &str) -> Result<Self> {
        let tr = parse_calib_rows::<f32>(calib_path, calib, f32::is_finite)?
            .into_iter()
            .find(|(name, _)| name == "Tr")
            .map(|(_, v)| float::from_row_major_3x4(&v))
            .ok_or_else(|| missing_tr(calib_path))?;
        let camera = parse_pose_rows::<f32>(poses_path, poses, f32::is_finite)?;
        let tr_inv = float::inverse(&tr);
        let poses = camera
            .iter()
            .map(|p| float::mul(&float::mul(&tr_inv, &float::from_row_major_3x4(p)), &tr))
            .collect();
        Ok(SequencePoses { poses })
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether there are no poses.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The frames the original writes for a sequence of `scans` scans, in order: 0, then the
    /// first scan at least `stride_num` scans and `stride_distance` metres of trajectory
    /// further, and so on.
    pub fn frames(&self, scans: usize, cfg: &VoxelizeConfig) -> Vec<usize> {
        let mut frames = Vec::new();
        let n_poses = self.poses.len();
        let mut current = 0usize;
        while current < scans {
            frames.push(current);
            let mut distance = 0.0f32;
            let mut count = 0u32;
            let more = |count: u32, distance: f32| {
                count < cfg.stride_num || distance < cfg.stride_distance || count == 0
            };
            while more(count, distance) && current + 1 < n_poses {
                let (a, b) = (&self.poses[current], &self.poses[current + 1]);
                let d = std::array::from_fn(|i| a[12 + i] - b[12 + i]);
                distance += float::norm3(d);
                count += 1;
                current += 1;
            }
            if more(count, distance) && current + 1 >= n_poses {
                break;
            }
        }
        frames
    }
}

/// The scans of a sequence directory as the voxelizer reads them.
#[derive(Debug, Clone)]
pub struct VoxelizerInput {
    /// The sequence directory.
    pub dir: PathBuf,
    /// `velodyne/*.bin`, in file-name order; scan i is frame i.
    pub scans: Vec<PathBuf>,
    /// `labels/<stem>.label` of each scan, `None` where the file does not exist (the scan
    /// counts as unlabelled: all zeros).
    pub labels: Vec<Option<PathBuf>>,
    /// The poses; may be more than `scans` (the stride walks the poses).
    poses: SequencePoses,
}

impl VoxelizerInput {
    /// Lists a sequence directory: `velodyne/`, `labels/`, `calib.txt` (its `Tr` line) and
    /// `poses.txt` (at least one pose per scan).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        let vel = dir.join("velodyne");
        let rd = std::fs::read_dir(&vel).map_err(|e| DataError::io(&vel, "velodyne directory", e))?;
        let mut scans = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| DataError::io(&vel, "velodyne directory", e))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if name.ends_with(".bin") && !name.starts_with('.') && entry.path().is_file() {
                scans.push(entry.path());
            }
        }
        scans.sort();
        let labels = scans
            .iter()
            .map(|s| {
                // The original's label name is the scan's name up to its first dot.
                let name = s.file_name().unwrap_or_default().to_string_lossy();
                let stem = name.split('.').next().unwrap_or_default();
                let p = dir.join("labels").join(format!("{stem}.label"));
                p.is_file().then_some(p)
            })
            .collect();
        let poses = SequencePoses::read(&dir)?;
        if poses.len() < scans.len() {
            return Err(DataError::invalid(
                &dir.join("poses.txt"),
                format!(
                    "missing poses: {} poses for {} scans in {}",
                    poses.len(),
                    scans.len(),
                    vel.display()
                ),
            ));
        }
        Ok(VoxelizerInput {
            dir,
            scans,
            labels,
            poses,
        })
    }

    /// The frames the original writes, in order ([`SequencePoses::frames`]).
    pub fn frames(&self, cfg: &VoxelizeConfig) -> Vec<usize> {
        self.poses.frames(self.scans.len(), cfg)
    }
}

/// Frame t's scans in a sequence of `n` scans: `prior` (the input grid: earlier scans and t
/// itself) and `past` (the following scans, also in the target; for the last scan it is the
/// scan itself again).
fn window(n: usize, cfg: &VoxelizeConfig, t: usize) -> (Vec<usize>, Vec<usize>) {
    let prior = (t.saturating_sub(cfg.prior_scans as usize)..=t).collect();
    let past = ((t + 1).min(n - 1)..(t + cfg.past_scans as usize + 1).min(n)).collect();
    (prior, past)
}

/// The scans [`voxelize_frame_in_memory`] voxelizes: `0..len` of a sequence, any of which
/// the caller may hold (a frame reads its own scan, its `prior_scans` earlier ones and its
/// `past_scans` following ones).
pub trait ScanSource: Sync {
    /// Number of scans of the sequence.
    fn len(&self) -> usize;
    /// Whether the sequence has no scans.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Scan `s`, or `None` when it is not held.
    fn scan(&self, s: usize) -> Option<&LabelledScan>;
}

/// A scan as the voxelizer uses it: its points in its own sensor frame (as `velodyne/*.bin`
/// stores them, remission dropped) and their raw semantic labels (`labels/*.label`, lower
/// 16 bits).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelledScan {
    /// Points, sensor frame.
    pub points: Vec<[f32; 3]>,
    /// Raw semantic label of each point.
    pub labels: Vec<u16>,
}

/// What one frame holds, counted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameStats {
    /// Frame (scan) number: `voxels/NNNNNN.*`.
    pub frame: usize,
    /// Scans accumulated into its target (its own and the following ones).
    pub scans: usize,
    /// Voxels set in `.bin`.
    pub input_voxels: usize,
    /// Voxels with a non-zero `.label`.
    pub label_voxels: usize,
    /// Voxels set in `.invalid`.
    pub invalid_voxels: usize,
    /// Voxels set in `.occluded`.
    pub occluded_voxels: usize,
}

/// What [`voxelize_sequence`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VoxelizeSummary {
    /// Written frames, in order.
    pub frames: Vec<FrameStats>,
    /// Frames skipped because no point of their following scans has a label > 0.
    pub skipped: Vec<usize>,
    /// Scans in `velodyne/`.
    pub scans: usize,
    /// Scans without a label file (treated as unlabelled).
    pub missing_labels: usize,
    /// The directory the voxel files went to (`OUT/voxels`).
    pub voxels_dir: PathBuf,
}

/// The four volumes of one frame, in the file order (x slowest, z fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameVoxels {
    /// `.bin`: the frame's own scan, majority label > 0.
    pub input: Vec<bool>,
    /// `.label`: majority raw label of the accumulated scans (0 = empty).
    pub labels: Vec<u16>,
    /// `.invalid`: occluded from the frame's origin and every following origin, not occupied.
    pub invalid: Vec<bool>,
    /// `.occluded`: occluded from the frame's origin (occupied voxels included).
    pub occluded: Vec<bool>,
}

fn load_scan(input: &VoxelizerInput, s: usize, unlabelled_id: u16) -> Result<LabelledScan> {
    let points = read_scan_xyz(&input.scans[s])?;
    let labels = match &input.labels[s] {
        Some(p) => {
            let l = read_point_labels(p)?.semantic;
            if l.len() != points.len() {
                return Err(DataError::invalid(
                    p,
                    format!(
                        "label/scan count mismatch: {} labels for the {} points of {}",
                        l.len(),
                        points.len(),
                        input.scans[s].display()
                    ),
                ));
            }
            l
        }
        None => vec![unlabelled_id; points.len()],
    };
    Ok(LabelledScan { points, labels })
}

/// The per-point filters of the original's `fillVoxelGrid`.
struct Filter {
    min_range: f32,
    max_range: f32,
    hide_car: bool,
    join: std::collections::BTreeMap<u32, u32>,
    ignore: Vec<u32>,
}

impl Filter {
    fn new(cfg: &VoxelizeConfig) -> Self {
        Filter {
            min_range: cfg.min_range,
            max_range: cfg.max_range,
            hide_car: cfg.hide_car,
            join: cfg.join_map(),
            ignore: cfg.ignore.clone(),
        }
    }

    /// Whether a point (in its own sensor frame) with this raw label is inserted.
    #[inline(always)]
    fn keeps(&self, p: [f32; 3], label: u16) -> bool {
        let r = float::norm3(p);
        if r < self.min_range || r > self.max_range {
            return false;
        }
        if self.hide_car && p[0] < 3.0 && p[0] > -2.0 && p[1].abs() < 2.0 {
            return false;
        }
        if self.ignore.is_empty() {
            return true;
        }
        let l = label as u32;
        let mapped = self.join.get(&l).copied().unwrap_or(l);
        !self.ignore.contains(&mapped)
    }
}

/// Where a frame's scans come from: the files of a sequence directory, or memory.
#[derive(Clone, Copy)]
enum Scans<'a> {
    /// A sequence's files, and the raw id of the points of scans without a label file.
    Files(&'a VoxelizerInput, u16),
    Memory(&'a dyn ScanSource),
}

impl<'a> Scans<'a> {
    fn len(&self) -> usize {
        match self {
            Scans::Files(input, _) => input.scans.len(),
            Scans::Memory(source) => source.len(),
        }
    }

    /// Scan `s`: read from its files, or borrowed (and checked) from memory.
    fn get(&self, s: usize) -> Result<std::borrow::Cow<'a, LabelledScan>> {
        match *self {
            Scans::Files(input, id) => load_scan(input, s, id).map(std::borrow::Cow::Owned),
            Scans::Memory(source) => {
                let name = || PathBuf::from(format!("<scan {s} in memory>"));
                let scan = source
                    .scan(s)
                    .ok_or_else(|| DataError::invalid(&name(), "not held by the scan source"))?;
                if scan.labels.len() != scan.points.len() {
                    return Err(DataError::invalid(
                        &name(),
                        format!(
                            "label/scan count mismatch: {} labels for {} points",
                            scan.labels.len(),
                            scan.points.len()
                        ),
                    ));
                }
                Ok(std::borrow::Cow::Borrowed(scan))
            }
        }
    }
}

fn geometry(cfg: &VoxelizeConfig) -> Result<Geometry> {
    let spec = cfg.grid().map_err(|message| DataError::Config {
        path: PathBuf::from("<voxelizer configuration>"),
        message,
    })?;
    Ok(Geometry::new(spec))
}

/// Computes frame `t`'s volumes, or `None` when the original skips it (no label > 0 in its
/// following scans).
pub fn voxelize_frame(input: &VoxelizerInput, cfg: &VoxelizeConfig, t: usize) -> Result<Option<FrameVoxels>> {
    let g = geometry(cfg)?;
    frame_volumes(Scans::Files(input, cfg.unlabelled_id), &input.poses, cfg, &g, t).map(|v| v.map(|(v, _)| v))
}

/// Computes frame `t`'s volumes from scans held in memory, exactly as [`voxelize_frame`] does
/// from the files of the same scans (what `lode synth` uses: its simulated scans need not be
/// written and read back). `poses` must hold a pose per scan of `scans`, and `scans` the
/// frame's window (scan `t`, its `prior_scans` earlier and `past_scans` following ones, as
/// far as the sequence goes). `None` when the original skips the frame.
pub fn voxelize_frame_in_memory(
    poses: &SequencePoses,
    scans: &dyn ScanSource,
    cfg: &VoxelizeConfig,
    t: usize,
) -> Result<Option<FrameVoxels>> {
    let g = geometry(cfg)?;
    if poses.len() < scans.len() || t >= scans.len() {
        return Err(DataError::invalid(
            Path::new("<scans in memory>"),
            format!(
                "frame {t} of {} scans with {} poses: every scan needs a pose, and the frame a scan",
                scans.len(),
                poses.len()
            ),
        ));
    }
    frame_volumes(Scans::Memory(scans), poses, cfg, &g, t).map(|v| v.map(|(v, _)| v))
}

fn frame_volumes(
    scans: Scans<'_>,
    poses: &SequencePoses,
    cfg: &VoxelizeConfig,
    g: &Geometry,
    t: usize,
) -> Result<Option<(FrameVoxels, usize)>> {
    let (prior, past) = window(scans.len(), cfg, t);
    // Following scans first: without a labelled point among them the frame is skipped.
    let mut past_scans = Vec::with_capacity(past.len());
    let mut labelled = false;
    for &s in &past {
        let scan = scans.get(s)?;
        labelled |= scan.labels.iter().any(|&l| l > 0);
        past_scans.push(scan);
    }
    if !labelled {
        return Ok(None);
    }
    let filter = Filter::new(cfg);
    let anchor_inv = float::inverse(&poses.poses[t]);
    let relative = |s: usize| float::mul(&anchor_inv, &poses.poses[s]);

    let mut input_hist = Histogram::with_capacity(1 << 17);
    let mut target_hist = Histogram::with_capacity(past.len().max(1) << 17);
    for &s in &prior {
        let scan = scans.get(s)?;
        let m = relative(s);
        for (&p, &l) in scan.points.iter().zip(&scan.labels) {
            if !filter.keeps(p, l) {
                continue;
            }
            if let Some(v) = g.voxel_of(float::transform_point(&m, p)) {
                input_hist.insert(v, l);
                target_hist.insert(v, l);
            }
        }
    }
    for (&s, scan) in past.iter().zip(&past_scans) {
        let m = relative(s);
        for (&p, &l) in scan.points.iter().zip(&scan.labels) {
            if !filter.keeps(p, l) {
                continue;
            }
            if let Some(v) = g.voxel_of(float::transform_point(&m, p)) {
                target_hist.insert(v, l);
            }
        }
    }
    drop(past_scans);
    let (_, input_labels) = input_hist.finish(g.len());
    let (occupied, labels) = target_hist.finish(g.len());

    let occupancy = Occupancy::from_bools(&occupied);
    let mut occlusion = Occlusion::new(g);
    let occl = occlusion.occlusions(&occupancy);
    // An occupied voxel is its own occluder in every pass, and its walk crosses nothing: its
    // visits change nothing but its own state, which `.invalid` ignores (an occupied voxel is
    // never invalid). Marking it visible skips those walks; every other voxel's passes are
    // unchanged.
    let mut invalid: Vec<i8> = occl
        .iter()
        .zip(&occupied)
        .map(|(&s, &o)| if o { grid::VISIBLE } else { s })
        .collect();
    for &s in &past {
        occlusion.update_invalid(&occupancy, &mut invalid, float::translation(&relative(s)));
    }
    let voxels = FrameVoxels {
        input: input_labels.iter().map(|&l| l > 0).collect(),
        labels,
        invalid: invalid
            .iter()
            .zip(&occupied)
            .map(|(&s, &o)| s == OCCLUDED && !o)
            .collect(),
        occluded: occl.iter().map(|&s| s == OCCLUDED).collect(),
    };
    Ok(Some((voxels, prior.len() + past.len())))
}

fn write_frame(dir: &Path, t: usize, v: &FrameVoxels) -> Result<()> {
    let path = |ext: &str| dir.join(format!("{t:06}.{ext}"));
    write_atomic(&path("bin"), &pack_bits(&v.input))?;
    let bytes: Vec<u8> = v.labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    write_atomic(&path("label"), &bytes)?;
    write_atomic(&path("invalid"), &pack_bits(&v.invalid))?;
    write_atomic(&path("occluded"), &pack_bits(&v.occluded))
}

/// `path` made absolute with its existing part canonical (it need not exist yet).
fn resolve(path: &Path) -> PathBuf {
    let abs = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut existing = abs.as_path();
    let mut rest = Vec::new();
    loop {
        if let Ok(c) = existing.canonicalize() {
            return rest.iter().rev().fold(c, |acc: PathBuf, part| acc.join(part));
        }
        match (existing.parent(), existing.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                existing = parent;
            }
            _ => return abs,
        }
    }
}

/// Voxelizes the sequence directory `sequence_dir` into `out_dir/voxels/NNNNNN.{bin, label,
/// invalid, occluded}`, frames in parallel on the current rayon pool. `progress(done, total)`
/// is called after each frame. Errors before writing anything on a missing `velodyne/`,
/// `calib.txt` `Tr` line or pose, a label file whose count differs from its scan's, or an
/// output directory inside the input; never writes into the input directory.
pub fn voxelize_sequence(
    sequence_dir: impl AsRef<Path>,
    out_dir: impl AsRef<Path>,
    cfg: &VoxelizeConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<VoxelizeSummary> {
    let sequence_dir = sequence_dir.as_ref();
    let out_dir = out_dir.as_ref();
    let geometry = geometry(cfg)?;
    let input = VoxelizerInput::open(sequence_dir)?;
    if resolve(out_dir).starts_with(resolve(sequence_dir)) {
        return Err(DataError::invalid(
            out_dir,
            format!(
                "the output directory is inside the input sequence {}: the voxelizer never \
                 writes into its input",
                sequence_dir.display()
            ),
        ));
    }
    let frames = input.frames(cfg);
    // Every scan a frame's window touches must have as many labels as points: check the
    // sizes before any work (the original fails when it reaches the scan).
    let mut touched = vec![false; input.scans.len()];
    for &t in &frames {
        let (prior, past) = window(input.scans.len(), cfg, t);
        for s in prior.into_iter().chain(past) {
            touched[s] = true;
        }
    }
    for (s, _) in touched.iter().enumerate().filter(|(_, t)| **t) {
        check_counts(&input, s)?;
    }
    let voxels_dir = out_dir.join("voxels");
    std::fs::create_dir_all(&voxels_dir).map_err(|e| DataError::io(&voxels_dir, "output directory", e))?;

    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<Option<FrameStats>>> = frames
        .par_iter()
        .map(|&t| {
            let r = frame_volumes(
                Scans::Files(&input, cfg.unlabelled_id),
                &input.poses,
                cfg,
                &geometry,
                t,
            )
            .and_then(|v| match v {
                None => Ok(None),
                Some((v, scans)) => {
                    write_frame(&voxels_dir, t, &v)?;
                    let count = |b: &[bool]| b.iter().filter(|&&x| x).count();
                    Ok(Some(FrameStats {
                        frame: t,
                        scans,
                        input_voxels: count(&v.input),
                        label_voxels: v.labels.iter().filter(|&&l| l != 0).count(),
                        invalid_voxels: count(&v.invalid),
                        occluded_voxels: count(&v.occluded),
                    }))
                }
            });
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, frames.len());
            r
        })
        .collect();
    let mut summary = VoxelizeSummary {
        frames: Vec::new(),
        skipped: Vec::new(),
        scans: input.scans.len(),
        missing_labels: input.labels.iter().filter(|l| l.is_none()).count(),
        voxels_dir,
    };
    for (&t, r) in frames.iter().zip(results) {
        match r? {
            Some(stats) => summary.frames.push(stats),
            None => summary.skipped.push(t),
        }
    }
    Ok(summary)
}

/// Errors when scan `s`'s label file does not hold one label per point (by file size).
fn check_counts(input: &VoxelizerInput, s: usize) -> Result<()> {
    let Some(label_path) = &input.labels[s] else {
        return Ok(());
    };
    let size = |p: &Path, what| {
        std::fs::metadata(p)
            .map(|m| m.len())
            .map_err(|e| DataError::io(p, what, e))
    };
    let points = size(&input.scans[s], "velodyne scan")? / crate::scan::SCAN_POINT_BYTES as u64;
    let labels = size(label_path, "point labels")? / 4;
    if points != labels {
        return Err(DataError::invalid(
            label_path,
            format!(
                "label/scan count mismatch: {labels} labels for the {points} points of {}",
                input.scans[s].display()
            ),
        ));
    }
    Ok(())
}
