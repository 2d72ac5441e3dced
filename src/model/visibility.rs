//! Whether the detected point is here at all, and whether it is in sight (issue 42's "not
//! found"): a small head on the decoder that gives two logits per view, `found` (the point is
//! in the frame and on this shoe) and `hidden` (found, but behind the shoe).
//!
//! The heatmap's own sharpness cannot say either. TACK finds hidden points too (the paper
//! detects occluded ones on purpose), so a sharp heatmap on the far side of the shoe is a right
//! answer, and the score of [`crate::detect::Detection::score`] ranks visible above hidden views
//! no better than chance (ROC AUC 0.49–0.59, `scripts/eval-suite`). Whether a part is in sight
//! depends on which part it is (the embedding) and from where the shoe is seen, and the
//! pretrained trunk knows the latter: it was trained to regress the shoe's 3D box. Whether the
//! point is here at all is what the appearance path measures, as TAPIR predicts occlusion from
//! its cost volume: how well the best position of the view matches the annotation, and how much
//! of the view is shoe. So the head pools the trunk's stride-16 features and the decoder's
//! finest, conditioned features, each under the predicted heatmap and over the whole image,
//! adds [`CUES`] scalars (the heatmap's peak, spread and mass at the border, the segmentation's mass over the view
//! and under the heatmap, and each cost-volume level's best, mean and under-the-heatmap
//! cosine), appends the embedding, and maps them through an MLP to the two logits. It trains by
//! binary cross-entropy on the sampler's labels: `found` on every view
//! ([`crate::data::task::View::present`]: views without a shoe or zoomed away from the point
//! are the negatives), `hidden` on the views that show the point
//! ([`crate::data::task::View::visible`]). (On the decoder's features alone a visibility head
//! learnt nothing in 400 steps: its loss stayed at the labels' entropy.)
//!
//! Its inputs are detached by default: the head's loss trains the head only, so adding it to a
//! trained detector leaves the detector's heatmaps exactly as they were. A training run may let
//! a share of its gradient through ([`VisibilityHead::with_gradient`]), so that the decoder
//! learns features that say where the point is, beside its own losses.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{log_softmax, relu, sigmoid};
use burn::tensor::{Device, Tensor};

use super::blocks::he_normal;
use super::widen::{self, Layout, WidenError};
use crate::heatmap::weighted_mean;

/// Hidden width of the head's MLP.
const WIDTH: usize = 64;

/// Scalar cues besides the pooled features: the heatmap's log peak probability (over ten), its
/// entropy (over its largest) and its mass in the border band ([`BORDER`]: a point out of the
/// frame pulls the heatmap to the edge nearest to it), the segmentation's mean probability over
/// the view and under the heatmap, and for each of the cost volume's three levels the best, the
/// mean and the under-the-heatmap cosine (zero without a cost volume).
pub const CUES: usize = 5 + 3 * 3;

/// Width of the border band, as a fraction of each side.
const BORDER: f32 = 0.1;

/// The presence and occlusion head of a [`super::pretrained::Pretrained`] decoder.
#[derive(Module, Debug)]
pub struct VisibilityHead {
    hidden: Linear,
    out: Linear,
    /// The share of the head's gradient that reaches what it reads (0: none). Not saved:
    /// a training run sets it.
    gradient: f32,
}

/// The column of "found here" in the head's `[n, 2]` logits.
pub const FOUND: usize = 0;
/// The column of "hidden behind the shoe".
pub const HIDDEN: usize = 1;

impl VisibilityHead {
    /// A head for `channels`-channel decoder features, `trunk_channels`-channel trunk
    /// features and a `embedding_size`-long embedding.
    pub fn new(
        channels: usize,
        trunk_channels: usize,
        embedding_size: usize,
        device: &Device,
    ) -> Self {
        Self {
            hidden: LinearConfig::new(
                2 * (channels + trunk_channels) + CUES + embedding_size,
                WIDTH,
            )
            .with_initializer(he_normal())
            .init(device),
            out: LinearConfig::new(WIDTH, 2).init(device),
            gradient: 0.0,
        }
    }

