//! Heatmap math: Gaussian targets, spatial softmax, soft-argmax and the KL loss (Section III-B/C).
//!
//! Pixel convention, used everywhere in tack: pixel `(x, y)` is column `x`, row `y`, and its centre
//! lies at the integer coordinates `(x, y)` (OpenCV's convention). A soft-argmax of `(2.0, 3.0)`
//! therefore means "the centre of column 2, row 3".
//!
//! The tensor functions (`[batch, 1, H, W]`) are what training uses; [`Heatmap`] holds one map on
//! plain `f32`s for inference and triangulation. Both implement the same formulas and are tested
//! against each other.

use burn::tensor::activation::log_softmax;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};

/// σ of the target Gaussian, in pixels of a [`TARGET_FRAME`] image (paper, "Hyperparameters").
pub const TARGET_SIGMA: f32 = 5.0;

/// The image size, width × height, that [`TARGET_SIGMA`] is given in: the paper's renders. A
/// model at another input size scales σ with its width ([`crate::detect::target_sigma`]).
pub const TARGET_FRAME: (usize, usize) = (160, 120);

/// Floor under target probabilities inside `log`, so that `0 · log 0` evaluates to exactly 0.
const LOG_FLOOR: f32 = 1e-30;

/// Unnormalised Gaussian target `t_ij = exp(−((i − i_x)² + (j − j_x)²) / (2σ²))` (Section III-B; the
/// paper's formula lost its minus sign), row-major `height × width`, peak 1 at `(x, y)`.
pub fn gaussian_target(width: usize, height: usize, x: f32, y: f32, sigma: f32) -> Vec<f32> {
    let inv_two_sigma_sq = 1.0 / (2.0 * sigma * sigma);
    let mut out = Vec::with_capacity(width * height);
    for j in 0..height {
        let dy = j as f32 - y;
        for i in 0..width {
            let dx = i as f32 - x;
            out.push((-(dx * dx + dy * dy) * inv_two_sigma_sq).exp());
        }
    }
    out
}

/// Gaussian targets for a batch of points, as one tensor.
///
/// # Shapes
/// - `points`: `batch` pixel positions `(x, y)`
/// - output: `[batch, 1, height, width]`
pub fn gaussian_targets(
    points: &[(f32, f32)],
    width: usize,
    height: usize,
    sigma: f32,
    device: &Device,
) -> Tensor<4> {
    let mut values = Vec::with_capacity(points.len() * width * height);
    for &(x, y) in points {
        values.extend(gaussian_target(width, height, x, y, sigma));
    }
    Tensor::from_data(
        TensorData::new(values, [points.len(), 1, height, width]),
        device,
    )
}

/// Log of the spatial softmax over all pixels of each map.
///
/// # Shapes
/// - `logits`: `[batch, 1, H, W]`
/// - output: `[batch, H·W]`
pub fn log_spatial_softmax(logits: Tensor<4>) -> Tensor<2> {
    let [batch, _, height, width] = logits.dims();
    log_softmax(logits.reshape([batch, height * width]), 1)
}

/// Soft-argmax: the expected pixel position `(E[x], E[y])` under the spatial softmax of the logits
/// (Eq. 4's `E_P(x), E_P(y)`), in pixel coordinates of the map.
///
/// # Shapes
/// - `logits`: `[batch, 1, H, W]`
/// - output: `[batch, 2]`, columns `x`, `y`
pub fn soft_argmax(logits: Tensor<4>) -> Tensor<2> {
    let [batch, _, height, width] = logits.dims();
    let device = logits.device();
    let probs = log_spatial_softmax(logits)
        .exp()
        .reshape([batch, height, width]);
    let xs = Tensor::<1>::from_data(
        TensorData::new((0..width).map(|i| i as f32).collect::<Vec<_>>(), [width]),
        &device,
    )
    .reshape([1, 1, width]);
    let ys = Tensor::<1>::from_data(
        TensorData::new((0..height).map(|j| j as f32).collect::<Vec<_>>(), [height]),
        &device,
    )
    .reshape([1, height, 1]);
    let ex = (probs.clone() * xs)
        .sum_dim(2)
        .sum_dim(1)
        .reshape([batch, 1]);
    let ey = (probs * ys).sum_dim(2).sum_dim(1).reshape([batch, 1]);
    Tensor::cat(vec![ex, ey], 1)
}

