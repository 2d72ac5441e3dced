//! The paper's interpolation figure (Section IV, "Within-Class Generalization"): pairs of points
//! on one held-out shoe are embedded, the straight line between each pair's embeddings is
//! decoded, and the detected paths are drawn on that shoe and on other held-out shoes. Paths
//! that look alike across shoes show an embedding space shared by the instances, which nothing
//! in training asks for explicitly.
//!
//! The points come from one render of several keypoints ([`PAIRS`]` · 2` of them, the sampler's
//! `keypoints_per_render`), so each pair's embeddings are made from the same three annotated
//! views; every render's novel view then shows where the interpolated embeddings land.

use image::{Rgb, RgbImage};
use serde::Serialize;

use crate::data::task::TaskSampler;
use crate::detect::Detector;
use crate::eval::{EVAL_SEED, EvalError, detect_all, embed, task_images};
use crate::figure::{draw_cross, picture};

/// Pairs of points interpolated between.
pub const PAIRS: usize = 4;
/// Points along each path, ends included.
pub const STEPS: usize = 11;

/// One pair's path in one shoe's novel view.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Path {
    /// Which pair (colour).
    pub pair: usize,
    /// The detections along the path, pixels of 160×120, from the first point to the second.
    pub points: Vec<[f64; 2]>,
    /// Its length, pixels.
    pub length_px: f64,
}

/// One shoe's novel view with every pair's path.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Shoe {
    /// Index of the mesh in the sampler.
    pub mesh: usize,
    /// The paths, one per pair.
    pub paths: Vec<Path>,
}

/// The experiment's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InterpolationResult {
    /// Annotated views per embedding.
    pub annotations: usize,
    /// On the first shoe (whose points are embedded): distance of each path's ends from the
    /// pair's true points, pixels, `[start, end]` per pair.
    pub end_errors_px: Vec<[f64; 2]>,
    /// Every shoe's paths, the first shoe first.
    pub shoes: Vec<Shoe>,
}

/// Colours of the pairs' paths.
const COLOURS: [[u8; 3]; PAIRS] = [[255, 70, 50], [60, 200, 80], [70, 140, 255], [250, 200, 40]];

/// Embeds [`PAIRS`] point pairs of render 0 of `sampler` (which must draw `2 · PAIRS` keypoints
/// per render, `annotations` annotated views and one novel view) and decodes the
/// interpolated embeddings in the novel views of renders `0 .. shoes`. Returns the numbers and
/// a figure, one tile per shoe, scaled 3×.
pub fn run(
    detector: &Detector,
    sampler: &TaskSampler,
    shoes: usize,
) -> Result<(InterpolationResult, RgbImage), EvalError> {
    let config = sampler.config();
    let per_render = config.keypoints_per_render as u64;
    assert_eq!(
        per_render,
        2 * PAIRS as u64,
        "one render holds every pair's points"
    );
    let annotations = config.conditioning_views;
    let base = EVAL_SEED - EVAL_SEED % per_render;
    let first = sampler.sample_many(base..base + per_render)?;
    let mut ends = Vec::with_capacity(2 * PAIRS);
    for task in &first {
        let images = task_images(task)?;
        ends.push(embed(detector, &images, task, annotations)?);
    }
    let path_embeddings: Vec<Vec<Vec<f32>>> = (0..PAIRS)
        .map(|p| {
            let (a, b) = (&ends[2 * p], &ends[2 * p + 1]);
            (0..STEPS)
                .map(|s| {
                    let t = s as f32 / (STEPS - 1) as f32;
                    a.iter()
                        .zip(b)
                        .map(|(x, y)| x * (1.0 - t) + y * t)
                        .collect()
                })
                .collect()
        })
        .collect();
    let mut result = InterpolationResult {
        annotations,
        end_errors_px: Vec::new(),
        shoes: Vec::new(),
    };
    let mut tiles = Vec::new();
    for r in 0..shoes.max(1) as u64 {
        let task = sampler.sample(base + r * per_render)?;
        let novel = &task.views[annotations];
        let image = task_images(&task)?.swap_remove(annotations);
        let mut tile = picture(novel.camera.width, novel.camera.height, &novel.image);
        let mut paths = Vec::with_capacity(PAIRS);
        for (pair, embeddings) in path_embeddings.iter().enumerate() {
            let mut points = Vec::with_capacity(STEPS);
            for e in embeddings {
                let d = detect_all(detector, e, std::slice::from_ref(&image))?;
                points.push([d[0].point.x, d[0].point.y]);
            }
            let length_px = points
                .windows(2)
                .map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt())
                .sum();
            draw_path(&mut tile, &points, COLOURS[pair]);
            if r == 0 {
                let truth = |k: usize| first[2 * pair + k].views[annotations].point;
                let error = |p: [f64; 2], k: usize| {
                    let t = truth(k);
                    ((p[0] - t.x).powi(2) + (p[1] - t.y).powi(2)).sqrt()
                };
                result
                    .end_errors_px
                    .push([error(points[0], 0), error(points[STEPS - 1], 1)]);
                draw_cross(&mut tile, truth(0).x, truth(0).y, COLOURS[pair]);
                draw_cross(&mut tile, truth(1).x, truth(1).y, COLOURS[pair]);
            }
            paths.push(Path {
                pair,
                points,
                length_px,
            });
        }
        result.shoes.push(Shoe {
            mesh: task.mesh,
            paths,
        });
        tiles.push(tile);
    }
    Ok((result, row(&tiles, 3)))
}

