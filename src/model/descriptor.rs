//! A dense descriptor network, the Dense Object Nets baseline (Florence, Manuelli and Tedrake
//! 2018; the paper's "Comparisons to other methods"): one unconditioned U-Net maps every pixel
//! of an image to a K-dimensional descriptor, trained with the pixelwise contrastive loss
//! ([`crate::train::contrastive`]) so that a surface point has the same descriptor in every
//! view and other points are at least a margin away.
//!
//! It fits TACK's interface so that the same evaluation, experiments and page run it: the
//! "embedding" of an annotation is the descriptor under its heatmap (the annotated pixel's,
//! smoothed by the Gaussian), several annotations are averaged, and the heatmap logits of a
//! view are `−‖d(u) − c‖² / τ`: with a cold τ the soft-argmax is the pixel of the nearest
//! descriptor, DON's detection, refined between nearly equal neighbours. DON predicts no shoe
//! mask; its segmentation logits are zero.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};

use super::blocks::{Norm, channel_schedule};
use super::decoder::{BlockConfig, DecoderBlock, DecoderOutput, u_net};
use crate::heatmap::weighted_mean;

/// Temperature of the heatmap logits `−‖d − c‖² / τ`: a hundredth of the squared margin, so a
/// descriptor at the margin from `c` is e⁻¹⁰⁰ times less likely than an exact match.
pub const TEMPERATURE: f32 = 0.0025;

/// Power of the Gaussian target that weighs the descriptors a point is read from: the target
/// to this power is a Gaussian of a quarter of its σ, so a point's descriptor is its own pixel's
/// (shared with its nearest neighbours when it lies between them), as DON reads it, and the
/// detection (the nearest pixel descriptor) compares like with like. Read as the plain target's
/// mean over a 5×5 patch, the loss made those means agree across views while no single pixel
/// had to match them: after 10 minutes of dense training every detection, even in the
/// annotated views themselves, was at the floor (`docs/EXPERIMENTS.md`).
pub const POINT_SHARPNESS: i32 = 16;

/// A point's descriptor: the descriptors' mean under its target sharpened to
/// [`POINT_SHARPNESS`].
///
/// # Shapes
/// - `descriptors`: `[batch, K, H, W]`; `targets`: `[batch, 1, H, W]`, peak 1
/// - output: `[batch, K]`
pub fn point_descriptor(descriptors: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
    weighted_mean(descriptors, targets.powi_scalar(POINT_SHARPNESS))
}

/// The contrastive loss's margin M (DON's 0.5): non-matching descriptors are pushed at least
/// this far apart.
pub const MARGIN: f32 = 0.5;

/// Configuration of a [`DescriptorNet`].
#[derive(Config, Debug)]
pub struct DescriptorConfig {
    /// Channels of the U-Net's level 0.
    pub base_channels: usize,
    /// Down (and up) blocks.
    pub stages: usize,
    /// Upper bound on channels per level.
    pub max_channels: usize,
    /// Descriptor size (DON's D; TACK's K).
    pub descriptor_size: usize,
    /// Normalisation in the blocks.
    #[config(default = "Norm::None")]
    pub norm: Norm,
    /// Stride of the stem: 1 or 2.
    #[config(default = 1)]
    pub stem_stride: usize,
}

/// The U-Net and its 1×1 descriptor head.
#[derive(Module, Debug)]
pub struct DescriptorNet {
    stem: DecoderBlock,
    down: Vec<DecoderBlock>,
    up: Vec<DecoderBlock>,
    out: Conv2d,
}

impl DescriptorConfig {
    /// Builds the network on `device`.
    pub fn init(&self, device: &Device) -> DescriptorNet {
        let channels = channel_schedule(self.base_channels, self.stages + 1, self.max_channels);
        let plain = BlockConfig {
            conditioning: None,
            norm: self.norm,
        };
        let (stem, down, up) = plain.u_net(3, &channels, self.stem_stride, device);
        DescriptorNet {
            stem,
            down,
            up,
            out: Conv2dConfig::new([channels[0], self.descriptor_size], [1, 1]).init(device),
        }
    }
}

impl DescriptorNet {
    /// Every pixel's descriptor, at the input's resolution (bilinearly upsampled after a
    /// stride-2 stem).
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, centred RGB
    /// - output: `[batch, K, H, W]`
    pub fn descriptors(&self, images: Tensor<4>) -> Tensor<4> {
        let [_, _, height, width] = images.dims();
        let d = self
            .out
            .forward(u_net(&self.stem, &self.down, &self.up, images, None));
        let [_, _, h, w] = d.dims();
        if [h, w] == [height, width] {
            d
        } else {
            interpolate(
                d,
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_output_size([height, width]),
            )
        }
    }

    /// Each annotation's descriptor ([`point_descriptor`]).
    ///
    /// # Shapes
    /// - `descriptors`: `[batch, K, H, W]`; `targets`: `[batch, 1, H, W]`
    /// - output: `[batch, K]`
    pub fn encode_descriptors(&self, descriptors: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        point_descriptor(descriptors, targets)
    }

