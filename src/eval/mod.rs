//! Evaluation (native only): RMS pixel error of the soft-argmax against the ground truth over a
//! fixed, seeded set of tasks, in the pixel frame of a 160×120 image (Section IV).
//!
//! Two settings, as in the paper's Table I:
//! - **task adaptation**: the embedding of a task's L annotated views, decoded on its novel view;
//! - **autoencoder**: the same embedding decoded on the annotated views themselves.
//!
//! Every detection goes through [`Detector`], the path `tack detect` and the page take: the
//! rendered 160×120 views are annotated at their true points, letterboxed to the model's input as
//! a user's photo would be, and the soft-argmax is taken over the image's part of the heatmap,
//! so a model at another resolution is judged in the same pixels as what users run.

use image::{Rgb, RgbImage};
use serde::Serialize;

use crate::data::mesh::Mesh;
use crate::data::task::{Task, TaskError, TaskSampler, View};
use crate::detect::{Annotation, DetectError, Detection, Detector, PlanarRgb};
use crate::figure::{PREDICTION, PREDICTION_MARK, TARGET_MARK, blend_heatmap, draw_cross};

pub mod boxes;
pub mod found;

use found::{FoundCurve, found_curve};

/// Seed of the first evaluation task: far from the training seeds (which start at 0), so
/// `--split train` measures held-out views and points of the training shoes.
pub const EVAL_SEED: u64 = 1 << 40;

/// Why an evaluation stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// A task could not be drawn.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// The detector refused a task's views or failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
}

/// The error statistics of one setting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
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
    /// The statistics of these distances, pixels.
    pub fn of(mut distances: Vec<f64>) -> Self {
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

/// Errors as shares of the shoe's length in the image ([`length_px`]): what a user judges on a
/// real photo, where pixels depend on how near the camera was.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct LengthStats {
    /// Median error, as a share of the length.
    pub median: f64,
    /// Fraction of detections within 5 % of the length.
    pub within_5pct: f64,
    /// Fraction of detections within 10 % of the length.
    pub within_10pct: f64,
    /// Detections measured.
    pub count: usize,
}

impl LengthStats {
    /// The statistics of these errors, each a share of its view's shoe length.
    pub fn of(shares: Vec<f64>) -> Self {
        let n = shares.len();
        let within = |limit: f64| shares.iter().filter(|s| **s <= limit).count() as f64 / n as f64;
        if n == 0 {
            return Self::default();
        }
        Self {
            median: ErrorStats::of(shares.clone()).median_px,
            within_5pct: within(0.05),
            within_10pct: within(0.1),
            count: n,
        }
    }
}

/// The shoe's length in pixels of `view`: the longest side of `mesh`'s bounding box as it
/// would look square on at the depth of the box's centre (`f · L / z`).
pub fn length_px(view: &View, mesh: &Mesh) -> f64 {
    let (lo, hi) = mesh.bounds();
    let length = f64::from((hi - lo).max());
    let centre = nalgebra::Point3::from((lo.coords + hi.coords).cast::<f64>() / 2.0);
    let depth = (view.world_from_object * centre).z;
    view.camera.intrinsics.fx * length / depth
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
    /// Task adaptation, all novel views, as shares of the shoe's length.
    pub adapt_length: LengthStats,
    /// Autoencoder setting, as shares of the shoe's length.
    pub autoenc_length: LengthStats,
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
    /// Task adaptation, all novel views, as searching each view only as it is would have
    /// found them: the same as `adapt` unless the detector searches mirrored views too.
    pub adapt_unmirrored: ErrorStats,
    /// Fraction of the novel views' detections that the mirrored search gave
    /// ([`Detector::with_mirror`]; 0 without it).
    pub mirror_wins: f64,
    /// The novel views' presence (weights with a presence head) or else their scores, as a
    /// test of whether the point is in them at all ([`View::present`]).
    pub found: FoundCurve,
    /// The presence test without the views where the point is hidden: in sight against not in
    /// the view at all, what a front end most needs to tell apart.
    pub found_in_sight: FoundCurve,
    /// The presence test against the views without the point that show no shoe at all (a
    /// background alone), and [`Self::found_against_shoe`] against those that show the shoe
    /// but not the point (it is outside the frame): which kind of absence the misses are.
    pub found_against_no_shoe: FoundCurve,
    /// See [`Self::found_against_no_shoe`].
    pub found_against_shoe: FoundCurve,
    /// Among the novel views that show the point, one minus its hidden probability (or the
    /// score), as a test of whether it is in sight there.
    pub in_sight: FoundCurve,
    /// [`Self::in_sight`] over the novel views whose detection is within [`RIGHT_SHARE`] of
    /// the shoe's length of the point: whether the hidden probability knows occlusion where
    /// the detector found the point (elsewhere it is read at the wrong place).
    pub in_sight_where_right: FoundCurve,
    /// Which score both tests use: `"presence"` or `"score"`.
    pub found_from: &'static str,
    /// Novel views that do not show the point ([`crate::data::task::TaskConfig::absent_share`]):
    /// only the two tests count them, not the errors.
    pub absent: usize,
}

