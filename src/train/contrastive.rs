//! The pixelwise contrastive loss of Dense Object Nets (Florence et al. 2018, Eq. 1–3), the
//! objective of the descriptor baseline ([`crate::model::descriptor`]), on TACK's tasks.
//!
//! A task's keypoint is one correspondence across its views. For every ordered pair of views
//! (a, b), a ≠ b, in which the point is unoccluded:
//! - match: `‖d_a − d_b‖²`, the squared distance of the point's descriptors in the two views;
//! - non-matches: every pixel of view b beyond 2σ of the point (the rest of the shoe and the
//!   background, DON's object and background non-matches alike) is pushed to at least the
//!   margin M from `d_a`: `max(0, M − ‖d_a − d_b(u)‖)²`, summed and divided by the number of
//!   such pixels still inside the margin (DON's hard-negative scaling).
//!
//! The loss is the mean over all such pairs of their match plus non-match terms. A point's
//! descriptor is its pixel's ([`point_descriptor`]), as the network's embedding.
//!
//! With `--correspondences N` the tasks also carry N surface points each, seen across their
//! views ([`crate::data::task::View::correspondences`]): DON's dense matches from depth, drawn
//! here by the renderer. [`points_contrastive`] treats every point like the keypoint, so each
//! task gives N + 1 matches per pair of views, and the other points' pixels are among each
//! one's non-matches.

use burn::tensor::{Tensor, TensorData};

use super::loss::{Batch, Losses, kl_terms, location_terms};
use crate::model::DescriptorNet;
use crate::model::centre;
use crate::model::descriptor::{MARGIN, point_descriptor};

/// Target value at 2σ from the point, `exp(−2)`: pixels below it are non-matches.
const NON_MATCH_TARGET: f32 = 0.135_335_28;

/// Guards the square root's gradient at a zero distance.
const EPSILON: f32 = 1e-6;

/// The pixelwise contrastive loss of a batch.
///
/// # Shapes
/// - `descriptors`: `[tasks·views, K, H, W]`, task-major
/// - `targets`: `[tasks·views, 1, H, W]`, Gaussian targets at the keypoint
/// - `visible`: `[tasks, views]`, 1 where the keypoint is unoccluded
/// - output: `[1]`
pub fn pixelwise_contrastive(
    descriptors: Tensor<4>,
    targets: Tensor<4>,
    visible: Tensor<2>,
    margin: f32,
) -> Tensor<1> {
    let [_, k, height, width] = descriptors.dims();
    let [tasks, views] = visible.dims();
    let pixels = height * width;
    let device = descriptors.device();
    let anchors = point_descriptor(descriptors.clone(), targets.clone()).reshape([tasks, views, k]);
    let matches = (anchors.clone().reshape([tasks, views, 1, k])
        - anchors.clone().reshape([tasks, 1, views, k]))
    .powi_scalar(2)
    .sum_dim(3)
    .reshape([tasks, views, views]);
    // ‖d_a − d_b(u)‖² = ‖d_a‖² − 2 d_a·d_b(u) + ‖d_b(u)‖² for every anchor a and pixel u of b.
    let all = descriptors
        .reshape([tasks, views, k, pixels])
        .swap_dims(1, 2)
        .reshape([tasks, k, views * pixels]);
    let cross = anchors
        .clone()
        .matmul(all.clone())
        .reshape([tasks, views, views, pixels]);
    let anchor_norms = anchors
        .powi_scalar(2)
        .sum_dim(2)
        .reshape([tasks, views, 1, 1]);
    let pixel_norms = all
        .powi_scalar(2)
        .sum_dim(1)
        .reshape([tasks, 1, views, pixels]);
    let squared = (anchor_norms + pixel_norms - cross.mul_scalar(2.0)).clamp_min(0.0);
    let far = targets
        .reshape([tasks, 1, views, pixels])
        .lower_elem(NON_MATCH_TARGET)
        .float();
    let hinge = squared
        .add_scalar(EPSILON)
        .sqrt()
        .neg()
        .add_scalar(margin)
        .clamp_min(0.0)
        .powi_scalar(2)
        * far;
    let hard = hinge
        .clone()
        .greater_elem(0.0)
        .float()
        .sum_dim(3)
        .clamp_min(1.0);
    let non_matches = (hinge.sum_dim(3) / hard).reshape([tasks, views, views]);
    let off_diagonal: Vec<f32> = (0..views * views)
        .map(|i| f32::from(u8::from(i / views != i % views)))
        .collect();
    let pairs = visible.clone().reshape([tasks, views, 1])
        * visible.reshape([tasks, 1, views])
        * Tensor::<3>::from_data(TensorData::new(off_diagonal, [1, views, views]), &device);
    let count = pairs.clone().sum().clamp_min(1.0);
    (((matches + non_matches) * pairs).sum() / count).reshape([1])
}

