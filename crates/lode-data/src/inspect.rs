//! What `lode inspect` reports about a file or directory: counts, ranges and histograms.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use lode_geom::VoxelGrid;
use serde::Serialize;

use crate::error::{DataError, Result};
use crate::index::{DatasetConfig, DatasetIndex, SequenceInfo};
use crate::labelmap::{DatasetKind, LabelMap};
use crate::poses::{lidar_poses, read_calib, read_poses};
use crate::scan::{read_point_labels, read_scan};
use crate::voxels::{BITS_BYTES, LABEL_BYTES, VOLUME_VOXELS, read_voxel_bits, read_voxel_labels};

/// A count of one class in a histogram.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ClassCount {
    /// Raw label id (or learning id, in learning histograms).
    pub id: u16,
    /// Class name (`"unknown"` for an id the label map does not define).
    pub name: String,
    /// Number of points or voxels.
    pub count: u64,
}

/// Statistics of a velodyne scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanStats {
    /// Finite points.
    pub points: usize,
    /// Points dropped for NaN / infinite values.
    pub non_finite: usize,
    /// Per-axis minimum of the finite points (metres).
    pub min: [f32; 3],
    /// Per-axis maximum.
    pub max: [f32; 3],
    /// Remission range.
    pub remission_range: [f32; 2],
    /// Points inside the completion grid (x 0..51.2, y -25.6..25.6, z -2..4.4 m).
    pub points_in_grid: usize,
    /// Distinct grid voxels those points fall in (the scan voxelised on the reference grid).
    pub occupied_voxels: usize,
    /// Where the laser rings meet the ground near the sensor.
    pub ground_rings: GroundRings,
}

/// The first laser rings on the ground, a fingerprint of the sensor's elevation angles and
/// mounting height (used to compare synthetic scans with real ones). Measured on points with
/// z < -1 m in 1 m wide corridors through the sensor: |y| < 0.5 m ahead (x > 0) and behind,
/// |x| < 0.5 m to the left (y > 0) and right. `None` where a corridor has no such point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroundRings {
    /// Range of the nearest ground point ahead (m).
    pub ahead: Option<f32>,
    /// Behind.
    pub behind: Option<f32>,
    /// To the left.
    pub left: Option<f32>,
    /// To the right.
    pub right: Option<f32>,
    /// Median gap between consecutive rings ahead with centres between 5 and 7 m (rings:
    /// runs of at least 5 ranges with gaps under 2.5 cm).
    pub spacing_ahead_6m: Option<f32>,
}

/// Gap between two ranges of one corridor that separates two rings (m).
const RING_GAP: f32 = 0.025;
/// Fewest points of a ring (fewer: a stray return).
const RING_POINTS: usize = 5;

fn ground_rings(points: &[[f32; 3]]) -> GroundRings {
    let mut corridors: [Vec<f32>; 4] = Default::default();
    for p in points.iter().filter(|p| p[2] < -1.0) {
        if p[1].abs() < 0.5 {
            corridors[if p[0] > 0.0 { 0 } else { 1 }].push(p[0].abs());
        }
        if p[0].abs() < 0.5 {
            corridors[if p[1] > 0.0 { 2 } else { 3 }].push(p[1].abs());
        }
    }
    for c in &mut corridors {
        c.sort_by(f32::total_cmp);
    }
    let nearest = |c: &Vec<f32>| c.first().copied();
    // Ring centres ahead: means of runs of ranges closer than RING_GAP.
    let mut centres = Vec::new();
    let mut run: Vec<f32> = Vec::new();
    let mut close = |run: &mut Vec<f32>| {
        if run.len() >= RING_POINTS {
            centres.push(run.iter().sum::<f32>() / run.len() as f32);
        }
        run.clear();
    };
    for &r in &corridors[0] {
        if run.last().is_some_and(|&l| r - l >= RING_GAP) {
            close(&mut run);
        }
        run.push(r);
    }
    close(&mut run);
    let mut gaps: Vec<f32> = centres
        .windows(2)
        .filter(|w| (5.0..=7.0).contains(&w[0]) && (5.0..=7.0).contains(&w[1]))
        .map(|w| w[1] - w[0])
        .collect();
    gaps.sort_by(f32::total_cmp);
    let spacing = gaps.get(gaps.len() / 2).copied();
    GroundRings {
        ahead: nearest(&corridors[0]),
        behind: nearest(&corridors[1]),
        left: nearest(&corridors[2]),
        right: nearest(&corridors[3]),
        spacing_ahead_6m: spacing,
    }
}

/// Statistics of a point-label file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointLabelStats {
    /// Labelled points.
    pub points: usize,
    /// Distinct non-zero instance ids.
    pub instances: usize,
    /// Points per raw class, ascending id.
    pub histogram: Vec<ClassCount>,
}