/// The mean of each map's features weighted by its heatmap (resampled bilinearly to the
/// features' size where they differ): what the features say at the annotated point, the
/// Gaussian smoothing it over a few pixels. The heatmap's scale does not matter.
///
/// # Shapes
/// - `features`: `[batch, C, h, w]`; `heatmaps`: `[batch, 1, H, W]`, non-negative
/// - output: `[batch, C]`
pub fn weighted_mean(features: Tensor<4>, heatmaps: Tensor<4>) -> Tensor<2> {
    let [batch, channels, height, width] = features.dims();
    let [_, _, map_height, map_width] = heatmaps.dims();
    let weights = if [map_height, map_width] == [height, width] {
        heatmaps
    } else {
        interpolate(
            heatmaps,
            InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([height, width]),
        )
    };
    let mass = weights.clone().sum_dims(&[2, 3]).clamp_min(1e-6);
    ((features * weights).sum_dims(&[2, 3]) / mass).reshape([batch, channels])
}

/// `KL(t̂ ‖ softmax(p))` per map, where `t̂` is the target normalised to sum to one (Eq. 1, 2).
///
/// # Shapes
/// - `targets`, `logits`: `[batch, 1, H, W]`; targets non-negative with a positive sum
/// - output: `[batch]`
pub fn kl_divergence(targets: Tensor<4>, logits: Tensor<4>) -> Tensor<1> {
    let [batch, _, height, width] = targets.dims();
    let targets = targets.reshape([batch, height * width]);
    let probs = targets.clone() / targets.sum_dim(1);
    let log_probs = probs.clone().clamp_min(LOG_FLOOR).log();
    let log_pred = log_spatial_softmax(logits);
    (probs * (log_probs - log_pred)).sum_dim(1).reshape([batch])
}

/// The row-major indices of a `width × height` map's pixels whose centres lie within `radius`
/// of `(x, y)`, and always the pixel nearest to it, so that the set is never empty.
pub fn disc(width: usize, height: usize, x: f64, y: f64, radius: f64) -> Vec<usize> {
    let nearest = (
        x.round().clamp(0.0, width as f64 - 1.0) as usize,
        y.round().clamp(0.0, height as f64 - 1.0) as usize,
    );
    (0..width * height)
        .filter(|&k| {
            let (i, j) = (k % width, k / width);
            (i as f64 - x).powi(2) + (j as f64 - y).powi(2) <= radius * radius || (i, j) == nearest
        })
        .collect()
}

/// One heatmap of logits on the CPU, as the decoder produced it for one view.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    width: usize,
    height: usize,
    logits: Vec<f32>,
    max_logit: f32,
}

/// Why a [`Heatmap`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeatmapError {
    /// The buffer does not hold `width × height` values.
    #[error("heatmap of {width}×{height} needs {expected} values, got {got}")]
    SizeMismatch {
        /// Map width.
        width: usize,
        /// Map height.
        height: usize,
        /// `width · height`.
        expected: usize,
        /// Length of the buffer given.
        got: usize,
    },
    /// The map has no pixels.
    #[error("heatmap has no pixels ({width}×{height})")]
    Empty {
        /// Map width.
        width: usize,
        /// Map height.
        height: usize,
    },
    /// A probability is negative, NaN or infinite.
    #[error("heatmap value at pixel ({x}, {y}) is not a probability (negative or not finite)")]
    NotAProbability {
        /// Column of the bad value.
        x: usize,
        /// Row of the bad value.
        y: usize,
    },
    /// A logit is NaN or infinite.
    #[error("heatmap logit at pixel ({x}, {y}) is not finite")]
    NonFinite {
        /// Column of the bad value.
        x: usize,
        /// Row of the bad value.
        y: usize,
    },
}

impl Heatmap {
    /// Wraps row-major logits of a `width × height` map.
    pub fn new(width: usize, height: usize, logits: Vec<f32>) -> Result<Self, HeatmapError> {
        if width == 0 || height == 0 {
            return Err(HeatmapError::Empty { width, height });
        }
        if logits.len() != width * height {
            return Err(HeatmapError::SizeMismatch {
                width,
                height,
                expected: width * height,
                got: logits.len(),
            });
        }
        if let Some(k) = logits.iter().position(|v| !v.is_finite()) {
            return Err(HeatmapError::NonFinite {
                x: k % width,
                y: k / width,
            });
        }
        let max_logit = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        Ok(Self {
            width,
            height,
            logits,
            max_logit,
        })
    }

    /// A map from probabilities known up to a factor (e.g. an overlay scaled to peak 1): the
    /// logits are their logarithms, floored, which is the map up to a constant — all that a
    /// softmax, soft-argmax or the triangulation's score depends on. Negative values are errors.
    pub fn from_probabilities(
        width: usize,
        height: usize,
        probabilities: &[f32],
    ) -> Result<Self, HeatmapError> {
        if let Some(k) = probabilities
            .iter()
            .position(|p| !(*p >= 0.0 && p.is_finite()))
        {
            return Err(HeatmapError::NotAProbability {
                x: k % width.max(1),
                y: k / width.max(1),
            });
        }
        let logits = probabilities
            .iter()
            .map(|p| p.max(LOG_FLOOR).ln())
            .collect();
        Self::new(width, height, logits)
    }