/// A detection this near its point, as a share of the shoe's length, is a right one for
/// [`Report::in_sight_where_right`] (the model card's 10 % column).
pub const RIGHT_SHARE: f64 = 0.1;

/// A task's views as the detector takes them.
pub fn task_images(task: &Task) -> Result<Vec<PlanarRgb>, DetectError> {
    task.views
        .iter()
        .map(|v| {
            PlanarRgb::from_planar(
                v.camera.width as usize,
                v.camera.height as usize,
                v.image.clone(),
            )
        })
        .collect()
}

/// The task embedding of the first `annotations` views of `task`, annotated at their true points.
pub fn embed(
    detector: &Detector,
    images: &[PlanarRgb],
    task: &Task,
    annotations: usize,
) -> Result<Vec<f32>, DetectError> {
    let annotated: Vec<Annotation<'_>> = images
        .iter()
        .zip(&task.views)
        .take(annotations)
        .map(|(image, view)| Annotation {
            image,
            x: view.point.x,
            y: view.point.y,
        })
        .collect();
    futures_lite::future::block_on(detector.embed(&annotated))
}

/// `embedding` found in every one of `images`.
pub fn detect_all(
    detector: &Detector,
    embedding: &[f32],
    images: &[PlanarRgb],
) -> Result<Vec<Detection>, DetectError> {
    let all: Vec<&PlanarRgb> = images.iter().collect();
    futures_lite::future::block_on(detector.detect_many(embedding, &all))
}

/// [`detect_all`] with the first `annotations` views' true points as their clicks
/// ([`Detector::detect_many_near`]), as a front end knows where each image was annotated.
fn detect_annotated(
    detector: &Detector,
    embedding: &[f32],
    images: &[PlanarRgb],
    task: &Task,
    annotations: usize,
) -> Result<Vec<Detection>, DetectError> {
    let all: Vec<&PlanarRgb> = images.iter().collect();
    let clicks: Vec<_> = (0..images.len())
        .map(|v| (v < annotations).then(|| task.views[v].point))
        .collect();
    futures_lite::future::block_on(detector.detect_many_near(embedding, &all, &clicks))
}

/// Detects every view of `task` as a user would: the first `annotations` views annotated at
/// their true points, their embedding found in all views (through [`Detector`], the path of
/// `tack detect` and the page).
pub fn detect_task(
    detector: &Detector,
    task: &Task,
    annotations: usize,
) -> Result<Vec<Detection>, DetectError> {
    let images = task_images(task)?;
    let embedding = embed(detector, &images, task, annotations)?;
    detect_annotated(detector, &embedding, &images, task, annotations)
}

