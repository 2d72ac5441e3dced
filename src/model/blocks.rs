//! Building blocks shared by the encoder and the decoder.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// He initialisation for a layer followed by a ReLU: weight variance `2 / fan_in` keeps the
/// activations' scale from layer to layer.
///
/// Burn's default (uniform, variance `1 / (3 · fan_in)`) shrinks the signal about six-fold per
/// convolution + ReLU: an untrained small encoder's embedding then varied by a variance of
/// ~4·10⁻⁷ across inputs (measured), against ~7·10⁻³ with this initialisation, so the decoder
/// starts from an embedding that says something about its input.
pub fn he_normal() -> Initializer {
    Initializer::KaimingNormal {
        gain: std::f64::consts::SQRT_2,
        fan_out_only: false,
    }
}

/// A 3×3 convolution with one pixel of zero padding, so stride 1 keeps the size and stride 2
/// halves it (rounding up: 120 → 60 → 30 → 15 → 8 → 4); He-initialised.
pub fn conv3x3(channels_in: usize, channels_out: usize, stride: usize) -> Conv2dConfig {
    Conv2dConfig::new([channels_in, channels_out], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_initializer(he_normal())
}

/// Gain of a residual branch's last convolution: small, so that each block adds a fraction of
/// its input's variance (×1.125 instead of ×2 with plain He) and a deep U-Net starts near the
/// identity path.
const RESIDUAL_BRANCH_GAIN: f64 = 0.5;

/// The channel count of each level: `base · 2ˢ`, capped at `max_channels` (the paper doubles
/// without a cap; the cap keeps small models small).
pub fn channel_schedule(base: usize, levels: usize, max_channels: usize) -> Vec<usize> {
    (0..levels)
        .map(|s| base.saturating_mul(1 << s.min(30)).min(max_channels))
        .collect()
}

/// Configuration of a [`ResidualBlock`].
#[derive(Config, Debug)]
pub struct ResidualBlockConfig {
    /// Channels in and out.
    pub channels: usize,
}

/// Residual block (He et al. 2016): `x + conv(relu(conv(x)))`, two 3×3 convolutions at constant
/// size. No normalisation layer: the conditioning (FiLM) sets the feature scale per task.
#[derive(Module, Debug)]
pub struct ResidualBlock {
    conv1: Conv2d,
    conv2: Conv2d,
}

impl ResidualBlockConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> ResidualBlock {
        ResidualBlock {
            conv1: conv3x3(self.channels, self.channels, 1).init(device),
            conv2: conv3x3(self.channels, self.channels, 1)
                .with_initializer(Initializer::KaimingNormal {
                    gain: RESIDUAL_BRANCH_GAIN,
                    fan_out_only: false,
                })
                .init(device),
        }
    }
}

impl ResidualBlock {
    /// # Shapes
    /// - `x`: `[batch, channels, H, W]`
    /// - output: `[batch, channels, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let branch = self.conv2.forward(relu(self.conv1.forward(x.clone())));
        x + branch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_doubles_then_caps() {
        assert_eq!(
            channel_schedule(32, 6, 1024),
            vec![32, 64, 128, 256, 512, 1024]
        );
        assert_eq!(channel_schedule(16, 5, 64), vec![16, 32, 64, 64, 64]);
    }

    #[test]
    fn conv_sizes_round_up_when_halving() {
        let dev = Device::flex();
        let conv = conv3x3(1, 1, 2).init(&dev);
        let x = Tensor::<4>::zeros([1, 1, 15, 20], &dev);
        assert_eq!(conv.forward(x).dims(), [1, 1, 8, 10]);
    }
}
