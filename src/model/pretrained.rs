//! TACK on a pretrained trunk (issue 26): the Objectron sneakers network's features
//! ([`super::objectron`]), frozen (or all but its last blocks, a training run's choice), with
//! TACK's task encoder and FiLM-conditioned decoder trained on top.
//!
//! A network trained from nothing on two cores learns shortcuts (image position, background);
//! one that already finds shoe parts across real photos only has to learn which part it was
//! shown and where that part is in another view. The encoder pools the trunk's features under
//! the annotation's heatmap, as the shared trunk's does ([`super::shared`]); the decoder fuses
//! strides 16, 8 and 4 top-down (a feature pyramid, Lin et al. 2017), conditioning every level on
//! the embedding, and reads the heatmap and the shoe's segmentation out at stride 4, upsampled
//! to the input by the soft-argmax's caller. With the trunk to stride 32 a fourth level starts
//! the pyramid ([`Stride32Level`]), the lever of more context (measured: no gain at 250 steps).

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};

use super::blocks::{Norm, he_normal};
use super::condition::{ConditionConfig, Conditioning, concat_embedding};
use super::cost_volume::{CostVolume, CostVolumeConfig};
use super::decoder::{BlockConfig, DecoderBlock, DecoderOutput, head_output};
use super::objectron::{FEATURE_CHANNELS, ObjectronTrunk, STRIDE32_CHANNELS, TrunkFeatures};
use super::visibility::VisibilityHead;
use super::widen::{self, Layout, WidenError};

/// Channels of the trunk's stride-16 features, which the visibility head also pools.
const TRUNK_CHANNELS: usize = FEATURE_CHANNELS[2];
use crate::heatmap::weighted_mean;

/// Configuration of a [`Pretrained`] network.
#[derive(Config, Debug)]
pub struct PretrainedConfig {
    /// Channels of the head at every level.
    pub channels: usize,
    /// Embedding size K.
    pub embedding_size: usize,
    /// Hidden width of the encoder's MLP.
    pub mlp_hidden: usize,
    /// How the decoder sees the embedding.
    pub conditioning: Conditioning,
    /// Normalisation in the head's blocks.
    #[config(default = "Norm::None")]
    pub norm: Norm,
    /// Whether the decoder has a [`VisibilityHead`].
    #[config(default = false)]
    pub visibility: bool,
    /// The trunk's coarsest stride: 16, or 32 with a [`Stride32Level`].
    #[config(default = 16)]
    pub trunk_stride: usize,
    /// Channels of each level's descriptor in the [`CostVolume`] (0: no cost volume).
    #[config(default = 0)]
    pub cost_volume: usize,
    /// Whether the cost volume correlates the flipped view too.
    #[config(default = false)]
    pub cost_volume_mirror: bool,
}

/// The pretrained trunk, the pooling encoder and the conditioned pyramid decoder.
#[derive(Module, Debug)]
pub struct Pretrained {
    /// The trunk, frozen but for its last `trained_blocks` blocks.
    pub trunk: ObjectronTrunk,
    trained_blocks: usize,
    /// 1×1 projections of the stride-4, -8 and -16 features to the head's width.
    lateral: Vec<Conv2d>,
    mlp_hidden: Linear,
    mlp_out: Linear,
    /// One conditioned block per level, coarse to fine: strides 16, 8, 4.
    levels: Vec<DecoderBlock>,
    /// The stride-32 level, with a trunk to stride 32.
    stride32: Option<Stride32Level>,
    out: Conv2d,
    /// Whether the point is in sight, from the finest level.
    visibility: Option<VisibilityHead>,
    /// The appearance path, whose query follows the embedding's K numbers.
    cost_volume: Option<CostVolume>,
    /// K, where the embedding ends and a cost volume's query begins.
    embedding_size: usize,
    concat: bool,
}

impl PretrainedConfig {
    /// Builds the network with `trunk` (the pretrained one, or a random one that a weights file
    /// will overwrite) to [`Self::trunk_stride`]; the trunk is frozen.
    pub fn init(&self, trunk: ObjectronTrunk, device: &Device) -> Pretrained {
        let c = self.channels;
        let block = self.block();
        let concat = self.conditioning == Conditioning::Concat;
        let first_in = self.first_block_channels();
        Pretrained {
            trunk: trunk.with_trainable_tail(0),
            trained_blocks: 0,
            lateral: FEATURE_CHANNELS
                .iter()
                .map(|&f| Conv2dConfig::new([f, c], [1, 1]).init(device))
                .collect(),
            // At the point and over the image, at each of the three levels.
            mlp_hidden: LinearConfig::new(4 * c, self.mlp_hidden)
                .with_initializer(he_normal())
                .init(device),
            mlp_out: LinearConfig::new(self.mlp_hidden, self.embedding_size).init(device),
            levels: [first_in, c, c]
                .iter()
                .map(|&c_in| block.init(c_in, c, 1, device))
                .collect(),
            stride32: (self.trunk_stride == 32).then(|| Stride32Level::new(self, device)),
            out: Conv2dConfig::new([c, 2], [1, 1]).init(device),
            visibility: self
                .visibility
                .then(|| VisibilityHead::new(c, TRUNK_CHANNELS, self.embedding_size, device)),
            cost_volume: self.cost_volume_config().map(|cv| cv.init(device)),
            embedding_size: self.embedding_size,
            concat,
        }
    }

