//! Training (native only): the paper's loss terms, Adam with a decaying learning rate, and runs
//! that checkpoint atomically and resume exactly.
//!
//! A run is a folder:
//! - `config.json` — the [`TrainConfig`], written once; `--resume` reads it back;
//! - `checkpoints/step-NNNNNNNN.ckpt` — model, optimiser state and step (the last few kept);
//! - `latest.tack` — the newest weights in the shipped format, for `tack eval` mid-run;
//! - `metrics.jsonl` — one [`metrics::StepMetrics`] per step;
//! - `curves.png` — the loss curves, redrawn at every checkpoint.
//!
//! Everything a step depends on is a function of the step number: batch `s` holds tasks
//! `data_seed + s·batch …` (the sampler is deterministic per task seed), and the learning rate
//! is [`TrainConfig::learning_rate`]`(s)`. So a checkpoint needs no RNG state beyond the step,
//! and a resumed run computes the same steps as an uninterrupted one.

pub mod checkpoint;
pub mod contrastive;
pub mod loss;
pub mod metrics;
pub mod mirror;
pub mod plot;
pub mod run;
pub mod study;

use serde::{Deserialize, Serialize};

use crate::data::source::DataSource;
use crate::model::{Tack, TackConfig, Trunk, objectron};
pub use loss::{LocationNorm, LossWeights};

/// Everything that defines a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The network to train.
    #[serde(deserialize_with = "TackConfig::deserialize_with_defaults")]
    pub model: TackConfig,
    /// The tasks it trains on.
    #[serde(default)]
    pub data: DataSource,
    /// Optimiser steps in the whole run (the learning-rate schedule spans them).
    pub steps: u64,
    /// Tasks per step (paper: 32).
    #[serde(default = "default_batch")]
    pub batch_tasks: usize,
    /// Learning rate at step 0 (paper: 1e-4).
    #[serde(default = "default_lr_start")]
    pub lr_start: f64,
    /// Learning rate at the last step (paper: 1e-5).
    #[serde(default = "default_lr_end")]
    pub lr_end: f64,
    /// Steps over which the learning rate ramps up linearly from zero to the schedule's
    /// (0: none, the paper). A high starting rate on a fresh Adam, whose second-moment
    /// estimates are still small, takes steps far larger than the rate says.
    #[serde(default)]
    pub warmup_steps: u64,
    /// Seed of the model's initial parameters.
    #[serde(default)]
    pub init_seed: u64,
    /// Seed of the first training task; batch `s` uses tasks from `data_seed + s·batch_tasks`.
    #[serde(default)]
    pub data_seed: u64,
    /// Write a checkpoint every this many steps.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: u64,
    /// Checkpoints kept on disk (older ones are deleted).
    #[serde(default = "default_keep")]
    pub keep_checkpoints: usize,
    /// Which loss terms to train, with their weights.
    #[serde(default)]
    pub loss: LossWeights,
    /// Train on only this many tasks, cycled (seeds `data_seed …`): the overfitting check that
    /// tells a broken pipeline from a slow one. `None` (the default) draws new tasks every step.
    #[serde(default)]
    pub task_pool: Option<u64>,
    /// Start from these weights (a `.tack` file of the same architecture; the input size may
    /// differ) instead of a seeded initialisation: the next stage of a curriculum, fine-tuning,
    /// or moving to a higher resolution. The optimiser starts fresh.
    #[serde(default)]
    pub init_from: Option<std::path::PathBuf>,
    /// Blocks at the end of the pretrained trunk ([`Trunk::Objectron`]) trained with the head
    /// (0, the default: the trunk frozen; at most its 11 blocks, or 15 to stride 32: see
    /// [`crate::model::objectron::BLOCKS`]).
    #[serde(default)]
    pub trained_trunk_blocks: usize,
    /// The visibility head's learning rate as a multiple of the run's: a head added untrained
    /// to trained weights needs steps the size of a new network's while the rest fine-tunes
    /// (30: 3e-5 → 9e-4, Adam's usual rate for a small MLP).
    #[serde(default = "default_visibility_lr_factor")]
    pub visibility_lr_factor: f64,
    /// The stride-32 decoder level's learning rate as a multiple of the run's
    /// (`--trunk-stride 32`): the level joins trained weights untrained, behind a gate that
    /// starts at zero, so the fine-tuning rate may leave it shut for hundreds of steps. 10 gives
    /// it a new network's rate (1e-3 against 1e-4). Measured over 250 steps at 1e-4 → 3e-5,
    /// neither 1 nor 10 moved a row by 0.05 px (`weights/README.md`).
    #[serde(default = "default_stride32_lr_factor")]
    pub stride32_lr_factor: f64,
    /// The cost volume's learning rate as a multiple of the run's (`--cost-volume`): like the
    /// stride-32 level it joins trained weights untrained, behind gates that start at zero.
    #[serde(default = "default_stride32_lr_factor")]
    pub cost_volume_lr_factor: f64,
    /// Show about half of each render's novel views mirrored left to right, their targets with
    /// them ([`mirror`]): mirror-aware training, so the network cannot find a part by which
    /// way the shoe faces (off by default: the paper's data).
    #[serde(default)]
    pub mirror_views: bool,
}

