//! A pretrained footwear detector: the SSD MobileNetV2 that MediaPipe's Objectron runs before
//! its 3D box network to find the shoe in the frame (npm `@mediapipe/objectron@0.4.1675468480`,
//! its packed assets' `object_detection_ssd_mobilenetv2_oidv4_fp16.tflite`, Apache-2.0), trained
//! on Open Images V4's 24 classes, among them Footwear, Boot and High heels.
//!
//! The network (Liu et al. 2016 on Sandler et al. 2018, batch norm folded into the
//! convolutions) sees a 300×300 RGB image in `[−1, 1]`: MobileNetV2's blocks (the inverted
//! residuals of [`super::objectron`], at their standard widths), a 1×1 convolution to 1280
//! channels, then four extra pairs of a 1×1 and a 3×3 stride-2 convolution. Six box predictors
//! read the 19×19 expansion of block 13, the 10×10 map of 1280 channels and the extras' 5×5,
//! 3×3, 2×2 and 1×1 maps; each has a 1×1 convolution for its anchors' box encodings and one for
//! their class logits. [`crate::detect::footwear`] decodes them into boxes.
//!
//! `scripts/import-footwear` converts the layers once into `weights/footwear-ssd.safetensors`
//! (f16, exact), checking each against [`BLOCKS`] and [`EXTRAS`]; a test compares this module's
//! outputs with onnxruntime's.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

use super::objectron::{BlockSpec, InvertedResidual, block, conv, pad_odd_sides, relu6};
use crate::io::safetensors::{NamedTensors, PretrainedWeightsError};

/// Side of the network's square input.
pub const SIDE: usize = 300;

/// Classes of the network's logits (Open Images names; the first is the background).
pub const CLASSES: usize = 24;

/// The feature extractor's inverted residual blocks, as `scripts/import_footwear.py` checks
/// them.
pub const BLOCKS: [BlockSpec; 17] = [
    block(32, None, 3, 1, 16),
    block(16, Some(96), 3, 2, 24),
    block(24, Some(144), 3, 1, 24),
    block(24, Some(144), 3, 2, 32),
    block(32, Some(192), 3, 1, 32),
    block(32, Some(192), 3, 1, 32),
    block(32, Some(192), 3, 2, 64),
    block(64, Some(384), 3, 1, 64),
    block(64, Some(384), 3, 1, 64),
    block(64, Some(384), 3, 1, 64),
    block(64, Some(384), 3, 1, 96),
    block(96, Some(576), 3, 1, 96),
    block(96, Some(576), 3, 1, 96),
    block(96, Some(576), 3, 2, 160),
    block(160, Some(960), 3, 1, 160),
    block(160, Some(960), 3, 1, 160),
    block(160, Some(960), 3, 1, 320),
];

/// The block whose expansion the first box predictor reads (stride 16, 576 channels).
const FIRST_TAP: usize = 13;

/// Channels of the 1×1 convolution after the blocks.
const LAST_CHANNELS: usize = 1280;

/// The extra layers: input, reduced and output channels of each 1×1 then 3×3 stride-2 pair.
pub const EXTRAS: [[usize; 3]; 4] = [
    [1280, 256, 512],
    [512, 128, 256],
    [256, 128, 256],
    [256, 64, 128],
];

/// Anchors per cell of each box predictor's map (19², 10², 5², 3², 2², 1²: 1917 in all).
pub const ANCHORS_PER_CELL: [usize; 6] = [3, 6, 6, 6, 6, 6];

/// Input channels of each box predictor.
const HEAD_CHANNELS: [usize; 6] = [576, 1280, 512, 256, 256, 128];

/// One extra layer pair.
#[derive(Module, Debug)]
struct Extra {
    reduce: Conv2d,
    down: Conv2d,
}

impl Extra {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let reduced = relu6(self.reduce.forward(x));
        relu6(self.down.forward(pad_odd_sides(reduced)))
    }
}

/// The SSD MobileNetV2 footwear detector's network.
#[derive(Module, Debug)]
pub struct FootwearNet {
    stem: Conv2d,
    blocks: Vec<InvertedResidual>,
    last: Conv2d,
    extras: Vec<Extra>,
    boxes: Vec<Conv2d>,
    classes: Vec<Conv2d>,
}

impl FootwearNet {
    /// The layers with Burn's random initialisation (to be overwritten).
    fn new(device: &Device) -> Self {
        let head = |per_anchor: usize| -> Vec<Conv2d> {
            HEAD_CHANNELS
                .iter()
                .zip(ANCHORS_PER_CELL)
                .map(|(&c, a)| conv([c, a * per_anchor], 1, 1, 1, device))
                .collect()
        };
        Self {
            stem: conv([3, 32], 3, 2, 1, device),
            blocks: BLOCKS
                .iter()
                .map(|b| InvertedResidual::new(b, device))
                .collect(),
            last: conv([320, LAST_CHANNELS], 1, 1, 1, device),
            extras: EXTRAS
                .iter()
                .map(|&[c_in, reduced, c_out]| Extra {
                    reduce: conv([c_in, reduced], 1, 1, 1, device),
                    down: conv([reduced, c_out], 3, 2, 1, device),
                })
                .collect(),
            boxes: head(4),
            classes: head(CLASSES),
        }
    }