    /// The probabilities scaled so the peak is 1, row-major: what an overlay shows.
    pub fn overlay(&self) -> Vec<f32> {
        let p = self.softmax();
        let max = p
            .iter()
            .copied()
            .fold(0.0f32, f32::max)
            .max(f32::MIN_POSITIVE);
        p.iter().map(|v| v / max).collect()
    }

    /// Map width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Map height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row-major logits.
    pub fn logits(&self) -> &[f32] {
        &self.logits
    }

    /// Spatial softmax, row-major, summing to one.
    pub fn softmax(&self) -> Vec<f32> {
        let weights: Vec<f64> = self
            .logits
            .iter()
            .map(|&v| f64::from(v - self.max_logit).exp())
            .collect();
        let total: f64 = weights.iter().sum();
        weights.iter().map(|w| (w / total) as f32).collect()
    }

    /// Soft-argmax `(E[x], E[y])` under the spatial softmax, in pixels of this map.
    pub fn soft_argmax(&self) -> (f64, f64) {
        let (mut total, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for (k, &v) in self.logits.iter().enumerate() {
            let w = f64::from(v - self.max_logit).exp();
            total += w;
            sx += w * (k % self.width) as f64;
            sy += w * (k / self.width) as f64;
        }
        (sx / total, sy / total)
    }

    /// [`Self::soft_argmax`] over the pixels of [`disc`] alone: a refinement that may move an
    /// estimate but not jump away from it.
    pub fn soft_argmax_within(&self, x: f64, y: f64, radius: f64) -> (f64, f64) {
        let inside = disc(self.width, self.height, x, y, radius);
        let max = inside
            .iter()
            .map(|&k| self.logits[k])
            .fold(f32::NEG_INFINITY, f32::max);
        let (mut total, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for k in inside {
            let w = f64::from(self.logits[k] - max).exp();
            total += w;
            sx += w * (k % self.width) as f64;
            sy += w * (k / self.width) as f64;
        }
        (sx / total, sy / total)
    }

    /// `exp(p − max p)` at a sub-pixel position, bilinearly interpolated between pixel centres; the
    /// per-view term of the paper's detection score S ("Determining 3D Points"). Positions beyond
    /// the outermost pixel centres clamp to the border; positions off the image (more than half a
    /// pixel outside) score 0, as the paper prescribes.
    pub fn peak_relative_at(&self, x: f64, y: f64) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        if !(x >= -0.5 && x <= w - 0.5 && y >= -0.5 && y <= h - 0.5) {
            return 0.0;
        }
        let x = x.clamp(0.0, w - 1.0);
        let y = y.clamp(0.0, h - 1.0);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at =
            |i: usize, j: usize| f64::from(self.logits[j * self.width + i] - self.max_logit).exp();
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    /// `KL(t̂ ‖ softmax(self))` against an unnormalised target of the same size, in f64.
    pub fn kl_from(&self, target: &[f32]) -> Result<f64, HeatmapError> {
        if target.len() != self.logits.len() {
            return Err(HeatmapError::SizeMismatch {
                width: self.width,
                height: self.height,
                expected: self.logits.len(),
                got: target.len(),
            });
        }
        let log_total: f64 = self
            .logits
            .iter()
            .map(|&v| f64::from(v - self.max_logit).exp())
            .sum::<f64>()
            .ln();
        let target_total: f64 = target.iter().map(|&t| f64::from(t)).sum();
        Ok(target
            .iter()
            .zip(&self.logits)
            .filter(|(t, _)| **t > 0.0)
            .map(|(&t, &p)| {
                let t = f64::from(t) / target_total;
                let log_pred = f64::from(p - self.max_logit) - log_total;
                t * (t.ln() - log_pred)
            })
            .sum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn device() -> Device {
        Device::flex()
    }

    fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn soft_argmax_within_a_disc_by_hand() {
        // 5×1 logits [0, ln 3, 0, 0, ln 9]: within 1 px of x = 1 the weights are 1, 3, 1 at
        // x = 0, 1, 2, so E[x] = (0 + 3 + 2) / 5 = 1; the far peak at x = 4 is left out, and the
        // whole map's soft-argmax is pulled to (0 + 3 + 2 + 3 + 36) / 15.
        let h = Heatmap::new(5, 1, vec![0.0, 3f32.ln(), 0.0, 0.0, 9f32.ln()]).unwrap();
        let (x, y) = h.soft_argmax_within(1.0, 0.0, 1.0);
        assert!((x - 1.0).abs() < 1e-6 && y.abs() < 1e-12, "{x}");
        assert!((h.soft_argmax().0 - 44.0 / 15.0).abs() < 1e-6);
        // A disc with no pixel centre in it keeps the nearest pixel.
        assert_eq!(h.soft_argmax_within(3.4, 0.3, 0.1), (3.0, 0.0));
        // A disc over everything is the plain soft-argmax.
        let all = h.soft_argmax_within(2.0, 0.0, 10.0);
        assert!((all.0 - h.soft_argmax().0).abs() < 1e-9);
    }

    #[test]
    fn gaussian_has_unit_peak_and_the_papers_falloff() {
        let t = gaussian_target(7, 5, 3.0, 2.0, 5.0);
        assert_eq!(t.len(), 35);
        assert_eq!(t[2 * 7 + 3], 1.0);
        // One pixel right of the peak: exp(−1/50).
        assert!((t[2 * 7 + 4] - (-1.0f32 / 50.0).exp()).abs() < 1e-7);
        // Corner (0, 0): distance² = 9 + 4 = 13 → exp(−13/50).
        assert!((t[0] - (-13.0f32 / 50.0).exp()).abs() < 1e-7);
    }

    #[test]
    fn soft_argmax_hand_computed() {
        // One row of 3 pixels with logits (0, ln 2, 0): weights 1, 2, 1 → E[x] = (0 + 2 + 2)/4 = 1.
        // Second case: logits (0, 0, ln 3) → weights 1, 1, 3 → E[x] = (0 + 1 + 6)/5 = 1.4.
        let logits = vec![0.0, 2f32.ln(), 0.0, 0.0, 0.0, 3f32.ln()];
        let t = Tensor::<4>::from_data(TensorData::new(logits.clone(), [2, 1, 1, 3]), &device());
        let xy = to_vec(soft_argmax(t));
        assert!((xy[0] - 1.0).abs() < 1e-6 && xy[1].abs() < 1e-6);
        assert!((xy[2] - 1.4).abs() < 1e-6 && xy[3].abs() < 1e-6);
        let h = Heatmap::new(3, 1, logits[3..].to_vec()).unwrap();
        let (x, y) = h.soft_argmax();
        assert!((x - 1.4).abs() < 1e-6 && y == 0.0);
    }

    #[test]
    fn soft_argmax_of_a_column_is_the_weighted_row() {
        // 1×2 map (one column, two rows), logits (0, ln 3): E[y] = 3/4.
        let h = Heatmap::new(1, 2, vec![0.0, 3f32.ln()]).unwrap();
        let (x, y) = h.soft_argmax();
        assert!(x == 0.0 && (y - 0.75).abs() < 1e-7);
    }

    #[test]
    fn kl_hand_computed() {
        // Target (1, 1) → t̂ = (½, ½); logits (0, ln 3) → q = (¼, ¾).
        // KL = ½ ln(½/¼) + ½ ln(½/¾) = ½ ln 2 + ½ ln(2/3).
        let expected = 0.5 * 2f64.ln() + 0.5 * (2.0f64 / 3.0).ln();
        let dev = device();
        let t = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 1.0], [1, 1, 1, 2]), &dev);
        let p = Tensor::<4>::from_data(TensorData::new(vec![0.0, 3f32.ln()], [1, 1, 1, 2]), &dev);
        let kl = to_vec(kl_divergence(t, p));
        assert!((f64::from(kl[0]) - expected).abs() < 1e-6);
        let h = Heatmap::new(2, 1, vec![0.0, 3f32.ln()]).unwrap();
        assert!((h.kl_from(&[1.0, 1.0]).unwrap() - expected).abs() < 1e-7);
    }

    #[test]
    fn kl_ignores_zero_target_pixels() {
        // Target (2, 0): t̂ = (1, 0); q = softmax(0, 0) = (½, ½) → KL = ln 2 exactly.
        let dev = device();
        let t = Tensor::<4>::from_data(TensorData::new(vec![2.0f32, 0.0], [1, 1, 2, 1]), &dev);
        let p = Tensor::<4>::zeros([1, 1, 2, 1], &dev);
        let kl = to_vec(kl_divergence(t, p));
        assert!((kl[0] - 2f32.ln()).abs() < 1e-6, "{kl:?}");
    }

    #[test]
    fn kl_is_zero_when_prediction_is_log_target() {
        let target = gaussian_target(16, 12, 6.3, 4.2, 2.0);
        let logits: Vec<f32> = target.iter().map(|t| t.max(1e-30).ln()).collect();
        let h = Heatmap::new(16, 12, logits).unwrap();
        assert!(h.kl_from(&target).unwrap().abs() < 1e-6);
    }

    #[test]
    fn peak_relative_samples_bilinearly_and_is_zero_off_image() {
        // Row of logits (0, ln 2 ... ) → exp(p − max) = (½, 1) with max ln 2.
        let h = Heatmap::new(2, 1, vec![0.0, 2f32.ln()]).unwrap();
        assert!((h.peak_relative_at(0.0, 0.0) - 0.5).abs() < 1e-7);
        assert!((h.peak_relative_at(1.0, 0.0) - 1.0).abs() < 1e-7);
        assert!((h.peak_relative_at(0.5, 0.0) - 0.75).abs() < 1e-7);
        // Within half a pixel of the border: clamped to the border value.
        assert!((h.peak_relative_at(1.4, 0.3) - 1.0).abs() < 1e-7);
        assert_eq!(h.peak_relative_at(1.6, 0.0), 0.0);
        assert_eq!(h.peak_relative_at(0.0, -0.6), 0.0);
        assert_eq!(h.peak_relative_at(f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn heatmap_rejects_bad_buffers() {
        assert!(matches!(
            Heatmap::new(3, 2, vec![0.0; 5]),
            Err(HeatmapError::SizeMismatch {
                expected: 6,
                got: 5,
                ..
            })
        ));
        let h = Heatmap::new(2, 1, vec![0.0, 0.0]).unwrap();
        assert!(matches!(
            h.kl_from(&[1.0]),
            Err(HeatmapError::SizeMismatch { got: 1, .. })
        ));
        assert!(matches!(
            Heatmap::new(0, 2, vec![]),
            Err(HeatmapError::Empty { .. })
        ));
        assert_eq!(
            Heatmap::new(2, 2, vec![0.0, 0.0, f32::NAN, 0.0]),
            Err(HeatmapError::NonFinite { x: 0, y: 1 })
        );
    }

    #[test]
    fn target_tensor_matches_slice_version() {
        let pts = [(3.0, 4.0), (10.5, 0.25)];
        let t = to_vec(gaussian_targets(&pts, 16, 12, 5.0, &device()));
        let mut expected = gaussian_target(16, 12, 3.0, 4.0, 5.0);
        expected.extend(gaussian_target(16, 12, 10.5, 0.25, 5.0));
        assert_eq!(t, expected);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]

        /// The tensor (training) and slice (inference) paths agree on random maps.
        #[test]
        fn tensor_and_slice_versions_agree(
            logits in proptest::collection::vec(-8.0f32..8.0, 12 * 9),
            tx in 0.0f32..12.0, ty in 0.0f32..9.0,
        ) {
            let dev = device();
            let target = gaussian_target(12, 9, tx, ty, 2.0);
            let h = Heatmap::new(12, 9, logits.clone()).unwrap();
            let p = Tensor::<4>::from_data(TensorData::new(logits, [1, 1, 9, 12]), &dev);
            let t = Tensor::<4>::from_data(TensorData::new(target.clone(), [1, 1, 9, 12]), &dev);
            let xy = to_vec(soft_argmax(p.clone()));
            let (x, y) = h.soft_argmax();
            prop_assert!((f64::from(xy[0]) - x).abs() < 1e-3);
            prop_assert!((f64::from(xy[1]) - y).abs() < 1e-3);
            let kl = to_vec(kl_divergence(t, p));
            let kl_ref = h.kl_from(&target).unwrap();
            prop_assert!((f64::from(kl[0]) - kl_ref).abs() < 1e-3 * (1.0 + kl_ref));
            let sm = h.softmax();
            prop_assert!((sm.iter().map(|&v| f64::from(v)).sum::<f64>() - 1.0).abs() < 1e-5);
        }

        /// A sharp Gaussian's soft-argmax recovers its centre (away from the border).
        #[test]
        fn soft_argmax_recovers_gaussian_centre(x in 4.0f32..28.0, y in 4.0f32..20.0) {
            let target = gaussian_target(32, 24, x, y, 1.0);
            let logits: Vec<f32> = target.iter().map(|t| t.max(1e-30).ln()).collect();
            let (ex, ey) = Heatmap::new(32, 24, logits).unwrap().soft_argmax();
            prop_assert!((ex - f64::from(x)).abs() < 1e-3 && (ey - f64::from(y)).abs() < 1e-3);
        }
    }
}
