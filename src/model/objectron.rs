//! A pretrained image trunk: the first layers of Google's Objectron "sneakers" network, which
//! learnt from real AR videos of shoes to find a shoe's 3D bounding box (npm
//! `@mediapipe/objectron@0.4.1675468480`, Apache-2.0; `weights/README.md`).
//!
//! The network is a MobileNetV2 (Sandler et al. 2018) with batch norm folded into the
//! convolutions: a stride-2 stem, then inverted residual blocks (1×1 expansion, depthwise k×k,
//! linear 1×1 projection, ReLU6 after the first two, the input added back where the shape is
//! kept). This module holds its layers up to stride 16 or 32 and returns the outputs of the last
//! block of strides 4, 8, 16 and 32 (24, 40, 112 and 192 channels): the feature maps that find
//! shoe parts across photos with no training at all (issue 26's probe). The stride-32 blocks were
//! added to give the decoder more context for telling a shoe's ends apart; at 250 steps they
//! moved no row of the evaluation (the stride-16 features' receptive field is already 339 px;
//! `weights/README.md`).
//!
//! `scripts/import-trunk` converts the layers once from the npm package into
//! `weights/objectron-trunk.safetensors` (f16, exact: the TFLite file stores f16), checking each
//! against [`BLOCKS`]; a test compares this module's features with onnxruntime's.
//!
//! Padding is TensorFlow's SAME (one pixel more at the bottom and right of a stride-2 layer on an
//! even side, as many before as after on an odd one). Inputs have sides divisible by 16
//! ([`STRIDE`]); the stride-32 blocks then may see an odd side (240 rows are 15 at stride 16).

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::ops::PadMode;
use burn::tensor::{Device, Tensor};

use crate::io::safetensors::{NamedTensors, PretrainedWeightsError};

/// Input sides must be multiples of this stride (the stride-16 trunk's coarsest).
pub const STRIDE: usize = 16;

/// The pretrained trunk's weights, as `scripts/import-trunk` wrote them (f16 safetensors). Native
/// builds only: the page and the npm package load trained `.tack` files, which hold the trunk.
#[cfg(not(target_arch = "wasm32"))]
pub const PRETRAINED: &[u8] = include_bytes!("../../weights/objectron-trunk.safetensors");

/// Channels of the stride-4, -8 and -16 feature maps.
pub const FEATURE_CHANNELS: [usize; 3] = [24, 40, 112];

/// Channels of the stride-32 feature map.
pub const STRIDE32_CHANNELS: usize = 192;

/// One inverted residual block: input channels, expansion channels (none: the first block
/// works at its input's width), depthwise kernel, stride, output channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockSpec {
    /// Input channels.
    pub channels_in: usize,
    /// Channels of the 1×1 expansion, if the block has one.
    pub expand: Option<usize>,
    /// Side of the depthwise kernel.
    pub kernel: usize,
    /// Stride of the depthwise convolution.
    pub stride: usize,
    /// Output channels.
    pub channels_out: usize,
}

pub(super) const fn block(
    channels_in: usize,
    expand: Option<usize>,
    kernel: usize,
    stride: usize,
    channels_out: usize,
) -> BlockSpec {
    BlockSpec {
        channels_in,
        expand,
        kernel,
        stride,
        channels_out,
    }
}

/// The sneakers network's blocks up to stride 32, as `scripts/import_trunk.py` checks them; the
/// first [`STRIDE16_BLOCKS`] reach stride 16.
pub const BLOCKS: [BlockSpec; 15] = [
    block(24, None, 3, 1, 16),
    block(16, Some(64), 3, 2, 24),
    block(24, Some(144), 3, 1, 24),
    block(24, Some(144), 5, 2, 40),
    block(40, Some(240), 5, 1, 40),
    block(40, Some(240), 3, 2, 80),
    block(80, Some(480), 3, 1, 80),
    block(80, Some(480), 3, 1, 80),
    block(80, Some(480), 5, 1, 112),
    block(112, Some(672), 5, 1, 112),
    block(112, Some(672), 5, 1, 112),
    block(112, Some(672), 5, 2, 192),
    block(192, Some(1152), 5, 1, 192),
    block(192, Some(1152), 5, 1, 192),
    block(192, Some(1152), 5, 1, 192),
];

/// Blocks of the trunk that ends at stride 16.
pub const STRIDE16_BLOCKS: usize = 11;

/// The blocks whose outputs are the stride-4, -8, -16 and -32 features.
const FEATURE_BLOCKS: [usize; 4] = [2, 4, 10, 14];