/// Statistics of a bit-packed voxel volume.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VoxelBitsStats {
    /// `input` (`.bin`), `invalid` or `occluded`.
    pub mask: String,
    /// Set voxels.
    pub occupied: usize,
    /// Set voxels / all voxels.
    pub fraction: f64,
    /// Set voxels of each z layer (z = 0 the bottom, 2 m below the sensor), as a fraction of
    /// the layer's 65,536 voxels.
    pub layer_fractions: Vec<f64>,
    /// For an `.invalid` mask: whether it looks like SemanticKITTI's first release (before
    /// August 2020), whose writer stored every voxel one place up in z. The bottom layer,
    /// under the road, is the most often invalid one in the current layout; in the first
    /// release it holds the top layer of the neighbouring column, open sky, almost never
    /// invalid. `None` for other masks, or an `.invalid` too empty to tell.
    pub first_release_layout: Option<bool>,
}

/// Whether an `.invalid` mask looks like the first release's layout (see
/// [`VoxelBitsStats::first_release_layout`]), from its layer fractions and its first bit (the
/// first release never sets voxel 0: nothing was written there).
fn first_release_layout(layers: &[f64], first_bit: bool) -> Option<bool> {
    // Too few invalid voxels just above the bottom to tell where the bottom went.
    if layers.len() < 2 || layers[1] < 0.1 {
        return None;
    }
    Some(!first_bit && layers[0] < 0.01)
}

/// Statistics of a voxel label volume (ground truth or prediction).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VoxelLabelStats {
    /// Non-zero voxels.
    pub occupied: usize,
    /// Voxels per raw class (zero = empty excluded), ascending id.
    pub histogram: Vec<ClassCount>,
    /// Voxels per completion learning class (255 = ignored), empty excluded.
    pub learning_histogram: Vec<ClassCount>,
}

/// Summary of one sequence directory.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceStats {
    /// The directory's index.
    #[serde(flatten)]
    pub info: SequenceInfo,
    /// Frames with point labels.
    pub label_files: usize,
    /// Poses in `poses.txt` (0 if absent).
    pub poses: usize,
    /// Whether `calib.txt` has a `Tr`.
    pub has_tr: bool,
    /// Path length of the lidar pose chain over the whole sequence, metres (needs poses and
    /// calib).
    pub path_length_m: Option<f64>,
}

/// Summary of a dataset root.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetStats {
    /// Kind and splits in force (from `lode-dataset.toml` or the defaults).
    pub config: DatasetConfig,
    /// Every sequence.
    pub sequences: Vec<SequenceStats>,
}

/// What `inspect` found.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Inspection {
    /// A velodyne scan.
    Scan {
        /// The file.
        path: PathBuf,
        /// Its statistics.
        #[serde(flatten)]
        stats: ScanStats,
    },
    /// A per-point label file.
    PointLabels {
        /// The file.
        path: PathBuf,
        /// Its statistics.
        #[serde(flatten)]
        stats: PointLabelStats,
    },
    /// A bit-packed voxel volume.
    VoxelBits {
        /// The file.
        path: PathBuf,
        /// Its statistics.
        #[serde(flatten)]
        stats: VoxelBitsStats,
    },
    /// A voxel label volume.
    VoxelLabels {
        /// The file.
        path: PathBuf,
        /// Its statistics.
        #[serde(flatten)]
        stats: VoxelLabelStats,
    },
    /// A SemanticPOSS range-image tag (`tag/NNNNNN.tag`).
    Tag {
        /// The file.
        path: PathBuf,
        /// Its statistics.
        #[serde(flatten)]
        stats: TagStats,
    },
    /// A sequence directory.
    Sequence {
        /// Its summary.
        #[serde(flatten)]
        stats: SequenceStats,
    },
    /// A dataset root (a directory with `sequences/`).
    Dataset {
        /// The root.
        path: PathBuf,
        /// Its summary.
        #[serde(flatten)]
        stats: DatasetStats,
    },
}

/// Statistics of a scan.
pub fn scan_stats(path: impl AsRef<Path>) -> Result<ScanStats> {
    let scan = read_scan(path)?;
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    let mut occupied = vec![false; grid.len()];
    let mut in_grid = 0;
    for p in &scan.points {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
        if let Some(v) = grid.voxel_of(*p) {
            in_grid += 1;
            occupied[grid.linear(v)] = true;
        }
    }
    let rmin = scan.remission.iter().copied().fold(f32::INFINITY, f32::min);
    let rmax = scan.remission.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Ok(ScanStats {
        points: scan.len(),
        non_finite: scan.dropped_non_finite.len(),
        min,
        max,
        remission_range: [rmin, rmax],
        points_in_grid: in_grid,
        occupied_voxels: occupied.iter().filter(|&&b| b).count(),
        ground_rings: ground_rings(&scan.points),
    })
}