    /// Detects each embedded descriptor in its view: heatmap logits `−‖d(u) − c‖² / τ`, zero
    /// segmentation logits.
    ///
    /// # Shapes
    /// - `embedding`: `[batch, K]`; `descriptors`: `[batch, K, H, W]`
    /// - output: `[batch, 1, H, W]` each
    pub fn decode_descriptors(
        &self,
        embedding: Tensor<2>,
        descriptors: Tensor<4>,
    ) -> DecoderOutput {
        let [batch, k, height, width] = descriptors.dims();
        let device = descriptors.device();
        let c = embedding.reshape([batch, k, 1, 1]);
        let distance = (descriptors - c).powi_scalar(2).sum_dim(1);
        DecoderOutput {
            heatmap: distance.div_scalar(-TEMPERATURE),
            segmentation: Tensor::zeros([batch, 1, height, width], &device),
            visibility: None,
            cosines: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn net() -> DescriptorNet {
        DescriptorConfig::new(4, 2, 8, 2).init(&Device::flex())
    }

    /// Descriptors `[1, 2, 2, 3]` given channel by channel.
    fn descriptors(values: [[f32; 6]; 2]) -> Tensor<4> {
        let data: Vec<f32> = values.iter().flatten().copied().collect();
        Tensor::from_data(TensorData::new(data, [1, 2, 2, 3]), &Device::flex())
    }

    #[test]
    fn logits_are_minus_the_squared_distance_over_the_temperature() {
        // Pixel (x, y) has descriptor (x, y); the query (1, 0) is pixel (1, 0) exactly.
        let d = descriptors([[0., 1., 2., 0., 1., 2.], [0., 0., 0., 1., 1., 1.]]);
        let c = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &Device::flex());
        let out = net().decode_descriptors(c, d);
        let logits = out.heatmap.into_data().try_to_vec::<f32>().unwrap();
        let squared = [1., 0., 1., 2., 1., 2.];
        for (got, s) in logits.iter().zip(squared) {
            assert!((got + s / TEMPERATURE).abs() < 1e-3, "{logits:?}");
        }
        let zero: f32 = out.segmentation.abs().sum().into_scalar();
        assert_eq!(zero, 0.0);
    }

    #[test]
    fn detection_is_the_pixel_of_the_nearest_descriptor() {
        // The soft-argmax of the cold logits lands on the nearest descriptor's pixel even when
        // a near miss (distance 0.3, within the margin) is beside it.
        let d = descriptors([
            [0.0, 0.9, 0.3, 2.0, 2.0, 2.0],
            [0.0, 0.0, 0.0, 2.0, 2.0, 2.0],
        ]);
        let c = Tensor::<2>::from_data(TensorData::new(vec![0.9f32, 0.0], [1, 2]), &Device::flex());
        let logits = net().decode_descriptors(c, d).heatmap;
        let xy = crate::heatmap::soft_argmax(logits)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!((xy[0] - 1.0).abs() < 1e-3 && xy[1].abs() < 1e-3, "{xy:?}");
    }

    #[test]
    fn a_point_reads_its_own_pixels_descriptor_not_its_patchs_mean() {
        // Descriptors alternating ±1 pixel by pixel, and the paper's σ at 40×30 (1.25 px):
        // the plain target's mean is near 0, no pixel's value; the sharpened one is the centre
        // pixel's, and halfway between two pixels it is their mean.
        let (w, h) = (9, 9);
        let values: Vec<f32> = (0..w * h)
            .map(|i| if (i % w + i / w) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let d = Tensor::<4>::from_data(TensorData::new(values, [1, 1, h, w]), &Device::flex());
        let read = |x: f32, sharp: bool| -> f32 {
            let t = crate::heatmap::gaussian_target(w, h, x, 4.0, 1.25);
            let t = Tensor::<4>::from_data(TensorData::new(t, [1, 1, h, w]), &Device::flex());
            let c = if sharp {
                point_descriptor(d.clone(), t)
            } else {
                weighted_mean(d.clone(), t)
            };
            c.into_scalar()
        };
        assert!(read(4.0, false).abs() < 0.5, "{}", read(4.0, false));
        assert!((read(4.0, true) - 1.0).abs() < 0.05, "{}", read(4.0, true));
        assert!(read(4.5, true).abs() < 0.05, "{}", read(4.5, true));
    }

    #[test]
    fn an_annotation_embeds_as_the_descriptor_under_its_heatmap() {
        let d = descriptors([[0., 1., 2., 0., 1., 2.], [0., 0., 0., 1., 1., 1.]]);
        let mut t = vec![0.0f32; 6];
        t[5] = 2.0;
        let t = Tensor::<4>::from_data(TensorData::new(t, [1, 1, 2, 3]), &Device::flex());
        let c = net()
            .encode_descriptors(d, t)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!(c, vec![2.0, 1.0]);
    }
}
