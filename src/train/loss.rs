//! The training objective (Sections III-D, III-E and "Hyperparameters"):
//! `L = L_adapt + L_auto-enc + 0.1 · L_seg`, each term switchable for the paper's ablation.
//!
//! With `c = Σᵢ Enc(Iᵢ, tᵢ) / L` over a task's L conditioning views:
//! - `L_adapt = KL(t_{L+1} ‖ Dec(c, I_{L+1}))` on the validation view(s) (Eq. 1);
//! - `L_auto-enc = Σᵢ KL(tᵢ ‖ Dec(c, Iᵢ))` on the conditioning views themselves (Eq. 2);
//! - `L_seg`: per-pixel binary cross-entropy of the decoder's segmentation logits against the
//!   shoe mask, on every decoded view;
//! - `L_loc` (not the paper's, off by default): the distance of each view's soft-argmax from
//!   the keypoint, in σ, summed over the views. The KL terms are mode-covering: mass left on
//!   another part of the shoe costs them little (20 % of it elsewhere costs −ln 0.8 ≈ 0.22),
//!   yet it drags the soft-argmax — the detection and the paper's metric — a fifth of the way
//!   there. `L_loc` charges that mass by how far it pulls the point (integral regression, Sun
//!   et al. 2018).
//!
//! Each term is averaged over the tasks of a batch.

use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::data::task::Task;
use crate::detect::Letterbox;
use crate::heatmap::{gaussian_target, kl_divergence, soft_argmax};
use crate::model::{Tack, visibility};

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
    /// Weight of the visibility head's cross-entropy (not the paper's; a model without the
    /// head has no such term). Its inputs are detached unless [`Self::visibility_gradient`]
    /// says otherwise, so it trains the head alone.
    #[serde(default = "unit_weight")]
    pub visibility: f32,
    /// The share of the visibility head's gradient that reaches the decoder and trunk
    /// features it reads (0, the default: none, the detector untouched by it).
    #[serde(default)]
    pub visibility_gradient: f32,
    /// Weight of `L_loc` (not the paper's: 0, and 0 in configs written before it existed).
    #[serde(default)]
    pub location: f32,
    /// What `L_loc` charges for a view's offset.
    #[serde(default)]
    pub location_norm: LocationNorm,
}

/// How `L_loc` charges a view whose soft-argmax is `d` σ from its keypoint.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum LocationNorm {
    /// `d`: the loss a median minimises. Where the network is torn between two parts it
    /// learns to commit to the likelier one.
    #[default]
    Distance,
    /// `d²`: the loss the RMS error (the paper's metric) is; it learns to hedge between two
    /// parts, as the RMS rewards, and outliers dominate its gradient.
    Squared,
}

fn unit_weight() -> f32 {
    1.0
}

impl LossWeights {
    /// Whether only the visibility head learns (`tack train --losses visibility`).
    pub fn visibility_only(&self) -> bool {
        self.adapt == 0.0
            && self.autoenc == 0.0
            && self.segmentation == 0.0
            && self.visibility > 0.0
            && self.location == 0.0
    }
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            adapt: 1.0,
            autoenc: 1.0,
            segmentation: 0.1,
            visibility: 1.0,
            visibility_gradient: 0.0,
            location: 0.0,
            location_norm: LocationNorm::Distance,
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
    /// The distinct images when tasks share a render's views (`--keypoints-per-render`):
    /// `[renders · views, 3, H, W]` and, for each row of `images`, its row here. A frozen
    /// pretrained trunk then sees each image once ([`Tack::episode`]).
    pub distinct: Option<(Tensor<4>, Tensor<1, Int>)>,
    /// `[tasks · views, 1, H, W]` Gaussian targets.
    pub targets: Tensor<4>,
    /// `[tasks · views, 2]`: the keypoint `(x, y)` in each view, model input pixels (it may
    /// lie outside the image: an off-surface point).
    pub points: Tensor<2>,
    /// The targets' σ, model input pixels: `L_loc`'s unit.
    pub sigma: f32,
    /// `[tasks · views, 1, H, W]` shoe masks.
    pub masks: Tensor<4>,
    /// `[tasks, views]`: 1 where the keypoint is unoccluded in the view, else 0.
    pub visible: Tensor<2>,
    /// `[tasks, views]`: 1 where the keypoint is in the view at all
    /// ([`crate::data::task::View::present`]), else 0. The heatmap terms skip the others; the
    /// presence head learns from them.
    pub present: Tensor<2>,
    /// The tasks' correspondence points ([`crate::data::task::View::correspondences`]), if
    /// they have any.
    pub correspondences: Option<Correspondences>,
}

