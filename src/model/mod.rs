//! The TACK network: a task encoder and a conditioned decoder (Section III-C).
//!
//! [`TackConfig`] holds every architectural choice and is saved next to the weights, so a
//! checkpoint always knows the network that produced it. Images enter as RGB in `[0, 1]`; the
//! model centres them itself, so every caller feeds the same thing.

pub mod blocks;
pub mod condition;
pub mod cost_volume;
pub mod decoder;
pub mod descriptor;
pub mod encoder;
pub mod feature_match;
pub mod footwear;
pub mod objectron;
pub mod pretrained;
pub mod shared;
pub mod visibility;
pub mod weights;
pub mod widen;

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Int, Tensor};

use objectron::ObjectronTrunk;

pub use blocks::Norm;
pub use condition::Conditioning;
pub use decoder::{Decoder, DecoderConfig, DecoderOutput};
pub use descriptor::{DescriptorConfig, DescriptorNet};
pub use encoder::{Encoder, EncoderConfig};
pub use feature_match::FeatureMatch;
pub use pretrained::{Pretrained, PretrainedConfig};
pub use shared::{Shared, SharedConfig};

/// Which image networks a model has.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
pub enum Trunk {
    /// The paper's: an encoder of (image, heatmap) pairs and a conditioned U-Net decoder.
    Separate,
    /// One unconditioned U-Net whose features the encoder pools under the heatmap and a small
    /// conditioned head decodes ([`shared`]).
    Shared,
    /// No task network: a dense descriptor per pixel, the Dense Object Nets baseline
    /// ([`descriptor`]); trained with the pixelwise contrastive loss, `embedding_size` is its
    /// descriptor size and `mlp_hidden` and `conditioning` are unused.
    Descriptor,
    /// A pretrained trunk, the Objectron sneakers network up to stride 16, frozen, with TACK's
    /// pooling encoder and a FiLM-conditioned pyramid decoder on its features
    /// ([`pretrained`]); `base_channels` is the head's width, and `stages`, `max_channels` and
    /// `stem_stride` are unused. Input sides must be multiples of 16.
    Objectron,
    /// No task network and no training: nearest-neighbour matching of the pretrained trunk's
    /// stride-16 features ([`feature_match`]), the baseline of [`Trunk::Objectron`];
    /// `embedding_size` must be the features' 112 channels.
    ObjectronNearest,
}

/// Architecture of a TACK model. The defaults are the paper's network.
#[derive(Config, Debug, PartialEq)]
pub struct TackConfig {
    /// Model input width in pixels (paper: 160).
    #[config(default = 160)]
    pub width: usize,
    /// Model input height in pixels (paper: 120).
    #[config(default = 120)]
    pub height: usize,
    /// Channels of the first level (paper: 32).
    #[config(default = 32)]
    pub base_channels: usize,
    /// Downsampling stages of encoder and decoder (paper: 5).
    #[config(default = 5)]
    pub stages: usize,
    /// Cap on channels per level; the paper doubles to 32·2⁵ = 1024.
    #[config(default = 1024)]
    pub max_channels: usize,
    /// Embedding size K (paper: 4, appendix "Choosing the Embedding Size").
    #[config(default = 4)]
    pub embedding_size: usize,
    /// Hidden width of the encoder's final MLP.
    #[config(default = 64)]
    pub mlp_hidden: usize,
    /// Decoder conditioning (paper: FiLM).
    #[config(default = "Conditioning::Film")]
    pub conditioning: Conditioning,
    /// Normalisation in the blocks (paper: batch norm in the residual U-Net; here none or
    /// group norm).
    #[config(default = "Norm::None")]
    pub norm: Norm,
    /// Stride of the first convolution: 1 (the paper), or 2 to take an input twice the
    /// resolution at about the cost of one half its size (the logits are upsampled back).
    #[config(default = 1)]
    pub stem_stride: usize,
    /// Separate encoder and decoder (the paper) or a shared image trunk.
    #[config(default = "Trunk::Separate")]
    pub trunk: Trunk,
    /// Whether the decoder also says if the point is in sight ([`visibility`]): the
    /// pretrained trunk's head only.
    #[config(default = false)]
    pub visibility: bool,
    /// The pretrained trunk's coarsest stride ([`Trunk::Objectron`]): 16, or 32 with the
    /// sneakers network's blocks 11–14 and a fourth decoder level (issue 26's lever; 1.6 M
    /// parameters more).
    #[config(default = 16)]
    pub trunk_stride: usize,
    /// Channels of each level's descriptor in the pretrained trunk's appearance path
    /// ([`cost_volume`], issue 40; 0: none, the paper's network). Its query follows the K
    /// numbers of the embedding ([`Self::embedding_len`]).
    #[config(default = 0)]
    pub cost_volume: usize,
    /// Whether the cost volume also correlates each view's mirror image.
    #[config(default = false)]
    pub cost_volume_mirror: bool,
}

