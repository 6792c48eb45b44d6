//! The LODE network on candle.
//!
//! The only crate of the workspace that depends on candle. The model lands with issue 5
//! (sparse layers as custom ops over `lode-sparse`, trilinear sampling, positional encoding,
//! SIREN with explicit input gradients, Eikonal losses); until then it has no dependencies, so
//! the foundation builds in seconds.
