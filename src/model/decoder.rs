//! The decoder `Dec(c, I) → p` (Section III-C, appendices "Conditioning the Decoder" and
//! "Network diagrams"): a residual U-Net with skip connections and the encoder's channel schedule,
//! conditioned on the task embedding before every residual block.
//!
//! Level 0 works at input resolution; each of the `stages` down blocks halves the resolution
//! (stride-2 3×3 conv), each up block doubles it back (nearest upsampling, concatenation with the
//! skip of the same level, 3×3 conv). Every block is `conv → condition → residual → ReLU`. One
//! 1×1 head with two output channels gives the heatmap logits `p` and the auxiliary
//! segmentation logits. With a stride-2 stem (`stem_stride` 2, beyond the paper) level 0 is at
//! half the input resolution and the logits are upsampled back to it.
//!
//! The same U-Net without conditioning is the shared image trunk of [`super::shared`].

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
    /// Stride of the stem's convolution: 1 (the paper) or 2.
    #[config(default = 1)]
    pub stem_stride: usize,
}

/// `conv → (norm) → condition → residual → ReLU`, the unit of both halves of the U-Net.
#[derive(Module, Debug)]
pub struct DecoderBlock {
    pub(super) conv: Conv2d,
    pub(super) norm: Option<GroupNorm>,
    pub(super) condition: Option<Condition>,
    pub(super) residual: ResidualBlock,
}

/// Configuration of a [`DecoderBlock`].
#[derive(Debug, Clone, Copy)]
pub(super) struct BlockConfig {
    /// Conditioning of the block, with the embedding size K; `None` for an unconditioned block.
    pub conditioning: Option<(Conditioning, usize)>,
    /// Normalisation of the block.
    pub norm: Norm,
}

impl BlockConfig {
    /// A block from `c_in` to `c_out` channels whose convolution has `stride`.
    pub(super) fn init(
        &self,
        c_in: usize,
        c_out: usize,
        stride: usize,
        device: &Device,
    ) -> DecoderBlock {
        DecoderBlock {
            conv: conv3x3(c_in, c_out, stride).init(device),
            norm: norm_layer(self.norm, c_out, device),
            condition: self
                .conditioning
                .and_then(|(kind, k)| ConditionConfig::new(kind, k, c_out).init(device)),
            residual: ResidualBlockConfig::new(c_out)
                .with_norm(self.norm)
                .init(device),
        }
    }

    /// The blocks of a U-Net over `channels` (one level each, level 0 first) taking
    /// `input_channels`: the stem (stride `stem_stride`), the down blocks and the up blocks
    /// (`up[s]` brings level s+1 back to level s).
    pub(super) fn u_net(
        &self,
        input_channels: usize,
        channels: &[usize],
        stem_stride: usize,
        device: &Device,
    ) -> (DecoderBlock, Vec<DecoderBlock>, Vec<DecoderBlock>) {
        (
            self.init(input_channels, channels[0], stem_stride, device),
            channels
                .windows(2)
                .map(|c| self.init(c[0], c[1], 2, device))
                .collect(),
            channels
                .windows(2)
                .map(|c| self.init(c[1] + c[0], c[0], 1, device))
                .collect(),
        )
    }
}

impl DecoderBlock {
    /// # Shapes
    /// - `x`: `[batch, c_in, H, W]`; `embedding`: `[batch, K]`, unused by an unconditioned block
    /// - output: `[batch, c_out, H / stride, W / stride]`
    pub(super) fn forward(&self, x: Tensor<4>, embedding: Option<&Tensor<2>>) -> Tensor<4> {
        let mut x = self.conv.forward(x);
        if let Some(norm) = &self.norm {
            x = norm.forward(x);
        }
        if let (Some(condition), Some(embedding)) = (&self.condition, embedding) {
            x = condition.forward(x, embedding.clone());
        }
        relu(self.residual.forward(x))
    }
}

/// The U-Net's forward pass: the stem, down to the bottom level, back up with the skips.
///
/// # Shapes
/// - `input`: `[batch, c_in, H, W]`
/// - output: level 0's features, `[batch, channels[0], H / stem stride, W / stem stride]`
pub(super) fn u_net(
    stem: &DecoderBlock,
    down: &[DecoderBlock],
    up: &[DecoderBlock],
    input: Tensor<4>,
    embedding: Option<&Tensor<2>>,
) -> Tensor<4> {
    let mut skips = vec![stem.forward(input, embedding)];
    for block in down {
        let x = block.forward(skips[skips.len() - 1].clone(), embedding);
        skips.push(x);
    }
    let mut x = skips.pop().expect("the stem output is always present");
    for (block, skip) in up.iter().rev().zip(skips.into_iter().rev()) {
        let [_, _, height, width] = skip.dims();
        let up = interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Nearest).with_output_size([height, width]),
        );
        x = block.forward(Tensor::cat(vec![up, skip], 1), embedding);
    }
    x
}

/// Splits a 2-channel head output into heatmap and segmentation logits at `size` (`[H, W]`),
/// bilinearly upsampled when the head ran at a lower resolution (a stride-2 stem).
///
/// # Shapes
/// - `out`: `[batch, 2, h, w]`
/// - output: heatmap and segmentation logits, each `[batch, 1, H, W]`
pub(super) fn head_output(out: Tensor<4>, size: [usize; 2]) -> DecoderOutput {
    let [batch, _, height, width] = out.dims();
    let out = if [height, width] == size {
        out
    } else {
        interpolate(
            out,
            InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(size),
        )
    };
    let [height, width] = size;
    DecoderOutput {
        heatmap: out
            .clone()
            .narrow(1, 0, 1)
            .reshape([batch, 1, height, width]),
        segmentation: out.narrow(1, 1, 1).reshape([batch, 1, height, width]),
        visibility: None,
        cosines: None,
    }
}

/// What the decoder predicts for each image.
#[derive(Debug, Clone)]
pub struct DecoderOutput {
    /// Keypoint heatmap logits `p`, `[batch, 1, H, W]`.
    pub heatmap: Tensor<4>,
    /// Object segmentation logits, `[batch, 1, H, W]`.
    pub segmentation: Tensor<4>,
    /// Logits of "the point is found here" and "it is hidden", `[batch, 2]`, from a decoder
    /// with a [`super::visibility::VisibilityHead`].
    pub visibility: Option<Tensor<2>>,
    /// A cost volume's cosine maps of each view as it is, `[batch, 1, h_s, w_s]` for s = 4, 8,
    /// 16, from which the detector's refinement makes its appearance map
    /// ([`super::cost_volume::appearance`]) only when it runs, not on every training step.
    pub cosines: Option<[Tensor<4>; 3]>,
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
        let block = BlockConfig {
            conditioning: Some((self.conditioning, self.embedding_size)),
            norm: self.norm,
        };
        let concat = self.conditioning == Conditioning::Concat;
        let input_channels = 3 + if concat { self.embedding_size } else { 0 };
        let (stem, down, up) = block.u_net(input_channels, &channels, self.stem_stride, device);
        Decoder {
            stem,
            down,
            up,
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
        let [_, _, height, width] = images.dims();
        let input = if self.concat {
            concat_embedding(images, embedding.clone())
        } else {
            images
        };
        let x = u_net(&self.stem, &self.down, &self.up, input, Some(&embedding));
        head_output(self.head.forward(x), [height, width])
    }
}
