//! The training objective (Sections III-D, III-E and "Hyperparameters"):
//! `L = L_adapt + L_auto-enc + 0.1 · L_seg`, each term switchable for the paper's ablation.
//!
//! With `c = Σᵢ Enc(Iᵢ, tᵢ) / L` over a task's L conditioning views:
//! - `L_adapt = KL(t_{L+1} ‖ Dec(c, I_{L+1}))` on the validation view(s) (Eq. 1);
//! - `L_auto-enc = Σᵢ KL(tᵢ ‖ Dec(c, Iᵢ))` on the conditioning views themselves (Eq. 2);
//! - `L_seg`: per-pixel binary cross-entropy of the decoder's segmentation logits against the
//!   shoe mask, on every decoded view.
//!
//! Each term is averaged over the tasks of a batch.

use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use crate::data::task::Task;
use crate::heatmap::{gaussian_target, kl_divergence};
use crate::model::Tack;
use crate::model::input::Letterbox;

/// Which terms the loss includes, with their weights.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Weight of `L_adapt` (paper: 1; 0 trains autoencoder-only).
    pub adapt: f32,
    /// Weight of `L_auto-enc` (paper: 1; 0 trains adapt-only).
    pub autoenc: f32,
    /// Weight of the segmentation loss (paper: 0.1).
    pub segmentation: f32,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            adapt: 1.0,
            autoenc: 1.0,
            segmentation: 0.1,
        }
    }
}

/// A batch of tasks as tensors, conditioning views first.
#[derive(Debug, Clone)]
pub struct Batch {
    /// Tasks in the batch.
    pub tasks: usize,
    /// Conditioning views per task (L).
    pub conditioning: usize,
    /// Validation views per task.
    pub validation: usize,
    /// `[tasks · views, 3, H, W]`, task-major, each task's conditioning views first.
    pub images: Tensor<4>,
    /// `[tasks · views, 1, H, W]` Gaussian targets.
    pub targets: Tensor<4>,
    /// `[tasks · views, 1, H, W]` shoe masks.
    pub masks: Tensor<4>,
}

impl Batch {
    /// Stacks tasks (all with the same view count and image size) into tensors on `device`, at
    /// the model's input size: images and masks are resized through a [`Letterbox`] and each
    /// target is redrawn at the mapped keypoint with `sigma` (pixels of the task's images) scaled
    /// alike, so a model at 80×60 learns the paper's σ = 5 of a 160×120 image.
    ///
    /// # Panics
    /// If the tasks differ in view count or image size, or `conditioning` exceeds the views —
    /// the sampler never makes such batches.
    pub fn from_tasks(
        tasks: &[Task],
        conditioning: usize,
        input: (usize, usize),
        sigma: f32,
        device: &Device,
    ) -> Self {
        let views = tasks[0].views.len();
        assert!(conditioning <= views, "more conditioning views than views");
        let source = (
            tasks[0].views[0].camera.width as usize,
            tasks[0].views[0].camera.height as usize,
        );
        let letterbox = Letterbox::fit(source, input);
        let (w, h) = input;
        let n = tasks.len() * views;
        let (mut images, mut targets, mut masks) = (
            Vec::with_capacity(n * 3 * w * h),
            Vec::with_capacity(n * w * h),
            Vec::with_capacity(n * w * h),
        );
        let model_sigma = sigma * letterbox.scale().0 as f32;
        for task in tasks {
            assert_eq!(task.views.len(), views, "tasks differ in view count");
            for v in &task.views {
                assert_eq!(
                    (v.camera.width as usize, v.camera.height as usize),
                    source,
                    "tasks differ in image size"
                );
                if source == input {
                    images.extend_from_slice(&v.image);
                    targets.extend_from_slice(&v.heatmap);
                    masks.extend_from_slice(&v.mask);
                } else {
                    let p = letterbox.to_model(v.point);
                    images.extend(letterbox.rgb(&v.image));
                    targets.extend(gaussian_target(w, h, p.x as f32, p.y as f32, model_sigma));
                    masks.extend(letterbox.gray(&v.mask));
                }
            }
        }
        Self {
            tasks: tasks.len(),
            conditioning,
            validation: views - conditioning,
            images: Tensor::from_data(TensorData::new(images, [n, 3, h, w]), device),
            targets: Tensor::from_data(TensorData::new(targets, [n, 1, h, w]), device),
            masks: Tensor::from_data(TensorData::new(masks, [n, 1, h, w]), device),
        }
    }
}

/// The loss terms of one batch (each a one-element tensor), and their weighted sum.
#[derive(Debug, Clone)]
pub struct Losses {
    /// Mean over tasks of the validation views' summed KL.
    pub adapt: Tensor<1>,
    /// Mean over tasks of the conditioning views' summed KL.
    pub autoenc: Tensor<1>,
    /// Mean per-pixel segmentation cross-entropy over all decoded views.
    pub segmentation: Tensor<1>,
    /// `adapt·w_a + autoenc·w_e + segmentation·w_s`.
    pub total: Tensor<1>,
}

/// Binary cross-entropy of logits `x` against labels `y` in `[0, 1]`, per element, in the
/// stable form `max(x, 0) − x·y + log(1 + e^{−|x|})`.
pub fn binary_cross_entropy_with_logits<const D: usize>(
    logits: Tensor<D>,
    labels: Tensor<D>,
) -> Tensor<D> {
    relu(logits.clone()) - logits.clone() * labels + logits.abs().neg().exp().add_scalar(1.0).log()
}