/// [`pixelwise_contrastive`] over several points per task, as one mean over every point's pairs.
///
/// # Shapes
/// - `descriptors`: `[tasks·views, K, H, W]`, task-major
/// - `targets`: `[tasks·views, P, H, W]`, a Gaussian target per point (zero where unseen)
/// - `visible`: `[tasks, views, P]`, 1 where the point is seen
/// - output: `[1]`
pub fn points_contrastive(
    descriptors: Tensor<4>,
    targets: Tensor<4>,
    visible: Tensor<3>,
    margin: f32,
) -> Tensor<1> {
    let [rows, k, height, width] = descriptors.dims();
    let [tasks, views, points] = visible.dims();
    debug_assert_eq!(rows, tasks * views);
    // Each (task, point) becomes a task of its own over the same views' descriptors.
    let descriptors = descriptors
        .reshape([tasks, 1, views, k, height, width])
        .expand([tasks, points, views, k, height, width])
        .reshape([tasks * points * views, k, height, width]);
    let targets = targets
        .reshape([tasks, views, points, height, width])
        .swap_dims(1, 2)
        .reshape([tasks * points * views, 1, height, width]);
    let visible = visible.swap_dims(1, 2).reshape([tasks * points, views]);
    pixelwise_contrastive(descriptors, targets, visible, margin)
}

