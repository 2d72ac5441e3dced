//! Widening trained weights to more channels without changing what they compute (Net2Net's
//! idea, Chen et al. 2016, by zero-padding instead of unit copies).
//!
//! The study (`docs/training.md`) found the shared trunk at base 16 learning about twice as much
//! per step as at base 8, but at half the steps per minute; weights trained for hours at base 8
//! would be lost by starting base 16 from scratch. Widening keeps them: every layer of the wide
//! network holds the narrow layer's weights at the narrow channels' places, the new channels
//! start from the wide network's own random initialisation, and the weights from a new channel
//! into an old one are zero. The old channels therefore compute exactly what they computed
//! before, whatever the new ones do, and the layers that read the features (the head's 1×1
//! output and the encoder's MLP) ignore the new channels until training gives them weight.

use burn::module::Param;
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor, TensorData};

use super::blocks::{Norm, ResidualBlock, channel_schedule};
use super::condition::Condition;
use super::decoder::DecoderBlock;
use super::shared::Shared;
use super::{Tack, TackConfig, Trunk};

/// Why weights cannot be widened to a config.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot widen the weights: {0}")]
pub struct WidenError(String);

impl WidenError {
    pub(super) fn new(reason: String) -> Self {
        Self(reason)
    }
}

/// Where one dimension's channels sit in the narrow and in the wide layer: consecutive segments
/// (the parts of a concatenation), each with its narrow and wide length. The narrow segment's
/// channels are the first ones of the wide segment.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout(Vec<(usize, usize)>);

impl Layout {
    /// One segment of `narrow` channels that become `wide`.
    pub fn of(narrow: usize, wide: usize) -> Self {
        Layout(vec![(narrow, wide)])
    }

    /// A dimension that does not change (image channels, K, the MLP's hidden units).
    pub fn same(n: usize) -> Self {
        Self::of(n, n)
    }

    /// `self` followed by `next`, as `Tensor::cat` lays out its inputs.
    pub fn then(mut self, next: Layout) -> Self {
        self.0.extend(next.0);
        self
    }

    pub(super) fn narrow_len(&self) -> usize {
        self.0.iter().map(|s| s.0).sum()
    }

    pub(super) fn wide_len(&self) -> usize {
        self.0.iter().map(|s| s.1).sum()
    }

    /// The wide index of each narrow index.
    pub fn wide_indices(&self) -> Vec<usize> {
        let mut indices = Vec::with_capacity(self.narrow_len());
        let mut wide_start = 0;
        for &(narrow, wide) in &self.0 {
            indices.extend(wide_start..wide_start + narrow);
            wide_start += wide;
        }
        indices
    }

    /// Whether each wide index holds a narrow channel.
    fn wide_is_narrow(&self) -> Vec<bool> {
        let mut mask = vec![false; self.wide_len()];
        for i in self.wide_indices() {
            mask[i] = true;
        }
        mask
    }
}

/// Row-major strides of `shape`.
fn strides(shape: &[usize]) -> Vec<usize> {
    let mut strides = vec![1; shape.len()];
    for d in (0..shape.len().saturating_sub(1)).rev() {
        strides[d] = strides[d + 1] * shape[d + 1];
    }
    strides
}

