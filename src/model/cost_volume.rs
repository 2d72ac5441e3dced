//! The appearance path beside TACK's embedding (issue 40): a cost volume between what the
//! annotated point looks like and every position of a view, after the first stage of TAPIR
//! (Doersch, Yang, Vecerik et al., ICCV 2023), TACK's successor from the same group.
//!
//! TACK's embedding tells the decoder *which* point (on or off the surface, hidden or not) in
//! K = 4 numbers, which cannot say what the point looks like. The cost volume can: at each of
//! the trunk's strides 4, 8 and 16 a learned 1×1 projection (the same for the annotation and
//! the views) gives every pixel a unit descriptor; the annotation's *query* is the descriptors'
//! mean under its target heatmap, and in a view each position's cosine similarity to it, raw
//! and sharpened by a learned temperature, enters that level of the decoder through a 1×1 gate.
//! The gates start at zero, so weights trained without the path detect exactly as before when it
//! joins them, and a controlled pair of runs differs in the path alone.
//!
//! With `mirror`, the view's horizontally flipped image is correlated too and the maps flipped
//! back, as two more channels: a shoe's other side looks like the mirror image of the annotated
//! one, and the network learns when that is the match.
//!
//! The query travels with TACK's embedding, after its K numbers ([`CostVolume::query_len`]):
//! several annotations are averaged as the embedding is (Eq. 1), and the front ends carry one
//! vector as before. An embedding may also carry several queries one after another (the
//! detector's best-of-annotations search): then each position of a view takes its best match
//! among them.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Initializer;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};

use super::feature_match::unit;
use super::objectron::{FEATURE_CHANNELS, TrunkFeatures};
use crate::heatmap::weighted_mean;

/// The sharpened map's temperature at the start, `exp(τ (cos − max cos))`: a position 0.1 less
/// similar than the best is e⁻¹ as strong.
const INITIAL_TEMPERATURE: f32 = 10.0;

/// Configuration of a [`CostVolume`].
#[derive(Config, Debug)]
pub struct CostVolumeConfig {
    /// Channels of each level's descriptor.
    pub descriptor: usize,
    /// Channels of the decoder levels it joins.
    pub channels: usize,
    /// Whether the flipped view is correlated too.
    #[config(default = false)]
    pub mirror: bool,
}

/// The cost volume of the trunk's strides 4, 8 and 16.
#[derive(Module, Debug)]
pub struct CostVolume {
    /// 1×1 projections of the stride-4, -8 and -16 features to the descriptor's channels.
    project: Vec<Conv2d>,
    /// Each level's log temperature, `[3]`.
    log_temperature: Param<Tensor<1>>,
    /// Each level's 1×1 gate from its correlation maps into the decoder, zero at first.
    gate: Vec<Conv2d>,
    descriptor: usize,
    mirror: bool,
}

impl CostVolumeConfig {
    /// A cost volume whose gates are shut.
    pub fn init(&self, device: &Device) -> CostVolume {
        let maps = if self.mirror { 4 } else { 2 };
        CostVolume {
            project: FEATURE_CHANNELS
                .iter()
                .map(|&f| Conv2dConfig::new([f, self.descriptor], [1, 1]).init(device))
                .collect(),
            log_temperature: Param::from_tensor(Tensor::from_floats(
                [INITIAL_TEMPERATURE.ln(); 3],
                device,
            )),
            gate: (0..3)
                .map(|_| {
                    Conv2dConfig::new([maps, self.channels], [1, 1])
                        .with_initializer(Initializer::Zeros)
                        .init(device)
                })
                .collect(),
            descriptor: self.descriptor,
            mirror: self.mirror,
        }
    }
}

impl CostVolume {
    /// Length of the query: a descriptor per level.
    pub fn query_len(&self) -> usize {
        3 * self.descriptor
    }

    /// Whether it correlates the flipped view too (its caller passes that view's features).
    pub fn mirror(&self) -> bool {
        self.mirror
    }

