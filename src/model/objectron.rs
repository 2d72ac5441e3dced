//! A pretrained image trunk: the first layers of Google's Objectron "sneakers" network, which
//! learnt from real AR videos of shoes to find a shoe's 3D bounding box (npm
//! `@mediapipe/objectron@0.4.1675468480`, Apache-2.0; `weights/README.md`).
//!
//! The network is a MobileNetV2 (Sandler et al. 2018) with batch norm folded into the
//! convolutions: a stride-2 stem, then inverted residual blocks (1×1 expansion, depthwise k×k,
//! linear 1×1 projection, ReLU6 after the first two, the input added back where the shape is
//! kept). This module holds its layers up to stride 16 and returns the outputs of the last
//! block of strides 4, 8 and 16 (24, 40 and 112 channels): the feature maps that find shoe parts
//! across photos with no training at all (issue 26's probe).
//!
//! `scripts/import-trunk` converts the layers once from the npm package into
//! `weights/objectron-trunk.safetensors` (f16, exact: the TFLite file stores f16), checking each
//! against [`BLOCKS`]; a test compares this module's features with onnxruntime's.
//!
//! Padding is TensorFlow's SAME for even input sizes (one pixel more at the bottom and right of
//! a stride-2 layer), so inputs must have sides divisible by 16 ([`STRIDE`]).

use burn::module::Module;
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::{Device, Tensor};

use crate::io::safetensors::{NamedTensors, PretrainedWeightsError};

/// The trunk's coarsest stride: input sides must be multiples of it.
pub const STRIDE: usize = 16;

/// The pretrained trunk's weights, as `scripts/import-trunk` wrote them (f16 safetensors). Native
/// builds only: the page and the npm package load trained `.tack` files, which hold the trunk.
#[cfg(not(target_arch = "wasm32"))]
pub const PRETRAINED: &[u8] = include_bytes!("../../weights/objectron-trunk.safetensors");

/// Channels of the stride-4, -8 and -16 feature maps.
pub const FEATURE_CHANNELS: [usize; 3] = [24, 40, 112];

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

const fn block(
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

/// The sneakers network's blocks up to stride 16, as `scripts/import_trunk.py` checks them.
pub const BLOCKS: [BlockSpec; 11] = [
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
];

/// The blocks whose outputs are the stride-4, -8 and -16 features.
const FEATURE_BLOCKS: [usize; 3] = [2, 4, 10];

/// TensorFlow's SAME padding of a `kernel`-wide, `stride` convolution on an even input side:
/// `Explicit(top, left, bottom, right)`.
fn same_padding(kernel: usize, stride: usize) -> PaddingConfig2d {
    let total = if stride == 1 { kernel - 1 } else { kernel - 2 };
    let (before, after) = (total / 2, total - total / 2);
    PaddingConfig2d::Explicit(before, before, after, after)
}

fn conv(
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
    fn new(spec: &BlockSpec, device: &Device) -> Self {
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

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let hidden = match &self.expand {
            Some(expand) => relu6(expand.forward(x.clone())),
            None => x.clone(),
        };
        let out = self.project.forward(relu6(self.depthwise.forward(hidden)));
        if self.residual { out + x } else { out }
    }
}

fn relu6(x: Tensor<4>) -> Tensor<4> {
    x.clamp(0.0, 6.0)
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
}

impl TrunkFeatures {
    /// `f` applied to each level's map.
    pub fn map(self, f: impl Fn(Tensor<4>) -> Tensor<4>) -> Self {
        Self {
            stride4: f(self.stride4),
            stride8: f(self.stride8),
            stride16: f(self.stride16),
        }
    }
}

/// The Objectron sneakers network up to stride 16.
#[derive(Module, Debug)]
pub struct ObjectronTrunk {
    stem: Conv2d,
    blocks: Vec<InvertedResidual>,
}

impl ObjectronTrunk {
    /// The trunk's layers with Burn's random initialisation (to be overwritten by a record).
    pub fn new(device: &Device) -> Self {
        Self {
            stem: conv([3, 24], 3, 2, 1, device),
            blocks: BLOCKS
                .iter()
                .map(|b| InvertedResidual::new(b, device))
                .collect(),
        }
    }

    /// The pretrained trunk from `scripts/import-trunk`'s safetensors bytes (f16 or f32).
    pub fn from_safetensors(bytes: &[u8], device: &Device) -> Result<Self, PretrainedWeightsError> {
        let tensors = NamedTensors::parse(bytes)?;
        let load = |name: String, conv: &mut Conv2d| tensors.load_conv(&name, conv, device);
        let mut trunk = Self::new(device);
        load("stem".into(), &mut trunk.stem)?;
        for (i, block) in trunk.blocks.iter_mut().enumerate() {
            if let Some(expand) = &mut block.expand {
                load(format!("blocks.{i}.expand"), expand)?;
            }
            load(format!("blocks.{i}.depthwise"), &mut block.depthwise)?;
            load(format!("blocks.{i}.project"), &mut block.project)?;
        }
        Ok(trunk)
    }

    /// The trunk with the parameters of its last `tail` blocks trainable and the rest's (the
    /// stem's always) frozen: the lever of fine-tuning the layers nearest the head.
    pub fn with_trainable_tail(self, tail: usize) -> Self {
        let first = BLOCKS.len() - tail.min(BLOCKS.len());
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

    /// The stride-4, -8 and -16 features.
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
        let first_trained = BLOCKS.len() - tail.min(BLOCKS.len());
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
        let [stride4, stride8, stride16] = maps
            .try_into()
            .unwrap_or_else(|_| unreachable!("BLOCKS has the three feature blocks"));
        TrunkFeatures {
            stride4,
            stride8,
            stride16,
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

    #[test]
    fn features_match_onnxruntime_on_the_fixture() {
        let dev = Device::flex();
        let trunk = ObjectronTrunk::from_safetensors(PRETRAINED, &dev).unwrap();
        assert_eq!(trunk.num_params(), 690_624);
        let rgb = image::load_from_memory(INPUT).unwrap().to_rgb8();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let mut planar = vec![0.0f32; 3 * w * h];
        for (i, p) in rgb.pixels().enumerate() {
            for c in 0..3 {
                planar[c * w * h + i] = f32::from(p[c]) / 255.0;
            }
        }
        let images = Tensor::<4>::from_data(TensorData::new(planar, [1, 3, h, w]), &dev);
        let features = trunk.forward(images);
        let reference = NamedTensors::parse(REFERENCE).unwrap();
        for (name, ours) in [
            ("stride4", features.stride4),
            ("stride8", features.stride8),
            ("stride16", features.stride16),
        ] {
            let dims = ours.dims().to_vec();
            let want = reference
                .read(name, &dims)
                .unwrap()
                .try_to_vec::<f32>()
                .unwrap();
            let got = ours.into_data().try_to_vec::<f32>().unwrap();
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-3, "{name}: largest difference {worst}");
        }
    }

    #[test]
    fn bad_weight_files_are_refused_with_a_reason() {
        let dev = Device::flex();
        let err = ObjectronTrunk::from_safetensors(b"not safetensors", &dev).unwrap_err();
        assert!(matches!(err, PretrainedWeightsError::Format(_)), "{err}");
        // The reference features are a safetensors file without the trunk's parameters.
        let err = ObjectronTrunk::from_safetensors(REFERENCE, &dev).unwrap_err();
        assert!(err.to_string().contains("stem.weight"), "{err}");
    }
}