fn default_visibility_lr_factor() -> f64 {
    30.0
}

fn default_stride32_lr_factor() -> f64 {
    10.0
}

fn default_batch() -> usize {
    32
}
fn default_lr_start() -> f64 {
    1e-4
}
fn default_lr_end() -> f64 {
    1e-5
}
fn default_checkpoint_every() -> u64 {
    100
}
fn default_keep() -> usize {
    3
}

/// The losses one training step minimises: TACK's ([`loss::losses`]: L_adapt, L_auto-enc and
/// segmentation), or for a descriptor network the pixelwise contrastive loss
/// ([`contrastive::losses`], which still measures the KL terms so its curves read like a TACK
/// run's). The choice lives here, above both, so neither loss module needs the other's model.
pub fn step_losses(model: &Tack, batch: &loss::Batch, weights: &LossWeights) -> loss::Losses {
    match &model.descriptor {
        Some(net) => contrastive::losses(net, batch),
        None => loss::losses(model, batch, weights),
    }
}

/// A training config that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid training config: {0}")]
pub struct ConfigError(pub String);

impl TrainConfig {
    /// A run of `steps` steps of the paper's optimisation for `model` on the default data.
    pub fn new(model: TackConfig, steps: u64) -> Self {
        Self {
            model,
            data: DataSource::default(),
            steps,
            batch_tasks: default_batch(),
            lr_start: default_lr_start(),
            lr_end: default_lr_end(),
            warmup_steps: 0,
            init_seed: 0,
            data_seed: 0,
            checkpoint_every: default_checkpoint_every(),
            keep_checkpoints: default_keep(),
            loss: LossWeights::default(),
            task_pool: None,
            init_from: None,
            trained_trunk_blocks: 0,
            visibility_lr_factor: default_visibility_lr_factor(),
            stride32_lr_factor: default_stride32_lr_factor(),
            cost_volume_lr_factor: default_stride32_lr_factor(),
            mirror_views: false,
        }
    }

    /// Checks ranges that would otherwise fail deep inside a run.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError(m));
        self.model
            .validate()
            .map_err(|e| ConfigError(e.to_string()))?;
        if self.steps == 0 {
            return bad("steps must be positive".into());
        }
        if !(1..=4096).contains(&self.batch_tasks) {
            return bad(format!(
                "batch_tasks must be 1 to 4096, not {}",
                self.batch_tasks
            ));
        }
        let lr_ok = |lr: f64| lr.is_finite() && lr > 0.0 && lr < 1.0;
        if !lr_ok(self.lr_start) || !lr_ok(self.lr_end) {
            return bad(format!(
                "learning rates must lie in (0, 1): lr_start {}, lr_end {}",
                self.lr_start, self.lr_end
            ));
        }
        if self.checkpoint_every == 0 || self.keep_checkpoints == 0 {
            return bad("checkpoint_every and keep_checkpoints must be positive".into());
        }
        if self.trained_trunk_blocks > 0 && self.model.trunk != Trunk::Objectron {
            return bad(format!(
                "trained_trunk_blocks = {} needs the pretrained trunk, not {:?}",
                self.trained_trunk_blocks, self.model.trunk
            ));
        }
        let blocks = objectron::blocks_to_stride(self.model.trunk_stride);
        if self.trained_trunk_blocks > blocks {
            return bad(format!(
                "trained_trunk_blocks must be at most the trunk's {blocks} blocks, not {}",
                self.trained_trunk_blocks
            ));
        }
        for (name, f) in [
            ("visibility_lr_factor", self.visibility_lr_factor),
            ("stride32_lr_factor", self.stride32_lr_factor),
            ("cost_volume_lr_factor", self.cost_volume_lr_factor),
        ] {
            if !(f.is_finite() && f > 0.0 && self.lr_start.max(self.lr_end) * f < 1.0) {
                return bad(format!(
                    "{name} must be positive with the learning rates it gives below 1, not {f}"
                ));
            }
        }
        if self.data.conditioning_views == 0 {
            return bad("data.conditioning_views must be positive".into());
        }
        let w = self.loss;
        if [w.adapt, w.autoenc, w.segmentation, w.visibility, w.location]
            .iter()
            .any(|x| !x.is_finite() || *x < 0.0)
            || (w.adapt + w.autoenc == 0.0 && !(self.model.visibility && w.visibility > 0.0))
        {
            return bad(
                "loss weights must be non-negative with adapt or autoenc on (or, for a model \
                 with a visibility head, visibility alone)"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&w.visibility_gradient) {
            return bad(format!(
                "visibility_gradient must lie in [0, 1], not {}",
                w.visibility_gradient
            ));
        }
        if w.visibility_gradient > 0.0 && w.visibility_only() {
            return bad(
                "a visibility-only run freezes the detector: its gradient has nowhere to go                  (train the detector's losses too, or drop visibility_gradient)"
                    .into(),
            );
        }
        if self.task_pool == Some(0) {
            return bad("task_pool must be positive".into());
        }
        if w.adapt + w.autoenc == 0.0 && self.trained_trunk_blocks > 0 {
            return bad(
                "a visibility-only run trains no trunk blocks: drop trained_trunk_blocks".into(),
            );
        }
        if w.adapt > 0.0 && self.data.validation_views == 0 {
            return bad("the adapt loss needs data.validation_views > 0".into());
        }
        Ok(())
    }

