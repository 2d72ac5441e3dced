//! Building blocks shared by the encoder and the decoder.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Initializer, PaddingConfig2d};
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

/// Feature normalisation inside the network's blocks.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
pub enum Norm {
    /// None (the shipped nets): the conditioning (FiLM) alone sets the feature scale per task.
    None,
    /// Group norm (Wu & He 2018) of groups of about four channels, after the first convolution
    /// of every residual branch and before every decoder block's conditioning. Unlike the
    /// residual U-Net's batch norm (Zhang et al. 2018) it is the same at any batch size, in
    /// training and at detection.
    Group,
}

/// The group norm of `channels` under `norm`: groups of four channels (fewer when four does not
/// divide them), or `None`.
pub fn norm_layer(norm: Norm, channels: usize, device: &Device) -> Option<GroupNorm> {
    (norm == Norm::Group).then(|| {
        let groups = (1..=(channels / 4).max(1))
            .rev()
            .find(|g| channels.is_multiple_of(*g))
            .unwrap_or(1);
        GroupNormConfig::new(groups, channels).init(device)
    })
}

/// Configuration of a [`ResidualBlock`].
#[derive(Config, Debug)]
pub struct ResidualBlockConfig {
    /// Channels in and out.
    pub channels: usize,
    /// Normalisation of the branch.
    #[config(default = "Norm::None")]
    pub norm: Norm,
}

/// Residual block (He et al. 2016): `x + conv(relu(norm(conv(x))))`, two 3×3 convolutions at
/// constant size, the norm optional ([`Norm`]).
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub(super) conv1: Conv2d,
    pub(super) norm: Option<GroupNorm>,
    pub(super) conv2: Conv2d,
}

impl ResidualBlockConfig {
    /// Builds the block on `device`.
    pub fn init(&self, device: &Device) -> ResidualBlock {
        ResidualBlock {
            conv1: conv3x3(self.channels, self.channels, 1).init(device),
            norm: norm_layer(self.norm, self.channels, device),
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
        let mut branch = self.conv1.forward(x.clone());
        if let Some(norm) = &self.norm {
            branch = norm.forward(branch);
        }
        x + self.conv2.forward(relu(branch))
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
    fn group_norm_groups_divide_the_channels_and_normalise() {
        let dev = Device::flex();
        for (channels, groups) in [(8, 2), (16, 4), (6, 1), (12, 3), (10, 2), (3, 1)] {
            let layer = norm_layer(Norm::Group, channels, &dev).unwrap();
            assert_eq!(layer.num_groups, groups, "{channels}");
        }
        assert!(norm_layer(Norm::None, 8, &dev).is_none());
        // Each group of an input comes out with mean 0 and variance 1 (γ = 1, β = 0 at init).
        let layer = norm_layer(Norm::Group, 8, &dev).unwrap();
        let x = Tensor::<4>::random(
            [2, 8, 5, 6],
            burn::tensor::Distribution::Normal(3.0, 2.0),
            &dev,
        );
        let y = layer.forward(x).reshape([2, 2, 4 * 5 * 6]);
        let mean: f32 = y.clone().mean_dim(2).abs().max().into_scalar();
        let var: f32 = y.var(2).sub_scalar(1.0).abs().max().into_scalar();
        assert!(mean < 1e-4 && var < 1e-2, "{mean} {var}");
    }

    #[test]
    fn conv_sizes_round_up_when_halving() {
        let dev = Device::flex();
        let conv = conv3x3(1, 1, 2).init(&dev);
        let x = Tensor::<4>::zeros([1, 1, 15, 20], &dev);
        assert_eq!(conv.forward(x).dims(), [1, 1, 8, 10]);
    }
}