/// The descriptor baseline's losses of a batch: the contrastive loss as `total`, and beside it
/// the KL terms of detecting each task's point (its conditioning views' mean descriptor) in
/// every view, measured without gradient.
pub fn losses(net: &DescriptorNet, batch: &Batch) -> Losses {
    let descriptors = net.descriptors(centre(batch.images.clone()));
    let mut targets = batch.targets.clone();
    let [tasks, views] = batch.visible.dims();
    let mut visible = batch.visible.clone().reshape([tasks, views, 1]);
    if let Some(c) = &batch.correspondences {
        targets = Tensor::cat(vec![targets, c.targets.clone()], 1);
        visible = Tensor::cat(vec![visible, c.visible.clone()], 2);
    }
    let total = points_contrastive(descriptors.clone(), targets, visible, MARGIN);
    let views = batch.conditioning + batch.validation;
    let [rows, k, _, _] = descriptors.dims();
    let measured = descriptors.detach();
    let query = net
        .encode_descriptors(measured.clone(), batch.targets.clone())
        .reshape([batch.tasks, views, k])
        .narrow(1, 0, batch.conditioning)
        .mean_dim(1)
        .expand([batch.tasks, views, k])
        .reshape([rows, k]);
    let heatmap = net.decode_descriptors(query, measured).heatmap;
    let [location, _] = location_terms(batch, heatmap.clone());
    let (adapt, autoenc) = kl_terms(batch, heatmap);
    Losses {
        adapt,
        autoenc,
        location,
        segmentation: Tensor::zeros([1], &batch.images.device()),
        visibility: Tensor::zeros([1], &batch.images.device()),
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D]) -> Tensor<D> {
        Tensor::from_data(TensorData::new(values, shape), &Device::flex())
    }

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_data().try_to_vec::<f32>().unwrap()[0]
    }

    /// One task of two 1×3 views with 1-D descriptors; the point is pixel 0 in both views
    /// (a one-hot target, so pixels 1 and 2 are non-matches).
    fn two_views(a: [f32; 3], b: [f32; 3], visible: [f32; 2]) -> f32 {
        let descriptors = tensor([a, b].concat(), [2, 1, 1, 3]);
        let targets = tensor(vec![1., 0., 0., 1., 0., 0.], [2, 1, 1, 3]);
        scalar(pixelwise_contrastive(
            descriptors,
            targets,
            tensor(visible.to_vec(), [1, 2]),
            0.5,
        ))
    }

    #[test]
    fn hand_computed_matches_and_hard_negatives() {
        // Anchors 0 (view a) and 0.2 (view b): match 0.04 both ways.
        // a → b: view b's non-matches 0.1, 1.0 are at 0.1 and 1.0 from 0 → (0.4)² / 1 hard.
        // b → a: view a's non-matches 0.3, −0.1 are at 0.1 and 0.3 from 0.2 → (0.4² + 0.2²) / 2.
        let got = two_views([0.0, 0.3, -0.1], [0.2, 0.1, 1.0], [1.0, 1.0]);
        let expected = (0.04 + 0.16 + 0.04 + (0.16 + 0.04) / 2.0) / 2.0;
        assert!((got - expected).abs() < 1e-4, "{got} vs {expected}");
    }

    #[test]
    fn descriptors_that_separate_the_point_cost_nothing() {
        let got = two_views([0.3, 1.0, -0.5], [0.3, 2.0, 0.9], [1.0, 1.0]);
        assert!(got.abs() < 1e-6, "{got}");
    }

    #[test]
    fn several_points_average_their_pairs_as_one_point_each_would() {
        // Two points on the same two 1×3 views: the keypoint at pixel 0 (as `two_views`) and a
        // second point at pixel 2, seen in both views. The mean over both points' two pairs is
        // the mean of each point's own loss, since each has two pairs.
        let (a, b) = ([0.0, 0.3, -0.1], [0.2, 0.1, 1.0]);
        let descriptors = || tensor([a, b].concat(), [2, 1, 1, 3]);
        let first = vec![1., 0., 0.];
        let second = vec![0., 0., 1.];
        let single = |target: &Vec<f32>| {
            scalar(pixelwise_contrastive(
                descriptors(),
                tensor([target.clone(), target.clone()].concat(), [2, 1, 1, 3]),
                tensor(vec![1.0, 1.0], [1, 2]),
                0.5,
            ))
        };
        // Targets [views, points, 1, 3]: view a's two points, then view b's.
        let both = [first.clone(), second.clone(), first.clone(), second.clone()].concat();
        let got = scalar(points_contrastive(
            descriptors(),
            tensor(both.clone(), [2, 2, 1, 3]),
            tensor(vec![1.0; 4], [1, 2, 2]),
            0.5,
        ));
        let expected = (single(&first) + single(&second)) / 2.0;
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        assert!((single(&first) - two_views(a, b, [1.0, 1.0])).abs() < 1e-6);
        // A point unseen in one view adds no pair.
        let hidden = scalar(points_contrastive(
            descriptors(),
            tensor(both, [2, 2, 1, 3]),
            tensor(vec![1.0, 1.0, 1.0, 0.0], [1, 2, 2]),
            0.5,
        ));
        assert!((hidden - single(&first)).abs() < 1e-5, "{hidden}");
    }

    #[test]
    fn a_hidden_point_makes_no_pair() {
        assert_eq!(
            two_views([0.0, 0.3, -0.1], [0.2, 0.1, 1.0], [1.0, 0.0]),
            0.0
        );
    }

    #[test]
    fn the_loss_trains_descriptors_apart_and_together() {
        // Gradient descent on free descriptors lowers the loss: the matched pair moves together,
        // the near non-matches away.
        let dev = Device::flex().autodiff();
        let mut values: Vec<f32> = vec![0.0, 0.3, -0.1, 0.2, 0.1, 1.0];
        let targets = Tensor::<4>::from_data(
            TensorData::new(vec![1., 0., 0., 1., 0., 0.], [2, 1, 1, 3]),
            &dev,
        );
        let visible = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 1.0], [1, 2]), &dev);
        let mut losses = Vec::new();
        for _ in 0..100 {
            let d = Tensor::<4>::from_data(TensorData::new(values.clone(), [2, 1, 1, 3]), &dev)
                .require_grad();
            let loss = pixelwise_contrastive(d.clone(), targets.clone(), visible.clone(), 0.5);
            losses.push(loss.clone().into_scalar::<f32>());
            let grads = loss.backward();
            let g = d
                .grad(&grads)
                .unwrap()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            for (v, g) in values.iter_mut().zip(g) {
                *v -= 0.1 * g;
            }
        }
        assert!(losses[99] < 0.1 * losses[0], "{losses:?}");
    }
}