/// N surface points of each task seen across its views, as targets like the keypoint's.
#[derive(Debug, Clone)]
pub struct Correspondences {
    /// `[tasks · views, N, H, W]` Gaussian targets, zero where a point is not seen.
    pub targets: Tensor<4>,
    /// `[tasks, views, N]`: 1 where the point is seen in the view, else 0.
    pub visible: Tensor<3>,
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
        let mut visible = Vec::with_capacity(n);
        let mut present = Vec::with_capacity(n);
        let mut keypoints = Vec::with_capacity(n * 2);
        // A view of task t is the previous task's same view when both come from one render.
        let mut rows: Vec<i64> = Vec::with_capacity(n);
        let mut distinct = 0i64;
        let model_sigma = letterbox.length_to_model(sigma);
        let points = tasks[0].views[0].correspondences.len();
        let (mut point_targets, mut point_visible) = (
            Vec::with_capacity(n * points * w * h),
            Vec::with_capacity(n * points),
        );
        for (t, task) in tasks.iter().enumerate() {
            assert_eq!(task.views.len(), views, "tasks differ in view count");
            for (j, v) in task.views.iter().enumerate() {
                let shared = t > 0 && tasks[t - 1].views[j].image == v.image;
                rows.push(if shared {
                    rows[rows.len() - views]
                } else {
                    distinct += 1;
                    distinct - 1
                });
                assert_eq!(
                    (v.camera.width as usize, v.camera.height as usize),
                    source,
                    "tasks differ in image size"
                );
                images.extend(letterbox.rgb(&v.image));
                masks.extend(letterbox.gray(&v.mask));
                visible.push(f32::from(u8::from(v.visible)));
                present.push(f32::from(u8::from(v.present)));
                let p = letterbox.to_model(v.point);
                keypoints.extend([p.x as f32, p.y as f32]);
                if !v.present {
                    // No point to find: a flat target keeps the (skipped) KL finite.
                    targets.extend(std::iter::repeat_n(1.0, w * h));
                } else if source == input {
                    targets.extend_from_slice(&v.heatmap);
                } else {
                    targets.extend(gaussian_target(w, h, p.x as f32, p.y as f32, model_sigma));
                }
                assert_eq!(v.correspondences.len(), points, "tasks differ in points");
                for pixel in &v.correspondences {
                    point_visible.push(f32::from(u8::from(pixel.is_some())));
                    match pixel {
                        Some(pixel) => {
                            let p = letterbox.to_model(*pixel);
                            point_targets.extend(gaussian_target(
                                w,
                                h,
                                p.x as f32,
                                p.y as f32,
                                model_sigma,
                            ));
                        }
                        None => point_targets.extend(std::iter::repeat_n(0.0, w * h)),
                    }
                }
            }
        }
        let correspondences = (points > 0).then(|| Correspondences {
            targets: Tensor::from_data(TensorData::new(point_targets, [n, points, h, w]), device),
            visible: Tensor::from_data(
                TensorData::new(point_visible, [tasks.len(), views, points]),
                device,
            ),
        });
        let images = Tensor::from_data(TensorData::new(images, [n, 3, h, w]), device);
        let distinct = (distinct < n as i64).then(|| {
            // The first row showing each distinct image, in order.
            let mut firsts = vec![0i64; distinct as usize];
            for (row, &d) in rows.iter().enumerate().rev() {
                firsts[d as usize] = row as i64;
            }
            let firsts = TensorData::new(firsts, [distinct as usize]);
            (
                images.clone().select(0, Tensor::from_data(firsts, device)),
                Tensor::from_data(TensorData::new(rows, [n]), device),
            )
        });
        Self {
            tasks: tasks.len(),
            conditioning,
            validation: views - conditioning,
            images,
            distinct,
            targets: Tensor::from_data(TensorData::new(targets, [n, 1, h, w]), device),
            points: Tensor::from_data(TensorData::new(keypoints, [n, 2]), device),
            sigma: model_sigma,
            masks: Tensor::from_data(TensorData::new(masks, [n, 1, h, w]), device),
            visible: Tensor::from_data(TensorData::new(visible, [tasks.len(), views]), device),
            present: Tensor::from_data(TensorData::new(present, [tasks.len(), views]), device),
            correspondences,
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
    /// Mean cross-entropy of the visibility head over all decoded views (0 without one).
    pub visibility: Tensor<1>,
    /// Mean over tasks of the views' summed soft-argmax distance from the keypoint, in σ;
    /// measured whatever `L_loc`'s weight and norm.
    pub location: Tensor<1>,
    /// `adapt·w_a + autoenc·w_e + segmentation·w_s + location·w_l`; for the descriptor baseline the
    /// pixelwise contrastive loss, with `adapt` and `autoenc` measured beside it, not minimised.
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

/// Computes the losses of a batch from one [`Tack::episode`]: the embedding of each task's
/// conditioning views, decoded in every view. (A descriptor network trains on the pixelwise
/// contrastive loss instead; [`super::step_losses`] picks.)
pub fn losses(model: &Tack, batch: &Batch, weights: &LossWeights) -> Losses {
    let (_, out) = model.episode(
        batch.images.clone(),
        batch.distinct.clone(),
        batch.targets.clone(),
        batch.tasks,
        batch.conditioning,
    );
    let [location, squared] = location_terms(batch, out.heatmap.clone());
    let charged = match weights.location_norm {
        LocationNorm::Distance => &location,
        LocationNorm::Squared => &squared,
    };
    let (adapt, autoenc) = kl_terms(batch, out.heatmap);
    let segmentation = binary_cross_entropy_with_logits(out.segmentation, batch.masks.clone())
        .mean()
        .reshape([1]);
    let visibility = match out.visibility {
        Some(logits) => presence_terms(batch, logits),
        None => Tensor::zeros([1], &batch.images.device()),
    };
    // Only the terms that are on: a term times zero would still send its gradient back
    // through the whole network, and a visibility-only run would cost a full step.
    let total = [
        (&adapt, weights.adapt),
        (&autoenc, weights.autoenc),
        (&segmentation, weights.segmentation),
        (&visibility, weights.visibility),
        (charged, weights.location),
    ]
    .into_iter()
    .filter(|(_, w)| *w > 0.0)
    .map(|(term, w)| term.clone().mul_scalar(w))
    .reduce(|a, b| a + b)
    .unwrap_or_else(|| Tensor::zeros([1], &batch.images.device()));
    Losses {
        adapt,
        autoenc,
        segmentation,
        visibility,
        location,
        total,
    }
}

/// The presence head's loss over the novel views (the annotated ones show their point by
/// construction, and would swamp the views without it): the cross-entropy of `found`, plus
/// that of `hidden` over the views that show the point (`found` labels [`Batch::present`],
/// `hidden` one minus [`Batch::visible`]).
///
/// # Shapes
/// - `logits`: `[tasks · views, 2]`, columns [`visibility::FOUND`] and [`visibility::HIDDEN`]
pub(super) fn presence_terms(batch: &Batch, logits: Tensor<2>) -> Tensor<1> {
    let (first, novel) = (batch.conditioning, batch.validation);
    let rows = batch.tasks * novel;
    let novel_of = |t: Tensor<2>| t.narrow(1, first, novel).reshape([rows, 1]);
    let logits = logits
        .reshape([batch.tasks, first + novel, 2])
        .narrow(1, first, novel)
        .reshape([rows, 2]);
    let present = novel_of(batch.present.clone());
    let found = binary_cross_entropy_with_logits(
        logits.clone().narrow(1, visibility::FOUND, 1),
        present.clone(),
    )
    .mean();
    let hidden = binary_cross_entropy_with_logits(
        logits.narrow(1, visibility::HIDDEN, 1),
        novel_of(batch.visible.clone()).neg().add_scalar(1.0),
    );
    let shown = present.clone().sum().clamp_min(1.0);
    (found + (hidden * present).sum() / shown).reshape([1])
}

/// `L_loc` under both norms, `[distance, squared]`: each view's soft-argmax distance `d` from
/// its keypoint in units of the targets' σ, or `d²`, summed over a task's views and averaged
/// over the tasks. The distance is `√(|Δ|² + (σ/100)²)/σ`, smooth where the detection is exact.
pub(super) fn location_terms(batch: &Batch, heatmap_logits: Tensor<4>) -> [Tensor<1>; 2] {
    let views = batch.conditioning + batch.validation;
    let offset = (soft_argmax(heatmap_logits) - batch.points.clone()) / batch.sigma;
    let squared = offset.powi_scalar(2).sum_dim(1);
    let per_task = |per_view: Tensor<2>| {
        (per_view.reshape([batch.tasks, views]) * batch.present.clone())
            .sum_dim(1)
            .mean()
            .reshape([1])
    };
    [
        per_task(squared.clone().add_scalar(1e-4).sqrt()),
        per_task(squared),
    ]
}

/// `(L_adapt, L_auto-enc)`: the validation views' and the conditioning views' KL, each summed
/// over its views that show the point and averaged over the tasks.
pub(super) fn kl_terms(batch: &Batch, heatmap_logits: Tensor<4>) -> (Tensor<1>, Tensor<1>) {
    let views = batch.conditioning + batch.validation;
    let kl = kl_divergence(batch.targets.clone(), heatmap_logits).reshape([batch.tasks, views])
        * batch.present.clone();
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
    (
        sum_views(batch.conditioning, batch.validation),
        sum_views(0, batch.conditioning),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_data().try_to_vec::<f32>().unwrap()[0]
    }

    #[test]
    fn location_is_the_soft_argmax_offset_in_sigma_summed_over_views() {
        // One task of two 5×1 views, σ = 2. View 0's mass sits on x = 3 (logit 0, the rest
        // −1e4), its keypoint at x = 1: 2 px off. View 1 is uniform, soft-argmax x = 2, on its
        // keypoint. With the smoothing floor (σ/100)² = 4e-4:
        // (√(4 + 4e-4) + √(4e-4)) / 2 = (2.0001 + 0.02) / 2 = 1.01005.
        let dev = Device::flex();
        let mut logits = vec![-1e4f32; 5];
        logits[3] = 0.0;
        logits.extend([0.0f32; 5]);
        let batch = Batch {
            tasks: 1,
            conditioning: 1,
            validation: 1,
            images: Tensor::zeros([2, 3, 1, 5], &dev),
            distinct: None,
            targets: Tensor::zeros([2, 1, 1, 5], &dev),
            points: Tensor::from_data(TensorData::new(vec![1.0f32, 0.0, 2.0, 0.0], [2, 2]), &dev),
            sigma: 2.0,
            masks: Tensor::zeros([2, 1, 1, 5], &dev),
            visible: Tensor::ones([1, 2], &dev),
            present: Tensor::ones([1, 2], &dev),
            correspondences: None,
        };
        let logits = Tensor::<4>::from_data(TensorData::new(logits, [2, 1, 1, 5]), &dev);
        let [distance, squared] = location_terms(&batch, logits).map(scalar);
        assert!((distance - 1.01005).abs() < 1e-5, "{distance}");
        // (2/2)² + 0² = 1.
        assert!((squared - 1.0).abs() < 1e-6, "{squared}");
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
    fn tasks_of_one_render_share_their_distinct_images() {
        // Four tasks, two keypoints per render: renders 0 and 1, four views each, so eight
        // distinct images; row i of the batch is distinct image rows[i], and a pretrained
        // trunk's episode over them equals the one over every row.
        use crate::data::shoe::Split;
        use crate::data::task::{TaskConfig, TaskSampler};
        let dev = Device::flex();
        let config = TaskConfig {
            width: 32,
            height: 32,
            keypoints_per_render: 2,
            ..TaskConfig::default()
        };
        let sampler = TaskSampler::new(config, vec![Split::Train.shoe(0).1]).unwrap();
        let tasks = sampler.sample_many(0..4).unwrap();
        let batch = Batch::from_tasks(&tasks, 3, (32, 32), 5.0, &dev);
        let (distinct, rows) = batch.distinct.clone().expect("tasks share renders");
        assert_eq!(distinct.dims(), [8, 3, 32, 32]);
        let rows_seen = rows
            .clone()
            .into_data()
            .convert::<i64>()
            .try_to_vec::<i64>()
            .unwrap();
        assert_eq!(rows_seen, [0, 1, 2, 3, 0, 1, 2, 3, 4, 5, 6, 7, 4, 5, 6, 7]);
        let gathered = distinct.select(0, rows).into_data();
        assert_eq!(gathered, batch.images.clone().into_data());
        let model = crate::model::TackConfig::new()
            .with_trunk(crate::model::Trunk::Objectron)
            .with_width(32)
            .with_height(32)
            .with_base_channels(8)
            .with_mlp_hidden(16)
            .init_pretrained(crate::model::objectron::PRETRAINED, &dev)
            .unwrap();
        let run = |distinct| {
            let (c, out) =
                model.episode(batch.images.clone(), distinct, batch.targets.clone(), 4, 3);
            (c, out.heatmap)
        };
        let ((c1, h1), (c2, h2)) = (run(batch.distinct.clone()), run(None));
        let gap = |a: Tensor<2>, b: Tensor<2>| -> f32 { (a - b).abs().max().into_scalar() };
        assert!(gap(c1, c2) < 1e-5);
        let gap4 = |a: Tensor<4>, b: Tensor<4>| -> f32 { (a - b).abs().max().into_scalar() };
        assert!(gap4(h1, h2) < 1e-4);
        // One keypoint per render: every image is distinct and nothing is recorded.
        let single = TaskSampler::new(
            TaskConfig {
                width: 32,
                height: 32,
                ..TaskConfig::default()
            },
            vec![Split::Train.shoe(0).1],
        )
        .unwrap();
        let tasks = single.sample_many(0..2).unwrap();
        assert!(
            Batch::from_tasks(&tasks, 3, (32, 32), 5.0, &dev)
                .distinct
                .is_none()
        );
    }

    #[test]
    fn correspondences_become_targets_where_they_are_seen() {
        use crate::data::shoe::Split;
        use crate::data::task::{TaskConfig, TaskSampler};
        let dev = Device::flex();
        let config = TaskConfig {
            width: 32,
            height: 24,
            correspondences: 6,
            ..TaskConfig::default()
        };
        let sampler = TaskSampler::new(config, vec![Split::Train.shoe(0).1]).unwrap();
        let tasks = sampler.sample_many(0..2).unwrap();
        let batch = Batch::from_tasks(&tasks, 3, (32, 24), 5.0, &dev);
        let c = batch
            .correspondences
            .expect("the tasks have correspondences");
        assert_eq!(c.targets.dims(), [8, 6, 24, 32]);
        let visible = c.visible.into_data().try_to_vec::<f32>().unwrap();
        let targets = c.targets.into_data().try_to_vec::<f32>().unwrap();
        let views = tasks.iter().flat_map(|t| &t.views);
        for (row, v) in views.enumerate() {
            for (j, pixel) in v.correspondences.iter().enumerate() {
                assert_eq!(visible[row * 6 + j], f32::from(u8::from(pixel.is_some())));
                let map = &targets[(row * 6 + j) * 24 * 32..][..24 * 32];
                match pixel {
                    Some(p) => {
                        let (x, y) = (p.x.floor() as usize, p.y.floor() as usize);
                        assert!(map[y * 32 + x] > 0.9, "peak at the point");
                    }
                    None => assert!(map.iter().all(|&t| t == 0.0)),
                }
            }
        }
        assert!(visible.contains(&1.0) && visible.contains(&0.0));
        let plain = TaskSampler::new(
            TaskConfig {
                width: 32,
                height: 24,
                ..TaskConfig::default()
            },
            vec![Split::Train.shoe(0).1],
        )
        .unwrap();
        let tasks = plain.sample_many(0..2).unwrap();
        assert!(
            Batch::from_tasks(&tasks, 3, (32, 24), 5.0, &dev)
                .correspondences
                .is_none()
        );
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

    #[test]
    fn presence_terms_by_hand() {
        // One annotated view (its logits, −9 and 9, count for nothing), then two novel ones.
        // Novel view 1 shows its point in sight: logits (2, −1) give ln(1 + e⁻²) for found and
        // ln(1 + e⁻¹) for "not hidden". Novel view 2 shows no point: (0.5, 3) give
        // ln(1 + e^0.5) for "not found", and its hidden logit counts for nothing.
        let dev = Device::flex();
        let labels = || Tensor::from_data(TensorData::new(vec![1.0f32, 1.0, 0.0], [1, 3]), &dev);
        let batch = Batch {
            tasks: 1,
            conditioning: 1,
            validation: 2,
            images: Tensor::zeros([3, 3, 1, 5], &dev),
            distinct: None,
            targets: Tensor::zeros([3, 1, 1, 5], &dev),
            points: Tensor::zeros([3, 2], &dev),
            sigma: 1.0,
            masks: Tensor::zeros([3, 1, 1, 5], &dev),
            visible: labels(),
            present: labels(),
            correspondences: None,
        };
        let logits = Tensor::<2>::from_data(
            TensorData::new(vec![-9.0f32, 9.0, 2.0, -1.0, 0.5, 3.0], [3, 2]),
            &dev,
        );
        let got = scalar(presence_terms(&batch, logits));
        let ln1p = |x: f32| x.exp().ln_1p();
        let want = (ln1p(-2.0) + ln1p(0.5)) / 2.0 + ln1p(-1.0);
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }
}

#[cfg(test)]
mod gradient_tests {
    use super::{Batch, LossWeights, losses};
    use burn::tensor::{Device, Tensor, TensorData};

    #[test]
    fn embedding_expansion_sums_gradients_over_views() {
        // c: [2 tasks, 2], repeated for 3 views each, times fixed weights.
        let dev = Device::flex().autodiff();
        let c = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [2, 2]), &dev)
            .require_grad();
        let w: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let w = Tensor::<2>::from_data(TensorData::new(w, [6, 2]), &dev);
        let y = (c
            .clone()
            .reshape([2, 1, 2])
            .expand([2, 3, 2])
            .reshape([6, 2])
            * w)
            .sum();
        let grads = y.backward();
        let g = c
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        // Task 0 gets rows 0–2 of w: (0+2+4, 1+3+5); task 1 rows 3–5: (6+8+10, 7+9+11).
        assert_eq!(g, vec![6.0, 9.0, 24.0, 27.0]);
    }

    #[test]
    fn mean_then_expand_passes_gradient_to_every_encoding() {
        let dev = Device::flex().autodiff();
        let e = Tensor::<2>::from_data(
            TensorData::new((0..12).map(|i| i as f32).collect::<Vec<_>>(), [6, 2]),
            &dev,
        )
        .require_grad();
        let y = e
            .clone()
            .reshape([2, 3, 2])
            .mean_dim(1)
            .expand([2, 4, 2])
            .reshape([8, 2])
            .sum();
        let grads = y.backward();
        let g = e
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        // Each encoding contributes 1/3 to its task's mean, which is used 4 times.
        for v in g {
            assert!((v - 4.0 / 3.0).abs() < 1e-6, "{v}");
        }
    }

    #[test]
    fn film_broadcast_sums_gradients_over_pixels() {
        let dev = Device::flex().autodiff();
        let x = Tensor::<4>::from_data(
            TensorData::new((1..=8).map(|i| i as f32).collect::<Vec<_>>(), [1, 2, 2, 2]),
            &dev,
        );
        let gamma = Tensor::<2>::from_data(TensorData::new(vec![0.5f32, -1.0], [1, 2]), &dev)
            .require_grad();
        let beta =
            Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0], [1, 2]), &dev).require_grad();
        let y =
            (x * gamma.clone().reshape([1, 2, 1, 1]) + beta.clone().reshape([1, 2, 1, 1])).sum();
        let grads = y.backward();
        let gg = gamma
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let gb = beta
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(gg, vec![1.0 + 2.0 + 3.0 + 4.0, 5.0 + 6.0 + 7.0 + 8.0]);
        assert_eq!(gb, vec![4.0, 4.0]);
    }

    /// The conditional pathway learns at all: two coloured squares per image, the task's point on
    /// the red one or the green one. Only the embedding says which, so a decoder that ignores it
    /// cannot beat "between the two".
    #[test]
    fn the_decoder_learns_to_follow_the_embedding() {
        use crate::heatmap::{gaussian_target, soft_argmax};
        use crate::model::TackConfig;
        use burn::optim::{AdamConfig, GradientsParams};
        use rand::{RngExt, SeedableRng};
        let dev = Device::flex().autodiff();
        let (w, h, views) = (24usize, 24usize, 4usize);
        let mut rng = rand::rngs::Xoshiro256PlusPlus::seed_from_u64(7);
        // One batch: `tasks` tasks, each view with a red and a green 4×4 square.
        let make = |tasks: usize, rng: &mut rand::rngs::Xoshiro256PlusPlus| {
            let (mut images, mut targets, mut points) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..tasks {
                let red: bool = rng.random_bool(0.5);
                for _ in 0..views {
                    let mut img = vec![0.0f32; 3 * w * h];
                    let place = |rng: &mut rand::rngs::Xoshiro256PlusPlus| {
                        (rng.random_range(2..w - 6), rng.random_range(2..h - 6))
                    };
                    let a = place(rng);
                    let mut b = place(rng);
                    while a.0.abs_diff(b.0) < 6 && a.1.abs_diff(b.1) < 6 {
                        b = place(rng);
                    }
                    for (corner, channel) in [(a, 0), (b, 1)] {
                        for y in corner.1..corner.1 + 4 {
                            for x in corner.0..corner.0 + 4 {
                                img[channel * w * h + y * w + x] = 1.0;
                            }
                        }
                    }
                    let c = if red { a } else { b };
                    let (px, py) = (c.0 as f32 + 1.5, c.1 as f32 + 1.5);
                    images.extend(img);
                    targets.extend(gaussian_target(w, h, px, py, 1.5));
                    points.push((px, py));
                }
            }
            let n = tasks * views;
            let batch = Batch {
                tasks,
                conditioning: 3,
                validation: 1,
                images: Tensor::from_data(TensorData::new(images, [n, 3, h, w]), &dev),
                targets: Tensor::from_data(TensorData::new(targets, [n, 1, h, w]), &dev),
                points: Tensor::from_data(
                    TensorData::new(points.iter().flat_map(|&(x, y)| [x, y]).collect(), [n, 2]),
                    &dev,
                ),
                sigma: 1.5,
                masks: Tensor::zeros([n, 1, h, w], &dev),
                visible: Tensor::ones([tasks, views], &dev),
                present: Tensor::ones([tasks, views], &dev),
                correspondences: None,
                distinct: None,
            };
            (batch, points)
        };
        let config = TackConfig::new()
            .with_width(w)
            .with_height(h)
            .with_base_channels(8)
            .with_stages(2)
            .with_max_channels(16)
            .with_mlp_hidden(16);
        let mut model = config.init(&dev).unwrap();
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
        let weights = LossWeights {
            segmentation: 0.0,
            ..LossWeights::default()
        };
        for _ in 0..150 {
            let (batch, _) = make(8, &mut rng);
            let l = losses(&model, &batch, &weights);
            let grads = GradientsParams::from_grads(l.total.backward(), &model);
            model = optim.step(1e-3, model, grads);
        }
        // Adaptation error on new tasks, with each task's own embedding and with a flipped one.
        let (batch, points) = make(32, &mut rng);
        let enc = model.encode(
            batch
                .images
                .clone()
                .reshape([32, 4, 3, h, w])
                .narrow(1, 0, 3)
                .reshape([96, 3, h, w]),
            batch
                .targets
                .clone()
                .reshape([32, 4, 1, h, w])
                .narrow(1, 0, 3)
                .reshape([96, 1, h, w]),
        );
        let c = enc.reshape([32, 3, 4]).mean_dim(1).reshape([32, 4]);
        let novel = batch
            .images
            .reshape([32, 4, 3, h, w])
            .narrow(1, 3, 1)
            .reshape([32, 3, h, w]);
        let rms = |c: Tensor<2>| {
            let p = soft_argmax(model.decode(c, novel.clone()).heatmap)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let sq: f32 = (0..32)
                .map(|t| {
                    let (x, y) = points[t * 4 + 3];
                    (p[2 * t] - x).powi(2) + (p[2 * t + 1] - y).powi(2)
                })
                .sum();
            (sq / 32.0).sqrt()
        };
        let own = rms(c.clone());
        let shifted = rms(Tensor::cat(
            vec![c.clone().narrow(0, 1, 31), c.narrow(0, 0, 1)],
            0,
        ));
        assert!(
            own < 3.0 && own < 0.5 * shifted,
            "own embedding {own:.2} px, another task's {shifted:.2} px"
        );
    }

    #[test]
    fn the_visibility_head_learns_its_labels_and_leaves_the_heatmaps_alone() {
        // Bright views labelled visible, dark ones hidden: a rule the head can learn from the
        // trunk's features. Only the visibility term is minimised; its inputs are detached, so
        // the heatmap of a fixed image must come out bit for bit the same afterwards.
        use crate::model::{TackConfig, Trunk, objectron};
        use burn::optim::{AdamConfig, GradientsParams};
        let dev = Device::flex().autodiff();
        let (w, h, tasks, views) = (64usize, 48usize, 2usize, 4usize);
        let n = tasks * views;
        let bright = |row: usize| row % 3 != 1;
        let images: Vec<f32> = (0..n)
            .flat_map(|row| {
                let level = if bright(row) { 0.8 } else { 0.15 };
                (0..3 * w * h).map(move |i| level + 0.1 * ((i * (row + 3)) as f32 * 0.01).sin())
            })
            .collect();
        let labels: Vec<f32> = (0..n).map(|row| f32::from(u8::from(bright(row)))).collect();
        let batch = Batch {
            tasks,
            conditioning: 3,
            validation: 1,
            images: Tensor::from_data(TensorData::new(images, [n, 3, h, w]), &dev),
            targets: Tensor::ones([n, 1, h, w], &dev),
            points: Tensor::zeros([n, 2], &dev),
            sigma: 1.0,
            masks: Tensor::zeros([n, 1, h, w], &dev),
            visible: Tensor::from_data(TensorData::new(labels, [tasks, views]), &dev),
            present: Tensor::ones([tasks, views], &dev),
            correspondences: None,
            distinct: None,
        };
        let config = TackConfig::new()
            .with_trunk(Trunk::Objectron)
            .with_width(w)
            .with_height(h)
            .with_base_channels(8)
            .with_mlp_hidden(16)
            .with_visibility(true);
        let mut model = config.init_pretrained(objectron::PRETRAINED, &dev).unwrap();
        let only_visibility = LossWeights {
            adapt: 0.0,
            autoenc: 0.0,
            segmentation: 0.0,
            visibility: 1.0,
            ..LossWeights::default()
        };
        let embedding = Tensor::<2>::ones([1, 4], &dev);
        let heatmap = |m: &crate::model::Tack| {
            m.decode(embedding.clone(), batch.images.clone().narrow(0, 0, 1))
                .heatmap
                .into_data()
        };
        let before = heatmap(&model);
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
        let mut first = None;
        let mut last = 0.0;
        for _ in 0..60 {
            let l = losses(&model, &batch, &only_visibility);
            last = l
                .visibility
                .clone()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()[0];
            first.get_or_insert(last);
            let grads = GradientsParams::from_grads(l.total.backward(), &model);
            model = optim.step(1e-2, model, grads);
        }
        let first = first.unwrap();
        assert!(last < 0.3 * first, "visibility loss {first:.3} → {last:.3}");
        assert_eq!(heatmap(&model), before);
        // Frozen but for the head, every loss term's gradient reaches only the head's four
        // tensors (two weights, two biases): no part of the graph is left unfreed.
        let frozen = model.with_only_the_visibility_head_trained();
        let all = losses(&frozen, &batch, &LossWeights::default());
        let grads = GradientsParams::from_grads(all.total.backward(), &frozen);
        assert_eq!(grads.len(), 4);
    }
}
