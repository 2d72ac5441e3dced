//! A learnt local refinement of the decoder's heatmap (issue 40), after TAPIR's second stage
//! (Doersch, Yang, Vecerik et al., ICCV 2023): around the first estimate, a small network reads
//! the cost volume's local correlations and moves the peak to where the point looks most like
//! the annotation.
//!
//! The detector's hand-set appearance refinement ([`crate::detect::Detector::with_appearance`])
//! adds a fixed multiple of the mean cosine map to the logits near the estimate; this one learns
//! what to add. At the decoder's stride 4 it sees, per position: the decoder's logits relative
//! to their peak, a Gaussian window around the first estimate (the logits' soft-argmax, detached,
//! as TAPIR's refinement starts from a fixed estimate), the three levels' cosine maps, and the
//! decoder's finest features reduced to a few channels. Three 3×3 convolutions turn them into a
//! residual logit map that only the window lets through, so the refinement moves the estimate
//! locally and cannot raise a far peak. Its last convolution starts at zero: joined to trained
//! weights it detects exactly as before, and a controlled pair of runs differs in it alone.

use burn::module::Module;
use burn::nn::Initializer;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};

use super::blocks::conv3x3;
use crate::heatmap::soft_argmax;

/// The window's σ in stride-4 cells: 12 px at the network's 320×240, about twice the shipped
/// detector's median novel-view error there, so the true point is mostly inside it.
pub const WINDOW_SIGMA: f32 = 3.0;

/// How far below the peak the logits it reads may go: far from the peak they say only "not
/// here", and unclamped they would swamp the correlations' scale.
const LOGIT_FLOOR: f32 = -10.0;

/// Channels the decoder's finest features are reduced to.
const REDUCED: usize = 8;

/// The learnt local refinement of a [`super::pretrained::Pretrained`] decoder.
#[derive(Module, Debug)]
pub struct Refiner {
    reduce: Conv2d,
    hidden: Vec<Conv2d>,
    /// The residual's last convolution, zero at first.
    out: Conv2d,
}

impl Refiner {
    /// A refiner of `hidden` channels on `channels`-channel decoder features, its output shut.
    pub fn new(channels: usize, hidden: usize, device: &Device) -> Self {
        Self::with_output(channels, hidden, Initializer::Zeros, device)
    }

    fn with_output(channels: usize, hidden: usize, out: Initializer, device: &Device) -> Self {
        // Logits, window, three cosine maps, reduced features.
        let inputs = 2 + 3 + REDUCED;
        Self {
            reduce: Conv2dConfig::new([channels, REDUCED], [1, 1]).init(device),
            hidden: vec![
                conv3x3(inputs, hidden, 1).init(device),
                conv3x3(hidden, hidden, 1).init(device),
            ],
            out: conv3x3(hidden, 1, 1).with_initializer(out).init(device),
        }
    }

    /// The refined heatmap logits.
    ///
    /// # Shapes
    /// - `logits`: `[n, 1, h, w]`, the decoder's at stride 4; `features`: `[n, C, h, w]`, its
    ///   finest level's
    /// - `cosines`: the cost volume's `[n, 1, h_s, w_s]` for s = 4, 8, 16
    /// - output: `[n, 1, h, w]`
    pub fn forward(
        &self,
        logits: Tensor<4>,
        features: Tensor<4>,
        cosines: &[Tensor<4>; 3],
    ) -> Tensor<4> {
        let [_, _, h, w] = logits.dims();
        let centre = soft_argmax(logits.clone().detach());
        let window = gaussian_window(centre, [h, w], WINDOW_SIGMA);
        let relative = (logits.clone() - logits.clone().max_dims(&[2, 3])).clamp_min(LOGIT_FLOOR);
        let at_stride4 = |c: &Tensor<4>| {
            interpolate(
                c.clone(),
                InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([h, w]),
            )
        };
        let mut x = Tensor::cat(
            vec![
                relative,
                window.clone(),
                at_stride4(&cosines[0]),
                at_stride4(&cosines[1]),
                at_stride4(&cosines[2]),
                self.reduce.forward(features),
            ],
            1,
        );
        for conv in &self.hidden {
            x = relu(conv.forward(x));
        }
        logits + window * self.out.forward(x)
    }

    /// The L2 norm of the residual's last weights: 0 while it is shut.
    #[cfg(test)]
    pub(crate) fn output_norm(&self) -> f32 {
        self.out
            .weight
            .val()
            .powi_scalar(2)
            .sum()
            .sqrt()
            .into_scalar()
    }
}