    fn cost_volume_config(&self) -> Option<CostVolumeConfig> {
        (self.cost_volume > 0).then(|| {
            CostVolumeConfig::new(self.cost_volume, self.channels)
                .with_mirror(self.cost_volume_mirror)
        })
    }

    fn block(&self) -> BlockConfig {
        BlockConfig {
            conditioning: Some((self.conditioning, self.embedding_size)),
            norm: self.norm,
        }
    }

    /// Input channels of a pyramid's coarsest block: the embedding joins them with concat
    /// conditioning.
    fn first_block_channels(&self) -> usize {
        self.channels
            + if self.conditioning == Conditioning::Concat {
                self.embedding_size
            } else {
                0
            }
    }
}

/// The pyramid's stride-32 level: the trunk's stride-32 features projected, through a
/// conditioned block, upsampled and added to the stride-16 level's input through a 1×1
/// convolution that starts at zero. Weights trained with three levels therefore detect exactly
/// as before when it joins them ([`Pretrained::with_stride32`]), and training decides how much
/// the whole-shoe view is heard.
#[derive(Module, Debug)]
pub struct Stride32Level {
    lateral: Conv2d,
    block: DecoderBlock,
    gate: Conv2d,
    concat: bool,
}

impl Stride32Level {
    fn new(config: &PretrainedConfig, device: &Device) -> Self {
        let c = config.channels;
        Self {
            lateral: Conv2dConfig::new([STRIDE32_CHANNELS, c], [1, 1]).init(device),
            block: config
                .block()
                .init(config.first_block_channels(), c, 1, device),
            gate: Conv2dConfig::new([c, c], [1, 1])
                .with_initializer(Initializer::Zeros)
                .init(device),
            concat: config.conditioning == Conditioning::Concat,
        }
    }

    /// What the level adds to the stride-16 level's input.
    ///
    /// # Shapes
    /// - `features`: the trunk's `[n, 192, h32, w32]`; `like`: `[n, C, h16, w16]`
    /// - `embedding`: `[n, K]`; output: `[n, C, h16, w16]`
    fn forward(&self, features: Tensor<4>, like: &Tensor<4>, embedding: &Tensor<2>) -> Tensor<4> {
        let x = self.lateral.forward(features);
        let x = if self.concat {
            concat_embedding(x, embedding.clone())
        } else {
            x
        };
        let x = self.block.forward(x, Some(embedding));
        self.gate.forward(upsample_to(x, like))
    }
}

fn upsample_to(x: Tensor<4>, like: &Tensor<4>) -> Tensor<4> {
    let [_, _, h, w] = like.dims();
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([h, w]),
    )
}

impl Pretrained {
    /// The network with the trunk's last `blocks` blocks trained with the head (0: the trunk
    /// frozen, as it is built).
    pub fn with_trained_trunk_blocks(self, blocks: usize) -> Self {
        Self {
            trunk: self.trunk.with_trainable_tail(blocks),
            trained_blocks: blocks,
            ..self
        }
    }

    /// The network carried on to stride 32: its trunk extended by `deeper`'s blocks past
    /// stride 16 (the pretrained trunk to stride 32) and a new [`Stride32Level`] whose gate
    /// starts at zero, so it detects exactly as before. `config` is the one that built it, with
    /// `trunk_stride` 32. A network that has the level keeps it.
    pub fn with_stride32(
        self,
        deeper: ObjectronTrunk,
        config: &PretrainedConfig,
        device: &Device,
    ) -> Self {
        if self.stride32.is_some() {
            return self;
        }
        let trunk = self
            .trunk
            .extended_by(deeper)
            .with_trainable_tail(self.trained_blocks);
        Self {
            trunk,
            stride32: Some(Stride32Level::new(config, device)),
            ..self
        }
    }

