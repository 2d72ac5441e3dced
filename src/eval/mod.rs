//! Evaluation (native only): RMS pixel error of the soft-argmax against the ground truth over a
//! fixed, seeded set of tasks, in the pixel frame of a 160×120 image (Section IV).
//!
//! Two settings, as in the paper's Table I:
//! - **task adaptation**: the embedding of a task's L annotated views, decoded on its novel view;
//! - **autoencoder**: the same embedding decoded on the annotated views themselves.
//!
//! Tasks are rendered at 160×120 and letterboxed to the model's input, exactly as a user's photo
//! would be, so a model at another resolution is judged in the same pixels.

use burn::tensor::{Device, Tensor};
use image::{Rgb, RgbImage};
use nalgebra::Point2;
use serde::Serialize;

use crate::data::preview::{PREDICTION, PREDICTION_MARK, TARGET_MARK, draw_cross, view_image};
use crate::data::task::{Task, TaskSampler};
use crate::heatmap::{log_spatial_softmax, soft_argmax};
use crate::model::input::Letterbox;
use crate::model::{Tack, TackConfig};
use crate::train::loss::Batch;

/// Seed of the first evaluation task: far from the training seeds (which start at 0), so
/// `--split train` measures held-out views and points of the training shoes.
pub const EVAL_SEED: u64 = 1 << 40;

/// One view's detection.
#[derive(Debug, Clone)]
pub struct Detection {
    /// Soft-argmax in the view's pixels.
    pub point: Point2<f64>,
    /// Spatial softmax in model pixels, row-major.
    pub probabilities: Vec<f32>,
}

/// The error statistics of one setting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Root mean squared distance, pixels.
    pub rms_px: f64,
    /// Median distance, pixels.
    pub median_px: f64,
    /// Fraction of detections within 5 pixels.
    pub within_5px: f64,
    /// Detections measured.
    pub count: usize,
}

impl ErrorStats {
    fn of(mut distances: Vec<f64>) -> Self {
        if distances.is_empty() {
            return Self::default();
        }
        let n = distances.len();
        let rms = (distances.iter().map(|d| d * d).sum::<f64>() / n as f64).sqrt();
        let within = distances.iter().filter(|d| **d <= 5.0).count() as f64 / n as f64;
        distances.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            distances[n / 2]
        } else {
            0.5 * (distances[n / 2 - 1] + distances[n / 2])
        };
        Self {
            rms_px: rms,
            median_px: median,
            within_5px: within,
            count: n,
        }
    }
}

/// The result of an evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// RMS error on the novel views (task adaptation), pixels of a 160×120 image.
    pub adapt_rms_px: f64,
    /// RMS error on the annotated views (autoencoder setting).
    pub autoenc_rms_px: f64,
    /// Tasks evaluated.
    pub tasks: usize,
    /// Annotated views per task (L).
    pub annotations: usize,
    /// Task adaptation, all novel views.
    pub adapt: ErrorStats,
    /// Task adaptation, novel views where the point is visible.
    pub adapt_visible: ErrorStats,
    /// Task adaptation, novel views where the point is hidden (behind the shoe or an occluder).
    pub adapt_occluded: ErrorStats,
    /// Autoencoder setting, all annotated views.
    pub autoenc: ErrorStats,
    /// Novel views decoded with another task's embedding (the previous task's): the error of
    /// a detector that ignores which point it was shown. A useful model is far below it.
    pub other_embedding: ErrorStats,
    /// Image size the errors are measured in.
    pub frame: (usize, usize),
}

/// A task prepared for the model: its views at the model's input size and its embedding.
pub struct EmbeddedTask {
    /// The views as tensors (conditioning views first).
    pub batch: Batch,
    /// `[1, K]`: the mean embedding of the first `annotations` views.
    pub embedding: Tensor<2>,
    letterbox: Letterbox,
}

/// Embeds the first `annotations` views of `task` (targets drawn with `sigma`, in the task's
/// pixels).
pub fn embed_task(
    model: &Tack,
    config: &TackConfig,
    task: &Task,
    annotations: usize,
    sigma: f32,
    device: &Device,
) -> EmbeddedTask {
    let input = (config.width, config.height);
    let batch = Batch::from_tasks(
        std::slice::from_ref(task),
        annotations,
        input,
        sigma,
        device,
    );
    let embedding = model.task_embedding(
        batch.images.clone().narrow(0, 0, annotations),
        batch.targets.clone().narrow(0, 0, annotations),
    );
    let source = (
        task.views[0].camera.width as usize,
        task.views[0].camera.height as usize,
    );
    EmbeddedTask {
        batch,
        embedding,
        letterbox: Letterbox::fit(source, input),
    }
}

/// Detects `embedding`'s point in every view of `task`.
pub fn detect_views(model: &Tack, task: &EmbeddedTask, embedding: Tensor<2>) -> Vec<Detection> {
    let [views, _, h, w] = task.batch.images.dims();
    let logits = model.decode(embedding, task.batch.images.clone()).heatmap;
    let points = soft_argmax(logits.clone())
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default();
    let probs: Tensor<2> = log_spatial_softmax(logits).exp();
    let probs = probs.into_data().try_to_vec::<f32>().unwrap_or_default();
    (0..views)
        .map(|v| Detection {
            point: task
                .letterbox
                .to_source(Point2::new(points[2 * v] as f64, points[2 * v + 1] as f64)),
            probabilities: probs[v * w * h..(v + 1) * w * h].to_vec(),
        })
        .collect()
}

/// Detects every view of `task`: the embedding of its first `annotations` views, decoded on all
/// views.
pub fn detect_task(
    model: &Tack,
    config: &TackConfig,
    task: &Task,
    annotations: usize,
    sigma: f32,
    device: &Device,
) -> Vec<Detection> {
    let embedded = embed_task(model, config, task, annotations, sigma, device);
    let embedding = embedded.embedding.clone();
    detect_views(model, &embedded, embedding)
}