    /// Every pixel's unit descriptor at each level.
    ///
    /// # Shapes
    /// - output: `[n, D, h_s, w_s]` for s = 4, 8, 16
    fn descriptors(&self, features: &TrunkFeatures) -> [Tensor<4>; 3] {
        let maps = [&features.stride4, &features.stride8, &features.stride16];
        std::array::from_fn(|l| unit(self.project[l].forward(maps[l].clone())))
    }

    /// The annotations' queries: at each level the unit descriptors' mean under the target
    /// heatmap, made unit again.
    ///
    /// # Shapes
    /// - `features`: a batch of `n`; `targets`: `[n, 1, H, W]`
    /// - output: `[n, 3·D]`
    pub fn query(&self, features: &TrunkFeatures, targets: Tensor<4>) -> Tensor<2> {
        let levels = self
            .descriptors(features)
            .into_iter()
            .map(|d| unit(weighted_mean(d, targets.clone())))
            .collect();
        Tensor::cat(levels, 1)
    }

    /// What the cost volume adds to the decoder's stride-4, -8 and -16 inputs, and each level's
    /// raw cosine map of the view as it is (what [`appearance`] reads).
    ///
    /// # Shapes
    /// - `query`: `[n, m·3·D]`, m ≥ 1 queries one after another, each position's best match
    ///   among them taken (a mean of queries is fine: each level is made unit again)
    /// - `features`, `mirrored`: a batch of `n` (`mirrored`: the flipped images')
    /// - output: `[n, C, h_s, w_s]` and `[n, 1, h_s, w_s]` for s = 4, 8, 16
    pub fn forward(
        &self,
        query: Tensor<2>,
        features: &TrunkFeatures,
        mirrored: Option<&TrunkFeatures>,
    ) -> ([Tensor<4>; 3], [Tensor<4>; 3]) {
        let [n, len] = query.dims();
        let d = self.descriptor;
        let queries = (len / self.query_len()).max(1);
        let seen = self.descriptors(features);
        let flipped = mirrored
            .filter(|_| self.mirror)
            .map(|m| self.descriptors(m));
        let temperature = self.log_temperature.val().exp();
        let mut cosines: [Option<Tensor<4>>; 3] = [None, None, None];
        let added = std::array::from_fn(|l| {
            let q: Vec<Tensor<4>> = (0..queries)
                .map(|j| {
                    let at = j * self.query_len() + l * d;
                    unit(query.clone().narrow(1, at, d)).reshape([n, d, 1, 1])
                })
                .collect();
            let t = temperature.clone().narrow(0, l, 1).reshape([1, 1, 1, 1]);
            let mut maps = correlation(&q, seen[l].clone(), t.clone());
            cosines[l] = Some(maps[0].clone());
            if let Some(f) = &flipped {
                maps.extend(
                    correlation(&q, f[l].clone(), t)
                        .into_iter()
                        .map(|m| m.flip([3])),
                );
            }
            self.gate[l].forward(Tensor::cat(maps, 1))
        });
        (added, cosines.map(|c| c.expect("every level correlated")))
    }
}

/// One embedding of several annotations' encodings that keeps each one's query: the mean of
/// their first `k` numbers (TACK's embedding, Eq. 1), then every row's query one after another,
/// which [`CostVolume::forward`] takes each position's best match among.
///
/// # Shapes
/// - `encodings`: `[L, k + 3·D]`; output: `[1, k + L·3·D]`
pub fn keeping_queries(encodings: Tensor<2>, k: usize) -> Tensor<2> {
    let [rows, len] = encodings.dims();
    Tensor::cat(
        vec![
            encodings.clone().narrow(1, 0, k).mean_dim(0),
            encodings
                .narrow(1, k, len - k)
                .reshape([1, rows * (len - k)]),
        ],
        1,
    )
}