    /// The head letting `share` (0 to 1) of its gradient back into the features, logits,
    /// cosines and embedding it reads; 0 detaches them.
    pub fn with_gradient(self, share: f32) -> Self {
        Self {
            gradient: share.clamp(0.0, 1.0),
            ..self
        }
    }

    /// The head reading a longer embedding laid out as `embedding` (its K numbers first), the
    /// new numbers' weights zero so that its logits stay as they were.
    pub(super) fn with_embedding(
        self,
        embedding: &Layout,
        device: &Device,
    ) -> Result<Self, WidenError> {
        let [inputs, _] = self.hidden.weight.dims();
        let features = Layout::same(inputs - embedding.narrow_len());
        let wide = LinearConfig::new(features.wide_len() + embedding.wide_len(), WIDTH)
            .with_initializer(he_normal())
            .init(device);
        Ok(Self {
            hidden: widen::linear(
                &self.hidden,
                wide,
                &features.then(embedding.clone()),
                &Layout::same(WIDTH),
            )?,
            ..self
        })
    }

    /// The logits of "the point is found here" and "it is hidden" for each image.
    ///
    /// # Shapes
    /// - `features`: `[n, C, h, w]`, the decoder's finest level
    /// - `logits`: `[n, 2, h, w]`, the heatmap's and the segmentation's at that level
    /// - `trunk`: `[n, T, h', w']`, the trunk's features (stride 16)
    /// - `cosines`: the cost volume's raw cosine maps, `[n, 1, h_s, w_s]` for s = 4, 8, 16
    /// - `embedding`: `[n, K]`
    /// - output: `[n, 2]`
    pub fn forward(
        &self,
        features: Tensor<4>,
        logits: Tensor<4>,
        trunk: Tensor<4>,
        cosines: Option<&[Tensor<4>; 3]>,
        embedding: Tensor<2>,
    ) -> Tensor<2> {
        let share = self.gradient;
        let cosines = cosines.map(|levels| levels.clone().map(|c| passed(c, share)));
        let (cues, belief) = cues(passed(logits, share), cosines.as_ref());
        let pooled = |f: Tensor<4>| {
            let [n, c, _, _] = f.dims();
            let f = passed(f, share);
            [
                standardised(weighted_mean(f.clone(), belief.clone())),
                standardised(f.mean_dims(&[2, 3]).reshape([n, c])),
            ]
        };
        let mut input: Vec<Tensor<2>> = pooled(features).into_iter().collect();
        input.extend(pooled(trunk));
        input.push(cues);
        input.push(passed(embedding, share));
        self.out
            .forward(relu(self.hidden.forward(Tensor::cat(input, 1))))
    }
}

/// The [`CUES`] of each view, `[n, CUES]`, from its heatmap and segmentation logits (`[n, 2,
/// h, w]`) and the cost volume's cosine maps, and the heatmap's probabilities they are pooled
/// under, `[n, 1, h, w]`.
fn cues(logits: Tensor<4>, cosines: Option<&[Tensor<4>; 3]>) -> (Tensor<2>, Tensor<4>) {
    let [n, _, h, w] = logits.dims();
    let device = logits.device();
    let log_belief = log_softmax(logits.clone().narrow(1, 0, 1).reshape([n, h * w]), 1);
    let belief = log_belief.clone().exp();
    let entropy = (belief.clone() * log_belief.clone())
        .sum_dim(1)
        .neg()
        .div_scalar(((h * w) as f32).ln().max(1e-6));
    let belief = belief.reshape([n, 1, h, w]);
    let shoe = sigmoid(logits.narrow(1, 1, 1));
    let band = border_band(h, w, &device);
    let mut cues = vec![
        log_belief.max_dim(1).div_scalar(10.0),
        entropy,
        (belief.clone() * band).sum_dims(&[2, 3]).reshape([n, 1]),
        shoe.clone().mean_dims(&[2, 3]).reshape([n, 1]),
        weighted_mean(shoe, belief.clone()),
    ];
    match cosines {
        Some(levels) => {
            for cos in levels {
                let cos = cos.clone();
                cues.push(cos.clone().max_dims(&[2, 3]).reshape([n, 1]));
                cues.push(cos.clone().mean_dims(&[2, 3]).reshape([n, 1]));
                cues.push(weighted_mean(cos, belief.clone()));
            }
        }
        None => cues.push(Tensor::zeros([n, 9], &device)),
    }
    (Tensor::cat(cues, 1), belief)
}