/// The wide tensor `wide` (of `wide_shape`, its own initialisation) with the narrow tensor placed
/// in it: each narrow element goes to the wide position that `layouts` (one per dimension) give
/// it, and, where `in_out` names an input and an output dimension, every weight from a new input
/// channel to a narrow output channel is zero, so narrow outputs see only narrow inputs.
pub fn embed(
    narrow: &[f32],
    narrow_shape: &[usize],
    mut wide: Vec<f32>,
    wide_shape: &[usize],
    layouts: &[Layout],
    in_out: Option<(usize, usize)>,
) -> Result<Vec<f32>, WidenError> {
    let fits = narrow_shape.len() == wide_shape.len()
        && layouts.len() == wide_shape.len()
        && layouts
            .iter()
            .zip(narrow_shape.iter().zip(wide_shape))
            .all(|(l, (&n, &w))| l.narrow_len() == n && l.wide_len() == w)
        && narrow.len() == narrow_shape.iter().product::<usize>()
        && wide.len() == wide_shape.iter().product::<usize>();
    if !fits {
        return Err(WidenError(format!(
            "a parameter of shape {narrow_shape:?} does not fit {wide_shape:?} as laid out ({layouts:?})"
        )));
    }
    let wide_strides = strides(wide_shape);
    if let Some((input, output)) = in_out {
        let input_is_narrow = layouts[input].wide_is_narrow();
        let output_is_narrow = layouts[output].wide_is_narrow();
        for (flat, value) in wide.iter_mut().enumerate() {
            let at = |d: usize| flat / wide_strides[d] % wide_shape[d];
            if output_is_narrow[at(output)] && !input_is_narrow[at(input)] {
                *value = 0.0;
            }
        }
    }
    let maps: Vec<Vec<usize>> = layouts.iter().map(Layout::wide_indices).collect();
    let narrow_strides = strides(narrow_shape);
    for (flat, &value) in narrow.iter().enumerate() {
        let target: usize = (0..narrow_shape.len())
            .map(|d| maps[d][flat / narrow_strides[d] % narrow_shape[d]] * wide_strides[d])
            .sum();
        wide[target] = value;
    }
    Ok(wide)
}

/// `wide` with `narrow` embedded ([`embed`]), as a tensor on `wide`'s device.
fn embed_tensor<const D: usize>(
    narrow: &Tensor<D>,
    wide: Tensor<D>,
    layouts: &[Layout],
    in_out: Option<(usize, usize)>,
) -> Result<Tensor<D>, WidenError> {
    let values = |t: Tensor<D>| {
        t.into_data()
            .try_to_vec::<f32>()
            .map_err(|e| WidenError(format!("{e:?}")))
    };
    let device = wide.device();
    let wide_shape = wide.dims();
    let narrow_shape = narrow.dims();
    let embedded = embed(
        &values(narrow.clone())?,
        &narrow_shape,
        values(wide)?,
        &wide_shape,
        layouts,
        in_out,
    )?;
    Ok(Tensor::from_data(
        TensorData::new(embedded, wide_shape),
        &device,
    ))
}

/// A new trainable parameter: `wide`'s values with `narrow`'s embedded.
fn embed_param<const D: usize>(
    narrow: &Param<Tensor<D>>,
    wide: Param<Tensor<D>>,
    layouts: &[Layout],
    in_out: Option<(usize, usize)>,
) -> Result<Param<Tensor<D>>, WidenError> {
    let embedded = embed_tensor(&narrow.val(), wide.val(), layouts, in_out)?;
    Ok(Param::from_tensor(embedded))
}

fn embed_bias(
    narrow: &Option<Param<Tensor<1>>>,
    wide: Option<Param<Tensor<1>>>,
    outputs: &Layout,
) -> Result<Option<Param<Tensor<1>>>, WidenError> {
    match (narrow, wide) {
        (Some(n), Some(w)) => Ok(Some(embed_param(
            n,
            w,
            std::slice::from_ref(outputs),
            None,
        )?)),
        (None, None) => Ok(None),
        _ => Err(WidenError("one layer has a bias, the other none".into())),
    }
}

/// A convolution (weight `[out, in, kh, kw]`) widened.
fn conv(
    narrow: &Conv2d,
    mut wide: Conv2d,
    inputs: &Layout,
    outputs: &Layout,
) -> Result<Conv2d, WidenError> {
    let [_, _, kh, kw] = wide.weight.val().dims();
    let layouts = [
        outputs.clone(),
        inputs.clone(),
        Layout::same(kh),
        Layout::same(kw),
    ];
    wide.weight = embed_param(&narrow.weight, wide.weight, &layouts, Some((1, 0)))?;
    wide.bias = embed_bias(&narrow.bias, wide.bias, outputs)?;
    Ok(wide)
}

/// A linear layer (weight `[in, out]`) widened.
pub(super) fn linear(
    narrow: &Linear,
    mut wide: Linear,
    inputs: &Layout,
    outputs: &Layout,
) -> Result<Linear, WidenError> {
    let layouts = [inputs.clone(), outputs.clone()];
    wide.weight = embed_param(&narrow.weight, wide.weight, &layouts, Some((0, 1)))?;
    wide.bias = embed_bias(&narrow.bias, wide.bias, outputs)?;
    Ok(wide)
}

