//! Checkpoints: every parameter and buffer of a model in one safetensors file, with the
//! model configuration embedded in the header so that a checkpoint cannot be loaded into a
//! model it does not fit.
//!
//! Layout: tensors named as in [`Params`] (`enc.0.conv.conv.weight`, ...), f32, in the
//! registry's shapes; header metadata `lode.format = "lode-rs-checkpoint-v1"`,
//! `lode.config` = the model configuration as JSON, and any extra entries the caller adds
//! (training step, epoch, optimiser state names).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{CheckpointError, NnError};
use crate::layers::Params;

/// The format tag written into every checkpoint.
pub const CHECKPOINT_FORMAT: &str = "lode-rs-checkpoint-v1";

fn f32_bytes(t: &Tensor) -> candle_core::Result<Vec<u8>> {
    let v = t
        .flatten_all()?
        .to_dtype(candle_core::DType::F32)?
        .to_vec1::<f32>()?;
    Ok(lode_data::f32_le_bytes(&v).into_owned())
}

/// Saves `params` (parameters, then buffers) with the configuration `config_json` and extra
/// metadata, atomically (temporary file and rename).
pub fn save_checkpoint(
    path: impl AsRef<Path>,
    params: &Params,
    config_json: &str,
    extra: &[(&str, String)],
) -> Result<(), CheckpointError> {
    let path = path.as_ref();
    let io = |message: String| CheckpointError::Io {
        path: path.to_path_buf(),
        message,
    };
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, v) in params.vars() {
        owned.push((
            name.clone(),
            v.dims().to_vec(),
            f32_bytes(v.as_tensor()).map_err(|e| io(e.to_string()))?,
        ));
    }
    for (name, b) in params.buffers() {
        let t = b.lock().expect("buffer lock").clone();
        owned.push((
            name.clone(),
            t.dims().to_vec(),
            f32_bytes(&t).map_err(|e| io(e.to_string()))?,
        ));
    }
    let views = owned
        .iter()
        .map(|(n, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map(|v| (n.clone(), v))
                .map_err(|e| io(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut meta = HashMap::new();
    meta.insert("lode.format".to_string(), CHECKPOINT_FORMAT.to_string());
    meta.insert("lode.config".to_string(), config_json.to_string());
    for (k, v) in extra {
        meta.insert(format!("lode.{k}"), v.clone());
    }
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| io(e.to_string()))?;
    lode_data::write_atomic(path, &bytes).map_err(|e| io(e.to_string()))
}

/// Rewrites the extra metadata of the checkpoint at `path`, its tensors unchanged: each
/// `(key, Some(value))` sets `lode.key` (as [`save_checkpoint`]'s `extra`), each `(key, None)`
/// removes it. Atomic (temporary file and rename); the format tag is checked first.
pub fn update_checkpoint_extras(
    path: impl AsRef<Path>,
    updates: &[(&str, Option<String>)],
) -> Result<(), CheckpointError> {
    let path = path.as_ref();
    let ck = Checkpoint::read(path)?;
    let format = |message: String| CheckpointError::Format {
        path: path.to_path_buf(),
        message,
    };
    let st = SafeTensors::deserialize(&ck.bytes).map_err(|e| format(e.to_string()))?;
    let mut views = st.tensors();
    views.sort_by(|a, b| a.0.cmp(&b.0));
    let mut meta = ck.metadata.clone();
    for (k, v) in updates {
        let key = format!("lode.{k}");
        match v {
            Some(v) => meta.insert(key, v.clone()),
            None => meta.remove(&key),
        };
    }
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| format(e.to_string()))?;
    lode_data::write_atomic(path, &bytes).map_err(|e| CheckpointError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// A checkpoint read from disk, not yet loaded into a model.
#[derive(Debug)]
pub struct Checkpoint {
    path: PathBuf,
    bytes: Vec<u8>,
    metadata: HashMap<String, String>,
}

impl Checkpoint {
    /// Reads a checkpoint and checks its format tag.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        let path = path.as_ref().to_path_buf();
        let bytes = std::fs::read(&path).map_err(|e| CheckpointError::Io {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| CheckpointError::Format {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let metadata = meta.metadata().clone().unwrap_or_default();
        match metadata.get("lode.format") {
            Some(f) if f == CHECKPOINT_FORMAT => {}
            other => {
                return Err(CheckpointError::Format {
                    path,
                    message: format!("format tag {other:?}, expected {CHECKPOINT_FORMAT:?}"),
                });
            }
        }
        Ok(Self {
            path,
            bytes,
            metadata,
        })
    }

    /// The embedded model configuration (JSON).
    pub fn config_json(&self) -> &str {
        self.metadata.get("lode.config").map(String::as_str).unwrap_or("")
    }

    /// An extra metadata entry saved with [`save_checkpoint`].
    pub fn extra(&self, key: &str) -> Option<&str> {
        self.metadata.get(&format!("lode.{key}")).map(String::as_str)
    }

    /// The operating threshold the checkpoint records (`threshold` in its metadata: the best
    /// threshold of the validation that selected it, or `lode eval --save-operating-point`'s).
    pub fn operating_threshold(&self) -> Result<Option<f32>, CheckpointError> {
        self.extra("threshold")
            .map(|t| {
                t.parse::<f32>()
                    .map_err(|_| self.metadata_error(format!("threshold {t:?} is not a number")))
            })
            .transpose()
    }

    /// The carving the checkpoint's operating point records (`carving` in its metadata,
    /// `MIN,REL`).
    pub fn operating_carving(&self) -> Result<Option<lode_geom::Carving>, CheckpointError> {
        self.extra("carving")
            .map(|c| {
                c.parse::<lode_geom::Carving>()
                    .map_err(|e| self.metadata_error(e.to_string()))
            })
            .transpose()
    }

    /// A fault of a metadata entry.
    pub(crate) fn metadata_error(&self, message: String) -> CheckpointError {
        CheckpointError::Metadata {
            path: self.path.clone(),
            message,
        }
    }

    /// The file it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn tensor_error(&self, name: &str, message: String) -> NnError {
        NnError::Checkpoint(CheckpointError::Tensor {
            path: self.path.clone(),
            name: name.to_string(),
            message,
        })
    }

    /// One f32 tensor of the checkpoint by name, checked against `dims`.
    pub fn tensor(&self, name: &str, dims: &[usize], device: &Device) -> candle_core::Result<Tensor> {
        let st = SafeTensors::deserialize(&self.bytes).map_err(|e| self.tensor_error(name, e.to_string()))?;
        let v = st
            .tensor(name)
            .map_err(|_| self.tensor_error(name, "missing".into()))?;
        if v.dtype() != Dtype::F32 || v.shape() != dims {
            return Err(self
                .tensor_error(
                    name,
                    format!("{:?} {:?}, expected F32 {dims:?}", v.dtype(), v.shape()),
                )
                .into());
        }
        // An F32 tensor of `dims` (checked above) has a multiple of 4 bytes.
        let data = lode_data::f32s_from_le_bytes(v.data())
            .ok_or_else(|| self.tensor_error(name, "a partial f32".into()))?;
        Tensor::from_vec(data, dims, device)
    }

    /// Loads every parameter and buffer of `params` from the checkpoint, after checking that
    /// the embedded configuration equals `config_json` (compared as JSON values, so key order
    /// does not matter).
    pub fn load_into(
        &self,
        params: &Params,
        config_json: &str,
        device: &Device,
    ) -> Result<(), CheckpointError> {
        let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).ok();
        if parse(self.config_json()).is_none() || parse(self.config_json()) != parse(config_json) {
            return Err(CheckpointError::ConfigMismatch {
                path: self.path.clone(),
                expected: config_json.to_string(),
                found: self.config_json().to_string(),
            });
        }
        let st = SafeTensors::deserialize(&self.bytes).map_err(|e| CheckpointError::Format {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        let terr = |name: &str, message: String| CheckpointError::Tensor {
            path: self.path.clone(),
            name: name.to_string(),
            message,
        };
        let read = |name: &str, dims: &[usize]| -> Result<Tensor, CheckpointError> {
            let v = st.tensor(name).map_err(|_| terr(name, "missing".into()))?;
            if v.dtype() != Dtype::F32 || v.shape() != dims {
                return Err(terr(
                    name,
                    format!(
                        "{:?} {:?} in the file, the model has F32 {dims:?}",
                        v.dtype(),
                        v.shape()
                    ),
                ));
            }
            let data =
                lode_data::f32s_from_le_bytes(v.data()).ok_or_else(|| terr(name, "a partial f32".into()))?;
            Tensor::from_vec(data, dims, device).map_err(|e| terr(name, e.to_string()))
        };
        for (name, var) in params.vars() {
            let t = read(name, var.dims())?;
            var.set(&t).map_err(|e| terr(name, e.to_string()))?;
        }
        for (name, b) in params.buffers() {
            let mut guard = b.lock().expect("buffer lock");
            *guard = read(name, guard.dims())?;
        }
        Ok(())
    }
}