    /// The network from `scripts/import-footwear`'s safetensors bytes (f16 or f32).
    pub fn from_safetensors(bytes: &[u8], device: &Device) -> Result<Self, PretrainedWeightsError> {
        let tensors = NamedTensors::parse(bytes)?;
        let mut net = Self::new(device);
        tensors.load_conv("stem", &mut net.stem, device)?;
        for (i, block) in net.blocks.iter_mut().enumerate() {
            block.load(&tensors, &format!("blocks.{i}"), device)?;
        }
        tensors.load_conv("last", &mut net.last, device)?;
        for (j, extra) in net.extras.iter_mut().enumerate() {
            tensors.load_conv(&format!("extras.{j}.reduce"), &mut extra.reduce, device)?;
            tensors.load_conv(&format!("extras.{j}.down"), &mut extra.down, device)?;
        }
        for (l, (boxes, classes)) in net.boxes.iter_mut().zip(&mut net.classes).enumerate() {
            tensors.load_conv(&format!("boxes.{l}"), boxes, device)?;
            tensors.load_conv(&format!("classes.{l}"), classes, device)?;
        }
        Ok(net)
    }

    /// Every anchor's raw box encoding (`[y, x, h, w]` offsets, TensorFlow's order) and class
    /// logits, anchors ordered by map, then row, column and anchor of the cell.
    ///
    /// # Shapes
    /// - `images`: `[n, 3, 300, 300]`, RGB in `[−1, 1]`
    /// - output: `[n, 1917, 4]` and `[n, 1917, 24]`
    pub fn forward(&self, images: Tensor<4>) -> (Tensor<3>, Tensor<3>) {
        let mut x = relu6(self.stem.forward(pad_odd_sides(images)));
        let mut maps = Vec::with_capacity(ANCHORS_PER_CELL.len());
        for (i, block) in self.blocks.iter().enumerate() {
            let hidden = block.expanded(x.clone());
            if i == FIRST_TAP {
                maps.push(hidden.clone());
            }
            x = block.finish(hidden, x);
        }
        x = relu6(self.last.forward(x));
        maps.push(x.clone());
        for extra in &self.extras {
            x = extra.forward(x);
            maps.push(x.clone());
        }
        let per_anchor = |heads: &[Conv2d], k: usize| {
            let levels = maps
                .iter()
                .zip(heads)
                .map(|(map, head)| {
                    let out = head.forward(map.clone());
                    let [n, c, h, w] = out.dims();
                    out.permute([0, 2, 3, 1]).reshape([n, h * w * c / k, k])
                })
                .collect();
            Tensor::cat(levels, 1)
        };
        (
            per_anchor(&self.boxes, 4),
            per_anchor(&self.classes, CLASSES),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    const WEIGHTS: &[u8] = include_bytes!("../../weights/footwear-ssd.safetensors");
    const INPUT: &[u8] = include_bytes!("../../tests/fixtures/footwear/input.png");
    const REFERENCE: &[u8] = include_bytes!("../../tests/fixtures/footwear/reference.safetensors");

    #[test]
    fn outputs_match_onnxruntime_on_the_fixture() {
        let dev = Device::flex();
        let net = FootwearNet::from_safetensors(WEIGHTS, &dev).unwrap();
        assert_eq!(net.num_params(), 4_951_996);
        let rgb = image::load_from_memory(INPUT).unwrap().to_rgb8();
        let plane = SIDE * SIDE;
        let mut planar = vec![0.0f32; 3 * plane];
        for (i, p) in rgb.pixels().enumerate() {
            for c in 0..3 {
                planar[c * plane + i] = f32::from(p[c]) / 127.5 - 1.0;
            }
        }
        let x = Tensor::<4>::from_data(TensorData::new(planar, [1, 3, SIDE, SIDE]), &dev);
        let (boxes, classes) = net.forward(x);
        let reference = NamedTensors::parse(REFERENCE).unwrap();
        for (name, ours) in [("boxes", boxes), ("classes", classes)] {
            let dims = ours.dims()[1..].to_vec();
            let got: Vec<f32> = ours.into_data().try_to_vec().unwrap();
            let worst = reference.largest_difference(name, &dims, &got);
            assert!(worst < 1e-3, "{name}: largest difference {worst}");
        }
    }

    #[test]
    fn bad_weight_files_are_refused_with_a_reason() {
        let dev = Device::flex();
        let err = FootwearNet::from_safetensors(b"nope", &dev).unwrap_err();
        assert!(matches!(err, PretrainedWeightsError::Format(_)), "{err}");
        let err = FootwearNet::from_safetensors(REFERENCE, &dev).unwrap_err();
        assert!(err.to_string().contains("stem.weight"), "{err}");
    }
}