/// Evaluates `model` on tasks `EVAL_SEED + first ..` of `sampler` (whose tasks carry
/// `annotations` conditioning views and at least one novel view). `on_task` sees progress.
pub fn evaluate(
    model: &Tack,
    config: &TackConfig,
    sampler: &TaskSampler,
    tasks: usize,
    annotations: usize,
    device: &Device,
    on_task: &mut dyn FnMut(usize, &Task, &[Detection]),
) -> Result<Report, crate::data::task::TaskError> {
    let sigma = sampler.config().sigma;
    let (mut adapt, mut visible, mut occluded, mut autoenc) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut other = Vec::new();
    let mut previous: Option<Tensor<2>> = None;
    // Render in parallel chunks while the model runs on one task at a time.
    const CHUNK: usize = 16;
    let mut done = 0;
    while done < tasks {
        let n = CHUNK.min(tasks - done);
        let seeds = EVAL_SEED + done as u64..EVAL_SEED + (done + n) as u64;
        for task in sampler.sample_many(seeds)? {
            let embedded = embed_task(model, config, &task, annotations, sigma, device);
            let detections = detect_views(model, &embedded, embedded.embedding.clone());
            for (v, (view, d)) in task.views.iter().zip(&detections).enumerate() {
                let dist = (d.point - view.point).norm();
                if v < annotations {
                    autoenc.push(dist);
                } else {
                    adapt.push(dist);
                    if view.visible {
                        visible.push(dist)
                    } else {
                        occluded.push(dist)
                    }
                }
            }
            // The same views decoded with the previous task's embedding: what the detector
            // finds when told about another point — the floor a useful embedding must beat.
            if let Some(prev) = previous.replace(embedded.embedding.clone()) {
                let wrong = detect_views(model, &embedded, prev);
                for (view, d) in task.views.iter().zip(&wrong).skip(annotations) {
                    other.push((d.point - view.point).norm());
                }
            }
            on_task(done, &task, &detections);
            done += 1;
        }
    }
    let adapt = ErrorStats::of(adapt);
    let autoenc = ErrorStats::of(autoenc);
    Ok(Report {
        adapt_rms_px: adapt.rms_px,
        autoenc_rms_px: autoenc.rms_px,
        tasks,
        annotations,
        adapt,
        adapt_visible: ErrorStats::of(visible),
        adapt_occluded: ErrorStats::of(occluded),
        autoenc,
        other_embedding: ErrorStats::of(other),
        frame: (sampler.config().width, sampler.config().height),
    })
}

/// One view with the target (blue heatmap and cross) and the prediction (red heatmap and
/// cross), like the paper's appendix figure.
pub fn detection_image(
    view: &crate::data::task::View,
    detection: &Detection,
    config: &TackConfig,
) -> RgbImage {
    let mut img = view_image(view);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let lb = Letterbox::fit((w, h), (config.width, config.height));
    let peak = detection
        .probabilities
        .iter()
        .copied()
        .fold(f32::MIN_POSITIVE, f32::max);
    for y in 0..h {
        for x in 0..w {
            let m = lb.to_model(Point2::new(x as f64, y as f64));
            let (mx, my) = (m.x.round() as isize, m.y.round() as isize);
            if mx < 0 || my < 0 || mx >= config.width as isize || my >= config.height as isize {
                continue;
            }
            let p = detection.probabilities[my as usize * config.width + mx as usize] / peak;
            let t = 0.6 * p;
            let px = img.get_pixel_mut(x as u32, y as u32);
            for (channel, red) in px.0.iter_mut().zip(PREDICTION) {
                let v = *channel as f32 / 255.0 * (1.0 - t) + red * t;
                *channel = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    }
    draw_cross(&mut img, view.point.x, view.point.y, TARGET_MARK);
    draw_cross(
        &mut img,
        detection.point.x,
        detection.point.y,
        PREDICTION_MARK,
    );
    img
}

/// A grid of tasks, one row each, every view with target and prediction, scaled `scale` times.
pub fn detection_grid(
    rows: &[(Task, Vec<Detection>)],
    config: &TackConfig,
    scale: u32,
) -> RgbImage {
    let Some((first, _)) = rows.first() else {
        return RgbImage::new(1, 1);
    };
    let (w, h) = (first.views[0].camera.width, first.views[0].camera.height);
    let cols = rows.iter().map(|(t, _)| t.views.len()).max().unwrap_or(1) as u32;
    let gap = 2;
    let mut grid = RgbImage::from_pixel(
        cols * (w + gap),
        rows.len() as u32 * (h + gap),
        Rgb([40, 40, 48]),
    );
    for (r, (task, dets)) in rows.iter().enumerate() {
        for (c, (view, det)) in task.views.iter().zip(dets).enumerate() {
            let tile = detection_image(view, det, config);
            image::imageops::overlay(
                &mut grid,
                &tile,
                i64::from(c as u32 * (w + gap)),
                i64::from(r as u32 * (h + gap)),
            );
        }
    }
    image::imageops::resize(
        &grid,
        grid.width() * scale,
        grid.height() * scale,
        image::imageops::FilterType::Nearest,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_by_hand() {
        let s = ErrorStats::of(vec![3.0, 4.0, 12.0, 1.0]);
        // RMS = √((9 + 16 + 144 + 1) / 4) = √42.5
        assert!((s.rms_px - 42.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.median_px, 3.5);
        assert_eq!(s.within_5px, 0.75);
        assert_eq!(s.count, 4);
        assert_eq!(ErrorStats::of(vec![]).count, 0);
    }
}