fn residual(
    narrow: &ResidualBlock,
    mut wide: ResidualBlock,
    channels: &Layout,
) -> Result<ResidualBlock, WidenError> {
    wide.conv1 = conv(&narrow.conv1, wide.conv1, channels, channels)?;
    wide.conv2 = conv(&narrow.conv2, wide.conv2, channels, channels)?;
    Ok(wide)
}

/// A conditioning layer widened: `embedding` lays out its inputs (the embedding's K numbers, the
/// same or more), `channels` its outputs.
pub(super) fn condition(
    narrow: &Condition,
    wide: Condition,
    embedding: &Layout,
    channels: &Layout,
) -> Result<Condition, WidenError> {
    match (narrow, wide) {
        (Condition::Film(n), Condition::Film(mut w)) => {
            w.gamma = linear(&n.gamma, w.gamma, embedding, channels)?;
            w.beta = linear(&n.beta, w.beta, embedding, channels)?;
            Ok(Condition::Film(w))
        }
        (Condition::Gate(n), Condition::Gate(mut w)) => {
            w.gate = linear(&n.gate, w.gate, embedding, channels)?;
            Ok(Condition::Gate(w))
        }
        _ => Err(WidenError("the conditioning layers differ".into())),
    }
}

fn block(
    narrow: &DecoderBlock,
    mut wide: DecoderBlock,
    inputs: &Layout,
    outputs: &Layout,
    k: usize,
) -> Result<DecoderBlock, WidenError> {
    wide.conv = conv(&narrow.conv, wide.conv, inputs, outputs)?;
    wide.condition = match (&narrow.condition, wide.condition) {
        (Some(n), Some(w)) => Some(condition(n, w, &Layout::same(k), outputs)?),
        (None, None) => None,
        _ => return Err(WidenError("one block is conditioned, the other not".into())),
    };
    wide.residual = residual(&narrow.residual, wide.residual, outputs)?;
    Ok(wide)
}

/// The shared network widened from channel schedule `narrow_channels` to `wide_channels`.
fn shared(
    narrow: &Shared,
    mut wide: Shared,
    narrow_channels: &[usize],
    wide_channels: &[usize],
    k: usize,
    mlp_hidden: usize,
) -> Result<Shared, WidenError> {
    let level = |l: usize| Layout::of(narrow_channels[l], wide_channels[l]);
    wide.stem = block(&narrow.stem, wide.stem, &Layout::same(3), &level(0), k)?;
    wide.down = narrow
        .down
        .iter()
        .zip(std::mem::take(&mut wide.down))
        .enumerate()
        .map(|(l, (n, w))| block(n, w, &level(l), &level(l + 1), k))
        .collect::<Result<_, _>>()?;
    // `up[l]` reads the upsampled level l+1 beside level l's skip.
    wide.up = narrow
        .up
        .iter()
        .zip(std::mem::take(&mut wide.up))
        .enumerate()
        .map(|(l, (n, w))| block(n, w, &level(l + 1).then(level(l)), &level(l), k))
        .collect::<Result<_, _>>()?;
    // The encoder's MLP reads the features under the point beside their mean over the image.
    wide.mlp_hidden = linear(
        &narrow.mlp_hidden,
        wide.mlp_hidden,
        &level(0).then(level(0)),
        &Layout::same(mlp_hidden),
    )?;
    wide.mlp_out = linear(
        &narrow.mlp_out,
        wide.mlp_out,
        &Layout::same(mlp_hidden),
        &Layout::same(k),
    )?;
    let concat = wide.concat;
    wide.head = narrow
        .head
        .iter()
        .zip(std::mem::take(&mut wide.head))
        .enumerate()
        .map(|(i, (n, w))| {
            // Concat conditioning appends the K embedding channels to the first block's input.
            let inputs = if i == 0 && concat {
                level(0).then(Layout::same(k))
            } else {
                level(0)
            };
            block(n, w, &inputs, &level(0), k)
        })
        .collect::<Result<_, _>>()?;
    wide.out = conv(&narrow.out, wide.out, &level(0), &Layout::same(2))?;
    Ok(wide)
}