/// A Gaussian of σ `sigma` cells around each row's `centre`, peak 1.
///
/// # Shapes
/// - `centre`: `[n, 2]`, columns `x`, `y` in cells of the `size = [h, w]` map
/// - output: `[n, 1, h, w]`
pub fn gaussian_window(centre: Tensor<2>, size: [usize; 2], sigma: f32) -> Tensor<4> {
    let [n, _] = centre.dims();
    let [h, w] = size;
    let device = centre.device();
    let grid = |len: usize| {
        Tensor::<1>::from_data(
            TensorData::new((0..len).map(|i| i as f32).collect::<Vec<_>>(), [len]),
            &device,
        )
    };
    let cx = centre.clone().narrow(1, 0, 1).reshape([n, 1, 1, 1]);
    let cy = centre.narrow(1, 1, 1).reshape([n, 1, 1, 1]);
    let dx = (grid(w).reshape([1, 1, 1, w]) - cx).powi_scalar(2);
    let dy = (grid(h).reshape([1, 1, h, 1]) - cy).powi_scalar(2);
    (dx + dy)
        .div_scalar(-2.0 * sigma * sigma)
        .exp()
        .reshape([n, 1, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_window_is_a_unit_peak_gaussian_at_each_rows_centre() {
        let device = Device::flex();
        let centre = Tensor::<2>::from_floats([[2.0, 1.0], [0.5, 3.0]], &device);
        let window = values(gaussian_window(centre, [4, 5], 2.0));
        // Row 0 at (x, y) = (2, 1): 1 there, e^{-1/8} one cell away, e^{-(4+4)/8} at (4, 3).
        let at = |row: usize, x: usize, y: usize| window[row * 20 + y * 5 + x];
        assert!((at(0, 2, 1) - 1.0).abs() < 1e-6);
        assert!((at(0, 3, 1) - (-0.125f32).exp()).abs() < 1e-6);
        assert!((at(0, 4, 3) - (-1.0f32).exp()).abs() < 1e-6);
        // Row 1 at (0.5, 3): (0, 3) and (1, 3) alike, e^{-0.25/8}.
        assert!((at(1, 0, 3) - (-0.25f32 / 8.0).exp()).abs() < 1e-6);
        assert!((at(1, 0, 3) - at(1, 1, 3)).abs() < 1e-6);
    }

    fn inputs(device: &Device) -> (Tensor<4>, Tensor<4>, [Tensor<4>; 3]) {
        let normal =
            |shape: [usize; 4]| Tensor::random(shape, Distribution::Normal(0.0, 1.0), device);
        // A sharp peak at (x, y) = (4, 3) of a 16×12 map, so the window sits there.
        let mut peak = vec![-8.0f32; 2 * 12 * 16];
        for row in 0..2 {
            peak[row * 192 + 3 * 16 + 4] = 8.0;
        }
        let logits = Tensor::<1>::from_floats(peak.as_slice(), device).reshape([2, 1, 12, 16]);
        let cosines = [
            normal([2, 1, 12, 16]),
            normal([2, 1, 6, 8]),
            normal([2, 1, 3, 4]),
        ];
        (logits, normal([2, 6, 12, 16]), cosines)
    }

    #[test]
    fn a_shut_refiner_leaves_the_logits_as_they_are() {
        let device = Device::flex();
        let (logits, features, cosines) = inputs(&device);
        let refined = Refiner::new(6, 4, &device).forward(logits.clone(), features, &cosines);
        assert_eq!(values(refined), values(logits));
    }

    #[test]
    fn an_open_refiner_changes_the_logits_only_inside_its_window() {
        let device = Device::flex();
        let (logits, features, cosines) = inputs(&device);
        let open = Refiner::with_output(6, 4, Initializer::Constant { value: 0.5 }, &device);
        let change: Vec<f32> = values(open.forward(logits.clone(), features, &cosines))
            .iter()
            .zip(values(logits))
            .map(|(a, b)| (a - b).abs())
            .collect();
        let at = |x: usize, y: usize| change[y * 16 + x];
        assert!(
            at(4, 3) > 1e-3,
            "the refinement moves nothing at its centre"
        );
        // 11 cells right and 8 down: the window is e^{-(121 + 64)/18} ≈ 3·10⁻⁵ there.
        let far = at(15, 11);
        assert!(far < 1e-3 * at(4, 3), "{far} changed far from the window");
    }
}