    /// The learning rate of step `step`: log-linear from `lr_start` at step 0 to `lr_end` at the
    /// last step (`steps − 1`), i.e. the same factor every step; during the first
    /// `warmup_steps` steps scaled by `(step + 1) / warmup_steps`.
    pub fn learning_rate(&self, step: u64) -> f64 {
        let last = self.steps.saturating_sub(1).max(1) as f64;
        let t = (step as f64 / last).clamp(0.0, 1.0);
        let warmup = if step < self.warmup_steps {
            (step + 1) as f64 / self.warmup_steps as f64
        } else {
            1.0
        };
        warmup * self.lr_start * (self.lr_end / self.lr_start).powf(t)
    }

    /// Seed of the first task of batch `step`.
    pub fn first_task(&self, step: u64) -> u64 {
        self.data_seed + step * self.batch_tasks as u64
    }

    /// Seeds of the tasks of batch `step`.
    pub fn batch_seeds(&self, step: u64) -> Vec<u64> {
        (0..self.batch_tasks as u64)
            .map(|j| {
                let k = step * self.batch_tasks as u64 + j;
                self.data_seed + self.task_pool.map_or(k, |pool| k % pool)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_decays_from_start_to_end() {
        let c = TrainConfig::new(TackConfig::compact(), 101);
        assert!((c.learning_rate(0) - 1e-4).abs() < 1e-18);
        assert!((c.learning_rate(100) - 1e-5).abs() < 1e-18);
        // Halfway in steps is halfway in log: √(1e-4 · 1e-5).
        assert!((c.learning_rate(50) - (1e-9f64).sqrt()).abs() < 1e-15);
        assert!(c.learning_rate(30) > c.learning_rate(31));
        // Warm-up: a tenth of the schedule's rate at step 0, the full rate from step 9 on.
        let warm = TrainConfig {
            warmup_steps: 10,
            ..c.clone()
        };
        assert!((warm.learning_rate(0) - 0.1 * c.learning_rate(0)).abs() < 1e-18);
        assert!((warm.learning_rate(4) - 0.5 * c.learning_rate(4)).abs() < 1e-18);
        assert_eq!(warm.learning_rate(9), c.learning_rate(9));
        assert_eq!(warm.learning_rate(50), c.learning_rate(50));
    }

    #[test]
    fn configs_round_trip_and_bad_ones_are_named() {
        let c = TrainConfig::new(TackConfig::compact(), 10);
        let text = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<TrainConfig>(&text).unwrap(), c);
        let mut bad = c.clone();
        bad.lr_start = 0.0;
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("learning rates")
        );
        let mut bad = c.clone();
        bad.loss.adapt = 0.0;
        bad.loss.autoenc = 0.0;
        assert!(bad.validate().is_err());
        assert!(c.validate().is_ok());
        // Trunk blocks to train: only for the pretrained trunk, and at most all of them.
        let mut bad = c.clone();
        bad.trained_trunk_blocks = 1;
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("pretrained trunk")
        );
        bad.model = bad
            .model
            .with_trunk(Trunk::Objectron)
            .with_width(64)
            .with_height(48);
        assert!(bad.validate().is_ok());
        bad.trained_trunk_blocks = 12;
        assert!(bad.validate().unwrap_err().to_string().contains("at most"));
    }
}
