//! Datasets for LODE-rs: SemanticKITTI and SemanticPOSS files, read and written; the dataset
//! index and splits; the label maps; and the official completion metric.
//!
//! Every reader returns a [`DataError`] that names the file and says what was expected and
//! what was found; every writer writes atomically (a temporary file renamed into place).
//!
//! ```no_run
//! use lode_data::{CompletionEvaluator, LabelMap, VoxelFrame};
//!
//! # fn main() -> lode_data::Result<()> {
//! let frame = VoxelFrame::read("dataset/sequences/08", 0)?;
//! let map = LabelMap::semantic_kitti();
//! let mut eval = CompletionEvaluator::for_label_map(map);
//! let gt = frame.labels.expect("frame has ground truth");
//! // Score the single-scan input itself as a prediction (occupied voxels as "car").
//! let pred: Vec<u16> = frame.input.iter().map(|&b| if b { 10 } else { 0 }).collect();
//! eval.add_raw(&pred, &gt, &frame.invalid, &map.completion_lut()).unwrap();
//! println!("input IoU {:.1}%", 100.0 * eval.scores().iou);
//! # Ok(())
//! # }
//! ```

mod bootstrap;
mod error;
mod fsutil;
mod index;
mod input;
mod inspect;
mod labelmap;
mod metric;
mod poses;
pub mod poss;
mod samples;
mod scan;
mod score;
pub mod synth;
pub mod voxelize;
mod voxels;

pub use bootstrap::{
    Interval, PairedBootstrap, PairedScore, ground_truth_classes, paired_bootstrap, quantile,
};
pub use error::{DataError, Result};
pub use fsutil::{f32_le_bytes, f32s_from_le_bytes, write_atomic};
pub use index::{
    DATASET_CONFIG_FILE, DatasetConfig, DatasetIndex, SequenceInfo, Split, Splits, labelled_frames,
};
pub use input::{FrameInput, is_voxel_volume};
pub use inspect::{
    ClassCount, DatasetStats, GroundRings, Inspection, PointLabelStats, ScanStats, SequenceStats, TagStats,
    VoxelBitsStats, VoxelLabelStats, dataset_kind_of, inspect, point_label_stats, scan_stats, sequence_stats,
    tag_stats, voxel_bits_stats, voxel_label_stats,
};
pub use labelmap::{CompletionLut, DatasetKind, IGNORED, LabelMap};
pub use metric::{CompletionEvaluator, CompletionScores, MetricInputError};
pub use poses::{
    Calib, calib_text, camera_pose_from_lidar, lidar_poses, poses_text, read_calib, read_poses, read_times,
    write_calib, write_poses, write_times,
};
pub use poss::{PossFrame, PossSequence};
pub use samples::{
    FrameGeometry, NormalOrient, SampleConfig, TrainingSample, draw_sample, normalise_index, rotate_frame,
};
pub use scan::{
    PointLabels, SCAN_POINT_BYTES, Scan, read_labelled_scan, read_point_labels, read_scan, read_scan_xyz,
    write_point_labels, write_scan,
};
pub use score::{FrameEvaluation, score_frames, score_predictions};
pub use synth::{SequenceSim, SynthConfig, SynthSummary};
pub use voxels::{
    BITS_BYTES, LABEL_BYTES, VOLUME_VOXELS, VoxelFrame, pack_bits, prediction_path, read_voxel_bits,
    read_voxel_labels, unpack_bits, voxel_path, write_voxel_bits, write_voxel_labels,
};