    /// The network with a new, untrained [`VisibilityHead`] (`config` is the one that built
    /// it, with `visibility` on): a trained detector learns to say whether its point is in
    /// sight without its heatmaps changing. A network that has one keeps it.
    pub fn with_visibility_head(self, config: &PretrainedConfig, device: &Device) -> Self {
        Self {
            visibility: self.visibility.or_else(|| {
                Some(VisibilityHead::new(
                    config.channels,
                    TRUNK_CHANNELS,
                    config.embedding_size,
                    device,
                ))
            }),
            ..self
        }
    }

    /// The network with a new [`CostVolume`] whose gates are shut (`config` is the one that
    /// built it, with `cost_volume` set), so it detects exactly as before. A network that has
    /// one keeps it.
    pub fn with_cost_volume(self, config: &PretrainedConfig, device: &Device) -> Self {
        Self {
            cost_volume: self
                .cost_volume
                .or_else(|| config.cost_volume_config().map(|cv| cv.init(device))),
            ..self
        }
    }

    /// The network with a longer embedding: `config.embedding_size` numbers where it had K (the
    /// paper's appendix finds training stable up to K = 32). The encoder's new outputs start
    /// from `config`'s initialisation and every weight that reads them (each level's FiLM, the
    /// visibility head) starts at zero, so the network detects exactly as before and training
    /// decides what the new numbers carry ([`super::widen`]'s zero-padding). A cost volume's
    /// query moves along, after the longer embedding.
    pub fn with_embedding_size(
        self,
        config: &PretrainedConfig,
        device: &Device,
    ) -> Result<Self, WidenError> {
        let (k, grown) = (self.embedding_size, config.embedding_size);
        if grown < k {
            return Err(WidenError::new(format!(
                "an embedding of {k} numbers cannot shrink to {grown}"
            )));
        }
        if self.concat {
            return Err(WidenError::new(
                "concat conditioning reads the embedding as image channels; only FiLM and gate \
                 conditioning grow it"
                    .into(),
            ));
        }
        let embedding = Layout::of(k, grown);
        let channels = Layout::same(config.channels);
        let grow = |block: DecoderBlock| -> Result<DecoderBlock, WidenError> {
            let Some(narrow) = &block.condition else {
                return Ok(block);
            };
            let wide = ConditionConfig::new(config.conditioning, grown, config.channels)
                .init(device)
                .ok_or_else(|| WidenError::new("the config's conditioning has no layer".into()))?;
            let condition = widen::condition(narrow, wide, &embedding, &channels)?;
            Ok(DecoderBlock {
                condition: Some(condition),
                ..block
            })
        };
        let [hidden, _] = self.mlp_out.weight.dims();
        let mlp_out = widen::linear(
            &self.mlp_out,
            LinearConfig::new(hidden, grown).init(device),
            &Layout::same(hidden),
            &embedding,
        )?;
        Ok(Self {
            mlp_out,
            levels: self
                .levels
                .into_iter()
                .map(grow)
                .collect::<Result<_, _>>()?,
            stride32: self
                .stride32
                .map(|level| -> Result<_, WidenError> {
                    Ok(Stride32Level {
                        block: grow(level.block)?,
                        ..level
                    })
                })
                .transpose()?,
            visibility: self
                .visibility
                .map(|head| head.with_embedding(&embedding, device))
                .transpose()?,
            embedding_size: grown,
            ..self
        })
    }

    /// The cost volume, if the network has one.
    pub fn cost_volume(&self) -> Option<&CostVolume> {
        self.cost_volume.as_ref()
    }

    /// The features of the flipped images when the cost volume correlates them, else `None`.
    ///
    /// # Shapes
    /// - `images`: as [`Self::features`]'
    pub fn mirrored_features(&self, images: &Tensor<4>) -> Option<TrunkFeatures> {
        self.cost_volume
            .as_ref()
            .filter(|cv| cv.mirror())
            .map(|_| self.features(images.clone().flip([3])))
    }

    /// The network with everything frozen but its visibility head.
    pub fn with_only_the_visibility_head_trained(self) -> Self {
        let frozen = self.no_grad();
        Self {
            visibility: frozen.visibility.map(|head| head.set_require_grad(true)),
            trained_blocks: 0,
            trunk: frozen.trunk.with_trainable_tail(0),
            ..frozen
        }
    }

    /// The network whose visibility head lets `share` of its gradient into the decoder
    /// ([`VisibilityHead::with_gradient`]); one without a head is returned as it is.
    pub fn with_visibility_gradient(self, share: f32) -> Self {
        Self {
            visibility: self.visibility.map(|head| head.with_gradient(share)),
            ..self
        }
    }

    /// The visibility head, if the network has one.
    pub fn visibility_head(&self) -> Option<&VisibilityHead> {
        self.visibility.as_ref()
    }

    /// The stride-32 level, if the network has one.
    pub fn stride32_level(&self) -> Option<&Stride32Level> {
        self.stride32.as_ref()
    }