/// `narrow` (built by `narrow_config`) as a network of `wide_config` that computes the same
/// detections and embeddings. Only the shared trunk without normalisation widens (a group norm's
/// groups would mix new channels into old ones), and only to a config that differs in its
/// channels (`base_channels`, `max_channels`), each level at least as wide as before; input size
/// and stem stride may differ too, since no layer's shape depends on them. The new channels take
/// their values from `wide_config`'s seeded initialisation on `device`.
pub fn widen(
    narrow: &Tack,
    narrow_config: &TackConfig,
    wide_config: &TackConfig,
    device: &Device,
) -> Result<Tack, WidenError> {
    let refuse = |reason: &str| Err(WidenError(reason.to_string()));
    if narrow_config.trunk != Trunk::Shared || wide_config.trunk != Trunk::Shared {
        return refuse("only the shared trunk widens");
    }
    if narrow_config.norm != Norm::None || wide_config.norm != Norm::None {
        return refuse("a network with group norm does not widen");
    }
    let comparable = |c: &TackConfig| {
        c.clone()
            .with_width(0)
            .with_height(0)
            .with_stem_stride(1)
            .with_base_channels(0)
            .with_max_channels(0)
    };
    if comparable(narrow_config) != comparable(wide_config) {
        return refuse(&format!(
            "the configs differ in more than their channels ({narrow_config:?} and {wide_config:?})"
        ));
    }
    let levels = narrow_config.stages + 1;
    let narrow_channels = channel_schedule(
        narrow_config.base_channels,
        levels,
        narrow_config.max_channels,
    );
    let wide_channels =
        channel_schedule(wide_config.base_channels, levels, wide_config.max_channels);
    if narrow_channels
        .iter()
        .zip(&wide_channels)
        .any(|(n, w)| w < n)
    {
        return refuse(&format!(
            "a level would get narrower ({narrow_channels:?} → {wide_channels:?})"
        ));
    }
    let (Some(narrow_net), Ok(wide)) = (&narrow.shared, wide_config.init(device)) else {
        return refuse("the narrow weights have no shared network, or the wide config is invalid");
    };
    let Some(wide_net) = wide.shared else {
        return refuse("the wide config built no shared network");
    };
    Ok(Tack {
        shared: Some(shared(
            narrow_net,
            wide_net,
            &narrow_channels,
            &wide_channels,
            wide_config.embedding_size,
            wide_config.mlp_hidden,
        )?),
        ..wide
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::condition::Conditioning;
    use burn::tensor::Distribution;

    #[test]
    fn layouts_place_each_segment_at_the_start_of_its_wide_segment() {
        let l = Layout::of(2, 4).then(Layout::of(3, 6));
        assert_eq!(l.wide_indices(), vec![0, 1, 4, 5, 6]);
        assert_eq!(
            l.wide_is_narrow(),
            vec![
                true, true, false, false, true, true, true, false, false, false
            ]
        );
    }

    #[test]
    fn embedding_a_matrix_copies_it_and_cuts_new_inputs_from_old_outputs() {
        // A [in 2 → 3, out 1 → 2] weight, by hand: the narrow [[a], [b]] goes to rows 0 and 1 of
        // column 0; row 2 (a new input) of column 0 (an old output) is zeroed; column 1 (a new
        // output) keeps its initialisation.
        let wide = vec![9.0; 6];
        let out = embed(
            &[1.0, 2.0],
            &[2, 1],
            wide,
            &[3, 2],
            &[Layout::of(2, 3), Layout::of(1, 2)],
            Some((0, 1)),
        )
        .unwrap();
        assert_eq!(out, vec![1.0, 9.0, 2.0, 9.0, 0.0, 9.0]);
    }

    #[test]
    fn embedding_refuses_a_shape_that_does_not_fit() {
        let err = embed(
            &[1.0; 4],
            &[2, 2],
            vec![0.0; 6],
            &[3, 2],
            &[Layout::same(3), Layout::same(2)],
            None,
        )
        .unwrap_err();
        assert!(err.to_string().contains("does not fit"), "{err}");
    }

    fn config(base: usize, conditioning: Conditioning) -> TackConfig {
        TackConfig::new()
            .with_width(16)
            .with_height(12)
            .with_base_channels(base)
            .with_stages(2)
            .with_max_channels(64)
            .with_mlp_hidden(8)
            .with_conditioning(conditioning)
            .with_trunk(Trunk::Shared)
    }

    /// Parameters with noise added, so that no weight is left at an initial value that hides a
    /// misplaced copy (FiLM's linear layers start near zero, biases at small values).
    fn perturbed(model: Tack) -> Tack {
        struct Noise;
        impl burn::module::ModuleMapper for Noise {
            fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                p.map(|t| {
                    let noise =
                        Tensor::random(t.dims(), Distribution::Normal(0.0, 0.1), &t.device());
                    t + noise
                })
            }
        }
        burn::module::Module::map(model, &mut Noise)
    }

    #[test]
    fn a_widened_network_detects_and_embeds_exactly_as_before() {
        let dev = Device::flex();
        for conditioning in [Conditioning::Film, Conditioning::Gate, Conditioning::Concat] {
            dev.seed(3);
            let narrow_config = config(4, conditioning);
            let wide_config = config(8, conditioning);
            let narrow = perturbed(narrow_config.init(&dev).unwrap());
            let wide = widen(&narrow, &narrow_config, &wide_config, &dev).unwrap();
            let images = Tensor::<4>::random([2, 3, 12, 16], Distribution::Normal(0.0, 1.0), &dev);
            let targets =
                Tensor::<4>::random([2, 1, 12, 16], Distribution::Uniform(0.0, 1.0), &dev);
            let (n, w) = (narrow.shared.unwrap(), wide.shared.unwrap());
            let (fn_, fw) = (n.features(images.clone()), w.features(images));
            assert_eq!(fw.dims()[1], 8);
            let (cn, cw) = (
                n.encode_features(fn_.clone(), targets.clone()),
                w.encode_features(fw.clone(), targets),
            );
            // Relative to the larger magnitude: the features reach a few hundred, where f32
            // sums in another order differ by 1e-4 (and the device's seed is shared by the tests
            // running beside this one, so the magnitudes vary from run to run).
            let max_diff = |a: Tensor<4>, b: Tensor<4>| -> f32 {
                let scale: f32 = a.clone().abs().max().into_scalar();
                let diff: f32 = (a - b).abs().max().into_scalar();
                diff / scale.max(1.0)
            };
            let embedding_diff: f32 = (cn.clone() - cw.clone()).abs().max().into_scalar();
            assert!(
                embedding_diff < 1e-4,
                "{conditioning:?}: embedding {embedding_diff}"
            );
            // The old feature channels are unchanged and the new ones are not all zero: they
            // will carry gradient.
            assert!(
                max_diff(fn_.clone(), fw.clone().narrow(1, 0, 4)) < 1e-4,
                "{conditioning:?}"
            );
            let new_features: f32 = fw.clone().narrow(1, 4, 4).abs().sum().into_scalar();
            assert!(new_features > 0.0, "{conditioning:?}");
            let (on, ow) = (
                n.decode_features(cn, fn_, [12, 16]),
                w.decode_features(cw, fw, [12, 16]),
            );
            assert!(max_diff(on.heatmap, ow.heatmap) < 1e-4, "{conditioning:?}");
            assert!(
                max_diff(on.segmentation, ow.segmentation) < 1e-4,
                "{conditioning:?}"
            );
        }
    }

    #[test]
    fn widening_refuses_what_it_cannot_preserve() {
        let dev = Device::flex();
        let narrow_config = config(8, Conditioning::Film);
        let narrow = narrow_config.init(&dev).unwrap();
        let narrower = config(4, Conditioning::Film);
        let other_k = config(16, Conditioning::Film).with_embedding_size(8);
        let normed = config(16, Conditioning::Film).with_norm(Norm::Group);
        let separate = config(16, Conditioning::Film).with_trunk(Trunk::Separate);
        for (wide, why) in [
            (narrower, "narrower"),
            (other_k, "more than their channels"),
            (normed, "group norm"),
            (separate, "shared trunk"),
        ] {
            let err = widen(&narrow, &narrow_config, &wide, &dev).unwrap_err();
            assert!(err.to_string().contains(why), "{err}");
        }
    }
}