/// Evaluates `detector` on tasks `EVAL_SEED + first ..` of `sampler` (whose tasks carry
/// `annotations` conditioning views and at least one novel view). `on_task` sees progress.
pub fn evaluate(
    detector: &Detector,
    sampler: &TaskSampler,
    tasks: usize,
    annotations: usize,
    on_task: &mut dyn FnMut(usize, &Task, &[Detection]),
) -> Result<Report, EvalError> {
    let (mut adapt, mut visible, mut occluded, mut autoenc) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut adapt_length, mut autoenc_length) = (Vec::new(), Vec::new());
    let mut other = Vec::new();
    let mut mirrored = 0usize;
    let mut unmirrored = Vec::new();
    let (mut scores, mut sight) = (Vec::new(), Vec::new());
    // Per entry of `sight`: whether the detection is right (within RIGHT_SHARE).
    let mut right = Vec::new();
    // Per entry of `scores`: whether the point is there but hidden, and whether the view shows
    // any of the shoe.
    let (mut hidden_there, mut shoe_there) = (Vec::new(), Vec::new());
    let mut absent = 0usize;
    let mut previous: Option<Vec<f32>> = None;
    // Render in parallel chunks while the model runs on one task at a time.
    const CHUNK: usize = 16;
    let mut done = 0;
    while done < tasks {
        let n = CHUNK.min(tasks - done);
        let seeds = EVAL_SEED + done as u64..EVAL_SEED + (done + n) as u64;
        for task in sampler.sample_many(seeds)? {
            let images = task_images(&task)?;
            let embedding = embed(detector, &images, &task, annotations)?;
            let detections = detect_annotated(detector, &embedding, &images, &task, annotations)?;
            let mesh = sampler.mesh(task.mesh).expect("the sampler's own task");
            for (v, (view, d)) in task.views.iter().zip(&detections).enumerate() {
                if v >= annotations {
                    scores.push((d.presence.unwrap_or(d.score), view.present));
                    hidden_there.push(view.present && !view.visible);
                    shoe_there.push(view.mask.iter().any(|&m| m > 0.5));
                }
                if !view.present {
                    absent += 1;
                    continue;
                }
                let dist = (d.point - view.point).norm();
                let share = dist / length_px(view, mesh);
                if v < annotations {
                    autoenc.push(dist);
                    autoenc_length.push(share);
                } else {
                    adapt.push(dist);
                    adapt_length.push(share);
                    mirrored += usize::from(d.mirrored);
                    unmirrored.push((d.unmirrored - view.point).norm());
                    sight.push((d.hidden.map_or(d.score, |h| 1.0 - h), view.visible));
                    right.push(share <= RIGHT_SHARE);
                    if view.visible {
                        visible.push(dist)
                    } else {
                        occluded.push(dist)
                    }
                }
            }
            // The novel views decoded with the previous task's embedding: what the detector
            // finds when told about another point — the floor a useful embedding must beat.
            if let Some(prev) = previous.replace(embedding) {
                let wrong = detect_all(detector, &prev, &images[annotations..])?;
                for (view, d) in task.views[annotations..].iter().zip(&wrong) {
                    if view.present {
                        other.push((d.point - view.point).norm());
                    }
                }
            }
            on_task(done, &task, &detections);
            done += 1;
        }
    }
    let mirror_wins = mirrored as f64 / adapt.len().max(1) as f64;
    let adapt = ErrorStats::of(adapt);
    let autoenc = ErrorStats::of(autoenc);
    Ok(Report {
        adapt_rms_px: adapt.rms_px,
        autoenc_rms_px: autoenc.rms_px,
        tasks,
        annotations,
        adapt,
        adapt_length: LengthStats::of(adapt_length),
        autoenc_length: LengthStats::of(autoenc_length),
        adapt_visible: ErrorStats::of(visible),
        adapt_occluded: ErrorStats::of(occluded),
        autoenc,
        other_embedding: ErrorStats::of(other),
        frame: (sampler.config().width, sampler.config().height),
        adapt_unmirrored: ErrorStats::of(unmirrored),
        mirror_wins,
        found_in_sight: found_curve(
            &scores
                .iter()
                .zip(&hidden_there)
                .filter(|(_, hidden)| !**hidden)
                .map(|(s, _)| *s)
                .collect::<Vec<_>>(),
        ),
        found_against_no_shoe: found_curve(&absent_kind(&scores, &shoe_there, false)),
        found_against_shoe: found_curve(&absent_kind(&scores, &shoe_there, true)),
        found: found_curve(&scores),
        in_sight_where_right: found_curve(
            &sight
                .iter()
                .zip(&right)
                .filter(|(_, right)| **right)
                .map(|(s, _)| *s)
                .collect::<Vec<_>>(),
        ),
        in_sight: found_curve(&sight),
        found_from: if detector.config().visibility {
            "presence"
        } else {
            "score"
        },
        absent,
    })
}

