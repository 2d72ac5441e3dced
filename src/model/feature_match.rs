//! Nearest-neighbour matching of the pretrained trunk's features, with no training at all: the
//! baseline that TACK on the trunk ([`super::pretrained`]) has to beat (issue 26's probe).
//!
//! A pixel's descriptor is the trunk's stride-16 feature there, bilinearly upsampled to stride 4
//! and L2-normalised; an annotation's embedding is the descriptor under its point (the target
//! sharpened as the DON baseline reads it, [`super::descriptor::point_descriptor`]), several
//! annotations are averaged, and a view's heatmap logits are the cosine similarity to it over a
//! cold temperature, so the soft-argmax is the most similar pixel. It predicts no mask; its
//! segmentation logits are zero.

use burn::module::Module;
use burn::tensor::Tensor;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use super::decoder::{DecoderOutput, head_output};
use super::descriptor::point_descriptor;
use super::objectron::{FEATURE_CHANNELS, ObjectronTrunk};

/// Temperature of the logits `cos(d, c) / τ`: a pixel 0.1 less similar than the best is e⁻¹⁰
/// times less likely, so the soft-argmax is the nearest neighbour, refined between near ties.
pub const TEMPERATURE: f32 = 0.01;

/// The descriptor size: the stride-16 features' channels.
pub const DESCRIPTOR_SIZE: usize = FEATURE_CHANNELS[2];

/// `x` scaled to unit length along dimension 1 (the channels); the cost volume's descriptors
/// are made unit the same way.
pub(crate) fn unit<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    let norm = x.clone().powi_scalar(2).sum_dim(1).sqrt().clamp_min(1e-6);
    x / norm
}

/// The frozen trunk as a matcher.
#[derive(Module, Debug)]
pub struct FeatureMatch {
    /// The pretrained trunk.
    pub trunk: ObjectronTrunk,
}

impl FeatureMatch {
    /// The matcher of `trunk`.
    pub fn new(trunk: ObjectronTrunk) -> Self {
        Self {
            trunk: trunk.no_grad(),
        }
    }

    /// Every pixel's unit descriptor at stride 4.
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, RGB in `[0, 1]`, sides multiples of 16
    /// - output: `[batch, 112, H/4, W/4]`
    pub fn descriptors(&self, images: Tensor<4>) -> Tensor<4> {
        let features = self.trunk.forward(images);
        let [_, _, h, w] = features.stride4.dims();
        let d = interpolate(
            features.stride16,
            InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([h, w]),
        );
        unit(d)
    }

    /// Each annotation's unit descriptor.
    ///
    /// # Shapes
    /// - `descriptors`: `[n, C, h, w]`; `targets`: `[n, 1, H, W]`, peak 1
    /// - output: `[n, C]`
    pub fn encode_descriptors(&self, descriptors: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        unit(point_descriptor(descriptors, targets))
    }

    /// The heatmap logits `cos(d(u), c) / τ` at the input's size, and zero segmentation logits.
    ///
    /// # Shapes
    /// - `embedding`: `[n, C]`; `descriptors`: `[n, C, h, w]`; `size`: the input's `[H, W]`
    /// - output: `[n, 1, H, W]` each
    pub fn decode_descriptors(
        &self,
        embedding: Tensor<2>,
        descriptors: Tensor<4>,
        size: [usize; 2],
    ) -> DecoderOutput {
        let [n, c, _, _] = descriptors.dims();
        // The mean of several annotations' unit descriptors is shorter than one.
        let embedding = unit(embedding);
        let similarity = (descriptors * embedding.reshape([n, c, 1, 1])).sum_dim(1);
        let logits = similarity.div_scalar(TEMPERATURE);
        head_output(
            Tensor::cat(vec![logits.clone(), logits.zeros_like()], 1),
            size,
        )
    }
}