    /// The trunk's features; a gradient reaches only the trained blocks.
    ///
    /// # Shapes
    /// - `images`: `[batch, 3, H, W]`, RGB in `[0, 1]`, sides multiples of 16 (the stride-32
    ///   blocks pad an odd side)
    pub fn features(&self, images: Tensor<4>) -> TrunkFeatures {
        self.trunk.forward_with_tail(images, self.trained_blocks)
    }

    /// The head's projections of the stride-4, -8 and -16 features.
    fn lateral(&self, features: &TrunkFeatures) -> [Tensor<4>; 3] {
        [&features.stride4, &features.stride8, &features.stride16]
            .map(Clone::clone)
            .into_iter()
            .zip(&self.lateral)
            .map(|(f, conv)| conv.forward(f))
            .collect::<Vec<_>>()
            .try_into()
            .unwrap_or_else(|_| unreachable!("three levels"))
    }

    /// Embeds each annotation: at each level, the projected features' mean weighted by the
    /// target heatmap (what the annotated part looks like), and at stride 16 their plain mean
    /// over the image (which shoe, which view), through an MLP. With a cost volume its query
    /// follows.
    ///
    /// # Shapes
    /// - `features`: a batch of `n`; `targets`: `[n, 1, H, W]`
    /// - output: `[n, K]`, or `[n, K + 3·D]` with a cost volume
    pub fn encode_features(&self, features: &TrunkFeatures, targets: Tensor<4>) -> Tensor<2> {
        let query = self
            .cost_volume
            .as_ref()
            .map(|cv| cv.query(features, targets.clone()));
        let [s4, s8, s16] = self.lateral(features);
        let [n, c, _, _] = s16.dims();
        let overall = s16.clone().mean_dims(&[2, 3]).reshape([n, c]);
        let pooled = Tensor::cat(
            vec![
                weighted_mean(s4, targets.clone()),
                weighted_mean(s8, targets.clone()),
                weighted_mean(s16, targets),
                overall,
            ],
            1,
        );
        let embedding = self.mlp_out.forward(relu(self.mlp_hidden.forward(pooled)));
        match query {
            Some(q) => Tensor::cat(vec![embedding, q], 1),
            None => embedding,
        }
    }

    /// Detects the embedded point in each image from its features (and with a mirroring cost
    /// volume its flipped images', [`Self::mirrored_features`]).
    ///
    /// # Shapes
    /// - `embedding`: `[n, K]`, or `[n, K + 3·D]` with a cost volume; `features`: a batch of `n`
    /// - `size`: the input's `[H, W]`
    /// - output: heatmap and segmentation logits, each `[n, 1, H, W]`, and with a visibility
    ///   head its logits, `[n, 2]` ([`super::visibility::FOUND`], [`super::visibility::HIDDEN`])
    pub fn decode_features(
        &self,
        embedding: Tensor<2>,
        features: &TrunkFeatures,
        mirrored: Option<&TrunkFeatures>,
        size: [usize; 2],
    ) -> DecoderOutput {
        let [s4, s8, s16] = self.lateral(features);
        let (embedding, [s4, s8, s16], cosines) = match &self.cost_volume {
            Some(cv) => {
                // One query or several (the detector's best of annotations), after K.
                let [_, len] = embedding.dims();
                let query =
                    embedding
                        .clone()
                        .narrow(1, self.embedding_size, len - self.embedding_size);
                let ([a4, a8, a16], cosines) = cv.forward(query, features, mirrored);
                (
                    embedding.narrow(1, 0, self.embedding_size),
                    [s4 + a4, s8 + a8, s16 + a16],
                    Some(cosines),
                )
            }
            None => (embedding, [s4, s8, s16], None),
        };
        let s16 = match (&self.stride32, &features.stride32) {
            (Some(level), Some(map)) => level.forward(map.clone(), &s16, &embedding) + s16,
            _ => s16,
        };
        let coarse = if self.concat {
            concat_embedding(s16, embedding.clone())
        } else {
            s16
        };
        let x = self.levels[0].forward(coarse, Some(&embedding));
        let x = self.levels[1].forward(s8.clone() + upsample_to(x, &s8), Some(&embedding));
        let x = self.levels[2].forward(s4.clone() + upsample_to(x, &s4), Some(&embedding));
        let out = self.out.forward(x.clone());
        let visibility = self.visibility.as_ref().map(|head| {
            head.forward(
                x,
                out.clone(),
                features.stride16.clone(),
                cosines.as_ref(),
                embedding,
            )
        });
        DecoderOutput {
            visibility,
            cosines,
            ..head_output(out, size)
        }
    }
}