/// 1 on the cells within [`BORDER`] of an `h × w` map's edges (at least the outermost ring),
/// else 0, `[1, 1, h, w]`.
fn border_band(h: usize, w: usize, device: &Device) -> Tensor<4> {
    let (bh, bw) = (
        ((h as f32 * BORDER).round() as usize).max(1),
        ((w as f32 * BORDER).round() as usize).max(1),
    );
    let band: Vec<f32> = (0..h * w)
        .map(|k| {
            let (i, j) = (k % w, k / w);
            let inside =
                (bw..w.saturating_sub(bw)).contains(&i) && (bh..h.saturating_sub(bh)).contains(&j);
            f32::from(u8::from(!inside))
        })
        .collect();
    Tensor::from_data(burn::tensor::TensorData::new(band, [1, 1, h, w]), device)
}

/// `x` as the head reads it: its value, with `share` of the gradient back into it (detached at
/// 0).
fn passed<const D: usize>(x: Tensor<D>, share: f32) -> Tensor<D> {
    if share > 0.0 {
        x.clone().detach().mul_scalar(1.0 - share) + x.mul_scalar(share)
    } else {
        x.detach()
    }
}

/// Each row scaled to zero mean and unit variance: the trunk's and the decoder's features differ
/// in scale by orders of magnitude, and the MLP's steps are the same size for both.
fn standardised(x: Tensor<2>) -> Tensor<2> {
    let centred = x.clone() - x.mean_dim(1);
    let std = centred
        .clone()
        .powi_scalar(2)
        .mean_dim(1)
        .sqrt()
        .add_scalar(1e-5);
    centred / std
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn standardised_rows_have_zero_mean_and_unit_variance() {
        // [1, 2, 3]: mean 2, variance 2/3, so (x − 2)/√(2/3) = [−1.2247, 0, 1.2247].
        let dev = Device::flex();
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 5.0, 5.0, 5.0], [2, 3]),
            &dev,
        );
        let y = standardised(x).into_data().try_to_vec::<f32>().unwrap();
        let r = (1.5f32).sqrt();
        for (a, b) in y.iter().zip([-r, 0.0, r, 0.0, 0.0, 0.0]) {
            assert!((a - b).abs() < 1e-4, "{y:?}");
        }
    }

    #[test]
    fn the_border_band_is_a_tenth_of_each_side() {
        // 10 × 20: one row and two columns on each side.
        let band: Vec<f32> = border_band(10, 20, &Device::flex())
            .into_data()
            .try_to_vec()
            .unwrap();
        let on = |i: usize, j: usize| band[j * 20 + i] == 1.0;
        assert!(on(0, 5) && on(1, 5) && !on(2, 5) && on(18, 5) && !on(17, 5));
        assert!(on(10, 0) && !on(10, 1) && on(10, 9) && !on(10, 8));
        assert_eq!(band.iter().filter(|&&b| b == 1.0).count(), 200 - 16 * 8);
    }

    #[test]
    fn cues_by_hand() {
        // One 2×2 view: a flat heatmap (peak ¼, entropy ln 4 of ln 4, all of it in the border
        // band: every cell of a 2×2 map is on its edge), segmentation logits 0
        // but one pixel at +∞ (shoe mean (3·½ + 1)/4 = 0.625, the same under the flat belief),
        // and cosine levels constant 0.2 but one 0.8 (best 0.8, mean 0.35, under the belief
        // 0.35).
        let dev = Device::flex();
        let logits = Tensor::<4>::from_data(
            TensorData::new(
                vec![0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e4],
                [1, 2, 2, 2],
            ),
            &dev,
        );
        let cos = Tensor::<4>::from_data(
            TensorData::new(vec![0.2f32, 0.2, 0.2, 0.8], [1, 1, 2, 2]),
            &dev,
        );
        let levels = [cos.clone(), cos.clone(), cos];
        let got: Vec<f32> = cues(logits.clone(), Some(&levels))
            .0
            .into_data()
            .try_to_vec()
            .unwrap();
        let mut want = vec![-(4f32.ln()) / 10.0, 1.0, 1.0, 0.625, 0.625];
        want.extend([0.8, 0.35, 0.35].repeat(3));
        assert_eq!(got.len(), CUES);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{got:?}");
        }
        let without: Vec<f32> = cues(logits, None).0.into_data().try_to_vec().unwrap();
        assert_eq!(&without[..5], &got[..5]);
        assert!(without[5..].iter().all(|&c| c == 0.0));
    }

    #[test]
    fn two_logits_per_image_and_no_gradient_into_its_inputs() {
        let dev = Device::flex().autodiff();
        let head = VisibilityHead::new(3, 5, 2, &dev);
        let features = Tensor::<4>::from_data(
            TensorData::new(
                (0..2 * 3 * 4 * 5).map(|v| v as f32 / 40.0).collect(),
                [2, 3, 4, 5],
            ),
            &dev,
        )
        .require_grad();
        let logits = Tensor::<4>::zeros([2, 2, 4, 5], &dev).require_grad();
        let embedding = Tensor::<2>::ones([2, 2], &dev).require_grad();
        let trunk = Tensor::<4>::ones([2, 5, 2, 3], &dev).require_grad();
        let cosines = [[4, 5], [2, 3], [1, 2]]
            .map(|[h, w]| Tensor::<4>::full([2, 1, h, w], 0.5, &dev).require_grad());
        for cues in [None, Some(&cosines)] {
            let out = head.forward(
                features.clone(),
                logits.clone(),
                trunk.clone(),
                cues,
                embedding.clone(),
            );
            assert_eq!(out.dims(), [2, 2]);
            let grads = out.sum().backward();
            assert!(features.grad(&grads).is_none());
            assert!(trunk.grad(&grads).is_none());
            assert!(logits.grad(&grads).is_none());
            assert!(embedding.grad(&grads).is_none());
            assert!(cosines.iter().all(|c| c.grad(&grads).is_none()));
        }
        // A share of the gradient: the inputs get that share of what they get undetached.
        let grad = |share: f32| -> Vec<f32> {
            let head = head.clone().with_gradient(share);
            let out = head.forward(
                features.clone(),
                logits.clone(),
                trunk.clone(),
                Some(&cosines),
                embedding.clone(),
            );
            let grads = out.sum().backward();
            let mut all: Vec<f32> = features
                .grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec()
                .unwrap();
            all.extend(
                embedding
                    .grad(&grads)
                    .unwrap()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap(),
            );
            all.extend(
                cosines[0]
                    .grad(&grads)
                    .unwrap()
                    .into_data()
                    .try_to_vec::<f32>()
                    .unwrap(),
            );
            all
        };
        let (whole, tenth) = (grad(1.0), grad(0.1));
        assert!(whole.iter().any(|&g| g.abs() > 1e-4));
        for (w, t) in whole.iter().zip(&tenth) {
            assert!((0.1 * w - t).abs() <= 1e-5 + 1e-3 * w.abs(), "{w} {t}");
        }
    }
}