impl TackConfig {
    /// Reads a config as serde field attribute (`#[serde(deserialize_with = …)]`): fields that
    /// a file written before they existed lacks (`norm`, say) take their defaults, so old
    /// weights and runs keep loading.
    pub fn deserialize_with_defaults<'de, D>(deserializer: D) -> Result<Self, D::Error>
    where
        D: serde::Deserializer<'de>,
    {
        use serde::Deserialize as _;
        use serde::de::Error as _;
        let given = serde_json::Value::deserialize(deserializer)?;
        let serde_json::Value::Object(given) = given else {
            return Err(D::Error::custom("a model config must be a JSON object"));
        };
        let mut merged = serde_json::to_value(Self::new()).map_err(D::Error::custom)?;
        let fields = merged
            .as_object_mut()
            .ok_or_else(|| D::Error::custom("a model config serialises to an object"))?;
        fields.extend(given);
        serde_json::from_value(merged).map_err(D::Error::custom)
    }
}

/// A configuration that cannot build a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A size is zero or out of range.
    #[error("invalid model config: {field} = {value} ({reason})")]
    BadConfig {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: usize,
        /// What it must be.
        reason: &'static str,
    },
}

impl TackConfig {
    /// The paper's network: base 32, 5 stages, K = 4, 160×120, FiLM.
    pub fn paper() -> Self {
        Self::new()
    }

    /// The size proposed for shipping (browser and 2-core training): base 16, 4 stages, channels
    /// capped at 128, at the paper's 160×120 input.
    pub fn compact() -> Self {
        Self::new()
            .with_base_channels(16)
            .with_stages(4)
            .with_max_channels(128)
    }

    /// `tack train`'s default size: base 8, 4 stages, channels capped at 128, at half the
    /// paper's resolution (80×60). A quarter of the pixels and a quarter of the channel work of
    /// the compact net, so it trains at ~6 tasks/s on a 2-core CPU and runs quickly in a browser.
    /// (The shipped weights are smaller still; their config is in their header.)
    /// Images of any size are letterboxed to it (letterboxed, as `tack::detect` does); errors are still
    /// reported in 160×120 pixels.
    pub fn small() -> Self {
        Self::compact()
            .with_base_channels(8)
            .with_width(80)
            .with_height(60)
    }

    /// Length of the vector an annotation is embedded as, which the front ends carry: K, and
    /// with a cost volume its query after it.
    pub fn embedding_len(&self) -> usize {
        self.embedding_size + 3 * self.cost_volume
    }

    /// Checks that the config builds a usable model.
    pub fn validate(&self) -> Result<(), ModelError> {
        let check = |field, value: usize, ok: bool, reason| {
            if ok {
                Ok(())
            } else {
                Err(ModelError::BadConfig {
                    field,
                    value,
                    reason,
                })
            }
        };
        check(
            "width",
            self.width,
            (1..=4096).contains(&self.width),
            "1 to 4096",
        )?;
        check(
            "height",
            self.height,
            (1..=4096).contains(&self.height),
            "1 to 4096",
        )?;
        check(
            "base_channels",
            self.base_channels,
            (1..=1024).contains(&self.base_channels),
            "1 to 1024",
        )?;
        check(
            "stages",
            self.stages,
            (1..=8).contains(&self.stages),
            "1 to 8",
        )?;
        check(
            "max_channels",
            self.max_channels,
            self.max_channels >= self.base_channels && self.max_channels <= 4096,
            "base_channels to 4096",
        )?;
        check(
            "embedding_size",
            self.embedding_size,
            (1..=1024).contains(&self.embedding_size),
            "1 to 1024",
        )?;
        check(
            "mlp_hidden",
            self.mlp_hidden,
            (1..=4096).contains(&self.mlp_hidden),
            "1 to 4096",
        )?;
        check(
            "stem_stride",
            self.stem_stride,
            (1..=2).contains(&self.stem_stride),
            "1 or 2",
        )?;
        check(
            "visibility",
            usize::from(self.visibility),
            !self.visibility || self.trunk == Trunk::Objectron,
            "a visibility head needs the Objectron trunk",
        )?;
        check(
            "cost_volume",
            self.cost_volume,
            self.cost_volume == 0 || (self.cost_volume <= 256 && self.trunk == Trunk::Objectron),
            "0, or up to 256 with the Objectron trunk",
        )?;
        check(
            "cost_volume_mirror",
            usize::from(self.cost_volume_mirror),
            !self.cost_volume_mirror || self.cost_volume > 0,
            "mirror channels need a cost volume",
        )?;
        check(
            "trunk_stride",
            self.trunk_stride,
            self.trunk_stride == 16 || (self.trunk_stride == 32 && self.trunk == Trunk::Objectron),
            "16, or 32 with the Objectron trunk",
        )?;
        if self.trunk == Trunk::ObjectronNearest {
            check(
                "embedding_size",
                self.embedding_size,
                self.embedding_size == feature_match::DESCRIPTOR_SIZE,
                "112, the trunk's stride-16 channels",
            )?;
        }
        if matches!(self.trunk, Trunk::Objectron | Trunk::ObjectronNearest) {
            let multiple = |n: usize| n.is_multiple_of(objectron::STRIDE);
            check(
                "width",
                self.width,
                multiple(self.width),
                "a multiple of 16",
            )?;
            check(
                "height",
                self.height,
                multiple(self.height),
                "a multiple of 16",
            )?;
        }
        Ok(())
    }

