//! Checkpoints: one checked file per saved step with the run state, the model (in the `.tack`
//! weights format) and Adam's moments, written atomically; the last few are kept.

use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};

use super::TrainConfig;
use crate::io::atomic::write_atomically;
use crate::io::container::{ContainerError, Format};
use crate::model::Tack;
use crate::model::weights::{self, WeightsError, WeightsMeta};

const FORMAT: Format = Format {
    kind: "tack checkpoint",
    magic: *b"TACKCKP\n",
    version: 1,
};

/// Where a run stands at a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunState {
    /// Steps completed; the next step to run.
    pub step: u64,
    /// Tasks trained on so far.
    pub tasks: u64,
    /// Training wall time so far, seconds (summed over resumed sessions).
    pub elapsed_s: f64,
    /// The run's config, so a checkpoint alone says what it continues.
    pub config: TrainConfig,
}

/// Why a checkpoint cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File system trouble.
    #[error("{path}: {source}")]
    Io {
        /// File or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not a checkpoint, or a damaged one.
    #[error("{path}: {source}")]
    Container {
        /// File.
        path: PathBuf,
        /// What is wrong.
        source: ContainerError,
    },
    /// The model inside does not load.
    #[error("{path}: {source}")]
    Weights {
        /// File.
        path: PathBuf,
        /// What is wrong.
        source: WeightsError,
    },
    /// The run state or optimiser state is malformed.
    #[error("{path}: {message}")]
    Malformed {
        /// File.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// A loaded checkpoint.
pub struct Checkpoint {
    /// Run state at the checkpoint.
    pub state: RunState,
    /// The model, on the device it was loaded to.
    pub model: Tack,
    /// The optimiser with its moments restored.
    pub optimizer: ModuleOptimizer,
}

/// The file name of the checkpoint after `step` steps; zero-padded so names sort by step.
fn file_name(step: u64) -> String {
    format!("step-{step:08}.ckpt")
}

/// The checkpoints in `dir`, oldest first, with their steps.
pub fn list(dir: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: dir.to_path_buf(),
        source,
    };
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        let Some(step) = name
            .to_str()
            .and_then(|n| n.strip_prefix("step-"))
            .and_then(|n| n.strip_suffix(".ckpt"))
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        found.push((step, entry.path()));
    }
    found.sort();
    Ok(found)
}

/// Writes the checkpoint of `state` into `dir` and deletes all but the newest `keep`.
pub fn save(
    dir: &Path,
    state: &RunState,
    model: &Tack,
    optimizer: &ModuleOptimizer,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    let path = dir.join(file_name(state.step));
    let malformed = |message: String| CheckpointError::Malformed {
        path: path.clone(),
        message,
    };
    std::fs::create_dir_all(dir).map_err(|source| CheckpointError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let state_json = serde_json::to_vec(state).map_err(|e| malformed(e.to_string()))?;
    let meta = WeightsMeta {
        steps: state.step,
        tasks: state.tasks,
        ..WeightsMeta::default()
    };
    let model_bytes = weights::to_bytes(model, &state.config.model, &meta).map_err(|source| {
        CheckpointError::Weights {
            path: path.clone(),
            source,
        }
    })?;
    let optim_bytes = optimizer
        .into_bytes()
        .map_err(|e| malformed(format!("cannot serialise the optimiser: {e}")))?;
    let bytes = FORMAT.write(&[&state_json, &model_bytes, &optim_bytes]);
    write_atomically(&path, &bytes).map_err(|source| CheckpointError::Io {
        path: path.clone(),
        source,
    })?;
    let all = list(dir)?;
    for (_, old) in all.iter().take(all.len().saturating_sub(keep)) {
        std::fs::remove_file(old).map_err(|source| CheckpointError::Io {
            path: old.clone(),
            source,
        })?;
    }
    Ok(path)
}

/// Reads a checkpoint; the model goes to `device`, the moments into `optimizer` (a fresh one
/// of the run's kind).
pub fn load(
    path: &Path,
    device: &Device,
    optimizer: ModuleOptimizer,
) -> Result<Checkpoint, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let sections = FORMAT
        .read(&bytes, 3)
        .map_err(|source| CheckpointError::Container {
            path: path.to_path_buf(),
            source,
        })?;
    let malformed = |message: String| CheckpointError::Malformed {
        path: path.to_path_buf(),
        message,
    };
    let state: RunState =
        serde_json::from_slice(sections[0]).map_err(|e| malformed(format!("run state: {e}")))?;
    let (model, config, _) =
        weights::from_bytes(sections[1], device).map_err(|source| CheckpointError::Weights {
            path: path.to_path_buf(),
            source,
        })?;
    if config != state.config.model {
        return Err(malformed(
            "model config differs from the run's config".into(),
        ));
    }
    let optimizer = optimizer
        .from_bytes(Bytes::from_bytes_vec(sections[2].to_vec()))
        .map_err(|e| malformed(format!("optimiser state: {e}")))?;
    Ok(Checkpoint {
        state,
        model,
        optimizer,
    })
}