/// Computes the losses of a batch: one encoder pass over the conditioning views, one decoder pass
/// over every view.
pub fn losses(model: &Tack, batch: &Batch, weights: &LossWeights) -> Losses {
    let views = batch.conditioning + batch.validation;
    let [n, _, h, w] = batch.images.dims();
    // Conditioning views of every task: rows t·views + i for i < L.
    let per_task = |x: Tensor<4>, c: usize| x.reshape([batch.tasks, views, c, h, w]);
    let cond_images = per_task(batch.images.clone(), 3)
        .narrow(1, 0, batch.conditioning)
        .reshape([batch.tasks * batch.conditioning, 3, h, w]);
    let cond_targets = per_task(batch.targets.clone(), 1)
        .narrow(1, 0, batch.conditioning)
        .reshape([batch.tasks * batch.conditioning, 1, h, w]);
    let encodings = model.encode(cond_images, cond_targets);
    let [_, k] = encodings.dims();
    let embedding = encodings
        .reshape([batch.tasks, batch.conditioning, k])
        .mean_dim(1)
        .expand([batch.tasks, views, k])
        .reshape([n, k]);
    let out = model.decode(embedding, batch.images.clone());
    let kl = kl_divergence(batch.targets.clone(), out.heatmap).reshape([batch.tasks, views]);
    let device = batch.images.device();
    let sum_views = |start: usize, len: usize| {
        if len == 0 {
            Tensor::<1>::zeros([1], &device)
        } else {
            kl.clone()
                .narrow(1, start, len)
                .sum_dim(1)
                .mean()
                .reshape([1])
        }
    };
    let autoenc = sum_views(0, batch.conditioning);
    let adapt = sum_views(batch.conditioning, batch.validation);
    let segmentation = binary_cross_entropy_with_logits(out.segmentation, batch.masks.clone())
        .mean()
        .reshape([1]);
    let total = adapt.clone().mul_scalar(weights.adapt)
        + autoenc.clone().mul_scalar(weights.autoenc)
        + segmentation.clone().mul_scalar(weights.segmentation);
    Losses {
        adapt,
        autoenc,
        segmentation,
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_data().try_to_vec::<f32>().unwrap()[0]
    }

    #[test]
    fn bce_matches_hand_computed_values() {
        // x = 0, y = 1: ln 2. x = 2, y = 0: ln(1 + e²) = 2 + ln(1 + e⁻²). x = −3, y = 1: ln(1 + e³).
        let dev = Device::flex();
        let x = Tensor::<1>::from_data(TensorData::new(vec![0.0f32, 2.0, -3.0], [3]), &dev);
        let y = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 0.0, 1.0], [3]), &dev);
        let got = binary_cross_entropy_with_logits(x, y)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let expected = [2f32.ln(), (1.0 + 2f32.exp()).ln(), (1.0 + 3f32.exp()).ln()];
        for (a, b) in got.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{got:?}");
        }
    }

    #[test]
    fn terms_split_views_and_sum_kl_per_task() {
        // A model whose decoder output we cannot fix by hand, so check the bookkeeping instead:
        // the terms equal KL sums computed view by view from one decoder pass.
        use crate::data::shoe::Split;
        use crate::data::task::{TaskConfig, TaskSampler};
        use crate::model::TackConfig;
        let dev = Device::flex();
        let config = TaskConfig {
            width: 32,
            height: 24,
            ..TaskConfig::default()
        };
        let sampler = TaskSampler::new(config, vec![Split::Train.shoe(0).1]).unwrap();
        let tasks = sampler.sample_many(0..2).unwrap();
        let batch = Batch::from_tasks(&tasks, 3, (32, 24), 5.0, &dev);
        let model = TackConfig::new()
            .with_width(32)
            .with_height(24)
            .with_base_channels(4)
            .with_stages(2)
            .with_max_channels(8)
            .init(&dev)
            .unwrap();
        let l = losses(&model, &batch, &LossWeights::default());
        // Reference: embedding per task from its 3 conditioning views, decode each view alone.
        let mut adapt = 0.0;
        let mut autoenc = 0.0;
        for task in &tasks {
            let one = Batch::from_tasks(std::slice::from_ref(task), 3, (32, 24), 5.0, &dev);
            let c = model.task_embedding(
                one.images.clone().narrow(0, 0, 3),
                one.targets.clone().narrow(0, 0, 3),
            );
            for v in 0..4 {
                let out = model.decode(c.clone(), one.images.clone().narrow(0, v, 1));
                let kl = scalar(kl_divergence(
                    one.targets.clone().narrow(0, v, 1),
                    out.heatmap,
                ));
                if v < 3 { autoenc += kl } else { adapt += kl }
            }
        }
        assert!((scalar(l.adapt.clone()) - adapt / 2.0).abs() < 1e-4 * (1.0 + adapt));
        assert!((scalar(l.autoenc.clone()) - autoenc / 2.0).abs() < 1e-4 * (1.0 + autoenc));
        let total = scalar(l.adapt.clone())
            + scalar(l.autoenc.clone())
            + 0.1 * scalar(l.segmentation.clone());
        assert!((scalar(l.total) - total).abs() < 1e-4 * (1.0 + total));
        // Switching a term off removes it.
        let only_adapt = losses(
            &model,
            &batch,
            &LossWeights {
                autoenc: 0.0,
                segmentation: 0.0,
                ..LossWeights::default()
            },
        );
        assert!((scalar(only_adapt.total) - scalar(l.adapt)).abs() < 1e-5);
    }
}