/// How many of [`BLOCKS`] a trunk ending at `stride` (16 or 32) has.
pub fn blocks_to_stride(stride: usize) -> usize {
    if stride >= 32 {
        BLOCKS.len()
    } else {
        STRIDE16_BLOCKS
    }
}

/// TensorFlow's SAME padding of a `kernel`-wide, `stride` convolution on an even input side:
/// `Explicit(top, left, bottom, right)`. On an odd side a stride-2 layer needs one pixel more
/// before ([`pad_odd_sides`]).
pub(super) fn same_padding(kernel: usize, stride: usize) -> PaddingConfig2d {
    let total = if stride == 1 { kernel - 1 } else { kernel - 2 };
    let (before, after) = (total / 2, total - total / 2);
    PaddingConfig2d::Explicit(before, before, after, after)
}

pub(super) fn conv(
    channels: [usize; 2],
    kernel: usize,
    stride: usize,
    groups: usize,
    device: &Device,
) -> Conv2d {
    Conv2dConfig::new(channels, [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(same_padding(kernel, stride))
        .with_groups(groups)
        .init(device)
}

/// An inverted residual block ([`BlockSpec`]).
#[derive(Module, Debug)]
pub struct InvertedResidual {
    expand: Option<Conv2d>,
    depthwise: Conv2d,
    project: Conv2d,
    residual: bool,
}

impl InvertedResidual {
    pub(super) fn new(spec: &BlockSpec, device: &Device) -> Self {
        let hidden = spec.expand.unwrap_or(spec.channels_in);
        Self {
            expand: spec
                .expand
                .map(|e| conv([spec.channels_in, e], 1, 1, 1, device)),
            depthwise: conv([hidden, hidden], spec.kernel, spec.stride, hidden, device),
            project: conv([hidden, spec.channels_out], 1, 1, 1, device),
            residual: spec.stride == 1 && spec.channels_in == spec.channels_out,
        }
    }

    /// Sets the block's convolutions to `{prefix}.expand`, `.depthwise` and `.project`.
    pub(super) fn load(
        &mut self,
        tensors: &NamedTensors<'_>,
        prefix: &str,
        device: &Device,
    ) -> Result<(), PretrainedWeightsError> {
        if let Some(expand) = &mut self.expand {
            tensors.load_conv(&format!("{prefix}.expand"), expand, device)?;
        }
        tensors.load_conv(&format!("{prefix}.depthwise"), &mut self.depthwise, device)?;
        tensors.load_conv(&format!("{prefix}.project"), &mut self.project, device)
    }

    pub(super) fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.finish(self.expanded(x.clone()), x)
    }

    /// The block's expansion of `x` (after its ReLU6), or `x` where it has none: SSD's first
    /// box predictor reads it.
    pub(super) fn expanded(&self, x: Tensor<4>) -> Tensor<4> {
        match &self.expand {
            Some(expand) => relu6(expand.forward(x)),
            None => x,
        }
    }

    /// The block's output from its expansion `hidden` of its input `x`.
    pub(super) fn finish(&self, hidden: Tensor<4>, x: Tensor<4>) -> Tensor<4> {
        let hidden = if self.depthwise.stride[0] == 2 {
            pad_odd_sides(hidden)
        } else {
            hidden
        };
        let out = self.project.forward(relu6(self.depthwise.forward(hidden)));
        if self.residual { out + x } else { out }
    }
}

pub(super) fn relu6(x: Tensor<4>) -> Tensor<4> {
    x.clamp(0.0, 6.0)
}

/// One zero row before an odd number of rows and one zero column before an odd number of
/// columns: with [`same_padding`]'s even-side padding after it, a stride-2 convolution then
/// pads an odd side as TensorFlow's SAME does ((k − 1)/2 on both sides).
pub(super) fn pad_odd_sides(x: Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    let (top, left) = (h % 2, w % 2);
    if top + left == 0 {
        return x;
    }
    x.pad([(top, 0), (left, 0)], PadMode::Constant(0.0))
}

/// The trunk's feature maps of one batch.
#[derive(Debug, Clone)]
pub struct TrunkFeatures {
    /// `[batch, 24, H/4, W/4]`.
    pub stride4: Tensor<4>,
    /// `[batch, 40, H/8, W/8]`.
    pub stride8: Tensor<4>,
    /// `[batch, 112, H/16, W/16]`.
    pub stride16: Tensor<4>,
    /// `[batch, 192, ⌈H/32⌉, ⌈W/32⌉]`, from a trunk to stride 32.
    pub stride32: Option<Tensor<4>>,
}

impl TrunkFeatures {
    /// `f` applied to each level's map.
    pub fn map(self, f: impl Fn(Tensor<4>) -> Tensor<4>) -> Self {
        Self {
            stride4: f(self.stride4),
            stride8: f(self.stride8),
            stride16: f(self.stride16),
            stride32: self.stride32.map(f),
        }
    }
}

/// The Objectron sneakers network up to stride 16 or 32.
#[derive(Module, Debug)]
pub struct ObjectronTrunk {
    stem: Conv2d,
    blocks: Vec<InvertedResidual>,
}

impl ObjectronTrunk {
    /// The trunk's layers up to `stride` (16 or 32) with Burn's random initialisation (to be
    /// overwritten by a record).
    pub fn new(stride: usize, device: &Device) -> Self {
        Self {
            stem: conv([3, 24], 3, 2, 1, device),
            blocks: BLOCKS[..blocks_to_stride(stride)]
                .iter()
                .map(|b| InvertedResidual::new(b, device))
                .collect(),
        }
    }

    /// The pretrained trunk up to `stride` (16 or 32) from `scripts/import-trunk`'s safetensors
    /// bytes (f16 or f32).
    pub fn from_safetensors(
        bytes: &[u8],
        stride: usize,
        device: &Device,
    ) -> Result<Self, PretrainedWeightsError> {
        let tensors = NamedTensors::parse(bytes)?;
        let mut trunk = Self::new(stride, device);
        tensors.load_conv("stem", &mut trunk.stem, device)?;
        for (i, block) in trunk.blocks.iter_mut().enumerate() {
            block.load(&tensors, &format!("blocks.{i}"), device)?;
        }
        Ok(trunk)
    }

    /// The stride this trunk ends at.
    pub fn stride(&self) -> usize {
        if self.blocks.len() > STRIDE16_BLOCKS {
            32
        } else {
            16
        }
    }

    /// This trunk (perhaps fine-tuned) carried on to stride 32 by `deeper`'s blocks past its
    /// own (the pretrained ones): weights trained at stride 16 keep every layer they have.
    pub fn extended_by(self, deeper: ObjectronTrunk) -> Self {
        let own = self.blocks.len();
        let mut blocks = self.blocks;
        blocks.extend(deeper.blocks.into_iter().skip(own));
        Self {
            stem: self.stem,
            blocks,
        }
    }

    /// The trunk with the parameters of its last `tail` blocks trainable and the rest's (the
    /// stem's always) frozen: the lever of fine-tuning the layers nearest the head.
    pub fn with_trainable_tail(self, tail: usize) -> Self {
        let first = self.blocks.len() - tail.min(self.blocks.len());
        Self {
            stem: self.stem.no_grad(),
            blocks: self
                .blocks
                .into_iter()
                .enumerate()
                .map(|(i, block)| block.set_require_grad(i >= first))
                .collect(),
        }
    }

    /// The stride-4, -8 and -16 features, and -32 if the trunk goes that far.
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, RGB in `[0, 1]` (the network's own input range), H and
    ///   W multiples of [`STRIDE`]
    pub fn forward(&self, images: Tensor<4>) -> TrunkFeatures {
        self.forward_with_tail(images, 0)
    }

    /// [`Self::forward`] with the gradient stopped after every block but the last `tail`
    /// (and after the stem): the frozen layers are a fixed function of the image whatever
    /// their parameters' gradient flags, so a training step never reaches them.
    pub fn forward_with_tail(&self, images: Tensor<4>, tail: usize) -> TrunkFeatures {
        let first_trained = self.blocks.len() - tail.min(self.blocks.len());
        let mut x = relu6(self.stem.forward(images)).detach();
        let mut maps = Vec::with_capacity(FEATURE_BLOCKS.len());
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(x);
            if i < first_trained {
                x = x.detach();
            }
            if FEATURE_BLOCKS.contains(&i) {
                maps.push(x.clone());
            }
        }
        let mut maps = maps.into_iter();
        let mut next = || {
            maps.next()
                .unwrap_or_else(|| unreachable!("a trunk has the stride-16 feature blocks"))
        };
        let (stride4, stride8, stride16) = (next(), next(), next());
        TrunkFeatures {
            stride4,
            stride8,
            stride16,
            stride32: maps.next(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    const INPUT: &[u8] = include_bytes!("../../tests/fixtures/objectron/input.png");
    const REFERENCE: &[u8] = include_bytes!("../../tests/fixtures/objectron/reference.safetensors");

    #[test]
    fn same_padding_is_tensorflows_for_even_sides() {
        // A 3×3 stride-2 layer on 224 needs (111·2 + 3 − 224) = 1 pixel, all after; a 5×5
        // needs 3, one before and two after; stride 1 keeps the size with k/2 each side.
        assert_eq!(same_padding(3, 2), PaddingConfig2d::Explicit(0, 0, 1, 1));
        assert_eq!(same_padding(5, 2), PaddingConfig2d::Explicit(1, 1, 2, 2));
        assert_eq!(same_padding(5, 1), PaddingConfig2d::Explicit(2, 2, 2, 2));
    }

    fn fixture_image(dev: &Device) -> Tensor<4> {
        let rgb = image::load_from_memory(INPUT).unwrap().to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let mut planar = vec![0.0f32; 3 * w * h];
        for (i, p) in rgb.pixels().enumerate() {
            for c in 0..3 {
                planar[c * w * h + i] = f32::from(p[c]) / 255.0;
            }
        }
        Tensor::<4>::from_data(TensorData::new(planar, [1, 3, h, w]), dev)
    }

    fn assert_matches_reference(name: &str, ours: Tensor<4>) {
        let reference = NamedTensors::parse(REFERENCE).unwrap();
        let dims = ours.dims().to_vec();
        let got = ours.into_data().try_to_vec::<f32>().unwrap();
        let worst = reference.largest_difference(name, &dims, &got);
        assert!(worst < 1e-3, "{name}: largest difference {worst}");
    }

    #[test]
    fn features_match_onnxruntime_on_the_fixture() {
        // The fixture is 80×96: 5×6 at stride 16, so the first stride-32 block pads an odd
        // number of rows (onnxruntime with SAME_UPPER padding, TensorFlow's rule, made the
        // reference).
        let dev = Device::flex();
        let trunk = ObjectronTrunk::from_safetensors(PRETRAINED, 32, &dev).unwrap();
        assert_eq!(trunk.stride(), 32);
        let features = trunk.forward(fixture_image(&dev));
        assert_eq!(features.stride32.as_ref().unwrap().dims(), [1, 192, 3, 3]);
        assert_matches_reference("stride4", features.stride4);
        assert_matches_reference("stride8", features.stride8);
        assert_matches_reference("stride16", features.stride16);
        assert_matches_reference("stride32", features.stride32.unwrap());
    }

    #[test]
    fn the_stride16_trunk_is_the_first_eleven_blocks_of_the_stride32_one() {
        let dev = Device::flex();
        let trunk = ObjectronTrunk::from_safetensors(PRETRAINED, 16, &dev).unwrap();
        assert_eq!(trunk.num_params(), 690_624);
        assert_eq!(trunk.stride(), 16);
        let features = trunk.forward(fixture_image(&dev));
        assert!(features.stride32.is_none());
        assert_matches_reference("stride16", features.stride16);
        // Carried on by the pretrained blocks, it is the stride-32 trunk.
        let deeper = ObjectronTrunk::from_safetensors(PRETRAINED, 32, &dev).unwrap();
        let full = deeper.num_params();
        let extended = trunk.extended_by(deeper);
        assert_eq!(extended.num_params(), full);
        let features = extended.forward(fixture_image(&dev));
        assert_matches_reference("stride32", features.stride32.unwrap());
    }

    #[test]
    fn odd_sides_get_their_extra_pixel_before() {
        let dev = Device::flex();
        let x = Tensor::<4>::ones([1, 1, 3, 4], &dev);
        let padded = pad_odd_sides(x);
        assert_eq!(padded.dims(), [1, 1, 4, 4]);
        let rows = padded
            .sum_dims(&[3])
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(rows, vec![0.0, 4.0, 4.0, 4.0]);
    }

    #[test]
    fn bad_weight_files_are_refused_with_a_reason() {
        let dev = Device::flex();
        let err = ObjectronTrunk::from_safetensors(b"not safetensors", 16, &dev).unwrap_err();
        assert!(matches!(err, PretrainedWeightsError::Format(_)), "{err}");
        // The reference features are a safetensors file without the trunk's parameters.
        let err = ObjectronTrunk::from_safetensors(REFERENCE, 16, &dev).unwrap_err();
        assert!(err.to_string().contains("stem.weight"), "{err}");
    }
}