/// The views of `scores` (score, point present) that show the point, and those without it
/// whose `shoe_there` is `shoe`.
fn absent_kind(scores: &[(f64, bool)], shoe_there: &[bool], shoe: bool) -> Vec<(f64, bool)> {
    scores
        .iter()
        .zip(shoe_there)
        .filter(|((_, present), there)| *present || **there == shoe)
        .map(|(s, _)| *s)
        .collect()
}

/// One view with the target (blue cross) and the prediction (red heatmap and cross), like the
/// paper's appendix figure.
pub fn detection_image(view: &View, detection: &Detection) -> RgbImage {
    let mut img = crate::figure::picture(view.camera.width, view.camera.height, &view.image);
    let size = (detection.heatmap.width(), detection.heatmap.height());
    blend_heatmap(&mut img, &detection.overlay(), size, PREDICTION);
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
pub fn detection_grid(rows: &[(Task, Vec<Detection>)], scale: u32) -> RgbImage {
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
            let tile = detection_image(view, det);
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
    fn absences_are_told_apart_by_whether_the_shoe_is_there() {
        // Two views with the point, one without it and without a shoe, one without it beside
        // the shoe.
        let scores = [(0.9, true), (0.8, true), (0.1, false), (0.7, false)];
        let shoe = [true, true, false, true];
        assert_eq!(
            absent_kind(&scores, &shoe, false),
            vec![(0.9, true), (0.8, true), (0.1, false)]
        );
        assert_eq!(
            absent_kind(&scores, &shoe, true),
            vec![(0.9, true), (0.8, true), (0.7, false)]
        );
    }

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

    #[test]
    fn length_stats_by_hand() {
        let s = LengthStats::of(vec![0.02, 0.05, 0.08, 0.5]);
        assert!((s.median - 0.065).abs() < 1e-12);
        assert_eq!((s.within_5pct, s.within_10pct, s.count), (0.5, 0.75, 4));
        assert_eq!(LengthStats::of(vec![]), LengthStats::default());
    }

    #[test]
    fn a_shoes_length_in_pixels_is_its_length_over_its_depth() {
        use crate::data::task::{TaskConfig, ViewPairs};
        // A 0.3 m procedural shoe at 2 m seen by a camera of focal length 400 px is 60 px long.
        let (_, mesh) = crate::data::shoe::Split::Eval.shoe_with(0, Default::default());
        let sampler = TaskSampler::new(
            TaskConfig {
                pairs: Some(ViewPairs::Sides),
                ..TaskConfig::default()
            },
            vec![mesh.clone()],
        )
        .unwrap();
        let mut view = sampler.sample(3).unwrap().views.remove(0);
        let (lo, hi) = mesh.bounds();
        let length = f64::from((hi - lo).max());
        let centre = (lo.coords + hi.coords).cast::<f64>() / 2.0;
        view.camera.intrinsics.fx = 400.0;
        view.world_from_object = nalgebra::Isometry3::translation(0.0, 0.0, 2.0)
            * nalgebra::Isometry3::translation(-centre.x, -centre.y, -centre.z);
        assert!((length_px(&view, &mesh) - 400.0 * length / 2.0).abs() < 1e-9);
    }
}