fn histogram(counts: &BTreeMap<u16, u64>, name: impl Fn(u16) -> String) -> Vec<ClassCount> {
    counts
        .iter()
        .map(|(&id, &count)| ClassCount {
            id,
            name: name(id),
            count,
        })
        .collect()
}

fn raw_name(map: &LabelMap, id: u16) -> String {
    map.raw_name(id).unwrap_or("unknown").to_string()
}

/// Statistics of a point-label file, class names from `map`.
pub fn point_label_stats(path: impl AsRef<Path>, map: &LabelMap) -> Result<PointLabelStats> {
    let labels = read_point_labels(path)?;
    let mut counts = BTreeMap::new();
    for &s in &labels.semantic {
        *counts.entry(s).or_insert(0u64) += 1;
    }
    let instances: BTreeSet<u16> = labels.instance.iter().copied().filter(|&i| i != 0).collect();
    Ok(PointLabelStats {
        points: labels.len(),
        instances: instances.len(),
        histogram: histogram(&counts, |id| raw_name(map, id)),
    })
}

/// Statistics of a bit-packed voxel volume.
pub fn voxel_bits_stats(path: impl AsRef<Path>, mask: &str) -> Result<VoxelBitsStats> {
    let bits = read_voxel_bits(path)?;
    let occupied = bits.iter().filter(|&&b| b).count();
    let nz = VoxelGrid::SEMANTIC_KITTI.dims[2];
    let mut layers = vec![0usize; nz];
    for (k, _) in bits.iter().enumerate().filter(|(_, b)| **b) {
        layers[k % nz] += 1;
    }
    let layer_fractions: Vec<f64> = layers
        .iter()
        .map(|&n| n as f64 / (VOLUME_VOXELS / nz) as f64)
        .collect();
    Ok(VoxelBitsStats {
        mask: mask.to_string(),
        occupied,
        fraction: occupied as f64 / VOLUME_VOXELS as f64,
        first_release_layout: if mask == "invalid" {
            first_release_layout(&layer_fractions, bits[0])
        } else {
            None
        },
        layer_fractions,
    })
}

/// Statistics of a voxel label volume, class names from `map`.
pub fn voxel_label_stats(path: impl AsRef<Path>, map: &LabelMap) -> Result<VoxelLabelStats> {
    let labels = read_voxel_labels(path)?;
    let lut = map.completion_lut();
    let mut raw = BTreeMap::new();
    let mut learning = BTreeMap::new();
    for &l in labels.iter().filter(|&&l| l != 0) {
        *raw.entry(l).or_insert(0u64) += 1;
        *learning.entry(lut.map(l) as u16).or_insert(0u64) += 1;
    }
    Ok(VoxelLabelStats {
        occupied: raw.values().sum::<u64>() as usize,
        histogram: histogram(&raw, |id| raw_name(map, id)),
        learning_histogram: histogram(&learning, |id| {
            map.classes
                .get(id as usize)
                .cloned()
                .unwrap_or_else(|| "ignored".to_string())
        }),
    })
}

/// Summary of a sequence directory.
pub fn sequence_stats(dir: impl AsRef<Path>) -> Result<SequenceStats> {
    let dir = dir.as_ref();
    let info = SequenceInfo::scan(dir)?;
    let label_files = std::fs::read_dir(dir.join("labels"))
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == "label"))
                .count()
        })
        .unwrap_or(0);
    let poses_path = dir.join("poses.txt");
    let poses = if poses_path.exists() {
        read_poses(&poses_path)?
    } else {
        Vec::new()
    };
    let calib_path = dir.join("calib.txt");
    let calib = if calib_path.exists() {
        Some(read_calib(&calib_path)?)
    } else {
        None
    };
    let tr = calib.as_ref().and_then(|c| c.get("Tr").copied());
    let path_length_m = match (&tr, poses.len()) {
        (Some(tr), n) if n > 1 => {
            let lp = lidar_poses(&poses, tr);
            Some(
                lp.windows(2)
                    .map(|w| {
                        let (a, b) = (w[0].translation(), w[1].translation());
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                    })
                    .sum(),
            )
        }
        _ => None,
    };
    Ok(SequenceStats {
        info,
        label_files,
        poses: poses.len(),
        has_tr: tr.is_some(),
        path_length_m,
    })
}

fn parent_name(path: &Path) -> Option<&str> {
    path.parent()?.file_name()?.to_str()
}

