//! Whether the detected point is in sight (issue 28's "not found"): a small head on the
//! decoder's finest features that says if the embedded point is unoccluded in the view.
//!
//! The heatmap's own sharpness cannot say so. TACK finds hidden points too (the paper detects
//! occluded ones on purpose), so a sharp heatmap on the far side of the shoe is a right answer,
//! and the score of [`crate::detect::Detection::score`] ranks visible above hidden views no
//! better than chance (ROC AUC 0.49–0.59, `scripts/eval-suite`). Whether a part is in sight
//! depends on which part it is (the embedding) and from where the shoe is seen, and the
//! pretrained trunk knows the latter: it was trained to regress the shoe's 3D box. The head
//! pools the trunk's stride-16 features and the decoder's finest, conditioned features, each
//! under the predicted heatmap and over the whole image, appends the embedding, and maps them
//! through an MLP to one logit, trained by binary cross-entropy on the renderer's visibility
//! ([`crate::data::task::View::visible`]). (On the decoder's features alone it learnt nothing
//! in 400 steps: its loss stayed at the labels' entropy.)
//!
//! Its inputs are detached: the visibility loss trains the head only, so adding it to a trained
//! detector leaves the detector's heatmaps exactly as they were.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor};

use super::blocks::he_normal;
use super::widen::{self, Layout, WidenError};
use crate::heatmap::weighted_mean;

/// Hidden width of the head's MLP.
const HIDDEN: usize = 64;

/// The visibility head of a [`super::pretrained::Pretrained`] decoder.
#[derive(Module, Debug)]
pub struct VisibilityHead {
    hidden: Linear,
    out: Linear,
}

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
            hidden: LinearConfig::new(2 * (channels + trunk_channels) + embedding_size, HIDDEN)
                .with_initializer(he_normal())
                .init(device),
            out: LinearConfig::new(HIDDEN, 1).init(device),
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
        let wide = LinearConfig::new(features.wide_len() + embedding.wide_len(), HIDDEN)
            .with_initializer(he_normal())
            .init(device);
        Ok(Self {
            hidden: widen::linear(
                &self.hidden,
                wide,
                &features.then(embedding.clone()),
                &Layout::same(HIDDEN),
            )?,
            ..self
        })
    }

    /// The logit of "the point is visible" for each image.
    ///
    /// # Shapes
    /// - `features`: `[n, C, h, w]`, the decoder's finest level
    /// - `heatmap_logits`: `[n, 1, h, w]`, the heatmap at that level
    /// - `trunk`: `[n, T, h', w']`, the trunk's features (stride 16)
    /// - `embedding`: `[n, K]`
    /// - output: `[n, 1]`
    pub fn forward(
        &self,
        features: Tensor<4>,
        heatmap_logits: Tensor<4>,
        trunk: Tensor<4>,
        embedding: Tensor<2>,
    ) -> Tensor<2> {
        let [n, _, h, w] = features.dims();
        let belief = softmax(heatmap_logits.detach().reshape([n, h * w]), 1).reshape([n, 1, h, w]);
        let pooled = |f: Tensor<4>| {
            let [n, c, _, _] = f.dims();
            let f = f.detach();
            [
                standardised(weighted_mean(f.clone(), belief.clone())),
                standardised(f.mean_dims(&[2, 3]).reshape([n, c])),
            ]
        };
        let mut input: Vec<Tensor<2>> = pooled(features).into_iter().collect();
        input.extend(pooled(trunk));
        input.push(embedding.detach());
        self.out
            .forward(relu(self.hidden.forward(Tensor::cat(input, 1))))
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
    fn one_logit_per_image_and_no_gradient_into_its_inputs() {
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
        let logits = Tensor::<4>::zeros([2, 1, 4, 5], &dev).require_grad();
        let embedding = Tensor::<2>::ones([2, 2], &dev).require_grad();
        let trunk = Tensor::<4>::ones([2, 5, 2, 3], &dev).require_grad();
        let out = head.forward(
            features.clone(),
            logits.clone(),
            trunk.clone(),
            embedding.clone(),
        );
        assert_eq!(out.dims(), [2, 1]);
        let grads = out.sum().backward();
        assert!(features.grad(&grads).is_none());
        assert!(trunk.grad(&grads).is_none());
        assert!(logits.grad(&grads).is_none());
        assert!(embedding.grad(&grads).is_none());
    }
}
