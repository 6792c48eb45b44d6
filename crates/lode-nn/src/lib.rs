//! The LODE network on candle.
//!
//! The only crate of the workspace that depends on candle: sparse layers as candle custom ops
//! over `lode-sparse`, the discriminative sparse U-Net with pruning and the shape-embedding
//! head, trilinear sampling of the embedding grid, and (with the MLP modules) the SIREN
//! generative model with explicitly built input gradients and the Eikonal losses.

#[macro_use]
mod simd;
#[macro_use]
mod custom_op;

mod adam;
mod background;
mod baselines;
mod bn;
mod calibrate;
mod checkpoint;
mod error;
mod eval;
mod eval_json;
mod layers;
mod lode;
mod loss;
mod mlp;
mod optim;
mod pe;
mod sampling;
mod semantic_a;
mod sparse;
mod train;
mod unet;

pub use adam::Adam;
pub use background::{BackgroundSource, cache_dir, prepare_background};
pub use baselines::{
    Bacon, BaconConfig, BaselineConfig, BaselineEval, BaselineLoss, BaselineNet, DigsConfig,
    FieldDerivatives, FitBatch, FitConfig, FitGradients, FitProgress, FourierConfig, FourierNet, Jet,
    KeptSdf, Method, PREDICT_CHUNK, ScanPoints, SineNet, SirenConfig, baseline_loss, evaluate_baseline,
    fit_gradients, fit_scan, grid_box, predict_grid, sensor_position,
};
pub use calibrate::{
    LabelCalibration, LabelRule, biased_argmax, calibrated_class, collect_label_calibration,
    format_label_bias, kept_at_scale, parse_label_bias, parse_label_scale,
};
pub use checkpoint::{CHECKPOINT_FORMAT, Checkpoint, save_checkpoint, update_checkpoint_extras};
pub use error::{CheckpointError, NnError, NnResult};
pub use eval::{
    CARVED, EvalReport, GROUND_RADIUS, LayerCounts, REFERENCE_THRESHOLDS, ThresholdEvaluator,
    ThresholdScores, carve_seen_free, completion_field, evaluate_frames, ground_level, input_coords,
    mesh_completion, prediction_volume, semantic_prediction_volume, volume_classes,
};
pub use eval_json::{
    CarvingJson, ClassIouJson, EvalJson, InputJson, LayerJson, MiouJson, PerLayerJson, SemanticJson,
    ThresholdJson,
};
pub use layers::{
    Activation, BatchNorm, ConvBnAct, ConvKind, ConvSpec, Params, ResBlock, SparseConv, l2_normalize_rows,
    uniform,
};
pub use lode::{
    KnownCells, Lode, LodeBatch, LodeConfig, LodeLosses, OUTSIDE_BAND, QueryRegion, SemanticConfig,
    SemanticMode, TrainStage, class_weights_from_counts, weighted_cross_entropy,
};
pub use sampling::{CellTable, SampleMode, SamplingPlan, embedding_jacobian_term, sample_embeddings};
pub use semantic_a::{ExtAConfig, SegNet, SscDecoder, full_set, nearest_class, pixel_shuffle_3d};
pub use sparse::{
    SparsePath, SparseTensor, densify, prune, set_sparse_path, sparse_avg_pool, sparse_conv, sparse_path,
    union_add,
};
pub use train::{
    BestCheckpoint, OptimConfig, RealValidation, Selection, StepMetrics, TrainConfig, TrainEvent,
    TrainSummary, best_checkpoint, last_checkpoint, load_model, train,
};
pub use unet::{PruneOutput, UNet, UNetConfig, UNetOutput, bce_with_logits, prune_loss, prune_targets};

pub use loss::{
    ChunkedSdfBackward, SdfLossValues, SdfLossWeights, SdfLosses, sdf_backward, sdf_backward_chunked,
    sdf_losses,
};
pub use mlp::{InputGradMode, Mlp, MlpActivation, MlpConfig, MlpKernel, SdfOutput};
pub use optim::{AdamConfig, StepLr, clip_grad_norm, global_grad_norm};
pub use pe::{PeConvention, PositionalEncoding, PositionalEncodingConfig};
