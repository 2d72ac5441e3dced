//! The task encoder `Enc(I, t) → c` (Section III-C, appendix "Network diagrams").
//!
//! Image and target heatmap are concatenated along channels (they are spatially aligned), a first
//! convolution projects them to `base_channels`, and each stage applies a residual block, a ReLU
//! and a stride-2 convolution that halves the resolution and doubles the channels. A spatial max
//! and an MLP reduce the result to the K-dimensional embedding.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::blocks::{
    Norm, ResidualBlock, ResidualBlockConfig, channel_schedule, conv3x3, he_normal,
};

/// Configuration of the [`Encoder`].
#[derive(Config, Debug)]
pub struct EncoderConfig {
    /// Channels after the first convolution (paper: 32).
    pub base_channels: usize,
    /// Number of downsampling stages (paper: 5).
    pub stages: usize,
    /// Upper bound on channels per level.
    pub max_channels: usize,
    /// Embedding size K (paper: 4).
    pub embedding_size: usize,
    /// Hidden width of the final MLP.
    pub mlp_hidden: usize,
    /// Normalisation in the residual blocks.
    #[config(default = "Norm::None")]
    pub norm: Norm,
    /// Stride of the first convolution: 1 (the paper) or 2.
    #[config(default = 1)]
    pub stem_stride: usize,
}

/// One encoder stage: residual block → ReLU → stride-2 convolution.
#[derive(Module, Debug)]
pub struct EncoderStage {
    residual: ResidualBlock,
    down: Conv2d,
}

/// The task encoder.
#[derive(Module, Debug)]
pub struct Encoder {
    stem: Conv2d,
    stages: Vec<EncoderStage>,
    mlp_hidden: Linear,
    mlp_out: Linear,
}

impl EncoderConfig {
    /// Builds the encoder on `device`.
    pub fn init(&self, device: &Device) -> Encoder {
        let channels = channel_schedule(self.base_channels, self.stages + 1, self.max_channels);
        let stages = channels
            .windows(2)
            .map(|c| EncoderStage {
                residual: ResidualBlockConfig::new(c[0])
                    .with_norm(self.norm)
                    .init(device),
                down: conv3x3(c[0], c[1], 2).init(device),
            })
            .collect();
        let last = channels[self.stages];
        Encoder {
            stem: conv3x3(4, self.base_channels, self.stem_stride).init(device),
            stages,
            mlp_hidden: LinearConfig::new(last, self.mlp_hidden)
                .with_initializer(he_normal())
                .init(device),
            mlp_out: LinearConfig::new(self.mlp_hidden, self.embedding_size).init(device),
        }
    }
}

impl Encoder {
    /// Embeds each (image, target) pair.
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, RGB centred on zero (see [`super::Tack`])
    /// - `targets`: `[batch, 1, H, W]`, Gaussian target heatmaps with peak 1
    /// - output: `[batch, K]`
    pub fn forward(&self, images: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        let mut x = self.stem.forward(Tensor::cat(vec![images, targets], 1));
        for stage in &self.stages {
            x = stage.down.forward(relu(stage.residual.forward(x)));
        }
        let [batch, channels, _, _] = x.dims();
        let pooled = x.max_dims(&[2, 3]).reshape([batch, channels]);
        self.mlp_out.forward(relu(self.mlp_hidden.forward(pooled)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    #[test]
    fn spatial_max_passes_gradient_to_the_maximum_only() {
        let dev = Device::flex().autodiff();
        let x = Tensor::<4>::from_data(
            TensorData::new(
                vec![1.0f32, 5.0, 2.0, 3.0, -1.0, 0.5, 4.0, 0.0],
                [1, 2, 2, 2],
            ),
            &dev,
        )
        .require_grad();
        let y = x.clone().max_dims(&[2, 3]).mul_scalar(2.0).sum();
        let grads = y.backward();
        let g = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(g, vec![0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0]);
    }

    #[test]
    fn the_target_channel_changes_the_embedding_and_gets_gradient() {
        let dev = Device::flex().autodiff();
        let enc = EncoderConfig::new(4, 2, 8, 4, 8).init(&dev);
        let wave =
            |n: usize, f: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * f).sin()).collect() };
        let images = Tensor::<4>::from_data(
            TensorData::new(wave(3 * 16 * 16, 0.3), [1, 3, 16, 16]),
            &dev,
        );
        let mut a = vec![0.0f32; 256];
        a[3 * 16 + 4] = 1.0;
        let mut b = vec![0.0f32; 256];
        b[12 * 16 + 11] = 1.0;
        let ta = Tensor::<4>::from_data(TensorData::new(a, [1, 1, 16, 16]), &dev);
        let tb = Tensor::<4>::from_data(TensorData::new(b, [1, 1, 16, 16]), &dev);
        let ca = enc.forward(images.clone(), ta);
        let cb = enc.forward(images, tb);
        let diff: f32 = (ca.clone() - cb).abs().sum().into_scalar();
        assert!(diff > 1e-6, "the embedding ignores the target: {diff}");
        let grads = ca.sum().backward();
        let g: f32 = enc
            .stem
            .weight
            .grad(&grads)
            .unwrap()
            .abs()
            .sum()
            .into_scalar();
        assert!(g > 0.0);
    }
}
