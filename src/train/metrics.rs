//! The run's metrics log: one JSON object per step in `metrics.jsonl`, appended as training goes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::io::atomic::write_atomically;
use crate::io::json_lines;

/// What one step measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// Step index (0-based).
    pub step: u64,
    /// Learning rate used.
    pub lr: f64,
    /// `L_adapt` of the batch.
    pub adapt: f32,
    /// `L_auto-enc` of the batch.
    pub autoenc: f32,
    /// Segmentation loss of the batch.
    pub segmentation: f32,
    /// Visibility head's loss of the batch (0 without a head; absent in older logs).
    #[serde(default)]
    pub visibility: f32,
    /// `L_loc` of the batch, the views' summed soft-argmax distance from the keypoint in σ
    /// (absent in older logs).
    #[serde(default)]
    pub location: f32,
    /// The weighted total that was minimised.
    pub total: f32,
    /// Tasks per second over this step (data wait included).
    pub tasks_per_s: f64,
    /// Training wall time up to the end of this step, seconds.
    pub elapsed_s: f64,
}

/// Appends one line.
pub fn append(path: &Path, m: &StepMetrics) -> std::io::Result<()> {
    json_lines::append(path, m)
}

/// Reads the log; a torn last line (the process was killed mid-write) is skipped.
pub fn read(path: &Path) -> std::io::Result<Vec<StepMetrics>> {
    json_lines::read(path)
}

/// Drops the entries of steps at or after `step` — the steps a resumed run will redo — so the log
/// holds each step once.
pub fn truncate_from(path: &Path, step: u64) -> std::io::Result<()> {
    let kept: Vec<StepMetrics> = read(path)?.into_iter().filter(|m| m.step < step).collect();
    let mut text = String::new();
    for m in &kept {
        text.push_str(&serde_json::to_string(m).map_err(std::io::Error::other)?);
        text.push('\n');
    }
    write_atomically(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(step: u64) -> StepMetrics {
        StepMetrics {
            step,
            lr: 1e-4,
            adapt: 1.0,
            autoenc: 2.0,
            segmentation: 0.5,
            visibility: 0.0,
            location: 1.5,
            total: 3.05,
            tasks_per_s: 4.0,
            elapsed_s: step as f64,
        }
    }

    #[test]
    fn append_read_truncate() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.jsonl");
        for s in 0..5 {
            append(&path, &m(s)).unwrap();
        }
        assert_eq!(read(&path).unwrap().len(), 5);
        truncate_from(&path, 3).unwrap();
        let left = read(&path).unwrap();
        assert_eq!(
            left.iter().map(|m| m.step).collect::<Vec<_>>(),
            vec![0, 1, 2]
        );
    }
}