/// The kind of the dataset `path` lies in: the `lode-dataset.toml` of the nearest directory
/// above it (or `path` itself) that has one, up to a dataset root's depth
/// (`ROOT/sequences/XX/labels/NNNNNN.label`); `None` when there is none.
pub fn dataset_kind_of(path: impl AsRef<Path>) -> Result<Option<DatasetKind>> {
    for dir in path.as_ref().ancestors().take(5) {
        let cfg = dir.join(crate::index::DATASET_CONFIG_FILE);
        if cfg.is_file() {
            return Ok(Some(DatasetConfig::load(&cfg)?.kind));
        }
    }
    Ok(None)
}

/// What a SemanticPOSS `.tag` holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TagStats {
    /// Set pixels (points of its scan).
    pub pixels: usize,
    /// Set pixels of each of the 40 lines, top line first.
    pub per_line: Vec<usize>,
    /// Points of the scan of the same name (`../velodyne/NNNNNN.bin`), if it exists; the
    /// tag is checked against it.
    pub scan_points: Option<usize>,
}

/// Statistics of a `.tag` file, checked against its scan when `../velodyne/` has it.
pub fn tag_stats(path: impl AsRef<Path>) -> Result<TagStats> {
    let path = path.as_ref();
    let mask = crate::poss::read_tag(path)?;
    let per_line: Vec<usize> = mask
        .chunks(crate::poss::POSS_COLUMNS)
        .map(|row| row.iter().filter(|&&b| b).count())
        .collect();
    let pixels = per_line.iter().sum();
    let scan = path
        .parent()
        .and_then(Path::parent)
        .zip(path.file_stem())
        .map(|(seq, stem)| seq.join("velodyne").join(stem).with_extension("bin"));
    let scan_points = match scan {
        Some(s) if s.is_file() => {
            let bytes = std::fs::metadata(&s)
                .map_err(|e| DataError::io(&s, "velodyne scan", e))?
                .len();
            let n = bytes as usize / crate::scan::SCAN_POINT_BYTES;
            crate::poss::point_pixels(path, &mask, n)?;
            Some(n)
        }
        _ => None,
    };
    Ok(TagStats {
        pixels,
        per_line,
        scan_points,
    })
}

/// Inspects `path`: a scan, a point-label file, a voxel file, a SemanticPOSS tag, a sequence directory or a
/// dataset root. The file kind comes from the extension and the parent directory
/// (`velodyne/`, `labels/`, `voxels/`, `predictions/`), then from the size. Class names
/// come from the label map of `kind`.
pub fn inspect(path: impl AsRef<Path>, kind: DatasetKind) -> Result<Inspection> {
    let path = path.as_ref();
    let map = kind.label_map();
    if path.is_dir() {
        if path.join("sequences").is_dir() {
            let index = DatasetIndex::open(path)?;
            let sequences = index
                .sequences
                .iter()
                .map(|s| sequence_stats(&s.dir))
                .collect::<Result<Vec<_>>>()?;
            return Ok(Inspection::Dataset {
                path: path.to_path_buf(),
                stats: DatasetStats {
                    config: index.config,
                    sequences,
                },
            });
        }
        return Ok(Inspection::Sequence {
            stats: sequence_stats(path)?,
        });
    }
    if !path.exists() {
        return Err(DataError::Missing {
            path: path.to_path_buf(),
            what: "file to inspect",
        });
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let parent = parent_name(path);
    let size = std::fs::metadata(path)
        .map_err(|e| DataError::io(path, "file", e))?
        .len();
    let p = path.to_path_buf();
    match ext {
        "invalid" | "occluded" => Ok(Inspection::VoxelBits {
            stats: voxel_bits_stats(path, ext)?,
            path: p,
        }),
        "bin" if parent == Some("voxels") || (parent != Some("velodyne") && size == BITS_BYTES as u64) => {
            Ok(Inspection::VoxelBits {
                stats: voxel_bits_stats(path, "input")?,
                path: p,
            })
        }
        "bin" => Ok(Inspection::Scan {
            stats: scan_stats(path)?,
            path: p,
        }),
        "label"
            if matches!(parent, Some("voxels") | Some("predictions"))
                || (parent != Some("labels") && size == LABEL_BYTES as u64) =>
        {
            Ok(Inspection::VoxelLabels {
                stats: voxel_label_stats(path, map)?,
                path: p,
            })
        }
        "label" => Ok(Inspection::PointLabels {
            stats: point_label_stats(path, map)?,
            path: p,
        }),
        "tag" => Ok(Inspection::Tag {
            stats: tag_stats(path)?,
            path: p,
        }),
        _ => Err(DataError::invalid(
            path,
            "unknown file kind: expected a .bin scan or voxel volume, a .label, .invalid, \
             .occluded or .tag file, or a sequence or dataset directory",
        )),
    }
}
