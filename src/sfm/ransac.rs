//! Random sample consensus (Fischler & Bolles 1981), shared by the two-view and the PnP
//! estimates: minimal samples drawn until one of inliers only has been drawn with the asked
//! confidence (Hartley & Zisserman §4.7.1, the adaptive number of samples).

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

/// How RANSAC searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacConfig {
    /// A datum is an inlier when its error is under this: in normalised image units (a pixel
    /// threshold divided by the focal length in pixels), or in pixels for pixel data.
    pub threshold: f64,
    /// Stop once a sample of inliers only has been drawn with this probability.
    pub confidence: f64,
    /// At most this many samples.
    pub max_iterations: usize,
    /// Fewest inliers of an accepted estimate (at least a minimal sample's).
    pub min_inliers: usize,
    /// Seed of the sampling, so an estimate is reproducible.
    pub seed: u64,
}

impl RansacConfig {
    /// A threshold of `pixels` for a camera of focal length `focal_px` (1 for pixel data),
    /// 99.9 % confidence, at most 2 000 samples, at least 15 inliers.
    pub fn pixels(pixels: f64, focal_px: f64) -> Self {
        Self {
            threshold: pixels / focal_px,
            confidence: 0.999,
            max_iterations: 2_000,
            min_inliers: 15,
            seed: 0,
        }
    }
}

/// Why a robust estimate failed; the data are matches, correspondences or observations, as
/// the estimate has them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RansacError {
    /// Fewer data than the estimate can work with.
    #[error("{given} matches; at least {needed} are needed")]
    TooFew {
        /// Data given.
        given: usize,
        /// The least that can work.
        needed: usize,
    },
    /// No sample gave an estimate that enough data agree with.
    #[error(
        "no estimate agrees with enough matches: {inliers} of {given} at best, {needed} needed"
    )]
    NoConsensus {
        /// Inliers of the best estimate.
        inliers: usize,
        /// Data given.
        given: usize,
        /// Inliers required.
        needed: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("match {0} has a coordinate that is not finite")]
    NotFinite(usize),
}

/// Samples still needed to draw one of `size` inliers only with probability `confidence`, at
/// an inlier ratio `ratio`.
fn samples_needed(ratio: f64, size: usize, confidence: f64) -> f64 {
    let all_inliers = ratio.powi(size as i32);
    if all_inliers >= 1.0 {
        0.0
    } else if all_inliers <= 0.0 {
        f64::INFINITY
    } else {
        (1.0 - confidence).ln() / (1.0 - all_inliers).ln()
    }
}

/// The model with the most inliers among those `fit` makes of random `size`-element samples
/// of `0..n` (`None` from `fit`: a degenerate sample), with `inliers` counting a model's
/// inliers; `None` when no sample gave a model.
pub fn best_model<M>(
    n: usize,
    size: usize,
    config: &RansacConfig,
    mut fit: impl FnMut(&[usize]) -> Option<M>,
    mut inliers: impl FnMut(&M) -> usize,
) -> Option<(M, usize)> {
    if n < size {
        return None;
    }
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(config.seed);
    let mut best: Option<(M, usize)> = None;
    let mut sample = Vec::with_capacity(size);
    let mut iteration = 0;
    loop {
        let ratio = best.as_ref().map_or(0.0, |(_, k)| *k as f64 / n as f64);
        let needed = samples_needed(ratio, size, config.confidence);
        if iteration as f64 >= needed.min(config.max_iterations as f64) {
            return best;
        }
        iteration += 1;
        sample.clear();
        while sample.len() < size {
            let i = rng.random_range(0..n);
            if !sample.contains(&i) {
                sample.push(i);
            }
        }
        let Some(model) = fit(&sample) else {
            continue;
        };
        let count = inliers(&model);
        if best.as_ref().is_none_or(|(_, k)| count > *k) {
            best = Some((model, count));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_number_of_samples_follows_the_inlier_ratio() {
        // Half inliers, samples of 8: 1 − (1 − 2⁻⁸)^N ≥ 0.999 at N = ln(0.001)/ln(1 − 1/256) ≈ 1765.
        assert!((samples_needed(0.5, 8, 0.999) - 1764.86).abs() < 0.1);
        assert_eq!(samples_needed(1.0, 8, 0.999), 0.0);
        assert_eq!(samples_needed(0.0, 8, 0.999), f64::INFINITY);
    }

    #[test]
    fn a_line_through_a_third_of_outliers_is_found() {
        // y = 2x + 1 on 60 points, every third moved far off: the fit from two points that
        // most points lie within 1e-9 of is the line.
        let points: Vec<(f64, f64)> = (0..60)
            .map(|i| {
                let x = i as f64;
                (x, if i % 3 == 0 { 500.0 - x } else { 2.0 * x + 1.0 })
            })
            .collect();
        let config = RansacConfig::pixels(1e-9, 1.0);
        let (line, count) = best_model(
            points.len(),
            2,
            &config,
            |s| {
                let ((x0, y0), (x1, y1)) = (points[s[0]], points[s[1]]);
                (x1 != x0).then(|| ((y1 - y0) / (x1 - x0), y0 - (y1 - y0) / (x1 - x0) * x0))
            },
            |&(m, c)| {
                points
                    .iter()
                    .filter(|(x, y)| (m * x + c - y).abs() < config.threshold)
                    .count()
            },
        )
        .unwrap();
        assert_eq!(count, 40);
        assert!((line.0 - 2.0).abs() < 1e-12 && (line.1 - 1.0).abs() < 1e-9);
        assert!(best_model(1, 2, &config, |_| Some(()), |_| 0).is_none());
    }
}