/// How much a view looks like the annotation at each pixel: the mean over the levels of their
/// cosine maps, bilinearly upsampled to the input's `size`, in `[−1, 1]`. The detector's
/// appearance refinement ([`crate::detect::Detector::with_appearance`]) adds it to the
/// decoder's logits, so that inside the decoder's estimate the pixel that looks most like the
/// annotation wins (TAPIR's second stage reads the same local correlations, with a learned
/// network).
///
/// # Shapes
/// - `cosines`: `[n, 1, h_s, w_s]` for s = 4, 8, 16; output: `[n, 1, H, W]`
pub fn appearance(cosines: [Tensor<4>; 3], size: [usize; 2]) -> Tensor<4> {
    let levels = cosines.len() as f32;
    cosines
        .into_iter()
        .map(|c| {
            interpolate(
                c,
                InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size(size),
            )
        })
        .reduce(|a, b| a + b)
        .expect("three levels")
        .div_scalar(levels)
}

/// The raw cosine map of unit `queries` against unit `descriptors`, each position's best over
/// the queries, and its sharpened form `exp(t (cos − max cos))`, 1 at the best match of each
/// image.
///
/// # Shapes
/// - `queries`: one or more `[n, D, 1, 1]`; `descriptors`: `[n, D, h, w]`; `t`: `[1, 1, 1, 1]`
/// - output: two `[n, 1, h, w]` maps
fn correlation(queries: &[Tensor<4>], descriptors: Tensor<4>, t: Tensor<4>) -> Vec<Tensor<4>> {
    let cos = queries
        .iter()
        .map(|q| (descriptors.clone() * q.clone()).sum_dim(1))
        .reduce(|a, b| a.max_pair(b))
        .expect("at least one query");
    let best = cos.clone().max_dims(&[2, 3]);
    let sharp = ((cos.clone() - best) * t).exp();
    vec![cos, sharp]
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    fn features(n: usize, device: &Device) -> TrunkFeatures {
        let map = |c, h, w| Tensor::random([n, c, h, w], Distribution::Normal(0.0, 1.0), device);
        TrunkFeatures {
            stride4: map(FEATURE_CHANNELS[0], 8, 12),
            stride8: map(FEATURE_CHANNELS[1], 4, 6),
            stride16: map(FEATURE_CHANNELS[2], 2, 3),
            stride32: None,
        }
    }

    #[test]
    fn a_shut_gate_adds_nothing_and_the_query_is_unit_per_level() {
        let device = Device::flex();
        let cv = CostVolumeConfig::new(8, 16).with_mirror(true).init(&device);
        let f = features(2, &device);
        let targets = Tensor::random([2, 1, 32, 48], Distribution::Uniform(0.0, 1.0), &device);
        let q = cv.query(&f, targets);
        assert_eq!(q.dims(), [2, 24]);
        let norms = q
            .clone()
            .reshape([2, 3, 8])
            .powi_scalar(2)
            .sum_dim(2)
            .sqrt();
        norms.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![1.0f32; 6], [2, 3, 1]),
            Default::default(),
        );
        let m = features(2, &device);
        let (added, cosines) = cv.forward(q, &f, Some(&m));
        for ((added, cos), size) in added
            .into_iter()
            .zip(cosines)
            .zip([[8, 12], [4, 6], [2, 3]])
        {
            assert_eq!(added.dims(), [2, 16, size[0], size[1]]);
            assert_eq!(added.abs().max().into_scalar::<f32>(), 0.0);
            assert_eq!(cos.dims(), [2, 1, size[0], size[1]]);
            assert!(cos.abs().max().into_scalar::<f32>() <= 1.0 + 1e-5);
        }
    }

    #[test]
    fn appearance_is_the_levels_mean_at_the_inputs_size() {
        // Constant levels 0.3, 0.6 and 0.9 upsample to themselves: the mean is 0.6 everywhere.
        // A level that is 1 in its left half and −1 in its right adds ±1/3 on those halves.
        let device = Device::flex();
        let constant = |v: f32, h, w| Tensor::<4>::full([1, 1, h, w], v, &device);
        let flat = appearance(
            [
                constant(0.3, 8, 12),
                constant(0.6, 4, 6),
                constant(0.9, 2, 3),
            ],
            [32, 48],
        );
        assert_eq!(flat.dims(), [1, 1, 32, 48]);
        flat.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![0.6f32; 32 * 48], [1, 1, 32, 48]),
            Default::default(),
        );
        let halves = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 1.0, -1.0, -1.0], [1, 1, 1, 4]),
            &device,
        );
        let split = appearance([halves, constant(0.0, 1, 4), constant(0.0, 1, 4)], [2, 16]);
        let v: Vec<f32> = split.into_data().try_to_vec().unwrap();
        assert!((v[0] - 1.0 / 3.0).abs() < 1e-6 && (v[15] + 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn the_maps_peak_where_the_view_looks_like_the_query() {
        // Descriptors by hand: the query is channel 0; the view's pixel (1, 2) is channel 0 and
        // every other pixel channel 1, so the cosine is 1 there and 0 elsewhere, and the
        // sharpened map is 1 there and e^(−t) elsewhere.
        let device = Device::flex();
        let (h, w) = (3, 4);
        let mut view = vec![0.0f32; 2 * h * w];
        for i in 0..h * w {
            view[if i == w + 2 { i } else { h * w + i }] = 1.0;
        }
        let view = Tensor::<4>::from_data(TensorData::new(view, [1, 2, h, w]), &device);
        let query =
            Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2, 1, 1]), &device);
        let t = Tensor::<4>::from_data(TensorData::new(vec![2.0f32], [1, 1, 1, 1]), &device);
        let maps = correlation(std::slice::from_ref(&query), view.clone(), t.clone());
        let cos: Vec<f32> = maps[0].clone().into_data().try_to_vec().unwrap();
        let sharp: Vec<f32> = maps[1].clone().into_data().try_to_vec().unwrap();
        for i in 0..h * w {
            let (c, s) = if i == w + 2 {
                (1.0, 1.0)
            } else {
                (0.0, (-2.0f32).exp())
            };
            assert!(
                (cos[i] - c).abs() < 1e-6 && (sharp[i] - s).abs() < 1e-6,
                "{i}"
            );
        }
        // A second query, channel 1, matches every other pixel: with both, each position takes
        // its best, so the cosine is 1 everywhere and so is the sharpened map.
        let other =
            Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 1.0], [1, 2, 1, 1]), &device);
        let both = correlation(&[query, other], view, t);
        for map in both {
            let v: Vec<f32> = map.into_data().try_to_vec().unwrap();
            assert!(v.iter().all(|x| (x - 1.0).abs() < 1e-6), "{v:?}");
        }
    }

    #[test]
    fn several_queries_take_each_positions_best_and_one_is_the_plain_query() {
        let device = Device::flex();
        let cv = CostVolumeConfig::new(8, 16).with_mirror(true).init(&device);
        let f = features(1, &device);
        let m = features(1, &device);
        let targets = Tensor::random([2, 1, 32, 48], Distribution::Uniform(0.0, 1.0), &device);
        let q = cv.query(&features(2, &device), targets);
        let (a, b) = (q.clone().narrow(0, 0, 1), q.narrow(0, 1, 1));
        let (_, alone) = cv.forward(a.clone(), &f, Some(&m));
        let (_, other) = cv.forward(b.clone(), &f, Some(&m));
        let (_, both) = cv.forward(Tensor::cat(vec![a, b], 1), &f, Some(&m));
        for ((x, y), z) in alone.into_iter().zip(other).zip(both) {
            z.into_data()
                .assert_approx_eq::<f32>(&x.max_pair(y).into_data(), Default::default());
        }
    }
}
