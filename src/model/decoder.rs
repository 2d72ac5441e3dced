//! The decoder `Dec(c, I) → p` (Section III-C, appendices "Conditioning the Decoder" and
//! "Network diagrams"): a residual U-Net with skip connections and the encoder's channel schedule,
//! conditioned on the task embedding before every residual block.
//!
//! Level 0 works at input resolution; each of the `stages` down blocks halves the resolution
//! (stride-2 3×3 conv), each up block doubles it back (nearest upsampling, concatenation with the
//! skip of the same level, 3×3 conv). Every block is `conv → condition → residual → ReLU`. One
//! 1×1 head with two output channels gives the heatmap logits `p` and the auxiliary
//! segmentation logits.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};

use burn::nn::GroupNorm;

use super::blocks::{
    Norm, ResidualBlock, ResidualBlockConfig, channel_schedule, conv3x3, norm_layer,
};
use super::condition::{Condition, ConditionConfig, Conditioning, concat_embedding};

/// Configuration of the [`Decoder`].
#[derive(Config, Debug)]
pub struct DecoderConfig {
    /// Channels at full resolution (paper: 32).
    pub base_channels: usize,
    /// Number of down (and up) blocks (paper: 5).
    pub stages: usize,
    /// Upper bound on channels per level.
    pub max_channels: usize,
    /// Embedding size K.
    pub embedding_size: usize,
    /// How the embedding enters the network.
    pub conditioning: Conditioning,
    /// Normalisation after each block's convolution and in its residual block.
    #[config(default = "Norm::None")]
    pub norm: Norm,
}

/// `conv → (norm) → condition → residual → ReLU`, the unit of both halves of the U-Net.
#[derive(Module, Debug)]
pub struct DecoderBlock {
    conv: Conv2d,
    norm: Option<GroupNorm>,
    condition: Option<Condition>,
    residual: ResidualBlock,
}

impl DecoderBlock {
    fn forward(&self, x: Tensor<4>, embedding: &Tensor<2>) -> Tensor<4> {
        let mut x = self.conv.forward(x);
        if let Some(norm) = &self.norm {
            x = norm.forward(x);
        }
        if let Some(condition) = &self.condition {
            x = condition.forward(x, embedding.clone());
        }
        relu(self.residual.forward(x))
    }
}

/// What the decoder predicts for each image.
#[derive(Debug, Clone)]
pub struct DecoderOutput {
    /// Keypoint heatmap logits `p`, `[batch, 1, H, W]`.
    pub heatmap: Tensor<4>,
    /// Object segmentation logits, `[batch, 1, H, W]`.
    pub segmentation: Tensor<4>,
}

/// The conditioned residual U-Net.
#[derive(Module, Debug)]
pub struct Decoder {
    stem: DecoderBlock,
    down: Vec<DecoderBlock>,
    up: Vec<DecoderBlock>,
    head: Conv2d,
    concat: bool,
}

impl DecoderConfig {
    /// Builds the decoder on `device`.
    pub fn init(&self, device: &Device) -> Decoder {
        let channels = channel_schedule(self.base_channels, self.stages + 1, self.max_channels);
        let block = |c_in: usize, c_out: usize, stride: usize| DecoderBlock {
            conv: conv3x3(c_in, c_out, stride).init(device),
            norm: norm_layer(self.norm, c_out, device),
            condition: ConditionConfig::new(self.conditioning, self.embedding_size, c_out)
                .init(device),
            residual: ResidualBlockConfig::new(c_out)
                .with_norm(self.norm)
                .init(device),
        };
        let concat = self.conditioning == Conditioning::Concat;
        let input_channels = 3 + if concat { self.embedding_size } else { 0 };
        Decoder {
            stem: block(input_channels, channels[0], 1),
            down: channels.windows(2).map(|c| block(c[0], c[1], 2)).collect(),
            // up[s] brings level s+1 back to level s; listed top (s = 0) to bottom.
            up: channels
                .windows(2)
                .map(|c| block(c[1] + c[0], c[0], 1))
                .collect(),
            head: Conv2dConfig::new([channels[0], 2], [1, 1]).init(device),
            concat,
        }
    }
}

impl Decoder {
    /// Detects the embedded point in each image.
    ///
    /// # Shapes
    /// - `embedding`: `[batch, K]` (repeat a task's embedding for each of its images)
    /// - `images`: `[batch, 3, H, W]`, RGB centred on zero (see [`super::Tack`])
    /// - output: heatmap and segmentation logits, each `[batch, 1, H, W]`
    pub fn forward(&self, embedding: Tensor<2>, images: Tensor<4>) -> DecoderOutput {
        let input = if self.concat {
            concat_embedding(images, embedding.clone())
        } else {
            images
        };
        let mut skips = vec![self.stem.forward(input, &embedding)];
        for block in &self.down {
            let x = block.forward(skips[skips.len() - 1].clone(), &embedding);
            skips.push(x);
        }
        let mut x = skips.pop().expect("the stem output is always present");
        for (block, skip) in self.up.iter().rev().zip(skips.into_iter().rev()) {
            let [_, _, height, width] = skip.dims();
            let up = interpolate(
                x,
                InterpolateOptions::new(InterpolateMode::Nearest).with_output_size([height, width]),
            );
            x = block.forward(Tensor::cat(vec![up, skip], 1), &embedding);
        }
        let [batch, _, height, width] = x.dims();
        let out = self.head.forward(x);
        DecoderOutput {
            heatmap: out
                .clone()
                .narrow(1, 0, 1)
                .reshape([batch, 1, height, width]),
            segmentation: out.narrow(1, 1, 1).reshape([batch, 1, height, width]),
        }
    }
}
