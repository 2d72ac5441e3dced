//! The paper's embedding visualisation (Section IV, "Visualizing the Embedding Space"): the
//! embedding of every visible surface pixel of a few held-out shoes, each pixel annotated alone
//! (L = 1), three of its K components normalised to RGB, seen from several views. The same
//! colour on the same part of a shoe from every view, and on the same part of other shoes,
//! shows a consistent embedding.
//!
//! The numbers measure that consistency without pictures: for each task's keypoint, the
//! embeddings from its views one at a time (L = 1) should lie closer to each other (the
//! `within_point` mean distance) than to the embeddings of other tasks' points
//! (`between_points`). Their ratio is below 1 for a consistent embedding, 1 for one that
//! says nothing about the point.

use image::{Rgb, RgbImage};
use nalgebra::Point2;
use serde::Serialize;

use crate::data::task::TaskSampler;
use crate::detect::{Annotation, Detector, Letterbox};
use crate::eval::{EVAL_SEED, EvalError, embed, task_images};
use crate::figure::picture;

use super::interpolation::row;

/// The experiment's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EmbeddingMapResult {
    /// Tasks measured.
    pub tasks: usize,
    /// Views per task, each embedded alone.
    pub views: usize,
    /// Mean Euclidean distance between embeddings of the same point from different views.
    pub within_point: f64,
    /// Mean distance between embeddings of different tasks' points (first views).
    pub between_points: f64,
    /// `within_point / between_points`.
    pub ratio: f64,
    /// Which embedding components the figure shows as red, green and blue.
    pub components: Vec<usize>,
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// Measures tasks `EVAL_SEED ..` of `sampler` (every view of a task is embedded alone) and
/// draws the first `shown` tasks' views, each beside its map of per-pixel embeddings, sampled
/// on the model's input grid.
pub fn run(
    detector: &Detector,
    sampler: &TaskSampler,
    tasks: usize,
    shown: usize,
) -> Result<(EmbeddingMapResult, RgbImage), EvalError> {
    let views = sampler.config().conditioning_views + sampler.config().validation_views;
    let (mut within, mut firsts) = (Vec::new(), Vec::new());
    let mut maps = Vec::new();
    for seed in EVAL_SEED..EVAL_SEED + tasks as u64 {
        let task = sampler.sample(seed)?;
        let images = task_images(&task)?;
        let single: Vec<Vec<f32>> = (0..views)
            .map(|v| {
                let one = crate::data::task::Task {
                    views: vec![task.views[v].clone()],
                    ..task.clone()
                };
                embed(detector, std::slice::from_ref(&images[v]), &one, 1)
            })
            .collect::<Result<_, _>>()?;
        for a in 0..views {
            for b in a + 1..views {
                within.push(distance(&single[a], &single[b]));
            }
        }
        firsts.push(single[0].clone());
        if maps.len() < shown {
            let mut row_maps = Vec::new();
            for (view, image) in task.views.iter().zip(&images) {
                row_maps.push((view.clone(), pixel_embeddings(detector, view, image)?));
            }
            maps.push(row_maps);
        }
    }
    let between: Vec<f64> = firsts.windows(2).map(|w| distance(&w[0], &w[1])).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let (within_point, between_points) = (mean(&within), mean(&between));
    let k = detector.config().embedding_size;
    let components: Vec<usize> = (0..k.min(3)).collect();
    // One normalisation for every pixel of every view, so colours compare across views.
    let all = maps.iter().flatten().flat_map(|(_, m)| m.iter().flatten());
    let mut lo = vec![f32::INFINITY; k];
    let mut hi = vec![f32::NEG_INFINITY; k];
    for e in all {
        for ((l, h), v) in lo.iter_mut().zip(hi.iter_mut()).zip(e) {
            *l = l.min(*v);
            *h = h.max(*v);
        }
    }
    let rows: Vec<RgbImage> = maps
        .iter()
        .map(|row_maps| {
            let tiles: Vec<RgbImage> = row_maps
                .iter()
                .flat_map(|(view, map)| {
                    let (w, h) = (view.camera.width, view.camera.height);
                    let colours = colour_map(map, detector, (w, h), &components, &lo, &hi);
                    [picture(w, h, &view.image), colours]
                })
                .collect();
            row(&tiles, 2)
        })
        .collect();
    let figure = super::saliency::stack(&rows);
    Ok((
        EmbeddingMapResult {
            tasks,
            views,
            within_point,
            between_points,
            ratio: within_point / between_points.max(1e-30),
            components,
        },
        figure,
    ))
}

