//! A shared image trunk (beyond the paper; issue 15's study): one unconditioned U-Net turns each
//! image into per-pixel features once; the task encoder pools those features under the
//! annotation's heatmap, and the decoder is a small conditioned head on the same features.
//!
//! In the paper's network the encoder and the decoder each learn their own view of the image;
//! here the features that describe the annotated part are the ones the decoder searches, so the
//! two losses train one image network, and a training task runs it once per view instead of an
//! encoder pass over the annotated views plus a decoder pass over every view.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::blocks::{Norm, channel_schedule, he_normal};
use super::condition::{Conditioning, concat_embedding};
use super::decoder::{BlockConfig, DecoderBlock, DecoderOutput, head_output, u_net};
use crate::heatmap::weighted_mean;

/// Configuration of a [`Shared`] network.
#[derive(Config, Debug)]
pub struct SharedConfig {
    /// Channels of the trunk's level 0.
    pub base_channels: usize,
    /// Down (and up) blocks of the trunk.
    pub stages: usize,
    /// Upper bound on channels per level.
    pub max_channels: usize,
    /// Embedding size K.
    pub embedding_size: usize,
    /// Hidden width of the encoder's MLP.
    pub mlp_hidden: usize,
    /// How the head sees the embedding.
    pub conditioning: Conditioning,
    /// Normalisation in the blocks.
    #[config(default = "Norm::None")]
    pub norm: Norm,
    /// Stride of the trunk's stem: 1 or 2.
    #[config(default = 1)]
    pub stem_stride: usize,
    /// Conditioned blocks of the head.
    #[config(default = 2)]
    pub head_blocks: usize,
}

/// Trunk, pooling encoder and conditioned head.
#[derive(Module, Debug)]
pub struct Shared {
    pub(super) stem: DecoderBlock,
    pub(super) down: Vec<DecoderBlock>,
    pub(super) up: Vec<DecoderBlock>,
    pub(super) mlp_hidden: Linear,
    pub(super) mlp_out: Linear,
    pub(super) head: Vec<DecoderBlock>,
    pub(super) out: Conv2d,
    pub(super) concat: bool,
}

impl SharedConfig {
    /// Builds the network on `device`.
    pub fn init(&self, device: &Device) -> Shared {
        let channels = channel_schedule(self.base_channels, self.stages + 1, self.max_channels);
        let c0 = channels[0];
        let plain = BlockConfig {
            conditioning: None,
            norm: self.norm,
        };
        let (stem, down, up) = plain.u_net(3, &channels, self.stem_stride, device);
        let conditioned = BlockConfig {
            conditioning: Some((self.conditioning, self.embedding_size)),
            norm: self.norm,
        };
        let concat = self.conditioning == Conditioning::Concat;
        let head = (0..self.head_blocks)
            .map(|i| {
                let c_in = if i == 0 && concat {
                    c0 + self.embedding_size
                } else {
                    c0
                };
                conditioned.init(c_in, c0, 1, device)
            })
            .collect();
        Shared {
            stem,
            down,
            up,
            mlp_hidden: LinearConfig::new(2 * c0, self.mlp_hidden)
                .with_initializer(he_normal())
                .init(device),
            mlp_out: LinearConfig::new(self.mlp_hidden, self.embedding_size).init(device),
            head,
            out: Conv2dConfig::new([c0, 2], [1, 1]).init(device),
            concat,
        }
    }
}

impl Shared {
    /// The trunk's per-pixel features.
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, centred RGB
    /// - output: `[batch, C₀, H / stem stride, W / stem stride]`
    pub fn features(&self, images: Tensor<4>) -> Tensor<4> {
        u_net(&self.stem, &self.down, &self.up, images, None)
    }

    /// Embeds each annotation from its image's features: the features' mean weighted by the
    /// target heatmap (what the annotated part looks like), beside their plain mean over the
    /// image (which shoe, which view), through an MLP.
    ///
    /// # Shapes
    /// - `features`: `[batch, C₀, h, w]`; `targets`: `[batch, 1, H, W]`, peak 1
    /// - output: `[batch, K]`
    pub fn encode_features(&self, features: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        let [batch, channels, _, _] = features.dims();
        let at_point = weighted_mean(features.clone(), targets);
        let overall = features.mean_dims(&[2, 3]).reshape([batch, channels]);
        let pooled = Tensor::cat(vec![at_point, overall], 1);
        self.mlp_out.forward(relu(self.mlp_hidden.forward(pooled)))
    }

    /// Detects the embedded point in each image from its features.
    ///
    /// # Shapes
    /// - `embedding`: `[batch, K]`; `features`: `[batch, C₀, h, w]`
    /// - `size`: the input's `[H, W]`
    /// - output: heatmap and segmentation logits, each `[batch, 1, H, W]`
    pub fn decode_features(
        &self,
        embedding: Tensor<2>,
        features: Tensor<4>,
        size: [usize; 2],
    ) -> DecoderOutput {
        let mut x = if self.concat {
            concat_embedding(features, embedding.clone())
        } else {
            features
        };
        for block in &self.head {
            x = block.forward(x, Some(&embedding));
        }
        head_output(self.out.forward(x), size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn config() -> SharedConfig {
        SharedConfig::new(4, 2, 8, 4, 8, Conditioning::Film)
    }

    #[test]
    fn pooling_reads_the_features_under_the_target() {
        // A target that is 1 on one pixel and 0 elsewhere pools exactly that pixel's features;
        // moving it to a pixel with other features changes the embedding.
        let dev = Device::flex();
        let net = config().init(&dev);
        let features = Tensor::<4>::from_data(
            TensorData::new((0..4 * 12).map(|i| i as f32).collect(), [1, 4, 3, 4]),
            &dev,
        );
        let one_hot = |pixel: usize| {
            let mut t = vec![0.0f32; 12];
            t[pixel] = 1.0;
            Tensor::<4>::from_data(TensorData::new(t, [1, 1, 3, 4]), &dev)
        };
        let a = net.encode_features(features.clone(), one_hot(5));
        let b = net.encode_features(features.clone(), one_hot(5).mul_scalar(3.0));
        let c = net.encode_features(features, one_hot(10));
        let diff = |x: Tensor<2>, y: Tensor<2>| -> f32 { (x - y).abs().sum().into_scalar() };
        assert!(
            diff(a.clone(), b) < 1e-5,
            "the pooling is a weighted mean: the target's scale does not matter"
        );
        assert!(diff(a, c) > 1e-4);
    }

    #[test]
    fn a_stride_two_stem_halves_the_features_and_keeps_the_output_size() {
        let dev = Device::flex();
        let net = config().with_stem_stride(2).init(&dev);
        let images = Tensor::<4>::zeros([2, 3, 12, 16], &dev);
        let features = net.features(images);
        assert_eq!(features.dims(), [2, 4, 6, 8]);
        let c = net.encode_features(features.clone(), Tensor::ones([2, 1, 12, 16], &dev));
        assert_eq!(c.dims(), [2, 4]);
        let out = net.decode_features(c, features, [12, 16]);
        assert_eq!(out.heatmap.dims(), [2, 1, 12, 16]);
        assert_eq!(out.segmentation.dims(), [2, 1, 12, 16]);
    }
}