    /// Builds a randomly initialised model on `device`.
    pub fn init(&self, device: &Device) -> Result<Tack, ModelError> {
        self.validate()?;
        Ok(match self.trunk {
            Trunk::Separate => Tack {
                encoder: Some(
                    EncoderConfig::new(
                        self.base_channels,
                        self.stages,
                        self.max_channels,
                        self.embedding_size,
                        self.mlp_hidden,
                    )
                    .with_norm(self.norm)
                    .with_stem_stride(self.stem_stride)
                    .init(device),
                ),
                decoder: Some(
                    DecoderConfig::new(
                        self.base_channels,
                        self.stages,
                        self.max_channels,
                        self.embedding_size,
                        self.conditioning,
                    )
                    .with_norm(self.norm)
                    .with_stem_stride(self.stem_stride)
                    .init(device),
                ),
                shared: None,
                descriptor: None,
                pretrained: None,
                feature_match: None,
            },
            Trunk::Shared => Tack {
                encoder: None,
                decoder: None,
                shared: Some(
                    SharedConfig::new(
                        self.base_channels,
                        self.stages,
                        self.max_channels,
                        self.embedding_size,
                        self.mlp_hidden,
                        self.conditioning,
                    )
                    .with_norm(self.norm)
                    .with_stem_stride(self.stem_stride)
                    .init(device),
                ),
                descriptor: None,
                pretrained: None,
                feature_match: None,
            },
            Trunk::Descriptor => Tack {
                encoder: None,
                decoder: None,
                shared: None,
                descriptor: Some(
                    DescriptorConfig::new(
                        self.base_channels,
                        self.stages,
                        self.max_channels,
                        self.embedding_size,
                    )
                    .with_norm(self.norm)
                    .with_stem_stride(self.stem_stride)
                    .init(device),
                ),
                pretrained: None,
                feature_match: None,
            },
            Trunk::Objectron => Tack {
                encoder: None,
                decoder: None,
                shared: None,
                descriptor: None,
                pretrained: Some(
                    self.pretrained_config()
                        .init(ObjectronTrunk::new(self.trunk_stride, device), device),
                ),
                feature_match: None,
            },
            Trunk::ObjectronNearest => Tack {
                encoder: None,
                decoder: None,
                shared: None,
                descriptor: None,
                pretrained: None,
                feature_match: Some(FeatureMatch::new(ObjectronTrunk::new(16, device))),
            },
        })
    }

    /// The head of a [`Trunk::Objectron`] model.
    fn pretrained_config(&self) -> PretrainedConfig {
        PretrainedConfig::new(
            self.base_channels,
            self.embedding_size,
            self.mlp_hidden,
            self.conditioning,
        )
        .with_norm(self.norm)
        .with_visibility(self.visibility)
        .with_trunk_stride(self.trunk_stride)
        .with_cost_volume(self.cost_volume)
        .with_cost_volume_mirror(self.cost_volume_mirror)
    }

    /// A [`Trunk::Objectron`] or [`Trunk::ObjectronNearest`] model whose trunk holds the
    /// pretrained weights of `scripts/import-trunk` (`trunk`: the safetensors bytes) and whose
    /// head, if any, is initialised at random, as a training run starts.
    pub fn init_pretrained(&self, trunk: &[u8], device: &Device) -> Result<Tack, PretrainedError> {
        self.validate()?;
        let mut model = self.init(device)?;
        let trunk = ObjectronTrunk::from_safetensors(trunk, self.trunk_stride, device)?;
        match self.trunk {
            Trunk::Objectron => {
                model.pretrained = Some(self.pretrained_config().init(trunk, device));
            }
            Trunk::ObjectronNearest => model.feature_match = Some(FeatureMatch::new(trunk)),
            other => return Err(PretrainedError::NotPretrained(other)),
        }
        Ok(model)
    }
}

