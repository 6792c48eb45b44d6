//! The LODE network on candle.
//!
//! The only crate of the workspace that depends on candle: sparse layers as candle custom ops
//! over `lode-sparse`, the discriminative sparse U-Net with pruning and the shape-embedding
//! head, trilinear sampling of the embedding grid, and (with the MLP modules) the SIREN
//! generative model with explicitly built input gradients and the Eikonal losses.

mod checkpoint;
mod layers;
mod loss;
mod mlp;
mod optim;
mod pe;
mod sampling;
mod sparse;
mod unet;

pub use checkpoint::{CHECKPOINT_FORMAT, Checkpoint, CheckpointError, save_checkpoint};
pub use layers::{
    Activation, BatchNorm, ConvBnAct, ConvKind, Params, ResBlock, SparseConv, l2_normalize_rows, uniform,
};
pub use sampling::{SampleMode, SamplingPlan, embedding_jacobian_term, sample_embeddings};
pub use sparse::{SparseTensor, densify, prune, sparse_avg_pool, sparse_conv, union_add};
pub use unet::{
    PruneOutput, UNet, UNetConfig, UNetOutput, bce_with_logits, prune_loss, prune_probability, prune_targets,
};

pub use loss::{
    ChunkedSdfBackward, SdfLossValues, SdfLossWeights, SdfLosses, sdf_backward_chunked, sdf_losses,
};
pub use mlp::{InputGradMode, Mlp, MlpActivation, MlpConfig, MlpKernel, SdfOutput};
pub use optim::{Adam, AdamConfig, StepLr, clip_grad_norm, global_grad_norm};
pub use pe::{PeConvention, PositionalEncoding, PositionalEncodingConfig};