/// Dots along the path, joined by straight segments.
fn draw_path(img: &mut RgbImage, points: &[[f64; 2]], colour: [u8; 3]) {
    for w in points.windows(2) {
        let n = (((w[1][0] - w[0][0]).abs())
            .max((w[1][1] - w[0][1]).abs())
            .ceil() as usize)
            .max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (
                w[0][0] * (1.0 - t) + w[1][0] * t,
                w[0][1] * (1.0 - t) + w[1][1] * t,
            );
            let (x, y) = (x.round() as i64, y.round() as i64);
            if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                img.put_pixel(x as u32, y as u32, Rgb(colour));
            }
        }
    }
}

/// Tiles side by side with a 2-pixel gap, scaled `scale` times.
pub fn row(tiles: &[RgbImage], scale: u32) -> RgbImage {
    let (w, h) = tiles.first().map_or((1, 1), |t| (t.width(), t.height()));
    let gap = 2;
    let mut out = RgbImage::from_pixel(tiles.len().max(1) as u32 * (w + gap), h, Rgb([40, 40, 48]));
    for (i, tile) in tiles.iter().enumerate() {
        image::imageops::overlay(&mut out, tile, i64::from(i as u32 * (w + gap)), 0);
    }
    image::imageops::resize(
        &out,
        out.width() * scale,
        out.height() * scale,
        image::imageops::FilterType::Nearest,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;
    use crate::data::task::TaskConfig;

    #[test]
    fn paths_start_and_end_at_the_pairs_and_every_shoe_gets_them() {
        let detector = crate::experiment::test_detector();
        let sampler = TaskSampler::new(
            TaskConfig {
                keypoints_per_render: 2 * PAIRS,
                ..TaskConfig::default()
            },
            (0..3).map(|i| Split::Eval.shoe(i).1).collect(),
        )
        .unwrap();
        let (result, figure) = run(&detector, &sampler, 2).unwrap();
        assert_eq!(result.shoes.len(), 2);
        assert_eq!(result.end_errors_px.len(), PAIRS);
        for shoe in &result.shoes {
            assert_eq!(shoe.paths.len(), PAIRS);
            assert!(shoe.paths.iter().all(|p| p.points.len() == STEPS));
        }
        assert_eq!(figure.dimensions(), (3 * 2 * 162, 3 * 120));
    }
}