/// The embedding of each model-input pixel that shows the shoe, annotated alone; `None` off it.
fn pixel_embeddings(
    detector: &Detector,
    view: &crate::data::task::View,
    image: &crate::detect::PlanarRgb,
) -> Result<Vec<Option<Vec<f32>>>, EvalError> {
    let (sw, sh) = (view.camera.width as usize, view.camera.height as usize);
    let (w, h) = (detector.config().width, detector.config().height);
    let letterbox = Letterbox::fit((sw, sh), (w, h));
    let mut out = Vec::with_capacity(w * h);
    for i in 0..w * h {
        let p = letterbox.to_source(Point2::new((i % w) as f64, (i / w) as f64));
        let (x, y) = (p.x.round(), p.y.round());
        let on_shoe = x >= 0.0
            && y >= 0.0
            && (x as usize) < sw
            && (y as usize) < sh
            && view.mask[y as usize * sw + x as usize] > 0.5;
        out.push(if on_shoe {
            let annotation = Annotation {
                image,
                x: p.x.clamp(0.0, sw as f64 - 1.0),
                y: p.y.clamp(0.0, sh as f64 - 1.0),
            };
            Some(futures_lite::future::block_on(
                detector.embed(&[annotation]),
            )?)
        } else {
            None
        });
    }
    Ok(out)
}

/// The per-pixel embeddings as colours at the source image's size (nearest model pixel),
/// components normalised by `lo`..`hi`; dark grey off the shoe.
fn colour_map(
    map: &[Option<Vec<f32>>],
    detector: &Detector,
    (sw, sh): (u32, u32),
    components: &[usize],
    lo: &[f32],
    hi: &[f32],
) -> RgbImage {
    let (w, h) = (detector.config().width, detector.config().height);
    let letterbox = Letterbox::fit((sw as usize, sh as usize), (w, h));
    RgbImage::from_fn(sw, sh, |x, y| {
        let q = letterbox.to_model(Point2::new(f64::from(x), f64::from(y)));
        let (mx, my) = (
            (q.x.round().max(0.0) as usize).min(w - 1),
            (q.y.round().max(0.0) as usize).min(h - 1),
        );
        match &map[my * w + mx] {
            Some(e) => Rgb(std::array::from_fn(|c| {
                components.get(c).map_or(0, |&k| {
                    let t = (e[k] - lo[k]) / (hi[k] - lo[k]).max(1e-12);
                    (t.clamp(0.0, 1.0) * 255.0).round() as u8
                })
            })),
            None => Rgb([30, 30, 30]),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;
    use crate::data::task::TaskConfig;

    #[test]
    fn consistency_is_measured_and_the_maps_drawn() {
        let detector = crate::experiment::test_detector();
        let sampler = TaskSampler::new(
            TaskConfig {
                conditioning_views: 2,
                validation_views: 0,
                ..TaskConfig::default()
            },
            vec![Split::Eval.shoe(1).1],
        )
        .unwrap();
        let (result, figure) = run(&detector, &sampler, 3, 1).unwrap();
        assert_eq!((result.tasks, result.views), (3, 2));
        assert!(result.within_point.is_finite() && result.between_points > 0.0);
        assert!((result.ratio - result.within_point / result.between_points).abs() < 1e-12);
        // One row: 2 views × (image, map) of 160×120, 2-pixel gaps, scaled 2×.
        assert_eq!(figure.dimensions(), (2 * 4 * 162, 2 * 120 + 2));
    }
}