/// Why a model with a pretrained trunk cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PretrainedError {
    /// The config is of a model without a pretrained trunk.
    #[error("a {0:?} model has no pretrained trunk")]
    NotPretrained(Trunk),
    /// The config cannot build a model.
    #[error(transparent)]
    Config(#[from] ModelError),
    /// The trunk's weights cannot be read.
    #[error(transparent)]
    Weights(#[from] crate::io::safetensors::PretrainedWeightsError),
}

/// The TACK model: the paper's encoder and decoder, a shared trunk, or the descriptor baseline
/// ([`Trunk`]); exactly one of the three is present, as [`TackConfig::init`] builds it.
#[derive(Module, Debug)]
pub struct Tack {
    /// `Enc(I, t) → c`.
    pub encoder: Option<Encoder>,
    /// `Dec(c, I) → p`.
    pub decoder: Option<Decoder>,
    /// Trunk, pooling encoder and head in one.
    pub shared: Option<Shared>,
    /// Dense descriptors (the baseline).
    pub descriptor: Option<DescriptorNet>,
    /// A pretrained trunk with TACK's encoder and decoder on it.
    pub pretrained: Option<Pretrained>,
    /// The pretrained trunk's features matched by nearest neighbour.
    pub feature_match: Option<FeatureMatch>,
}

/// The networks of a [`Tack`], by architecture.
enum Parts<'a> {
    Separate(&'a Encoder, &'a Decoder),
    Shared(&'a Shared),
    Descriptor(&'a DescriptorNet),
    Pretrained(&'a Pretrained),
    FeatureMatch(&'a FeatureMatch),
}

/// Maps RGB in `[0, 1]` to `[−½, ½]`.
pub(crate) fn centre(images: Tensor<4>) -> Tensor<4> {
    images.sub_scalar(0.5)
}

impl Tack {
    /// The model with its pretrained trunk's last `blocks` blocks trained with the head
    /// ([`Pretrained::with_trained_trunk_blocks`]); a model without one is returned as it is.
    pub fn with_trained_trunk_blocks(mut self, blocks: usize) -> Self {
        self.pretrained = self
            .pretrained
            .map(|net| net.with_trained_trunk_blocks(blocks));
        self
    }

    /// The model with an untrained visibility head added to its pretrained-trunk decoder
    /// ([`Pretrained::with_visibility_head`]), so `config` (the model's own with `visibility`
    /// on) describes it; a model without that decoder is returned as it is.
    pub fn with_visibility_head(mut self, config: &TackConfig, device: &Device) -> Self {
        let head = config.pretrained_config();
        self.pretrained = self
            .pretrained
            .map(|net| net.with_visibility_head(&head, device));
        self
    }

    /// The model carried on to the pretrained trunk's stride 32 ([`Pretrained::with_stride32`]):
    /// `config` is the model's own with `trunk_stride` 32, `trunk` the safetensors bytes of
    /// `scripts/import-trunk` that hold the blocks it lacks. It detects exactly as before until
    /// training opens the new level's gate. A model without a pretrained-trunk decoder is
    /// returned as it is.
    pub fn with_trunk_stride32(
        mut self,
        config: &TackConfig,
        trunk: &[u8],
        device: &Device,
    ) -> Result<Self, PretrainedError> {
        if let Some(net) = self.pretrained.take() {
            let deeper = ObjectronTrunk::from_safetensors(trunk, 32, device)?;
            self.pretrained = Some(net.with_stride32(deeper, &config.pretrained_config(), device));
        }
        Ok(self)
    }

    /// The model with a cost volume whose gates are shut added to its pretrained-trunk decoder
    /// ([`Pretrained::with_cost_volume`]), so `config` (the model's own with `cost_volume` set)
    /// describes it and it detects exactly as before; a model without that decoder is
    /// returned as it is.
    pub fn with_cost_volume(mut self, config: &TackConfig, device: &Device) -> Self {
        let head = config.pretrained_config();
        self.pretrained = self
            .pretrained
            .map(|net| net.with_cost_volume(&head, device));
        self
    }

    /// The model with a longer embedding ([`Pretrained::with_embedding_size`]): `config` is the
    /// model's own with `embedding_size` raised, and it detects exactly as before until training
    /// gives the new numbers weight. Only a pretrained-trunk decoder grows its embedding this way
    /// (the shared trunk's widens with [`widen::widen`]).
    pub fn with_embedding_size(
        mut self,
        config: &TackConfig,
        device: &Device,
    ) -> Result<Self, widen::WidenError> {
        let Some(net) = self.pretrained.take() else {
            return Err(widen::WidenError::new(
                "only the pretrained trunk's decoder grows its embedding".into(),
            ));
        };
        self.pretrained = Some(net.with_embedding_size(&config.pretrained_config(), device)?);
        Ok(self)
    }

    /// The cost volume, if the model has one (a training run steps it at its own rate).
    pub fn cost_volume(&self) -> Option<&cost_volume::CostVolume> {
        self.pretrained.as_ref().and_then(Pretrained::cost_volume)
    }

    /// The model with every parameter frozen but its visibility head's (a run that trains the
    /// head alone); a model without a pretrained-trunk decoder is returned as it is.
    pub fn with_only_the_visibility_head_trained(mut self) -> Self {
        self.pretrained = self
            .pretrained
            .map(Pretrained::with_only_the_visibility_head_trained);
        self
    }

    /// The model whose visibility head lets `share` of its gradient into the decoder
    /// ([`Pretrained::with_visibility_gradient`]); a model without one is returned as it is.
    pub fn with_visibility_gradient(mut self, share: f32) -> Self {
        self.pretrained = self
            .pretrained
            .map(|net| net.with_visibility_gradient(share));
        self
    }

    /// The visibility head, if the model has one (a training run steps it at its own rate).
    pub fn visibility_head(&self) -> Option<&visibility::VisibilityHead> {
        self.pretrained
            .as_ref()
            .and_then(Pretrained::visibility_head)
    }

    /// The stride-32 decoder level, if the model has one (a training run steps it at its own
    /// rate).
    pub fn stride32_level(&self) -> Option<&pretrained::Stride32Level> {
        self.pretrained
            .as_ref()
            .and_then(Pretrained::stride32_level)
    }

    fn parts(&self) -> Parts<'_> {
        if let Some(net) = &self.pretrained {
            return Parts::Pretrained(net);
        }
        if let Some(matcher) = &self.feature_match {
            return Parts::FeatureMatch(matcher);
        }
        match (&self.encoder, &self.decoder, &self.shared, &self.descriptor) {
            (_, _, Some(shared), _) => Parts::Shared(shared),
            (_, _, None, Some(descriptor)) => Parts::Descriptor(descriptor),
            (Some(encoder), Some(decoder), None, None) => Parts::Separate(encoder, decoder),
            _ => unreachable!("TackConfig::init builds an encoder and a decoder, or a trunk"),
        }
    }

    /// Embeds each annotation: one (image, target heatmap) pair per row.
    ///
    /// # Shapes
    /// - `images`: `[n, 3, H, W]`, RGB in `[0, 1]`
    /// - `targets`: `[n, 1, H, W]`, Gaussian targets (see [`crate::heatmap::gaussian_targets`])
    /// - output: `[n, K]`
    pub fn encode(&self, images: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        match self.parts() {
            Parts::Separate(encoder, _) => encoder.forward(centre(images), targets),
            Parts::Shared(shared) => {
                shared.encode_features(shared.features(centre(images)), targets)
            }
            Parts::Descriptor(net) => {
                net.encode_descriptors(net.descriptors(centre(images)), targets)
            }
            Parts::Pretrained(net) => net.encode_features(&net.features(images), targets),
            Parts::FeatureMatch(m) => m.encode_descriptors(m.descriptors(images), targets),
        }
    }

    /// The task embedding `c = Σᵢ Enc(Iᵢ, tᵢ) / L` of Eq. 1: the mean over L annotations.
    ///
    /// # Shapes
    /// - `images`: `[L, 3, H, W]`, `targets`: `[L, 1, H, W]`
    /// - output: `[1, K]`
    pub fn task_embedding(&self, images: Tensor<4>, targets: Tensor<4>) -> Tensor<2> {
        self.task_embeddings(images, targets, 1)
    }

    /// The task embeddings of `tasks` tasks at once (training's batches): rows `t·L .. (t+1)·L`
    /// are the L annotations of task `t`, and each task's embedding is their mean (Eq. 1).
    ///
    /// # Shapes
    /// - `images`: `[tasks·L, 3, H, W]`, `targets`: `[tasks·L, 1, H, W]`
    /// - output: `[tasks, K]`
    ///
    /// # Panics
    /// If the rows are not a whole number of tasks.
    pub fn task_embeddings(
        &self,
        images: Tensor<4>,
        targets: Tensor<4>,
        tasks: usize,
    ) -> Tensor<2> {
        let [rows, _, _, _] = images.dims();
        assert!(
            tasks > 0 && rows % tasks == 0,
            "{rows} annotations are not {tasks} tasks"
        );
        mean_per_task(self.encode(images, targets), tasks)
    }

    /// One training episode of `tasks` tasks: the task embeddings from each task's first
    /// `conditioning` views, and the detections in all its views with it (the conditioning
    /// views for L_auto-enc, the rest for L_adapt). A shared trunk sees each image once, and a
    /// pretrained one each of `distinct`'s images once: tasks drawn from one render share its
    /// views (`distinct` is the batch's distinct images and each row's index among them).
    ///
    /// # Shapes
    /// - `images`: `[tasks·V, 3, H, W]`, rows `t·V .. (t+1)·V` the V views of task `t`
    /// - `distinct`: `[D, 3, H, W]` and `[tasks·V]`, with `distinct.0[rows[i]] == images[i]`
    /// - `targets`: `[tasks·V, 1, H, W]` (only the conditioning views' are read)
    /// - output: embeddings `[tasks, K]`, and heatmap and segmentation logits `[tasks·V, 1, H, W]`
    pub fn episode(
        &self,
        images: Tensor<4>,
        distinct: Option<(Tensor<4>, Tensor<1, Int>)>,
        targets: Tensor<4>,
        tasks: usize,
        conditioning: usize,
    ) -> (Tensor<2>, DecoderOutput) {
        let [n, _, h, w] = images.dims();
        let views = n / tasks;
        let first_views = |x: Tensor<4>| {
            let [_, c, fh, fw] = x.dims();
            x.reshape([tasks, views, c, fh, fw])
                .narrow(1, 0, conditioning)
                .reshape([tasks * conditioning, c, fh, fw])
        };
        let per_view = |embedding: Tensor<2>| {
            let [_, k] = embedding.dims();
            embedding
                .reshape([tasks, 1, k])
                .expand([tasks, views, k])
                .reshape([n, k])
        };
        let cond_targets = first_views(targets);
        match self.parts() {
            Parts::Separate(..) => {
                let embedding =
                    self.task_embeddings(first_views(images.clone()), cond_targets, tasks);
                let out = self.decode(per_view(embedding.clone()), images);
                (embedding, out)
            }
            Parts::Shared(shared) => {
                let features = shared.features(centre(images));
                let embedding = mean_per_task(
                    shared.encode_features(first_views(features.clone()), cond_targets),
                    tasks,
                );
                let out = shared.decode_features(per_view(embedding.clone()), features, [h, w]);
                (embedding, out)
            }
            Parts::Descriptor(net) => {
                let descriptors = net.descriptors(centre(images));
                let embedding = mean_per_task(
                    net.encode_descriptors(first_views(descriptors.clone()), cond_targets),
                    tasks,
                );
                let out = net.decode_descriptors(per_view(embedding.clone()), descriptors);
                (embedding, out)
            }
            Parts::Pretrained(net) => {
                let (features, mirrored) = match distinct {
                    Some((distinct, rows)) => {
                        let select = |f: Tensor<4>| f.select(0, rows.clone());
                        (
                            net.features(distinct.clone()).map(select),
                            net.mirrored_features(&distinct).map(|m| m.map(select)),
                        )
                    }
                    None => (net.features(images.clone()), net.mirrored_features(&images)),
                };
                let annotated = features.clone().map(first_views);
                let embedding = mean_per_task(net.encode_features(&annotated, cond_targets), tasks);
                let out = net.decode_features(
                    per_view(embedding.clone()),
                    &features,
                    mirrored.as_ref(),
                    [h, w],
                );
                (embedding, out)
            }
            Parts::FeatureMatch(m) => {
                let descriptors = m.descriptors(images);
                let embedding = mean_per_task(
                    m.encode_descriptors(first_views(descriptors.clone()), cond_targets),
                    tasks,
                );
                let out = m.decode_descriptors(per_view(embedding.clone()), descriptors, [h, w]);
                (embedding, out)
            }
        }
    }

    /// Detects the embedded point in each image.
    ///
    /// # Shapes
    /// - `embedding`: `[n, K]`, or `[1, K]` to use one embedding for all images, or `[m, K]`
    ///   with one image to find m points in it (a pretrained trunk then sees the image once)
    /// - `images`: `[n, 3, H, W]`, RGB in `[0, 1]`
    /// - output: heatmap and segmentation logits, `[max(n, m), 1, H, W]` each
    pub fn decode(&self, embedding: Tensor<2>, images: Tensor<4>) -> DecoderOutput {
        let [n, c, h, w] = images.dims();
        let [rows, k] = embedding.dims();
        if n == 1 && rows > 1 {
            if let Parts::Pretrained(net) = self.parts() {
                let expand = |f: Tensor<4>| {
                    let [_, fc, fh, fw] = f.dims();
                    f.expand([rows, fc, fh, fw])
                };
                let mirrored = net.mirrored_features(&images).map(|m| m.map(expand));
                let features = net.features(images).map(expand);
                return net.decode_features(embedding, &features, mirrored.as_ref(), [h, w]);
            }
            return self.decode(embedding, images.expand([rows, c, h, w]));
        }
        let embedding = if rows == 1 && n > 1 {
            embedding.expand([n, k])
        } else {
            embedding
        };
        match self.parts() {
            Parts::Separate(_, decoder) => decoder.forward(embedding, centre(images)),
            Parts::Shared(shared) => {
                let [_, _, h, w] = images.dims();
                shared.decode_features(embedding, shared.features(centre(images)), [h, w])
            }
            Parts::Descriptor(net) => {
                net.decode_descriptors(embedding, net.descriptors(centre(images)))
            }
            Parts::Pretrained(net) => {
                let [_, _, h, w] = images.dims();
                let mirrored = net.mirrored_features(&images);
                net.decode_features(embedding, &net.features(images), mirrored.as_ref(), [h, w])
            }
            Parts::FeatureMatch(m) => {
                let [_, _, h, w] = images.dims();
                m.decode_descriptors(embedding, m.descriptors(images), [h, w])
            }
        }
    }
}

/// Adam's moment decays and guard in [`Tack::adapt_embedding`], its usual ones.
#[cfg(not(target_arch = "wasm32"))]
const ADAM: (f64, f64, f64) = (0.9, 0.999, 1e-8);

#[cfg(not(target_arch = "wasm32"))]
impl Tack {
    /// Test-time adaptation of a task embedding, what the paper's title names: `steps` steps
    /// of Adam at `rate` on the embedding alone, so that the decoder reproduces each
    /// annotation's target heatmap in its own image (L_auto-enc, Eq. 2); the network's weights
    /// stay as they are and need no gradient. The pretrained trunk sees the images once.
    ///
    /// # Shapes
    /// - `embedding`: `[1, E]` ([`TackConfig::embedding_len`])
    /// - `images`: `[L, 3, H, W]`, RGB in `[0, 1]`; `targets`: `[L, 1, H, W]`
    /// - output: `[1, E]`
    pub fn adapt_embedding(
        &self,
        embedding: Tensor<2>,
        images: Tensor<4>,
        targets: Tensor<4>,
        steps: usize,
        rate: f64,
    ) -> Tensor<2> {
        let [n, _, h, w] = images.dims();
        let [_, e] = embedding.dims();
        let decode: Box<dyn Fn(Tensor<2>) -> Tensor<4> + '_> = match self.parts() {
            Parts::Pretrained(net) => {
                let features = net.features(images.clone());
                let mirrored = net.mirrored_features(&images);
                Box::new(move |c| {
                    net.decode_features(c, &features, mirrored.as_ref(), [h, w])
                        .heatmap
                })
            }
            _ => Box::new(move |c| self.decode(c, images.clone()).heatmap),
        };
        let (b1, b2, eps) = ADAM;
        let mut c = embedding.without_autodiff();
        let (mut m, mut v) = (c.zeros_like(), c.zeros_like());
        for t in 1..=steps as i32 {
            let leaf = c.clone().autodiff().require_grad();
            let logits = decode(leaf.clone().expand([n, e]));
            let loss = crate::heatmap::kl_divergence(targets.clone(), logits).mean();
            let Some(g) = leaf.grad(&loss.backward()) else {
                break;
            };
            m = m * b1 + g.clone() * (1.0 - b1);
            v = v * b2 + g.powi_scalar(2) * (1.0 - b2);
            let m_hat = m.clone() / (1.0 - b1.powi(t));
            let v_hat = v.clone() / (1.0 - b2.powi(t));
            c = c - m_hat / (v_hat.sqrt() + eps) * rate;
        }
        c
    }
}

/// The mean of each task's consecutive rows (Eq. 1's average over its L annotations).
///
/// # Shapes
/// - `encodings`: `[tasks·L, K]`
/// - output: `[tasks, K]`
fn mean_per_task(encodings: Tensor<2>, tasks: usize) -> Tensor<2> {
    let [rows, k] = encodings.dims();
    encodings
        .reshape([tasks, rows / tasks, k])
        .mean_dim(1)
        .reshape([tasks, k])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    /// A 20×15 network of a few hundred parameters, for tests across the crate.
    pub(crate) fn tiny_config() -> TackConfig {
        TackConfig::new()
            .with_width(20)
            .with_height(15)
            .with_base_channels(4)
            .with_stages(2)
            .with_max_channels(8)
            .with_mlp_hidden(8)
    }

    fn tiny(conditioning: Conditioning) -> TackConfig {
        tiny_config().with_conditioning(conditioning)
    }

    #[test]
    fn shapes_hold_for_every_conditioning_trunk_and_stem() {
        let dev = Device::flex();
        for kind in [Conditioning::Film, Conditioning::Gate, Conditioning::Concat] {
            for trunk in [Trunk::Separate, Trunk::Shared, Trunk::Descriptor] {
                for stride in [1, 2] {
                    let config = tiny(kind).with_trunk(trunk).with_stem_stride(stride);
                    let model = config.init(&dev).unwrap();
                    let images =
                        Tensor::<4>::random([3, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
                    let targets =
                        Tensor::<4>::random([3, 1, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
                    assert_eq!(model.encode(images.clone(), targets.clone()).dims(), [3, 4]);
                    let c = model.task_embedding(images.clone(), targets);
                    assert_eq!(c.dims(), [1, 4]);
                    let out = model.decode(c, images);
                    let case = format!("{kind:?} {trunk:?} stride {stride}");
                    assert_eq!(out.heatmap.dims(), [3, 1, 15, 20], "{case}");
                    assert_eq!(out.segmentation.dims(), [3, 1, 15, 20], "{case}");
                }
            }
        }
    }

    #[test]
    fn adapting_the_embedding_fits_the_annotations_and_no_steps_change_nothing() {
        // A random tiny network's embedding of two annotations decodes them badly; Adam on the
        // embedding alone must lower L_auto-enc on them, leaving the weights as they were.
        let dev = Device::flex();
        dev.seed(11);
        let model = tiny(Conditioning::Film).init(&dev).unwrap();
        let images = Tensor::<4>::random([2, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
        let targets = Tensor::<4>::from_data(
            TensorData::new(
                [(4.0, 3.0), (15.0, 11.0)]
                    .iter()
                    .flat_map(|&(x, y)| crate::heatmap::gaussian_target(20, 15, x, y, 2.0))
                    .collect::<Vec<f32>>(),
                [2, 1, 15, 20],
            ),
            &dev,
        );
        let c = model.task_embedding(images.clone(), targets.clone());
        let loss = |c: Tensor<2>| -> f32 {
            let logits = model.decode(c.expand([2, 4]), images.clone()).heatmap;
            crate::heatmap::kl_divergence(targets.clone(), logits)
                .mean()
                .into_scalar()
        };
        let same = model.adapt_embedding(c.clone(), images.clone(), targets.clone(), 0, 0.1);
        assert_eq!(same.clone().into_data(), c.clone().into_data());
        let adapted = model.adapt_embedding(c.clone(), images.clone(), targets.clone(), 30, 0.1);
        assert_eq!(adapted.dims(), [1, 4]);
        let (before, after) = (loss(c.clone()), loss(adapted));
        assert!(after < before - 0.01, "L_auto-enc {before} → {after}");
        // The network itself is untouched: the encoder still gives the same embedding.
        let again = model.task_embedding(images, targets);
        assert_eq!(again.into_data(), c.into_data());
    }

    #[test]
    fn a_cost_volumes_query_follows_the_embedding_and_its_gates_start_shut() {
        let dev = Device::flex();
        dev.seed(3);
        let base = TackConfig::new()
            .with_trunk(Trunk::Objectron)
            .with_width(64)
            .with_height(48)
            .with_base_channels(8)
            .with_mlp_hidden(8);
        let with_cv = base
            .clone()
            .with_cost_volume(6)
            .with_cost_volume_mirror(true);
        assert_eq!(with_cv.embedding_len(), 4 + 18);
        assert!(with_cv.validate().is_ok());
        assert!(
            base.clone()
                .with_cost_volume_mirror(true)
                .validate()
                .is_err()
        );
        assert!(tiny_config().with_cost_volume(6).validate().is_err());
        let plain = base.init(&dev).unwrap();
        let joined = plain.clone().with_cost_volume(&with_cv, &dev);
        let images = Tensor::<4>::random([2, 3, 48, 64], Distribution::Uniform(0.0, 1.0), &dev);
        let targets = Tensor::<4>::random([2, 1, 48, 64], Distribution::Uniform(0.0, 1.0), &dev);
        let c = joined.task_embedding(images.clone(), targets.clone());
        assert_eq!(c.dims(), [1, 22]);
        let k = plain.task_embedding(images.clone(), targets);
        let diff = |a: Tensor<2>, b: Tensor<2>| -> f32 { (a - b).abs().max().into_scalar() };
        assert!(diff(c.clone().narrow(1, 0, 4), k.clone()) < 1e-6);
        let (new, old) = (joined.decode(c, images.clone()), plain.decode(k, images));
        assert_eq!(new.heatmap.into_data(), old.heatmap.into_data());
    }

    #[test]
    fn an_episode_is_the_embedding_of_the_first_views_decoded_in_all() {
        // Two tasks of three views, the first two conditioning: the episode must agree with
        // task_embeddings over rows 0, 1, 3, 4 and decode over all six rows.
        let dev = Device::flex();
        dev.seed(5);
        for trunk in [Trunk::Separate, Trunk::Shared, Trunk::Descriptor] {
            let model = tiny(Conditioning::Film)
                .with_mlp_hidden(32)
                .with_trunk(trunk)
                .init(&dev)
                .unwrap();
            let images = Tensor::<4>::random([6, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
            let targets =
                Tensor::<4>::random([6, 1, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
            let (embedding, out) = model.episode(images.clone(), None, targets.clone(), 2, 2);
            let rows = |x: Tensor<4>| {
                Tensor::cat([0, 1, 3, 4].map(|r| x.clone().narrow(0, r, 1)).to_vec(), 0)
            };
            let expected = model.task_embeddings(rows(images.clone()), rows(targets), 2);
            let diff = |a: Tensor<2>, b: Tensor<2>| -> f32 { (a - b).abs().max().into_scalar() };
            assert!(diff(embedding.clone(), expected) < 1e-5, "{trunk:?}");
            let per_view = embedding
                .reshape([2, 1, 4])
                .expand([2, 3, 4])
                .reshape([6, 4]);
            let decoded = model.decode(per_view, images).heatmap;
            let gap: f32 = (out.heatmap - decoded).abs().max().into_scalar();
            assert!(gap < 1e-5, "{trunk:?}: {gap}");
        }
    }

    #[test]
    fn task_embedding_is_the_mean_of_the_encodings() {
        let dev = Device::flex();
        let model = tiny(Conditioning::Film).init(&dev).unwrap();
        let images = Tensor::<4>::random([3, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
        let targets = Tensor::<4>::random([3, 1, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
        let each: Vec<f32> = model
            .encode(images.clone(), targets.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let mean: Vec<f32> = model
            .task_embedding(images, targets)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for k in 0..4 {
            let expected = (each[k] + each[4 + k] + each[8 + k]) / 3.0;
            assert!((mean[k] - expected).abs() < 1e-5);
        }
    }

    #[test]
    fn the_embedding_changes_the_detection() {
        // FiLM must make the decoder depend on c: two embeddings, two different heatmaps.
        let dev = Device::flex();
        let model = tiny(Conditioning::Film).init(&dev).unwrap();
        let images = Tensor::<4>::random([1, 3, 15, 20], Distribution::Uniform(0.0, 1.0), &dev);
        let a = model
            .decode(Tensor::zeros([1, 4], &dev), images.clone())
            .heatmap;
        let b = model.decode(Tensor::ones([1, 4], &dev), images).heatmap;
        let diff: f32 = (a - b).abs().sum().into_scalar();
        assert!(diff > 1e-4, "{diff}");
    }

    #[test]
    fn configs_are_validated_and_round_trip_as_json() {
        assert!(matches!(
            TackConfig::new().with_stages(0).init(&Device::flex()),
            Err(ModelError::BadConfig {
                field: "stages",
                ..
            })
        ));
        assert!(TackConfig::new().with_max_channels(8).validate().is_err());
        let config = TackConfig::compact().with_conditioning(Conditioning::Gate);
        let json = serde_json::to_string(&config).unwrap();
        assert_eq!(serde_json::from_str::<TackConfig>(&json).unwrap(), config);
        assert_eq!(TackConfig::paper().base_channels, 32);
    }

    #[test]
    fn parameter_count_matches_a_hand_count() {
        // Channels [4, 8, 8], K = 4, MLP hidden 8; a 3×3 conv c→d has 9cd + d parameters.
        // Encoder: stem 4→4 (148), stage 0 res(4) 296 + down 4→8 296, stage 1 res(8) 1168 +
        // down 8→8 584, MLP 8→8 (72) and 8→4 (36): 2600.
        // Decoder: stem 3→4 (112) + FiLM 2·(4·4+4) (40) + res 296; down 4→8 296 + FiLM 80 + res
        // 1168; down 8→8 584 + 80 + 1168; up (8+4)→4 436 + 40 + 296; up (8+8)→8 1160 + 80 +
        // 1168; head 1×1 4→2 (10): 7014.
        let model = tiny(Conditioning::Film).init(&Device::flex()).unwrap();
        assert_eq!(model.encoder.num_params(), 2600);
        assert_eq!(model.decoder.num_params(), 7014);
        // Gate has one linear layer per block instead of two: 20 + 40 + 40 + 20 + 40 fewer.
        let gate = tiny(Conditioning::Gate).init(&Device::flex()).unwrap();
        assert_eq!(gate.decoder.num_params(), 7014 - 160);
        // A stride-2 stem changes no parameter.
        let strided = tiny(Conditioning::Film).with_stem_stride(2);
        assert_eq!(
            strided.init(&Device::flex()).unwrap().num_params(),
            2600 + 7014
        );
        // Shared: the decoder's U-Net without FiLM (stem 3→4 112 + res 296; down 296 + 1168,
        // 584 + 1168; up 436 + 296, 1160 + 1168: 6684), MLP 8→8 (72) and 8→4 (36), two
        // head blocks 4→4 (148 + FiLM 40 + res 296 each: 968), 1×1 head 4→2 (10): 7770.
        let shared = tiny(Conditioning::Film).with_trunk(Trunk::Shared);
        let shared = shared.init(&Device::flex()).unwrap();
        assert!(shared.encoder.is_none() && shared.decoder.is_none());
        assert_eq!(shared.num_params(), 7770);
    }
}
