//! The detection pipeline: from images and clicked points to detections and a 3D point. The
//! command line (`tack detect`, `tack triangulate`), the evaluation (`tack eval`), the browser
//! API ([`crate::web`]) and through it the page all go this one way, and only adapt inputs and
//! outputs:
//!
//! 1. images of any size ([`PlanarRgb`]) reach the model through a [`Letterbox`];
//! 2. annotations become a task embedding ([`Detector::embed`]);
//! 3. the embedding is found in other images ([`Detector::detect_many`]): a [`Detection`] in the
//!    image's own pixels, with the heatmap over the image;
//! 4. images are paired with calibrated cameras ([`match_cameras`]) and the detections
//!    triangulated ([`triangulate_detections`]) into a [`Triangulation`].
//!
//! Reading results off the device is `async` because WebGPU allows no synchronous read-back;
//! native callers block on the future (flex finishes it at once).

mod cameras;
pub mod crop;
pub mod flow;
pub mod footwear;
mod image;
mod letterbox;
pub mod rotation;
pub mod track;
mod triangulation;

pub use cameras::{CameraMatch, ImageInfo, MatchError, match_cameras};
pub use image::{MAX_IMAGE_SIDE, PlanarRgb};
pub use letterbox::Letterbox;
pub use triangulation::{
    CameraDetection, PointsError, Triangulation, read_points, triangulate_detections,
    triangulate_observations, vote,
};

use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use crate::geometry::Camera;
use crate::heatmap::{Heatmap, HeatmapError, gaussian_target};
use crate::model::weights::{self, Appearance, WeightsError, WeightsMeta};
use crate::model::{Tack, TackConfig, cost_volume};

/// Why an annotation or detection could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The bytes are not an image of a supported format.
    #[error("not a readable PNG, JPEG or WebP image: {0}")]
    Decode(String),
    /// The image has no pixels, is too large, or its buffer does not match its size.
    #[error("bad image: {0}")]
    Image(String),
    /// A detection handed back (for triangulation) is not one this pipeline made.
    #[error("bad detection: {0}")]
    Detection(String),
    /// An annotated point lies outside its image.
    #[error(
        "annotation {index}: point ({x}, {y}) lies outside the {width}×{height} image (pixel centres run from 0 to size − 1)"
    )]
    PointOutside {
        /// Which annotation.
        index: usize,
        /// Given x.
        x: f64,
        /// Given y.
        y: f64,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// A keypoint asked for by number is not one of those tracked.
    #[error("there is no keypoint {index}: {count} are tracked")]
    NoKeypoint {
        /// The number asked for.
        index: usize,
        /// How many are tracked.
        count: usize,
    },
    /// No annotations were given.
    #[error("at least one annotation is needed to embed a point")]
    NoAnnotations,
    /// An embedding of the wrong length (e.g. from another model).
    #[error("the embedding has {got} values; this model's have {expected}")]
    EmbeddingSize {
        /// The model's K.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// An embedding value is NaN or infinite.
    #[error("the embedding contains a value that is not finite")]
    EmbeddingNotFinite,
    /// The appearance path (the refinement, the mirror search or the best of annotations by
    /// appearance, the correlation region) was asked of weights without a cost volume.
    #[error(
        "looking by appearance needs weights with a cost volume (trained with --cost-volume); these have none"
    )]
    NoAppearancePath,
    /// The mirror search's margin of appearance is not a number.
    #[error("the mirror search's margin of appearance must be a finite cosine difference, not {0}")]
    MirrorMargin(f32),
    /// The appearance refinement's settings are out of range.
    #[error(
        "the appearance refinement needs a finite weight ≥ 0, a radius ≥ 0 (σ) and a gate in [−1, 1], not {weight}, {radius} and {gate}"
    )]
    AppearanceSettings {
        /// Weight given.
        weight: f32,
        /// Radius given.
        radius: f32,
        /// Gate given.
        gate: f32,
    },
    /// The weights file is unusable.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The footwear detector's weights are unusable.
    #[error("the footwear detector's weights are unusable: {0}")]
    FootwearWeights(String),
    /// The backend failed to compute or read back a result.
    #[error("the {backend} backend failed: {message}")]
    Backend {
        /// Which backend.
        backend: String,
        /// Its message.
        message: String,
    },
}

/// One annotated point: the pixel of `image` (pixel-centre convention) where the keypoint is.
#[derive(Debug, Clone, Copy)]
pub struct Annotation<'a> {
    /// The annotated image.
    pub image: &'a PlanarRgb,
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
}

impl Annotation<'_> {
    /// The point, if it lies in its image (`index`: which annotation, for the error).
    pub fn check(&self, index: usize) -> Result<Point2<f64>, DetectError> {
        let (width, height) = (self.image.width(), self.image.height());
        let inside = self.x.is_finite()
            && self.y.is_finite()
            && (-0.5..=width as f64 - 0.5).contains(&self.x)
            && (-0.5..=height as f64 - 0.5).contains(&self.y);
        if !inside {
            return Err(DetectError::PointOutside {
                index,
                x: self.x,
                y: self.y,
                width,
                height,
            });
        }
        Ok(Point2::new(self.x, self.y))
    }
}

/// The keypoint found in one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The soft-argmax, in the image's own pixels.
    pub point: Point2<f64>,
    /// Probability mass of the heatmap within 2σ of the point (σ = the paper's 5 px at
    /// 160×120, scaled to the model input): near 1 for a sharp, single detection, low when the
    /// model spreads its belief (an unsure or absent point).
    pub score: f64,
    /// The decoder's logits over the part of the model input the image fills: stretched over
    /// the whole image, they line up with it.
    pub heatmap: Heatmap,
    /// How the image reached the model.
    pub letterbox: Letterbox,
    /// Whether the mirrored image gave it ([`Detector::with_mirror`]).
    pub mirrored: bool,
    /// The point that searching the image only as it is would have given (the same as
    /// `point` without the mirror search): what the evaluation compares the search against.
    pub unmirrored: Point2<f64>,
    /// The probability that the point is here at all (in the frame, on the shoe), from weights
    /// with a presence head ([`crate::model::visibility`]).
    pub presence: Option<f64>,
    /// The probability that the point, if here, is hidden behind the shoe (it is still
    /// located: the front ends draw it hollow, and triangulation weighs it less).
    pub hidden: Option<f64>,
    /// Whether the point counts as found: its presence at or above the weights'
    /// [`WeightsMeta::found_threshold`]. `None` when the weights cannot tell (no head, or no
    /// threshold chosen for them), and the point is then shown as it is.
    pub found: Option<bool>,
}

impl Detection {
    /// The heatmap's probabilities scaled so the peak is 1, row-major: an overlay.
    pub fn overlay(&self) -> Vec<f32> {
        self.heatmap.overlay()
    }

    /// The detection as data (what the browser API returns).
    pub fn record(&self) -> DetectionRecord {
        DetectionRecord {
            x: self.point.x,
            y: self.point.y,
            score: self.score,
            heatmap: self.overlay(),
            width: self.heatmap.width(),
            height: self.heatmap.height(),
            image_width: self.letterbox.source.0,
            image_height: self.letterbox.source.1,
            presence: self.presence,
            hidden: self.hidden,
            found: self.found,
        }
    }
}

/// A [`Detection`] as data: the browser API returns it and takes it back to triangulate. The
/// heatmap is the overlay (peak 1), which determines the logits up to a constant
/// ([`Heatmap::from_probabilities`]), all the triangulation needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct DetectionRecord {
    /// Column of the detection, pixels of the image.
    pub x: f64,
    /// Row of the detection, pixels of the image.
    pub y: f64,
    /// [`Detection::score`]; not needed to triangulate (0 when absent).
    #[serde(default)]
    pub score: f64,
    /// Probabilities scaled to peak 1, `width × height`, row-major, covering the whole image.
    pub heatmap: Vec<f32>,
    /// Heatmap width.
    pub width: usize,
    /// Heatmap height.
    pub height: usize,
    /// Width of the image it was found in.
    pub image_width: usize,
    /// Height of the image it was found in.
    pub image_height: usize,
    /// [`Detection::presence`].
    #[serde(default)]
    pub presence: Option<f64>,
    /// [`Detection::hidden`].
    #[serde(default)]
    pub hidden: Option<f64>,
    /// [`Detection::found`]: `false` is "not found", to be said instead of drawing the point.
    #[serde(default)]
    pub found: Option<bool>,
}

impl DetectionRecord {
    /// The point and heatmap back, to triangulate in `camera`: checked that the point is finite,
    /// the heatmap has its stated size, and the image is the size the camera is calibrated for.
    pub fn parts_in(&self, camera: &Camera) -> Result<(Point2<f64>, Heatmap), DetectError> {
        if (self.image_width, self.image_height) != (camera.width as usize, camera.height as usize)
        {
            return Err(DetectError::Detection(format!(
                "the image is {}×{} but its camera is calibrated for {}×{}",
                self.image_width, self.image_height, camera.width, camera.height
            )));
        }
        if !(self.x.is_finite() && self.y.is_finite()) {
            return Err(DetectError::Detection(format!(
                "the point ({}, {}) is not finite",
                self.x, self.y
            )));
        }
        let heatmap = Heatmap::from_probabilities(self.width, self.height, &self.heatmap)
            .map_err(|e: HeatmapError| DetectError::Detection(e.to_string()))?;
        Ok((Point2::new(self.x, self.y), heatmap))
    }
}

/// σ of the target heatmaps in a model's input pixels: the paper's σ of a 160×120 image
/// ([`crate::heatmap::TARGET_SIGMA`]) scaled to the input. Annotations are drawn with it
/// whatever the size of the annotated image, since this is the σ the network learnt.
pub fn target_sigma(config: &TackConfig) -> f32 {
    Letterbox::fit(crate::heatmap::TARGET_FRAME, (config.width, config.height))
        .length_to_model(crate::heatmap::TARGET_SIGMA)
}

/// The mirror search's default margin of appearance for weights with a cost volume
/// ([`Detector::with_mirror_by_appearance`]): at 0.05 it beat the decoder's score on every row
/// of the suite it was measured on, the real shoe's other side and the annotated view most
/// (`weights/README.md`, "The mirror search by appearance").
pub const MIRROR_MARGIN: f32 = 0.05;

/// A trained model ready to embed annotations and detect points.
#[derive(Debug)]
pub struct Detector {
    model: Tack,
    config: TackConfig,
    meta: WeightsMeta,
    device: Device,
    backend: String,
    /// In-plane rotations tried ([`Detector::with_rotations`]); 1 is none.
    rotations: usize,
    /// Whether each image is also searched mirrored ([`Detector::with_mirror`]).
    mirror: bool,
    /// Whether each image is cropped around the shoe first ([`Detector::with_crop`]).
    crop: bool,
    /// The pretrained footwear detector whose boxes the crop prefers
    /// ([`Detector::with_footwear`]).
    footwear: Option<footwear::FootwearDetector>,
    /// Test-time adaptation of each embedding ([`Detector::with_adaptation`]): steps, rate.
    adaptation: (usize, f64),
    /// The appearance refinement ([`Detector::with_appearance`]); `None`: the decoder alone.
    appearance: Option<Appearance>,
    /// How the mirror search picks between an image and its mirror image
    /// ([`Detector::with_mirror_by_appearance`]): `None` by the decoder's score, else by
    /// appearance with this margin.
    mirror_margin: Option<f32>,
    /// Whether an embedding keeps every annotation's query ([`Detector::with_best_of_annotations`]).
    best_of_annotations: bool,
    /// Whether detections carry the head's hidden probability ([`Detector::with_hidden`]).
    hidden: bool,
}

impl Detector {
    /// Loads a `.tack` weights file onto `device`; `backend` names it in error messages.
    pub fn from_weights(bytes: &[u8], device: Device, backend: &str) -> Result<Self, DetectError> {
        let (model, config, meta) = weights::from_bytes(bytes, &device)?;
        Ok(Self::new(model, config, meta, device, backend))
    }

    /// A detector of a model already on `device` (evaluation, training's checks). It searches
    /// each image once, as it is, and whole: on the evaluation suite the mirror search
    /// ([`Self::with_mirror`]) made the trained pretrained-trunk head worse on every
    /// distribution and helped nearest-neighbour matching only where views are far apart
    /// (`weights/README.md`), so every front end leaves it off unless asked.
    pub fn new(
        model: Tack,
        config: TackConfig,
        meta: WeightsMeta,
        device: Device,
        backend: &str,
    ) -> Self {
        Self {
            model,
            device,
            backend: backend.into(),
            rotations: 1,
            mirror: false,
            crop: false,
            footwear: None,
            adaptation: (0, 0.0),
            mirror_margin: (config.cost_volume > 0).then_some(MIRROR_MARGIN),
            best_of_annotations: false,
            hidden: meta.reports_hidden,
            appearance: meta
                .appearance
                .filter(|a| valid(a) && a.weight > 0.0 && config.cost_volume > 0),
            meta,
            config,
        }
    }

    /// Whether detections carry the presence head's probability that the point is hidden
    /// behind the shoe. By default the weights say ([`WeightsMeta::reports_hidden`]: only where
    /// it was measured to tell); the evaluation asks for it always, to measure it.
    pub fn with_hidden(mut self, report: bool) -> Self {
        self.hidden = report;
        self
    }

    /// Refines each detection by appearance: the decoder's heatmap logits plus `weight` times
    /// how much each pixel looks like the annotation ([`crate::model::cost_volume::appearance`],
    /// a cosine in `[−1, 1]`), their soft-argmax taken within `radius` target σ of the
    /// decoder's own estimate. The decoder knows which point it is looking for but places it
    /// coarsely (in the annotated image itself 6.8 px off); the cost volume knows what the
    /// point looks like but not which of the look-alikes it is. So the decoder picks the place
    /// and the appearance the pixel: in the annotated image the click. A weight of 0 is the
    /// decoder alone; the default is the weights' own ([`WeightsMeta::appearance`]), else none.
    /// Needs weights with a cost volume.
    pub fn with_appearance(
        mut self,
        weight: f32,
        radius: f32,
        gate: f32,
    ) -> Result<Self, DetectError> {
        let mut settings = Appearance {
            weight,
            radius,
            gate,
        };
        // An infinite radius (the whole view) as the largest finite one, which JSON can hold.
        settings.radius = settings.radius.min(f32::MAX);
        if !valid(&settings) || radius.is_nan() {
            return Err(DetectError::AppearanceSettings {
                weight,
                radius,
                gate,
            });
        }
        if weight > 0.0 && self.config.cost_volume == 0 {
            return Err(DetectError::NoAppearancePath);
        }
        self.appearance = (weight > 0.0).then_some(settings);
        Ok(self)
    }

    /// Keeps every annotation's cost-volume query in the embedding instead of their mean, so
    /// that each position of a view is compared with the annotation it looks most like (views
    /// of a shoe turned far apart show one point in looks that average to none of them). The
    /// embedding then has K values and a query per annotation (and per rotation); the
    /// detector takes any number of queries. Needs weights with a cost volume.
    pub fn with_best_of_annotations(mut self, best_of: bool) -> Result<Self, DetectError> {
        if best_of && self.config.cost_volume == 0 {
            return Err(DetectError::NoAppearancePath);
        }
        self.best_of_annotations = best_of;
        Ok(self)
    }

    /// Adapts each embedding to its annotations before it is returned: `steps` steps of Adam
    /// at `rate` on the embedding alone, so that the decoder finds every annotated point in its
    /// own image ([`Tack::adapt_embedding`]). Native only: it needs Burn's autodiff, which the
    /// wasm32 builds leave out. 0 steps (the default) is the paper's encoder alone.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn with_adaptation(mut self, steps: usize, rate: f64) -> Self {
        self.adaptation = (steps, rate);
        self
    }

    /// Embeds and detects at `n` in-plane rotations of the model input, evenly around the
    /// circle ([`rotation::angles`]): an embedding is the mean over every annotation at every
    /// rotation, and each image is decoded at every rotation, keeping the detection with the
    /// highest [`Detection::score`]. A net that learnt upright views then finds points at any
    /// roll, at `n` times the work. 1 (the default) is the plain pipeline.
    pub fn with_rotations(mut self, n: usize) -> Self {
        self.rotations = n.max(1);
        self
    }

    /// Also searches each image mirrored left to right, mapped back to the image as it is. With
    /// weights that have a cost volume it keeps the mirrored detection where it looks more like
    /// the annotation by [`MIRROR_MARGIN`] ([`Self::with_mirror_by_appearance`]); without one,
    /// the one with the higher [`Detection::score`]. The far side of a shoe
    /// seen from the other direction looks close to a mirror image of the near side, so a
    /// network that matches what a part looks like finds the wrong end there; in the mirrored
    /// image the part looks as it did when it was annotated. Twice the decoder's work.
    pub fn with_mirror(mut self, mirror: bool) -> Self {
        self.mirror = mirror;
        self
    }

    /// Picks between an image and its mirror image by what the annotation looks like rather
    /// than by the decoder's score: the mirrored search's detection wins when the cost volume's
    /// cosine to the annotation near it ([`cost_volume::appearance`], the best within 2 target σ)
    /// beats the unmirrored one's by more than `margin`. On a shoe's other side the decoder is
    /// often as sure of the wrong end as of the right one, while the mirrored view's match to
    /// what was clicked is what nearest-neighbour matching finds the other side by. `None`
    /// is the score (the only rule for weights without a cost volume, which refuse a margin);
    /// weights with one start at [`MIRROR_MARGIN`]. Does nothing without the mirror search.
    pub fn with_mirror_by_appearance(mut self, margin: Option<f32>) -> Result<Self, DetectError> {
        if let Some(m) = margin {
            if !m.is_finite() {
                return Err(DetectError::MirrorMargin(m));
            }
            if self.config.cost_volume == 0 {
                return Err(DetectError::NoAppearancePath);
            }
        }
        self.mirror_margin = margin;
        Ok(self)
    }

    /// Looks at each image twice: once whole, to find the shoe (the footwear detector's box,
    /// [`Self::with_footwear`], else the network's own segmentation), then in a window around
    /// it at the model's aspect ([`crop`]), so a shoe
    /// that fills a fifth of a photo fills most of the model's view. An annotation's window
    /// also contains its click. Images where the segmentation finds no shoe, or where it
    /// already fills most of the frame, are looked at whole. Detections and their heatmaps are
    /// in the whole image's pixels either way.
    pub fn with_crop(mut self, crop: bool) -> Self {
        self.crop = crop;
        self
    }

    /// Lets the crop ([`Self::with_crop`]) take its window around the footwear detector's best
    /// box (in an annotated image, the best one holding the click) where it finds one, and
    /// around the segmentation's shoe only where it finds none. On rendered photo-like views
    /// the two together find the shoe's box more often than the segmentation alone (`tack
    /// eval-shoes`, `weights/README.md`).
    pub fn with_footwear(mut self, footwear: Option<footwear::FootwearDetector>) -> Self {
        self.footwear = footwear;
        self
    }

    /// Crops around the shoe from now on, by `footwear`'s boxes first ([`Self::with_crop`],
    /// [`Self::with_footwear`]): the page's switch once a whole photo arrives and the detector
    /// has been fetched.
    pub fn crop_by(&mut self, footwear: footwear::FootwearDetector) {
        self.crop = true;
        self.footwear = Some(footwear);
    }

    /// The footwear detector the crop uses, if any.
    pub fn footwear(&self) -> Option<&footwear::FootwearDetector> {
        self.footwear.as_ref()
    }

    /// The device the model runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Whether each image is cropped around the shoe first.
    pub fn crop(&self) -> bool {
        self.crop
    }

    /// The appearance refinement, if any.
    pub fn appearance(&self) -> Option<Appearance> {
        self.appearance
    }

    /// Whether each image is also searched mirrored.
    pub fn mirror(&self) -> bool {
        self.mirror
    }

    /// The network's configuration.
    pub fn config(&self) -> &TackConfig {
        &self.config
    }

    /// What the weights file says about its training.
    pub fn meta(&self) -> &WeightsMeta {
        &self.meta
    }

    /// The backend's name.
    pub fn backend(&self) -> &str {
        &self.backend
    }

    fn input(&self) -> (usize, usize) {
        (self.config.width, self.config.height)
    }

    fn tensor(&self, planar: Vec<f32>, channels: usize) -> Tensor<4> {
        let (w, h) = self.input();
        Tensor::from_data(TensorData::new(planar, [1, channels, h, w]), &self.device)
    }

    /// The task embedding of one or more annotations of the same keypoint: the mean of their
    /// encodings (Eq. 1), `K` values.
    pub async fn embed(&self, annotations: &[Annotation<'_>]) -> Result<Vec<f32>, DetectError> {
        let whole = self.embed_views(annotations).await?;
        if !self.crop {
            return Ok(whole);
        }
        let images: Vec<&PlanarRgb> = annotations.iter().map(|a| a.image).collect();
        let clicks: Vec<_> = annotations
            .iter()
            .map(|a| Some(Point2::new(a.x, a.y)))
            .collect();
        let regions = self.shoe_regions(&whole, &images, &clicks).await?;
        let crops: Vec<Option<PlanarRgb>> = regions
            .iter()
            .zip(&images)
            .map(|(r, image)| r.map(|r| image.crop(&r)))
            .collect();
        let cropped: Vec<Annotation<'_>> = annotations
            .iter()
            .zip(regions.iter().zip(&crops))
            .map(|(a, pair)| match pair {
                (Some(region), Some(image)) if region.contains(Point2::new(a.x, a.y)) => {
                    let p = region.to_window(Point2::new(a.x, a.y));
                    Annotation {
                        image,
                        x: p.x,
                        y: p.y,
                    }
                }
                _ => *a,
            })
            .collect();
        self.embed_views(&cropped).await
    }

    /// [`Self::embed`] of the annotated images as they are.
    async fn embed_views(&self, annotations: &[Annotation<'_>]) -> Result<Vec<f32>, DetectError> {
        if annotations.is_empty() {
            return Err(DetectError::NoAnnotations);
        }
        let (w, h) = self.input();
        let mut images = Vec::with_capacity(annotations.len());
        let mut targets = Vec::with_capacity(annotations.len());
        for (index, a) in annotations.iter().enumerate() {
            a.check(index)?;
            let (width, height) = (a.image.width(), a.image.height());
            let letterbox = Letterbox::fit((width, height), (w, h));
            let rgb = letterbox.rgb(a.image.planar());
            let p = letterbox.to_model(Point2::new(a.x, a.y));
            for angle in rotation::angles(self.rotations) {
                let q = rotation::rotate_point(p, w, h, angle);
                let target =
                    gaussian_target(w, h, q.x as f32, q.y as f32, target_sigma(&self.config));
                images.push(self.tensor(rotation::rotate_planes(&rgb, w, h, angle, 0.0), 3));
                targets.push(self.tensor(target, 1));
            }
        }
        let (images, targets) = (Tensor::cat(images, 0), Tensor::cat(targets, 0));
        let embedding = if self.best_of_annotations {
            cost_volume::keeping_queries(
                self.model.encode(images.clone(), targets.clone()),
                self.config.embedding_size,
            )
        } else {
            self.model.task_embedding(images.clone(), targets.clone())
        };
        let embedding = match self.adaptation {
            #[cfg(not(target_arch = "wasm32"))]
            (steps @ 1.., rate) => self
                .model
                .adapt_embedding(embedding, images, targets, steps, rate),
            _ => embedding,
        };
        self.read(embedding).await
    }

    /// Finds the embedded keypoint in `image`.
    pub async fn detect(
        &self,
        embedding: &[f32],
        image: &PlanarRgb,
    ) -> Result<Detection, DetectError> {
        let mut found = self.detect_many(embedding, &[image]).await?;
        Ok(found.remove(0))
    }

    /// Finds the embedded keypoint in each of `images` (one decoder pass over all of them,
    /// two with [`Self::with_crop`]).
    pub async fn detect_many(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> Result<Vec<Detection>, DetectError> {
        self.detect_many_near(embedding, images, &vec![None; images.len()])
            .await
    }

    /// [`Self::detect_many`] where `clicks[i]`, if any, is a point annotated in image `i`:
    /// with the crop, that image's window holds it, as the annotation's own window did when it
    /// was embedded. (Without it, an annotated photo is looked at around the shoe's box alone,
    /// which may leave the click out where the box is wrong.)
    pub async fn detect_many_near(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
        clicks: &[Option<Point2<f64>>],
    ) -> Result<Vec<Detection>, DetectError> {
        self.check_embedding(embedding)?;
        if !self.crop || images.is_empty() {
            return self.search(embedding, images).await;
        }
        if clicks.len() != images.len() {
            return Err(DetectError::Detection(format!(
                "{} clicks for {} images",
                clicks.len(),
                images.len()
            )));
        }
        let regions = self.shoe_regions(embedding, images, clicks).await?;
        let crops: Vec<Option<PlanarRgb>> = regions
            .iter()
            .zip(images)
            .map(|(r, image)| r.map(|r| image.crop(&r)))
            .collect();
        let views: Vec<&PlanarRgb> = crops
            .iter()
            .zip(images)
            .map(|(c, image)| c.as_ref().unwrap_or(image))
            .collect();
        let found = self.search(embedding, &views).await?;
        found
            .into_iter()
            .zip(regions.iter().zip(images))
            .map(|(d, (region, image))| match region {
                None => Ok(d),
                Some(region) => {
                    let whole = Letterbox::fit((image.width(), image.height()), self.input());
                    let heatmap = crop::paste(&d.heatmap, *region, whole.scaled, whole.source)
                        .map_err(|e| DetectError::Backend {
                            backend: "model".into(),
                            message: e.to_string(),
                        })?;
                    Ok(Detection {
                        point: region.to_image(d.point),
                        unmirrored: region.to_image(d.unmirrored),
                        heatmap,
                        letterbox: whole,
                        ..d
                    })
                }
            })
            .collect()
    }

    /// Finds each of `embeddings` in `image` with one pass of the image network (a video
    /// frame's keypoints, [`track`]), looking only at `window` of the image when given. The
    /// window is seen at the scale the whole image is: its model input is its share of the
    /// frame's, sides rounded up to what the network takes, so a window a quarter of the frame
    /// costs about a quarter of a whole pass and finds what the whole pass would near its
    /// middle. Detections and heatmaps are in the whole image's pixels, in `embeddings`' order.
    pub async fn detect_points(
        &self,
        embeddings: &[Vec<f32>],
        image: &PlanarRgb,
        window: Option<crop::Region>,
    ) -> Result<Vec<Detection>, DetectError> {
        for e in embeddings {
            self.check_embedding(e)?;
            if e.len() != embeddings[0].len() {
                return Err(DetectError::EmbeddingSize {
                    expected: embeddings[0].len(),
                    got: e.len(),
                });
            }
        }
        if embeddings.is_empty() {
            return Ok(Vec::new());
        }
        let whole = Letterbox::fit((image.width(), image.height()), self.input());
        let cropped = window.map(|r| image.crop(&r));
        let region = window.map(|r| crop::Region {
            width: cropped.as_ref().map_or(r.width, PlanarRgb::width),
            height: cropped.as_ref().map_or(r.height, PlanarRgb::height),
            ..r
        });
        let seen = cropped.as_ref().unwrap_or(image);
        let letterbox = match region {
            None => whole,
            Some(r) => {
                let (sx, sy) = whole.scale();
                let step = self.input_multiple();
                let side = |length: usize, scale: f64, limit: usize| {
                    ((length as f64 * scale).ceil() as usize)
                        .div_ceil(step)
                        .max(1)
                        .saturating_mul(step)
                        .min(limit)
                };
                let (w, h) = self.input();
                Letterbox::fit(
                    (r.width, r.height),
                    (side(r.width, sx, w), side(r.height, sy, h)),
                )
            }
        };
        let (tw, th) = letterbox.target;
        let k = embeddings[0].len();
        let rows = embeddings.len();
        let c = Tensor::from_data(
            TensorData::new(embeddings.concat(), [rows, k]),
            &self.device,
        );
        let input = Tensor::from_data(
            TensorData::new(letterbox.rgb(seen.planar()), [1, 3, th, tw]),
            &self.device,
        );
        let out = self.model.decode(c, input);
        let logits = self.read(out.heatmap).await?;
        let visibility = match out.visibility {
            Some(v) => Some(self.read(v).await?),
            None => None,
        };
        let sigma = target_sigma(&self.config);
        logits
            .chunks_exact(tw * th)
            .enumerate()
            .map(|(i, map)| {
                let mut d = detection(map, letterbox, sigma)?;
                (d.presence, d.hidden) = presence_of(visibility.as_deref(), i, self.hidden);
                d.found = d
                    .presence
                    .zip(self.meta.found_threshold)
                    .map(|(v, t)| v >= t);
                let Some(region) = region else {
                    return Ok(d);
                };
                let heatmap =
                    crop::paste(&d.heatmap, region, whole.scaled, whole.source).map_err(|e| {
                        DetectError::Backend {
                            backend: "model".into(),
                            message: e.to_string(),
                        }
                    })?;
                let point = region.to_image(d.point);
                Ok(Detection {
                    point,
                    unmirrored: point,
                    heatmap,
                    letterbox: whole,
                    ..d
                })
            })
            .collect()
    }

    /// What the model input's sides must be a multiple of: the pretrained trunk's stride, or
    /// the U-Net's total downsampling.
    fn input_multiple(&self) -> usize {
        match self.config.trunk {
            crate::model::Trunk::Objectron | crate::model::Trunk::ObjectronNearest => {
                crate::model::objectron::STRIDE
            }
            _ => self.config.stem_stride << self.config.stages,
        }
    }

    /// The window around the shoe in each image ([`crop::window_around`] the footwear
    /// detector's box, else [`Self::segmented_boxes`]'); `include[i]` is a point the window of
    /// image `i` must contain.
    async fn shoe_regions(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
        include: &[Option<Point2<f64>>],
    ) -> Result<Vec<Option<crop::Region>>, DetectError> {
        let (w, h) = self.input();
        let aspect = w as f64 / h as f64;
        let found = match &self.footwear {
            Some(f) => f.find(images).await?,
            None => vec![Vec::new(); images.len()],
        };
        let mut shoes: Vec<Option<[f64; 4]>> = found
            .iter()
            .zip(include)
            .map(|(boxes, point)| {
                boxes
                    .iter()
                    .find(|b| point.is_none_or(|p| b.contains(p.x, p.y)))
                    .map(|b| b.edges)
            })
            .collect();
        // The segmentation's decoder pass only for the images the footwear detector left.
        let left: Vec<usize> = (0..images.len()).filter(|&i| shoes[i].is_none()).collect();
        if !left.is_empty() {
            let unboxed: Vec<&PlanarRgb> = left.iter().map(|&i| images[i]).collect();
            let segmented = self.segmented_boxes(embedding, &unboxed).await?;
            for (i, shoe) in left.into_iter().zip(segmented) {
                shoes[i] = shoe;
            }
        }
        Ok(shoes
            .into_iter()
            .zip(images.iter().zip(include))
            .map(|(shoe, (image, point))| {
                crop::window_around(shoe?, (image.width(), image.height()), *point, aspect)
            })
            .collect())
    }

    /// One decoder pass over `images` (at least one), each letterboxed whole into the model
    /// input, with their letterboxes.
    fn decode_whole(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> (Vec<Letterbox>, crate::model::DecoderOutput) {
        let letterboxes: Vec<Letterbox> = images
            .iter()
            .map(|image| Letterbox::fit((image.width(), image.height()), self.input()))
            .collect();
        let inputs: Vec<Tensor<4>> = images
            .iter()
            .zip(&letterboxes)
            .map(|(image, lb)| self.tensor(lb.rgb(image.planar()), 3))
            .collect();
        let k = embedding.len();
        let c = Tensor::from_data(TensorData::new(embedding.to_vec(), [1, k]), &self.device);
        (letterboxes, self.model.decode(c, Tensor::cat(inputs, 0)))
    }

    /// The box of the shoe in each image (edges in its pixels, [`crop::mask_box`]) from the
    /// segmentation of one decoder pass over the images as they are, letterboxed whole; `None`
    /// where too little of an image is shoe.
    pub async fn segmented_boxes(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> Result<Vec<Option<[f64; 4]>>, DetectError> {
        Ok(self
            .segmented(embedding, images)
            .await?
            .into_iter()
            .map(|(shoe, grid, image)| crop::mask_box(&shoe, grid, image))
            .collect())
    }

    /// Each image's segmentation from one decoder pass over the images letterboxed whole: the
    /// cells called shoe over the part of the model input the image fills, that grid's size,
    /// and the image's.
    async fn segmented(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> Result<Vec<(Vec<bool>, (usize, usize), (usize, usize))>, DetectError> {
        self.check_embedding(embedding)?;
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let (w, h) = self.input();
        let (letterboxes, out) = self.decode_whole(embedding, images);
        let logits = self.read(out.segmentation).await?;
        Ok(logits
            .chunks_exact(w * h)
            .zip(&letterboxes)
            .map(|(map, lb)| {
                let shoe = lb.image_part(map).into_iter().map(|logit| logit > 0.0);
                (shoe.collect(), lb.scaled, lb.source)
            })
            .collect())
    }

    /// The box of the shoe in each image from the segmentation of its [`crop::tiles`] (one
    /// decoder pass over them all): the box of the tile with the most cells called shoe, found
    /// there as [`Self::segmented_boxes`] finds an image's, in the image's pixels. A shoe small
    /// in a whole photo is seen at twice the scale, and whole in some tile; `None` where no
    /// tile has enough shoe.
    pub async fn tiled_boxes(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> Result<Vec<Option<[f64; 4]>>, DetectError> {
        let layouts: Vec<Vec<crop::Region>> = images
            .iter()
            .map(|image| crop::tiles((image.width(), image.height())))
            .collect();
        let cut: Vec<PlanarRgb> = images
            .iter()
            .zip(&layouts)
            .flat_map(|(image, tiles)| tiles.iter().map(|t| image.crop(t)))
            .collect();
        let refs: Vec<&PlanarRgb> = cut.iter().collect();
        let mut segmented = self.segmented(embedding, &refs).await?.into_iter();
        Ok(layouts
            .iter()
            .map(|tiles| {
                let found: Vec<_> = segmented.by_ref().take(tiles.len()).collect();
                tiles
                    .iter()
                    .zip(found)
                    .filter_map(|(t, (shoe, grid, size))| {
                        let cells = shoe.iter().filter(|&&s| s).count();
                        let b = crop::mask_box(&shoe, grid, size)?;
                        let (x, y) = (t.x as f64, t.y as f64);
                        Some((cells, [b[0] + x, b[1] + y, b[2] + x, b[3] + y]))
                    })
                    .max_by_key(|&(cells, _)| cells)
                    .map(|(_, b)| b)
            })
            .collect())
    }

    /// The box of the shoe in each image read off the cost volume instead of the segmentation
    /// (issue 42's "the appearance path's own correlation peak as the region"): one decoder
    /// pass over the images letterboxed whole, the mean cosine map to the annotation
    /// ([`cost_volume::appearance`]) over the part of the input each image fills, and the box
    /// of its [`crop::peak_region`] at each of `drops`, in the image's pixels. Indexed
    /// `[drop][image]`; `None` where the region has too few cells ([`crop::mask_box`]). Weights
    /// without a cost volume cannot say.
    pub async fn correlation_boxes(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
        drops: &[f32],
    ) -> Result<Vec<Vec<Option<[f64; 4]>>>, DetectError> {
        self.check_embedding(embedding)?;
        let (w, h) = self.input();
        let mut maps = Vec::with_capacity(images.len());
        if !images.is_empty() {
            let (letterboxes, out) = self.decode_whole(embedding, images);
            let cosines = out.cosines.ok_or(DetectError::NoAppearancePath)?;
            let looks = self.read(cost_volume::appearance(cosines, [h, w])).await?;
            for (map, lb) in looks.chunks_exact(w * h).zip(&letterboxes) {
                maps.push((lb.image_part(map), lb.scaled, lb.source));
            }
        }
        Ok(drops
            .iter()
            .map(|&drop| {
                maps.iter()
                    .map(|(map, grid, size)| {
                        crop::mask_box(&crop::peak_region(map, *grid, drop), *grid, *size)
                    })
                    .collect()
            })
            .collect())
    }

    /// Refuses an embedding of the wrong size or with a value that is not finite. With a cost
    /// volume it may carry more than one query ([`Self::with_best_of_annotations`]).
    fn check_embedding(&self, embedding: &[f32]) -> Result<(), DetectError> {
        let k = self.config.embedding_len();
        let (plain, query) = (self.config.embedding_size, 3 * self.config.cost_volume);
        let queries =
            embedding.len() > k && query > 0 && (embedding.len() - plain).is_multiple_of(query);
        if embedding.len() != k && !queries {
            return Err(DetectError::EmbeddingSize {
                expected: k,
                got: embedding.len(),
            });
        }
        if embedding.iter().any(|v| !v.is_finite()) {
            return Err(DetectError::EmbeddingNotFinite);
        }
        Ok(())
    }

    /// [`Self::detect_many`] in the images as they are: each at every rotation (and mirrored),
    /// the most confident answer kept.
    async fn search(
        &self,
        embedding: &[f32],
        images: &[&PlanarRgb],
    ) -> Result<Vec<Detection>, DetectError> {
        let k = embedding.len();
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let (w, h) = self.input();
        let mirrors: &[bool] = if self.mirror {
            &[false, true]
        } else {
            &[false]
        };
        let searches: Vec<(f64, bool)> = rotation::angles(self.rotations)
            .into_iter()
            .flat_map(|angle| mirrors.iter().map(move |&m| (angle, m)))
            .collect();
        let mut inputs = Vec::with_capacity(images.len() * searches.len());
        let mut letterboxes = Vec::with_capacity(images.len());
        for image in images {
            let letterbox = Letterbox::fit((image.width(), image.height()), (w, h));
            let rgb = letterbox.rgb(image.planar());
            let flipped = self.mirror.then(|| rotation::mirror_planes(&rgb, w));
            for &(angle, mirrored) in &searches {
                let seen = match (&flipped, mirrored) {
                    (Some(flipped), true) => flipped,
                    _ => &rgb,
                };
                inputs.push(self.tensor(rotation::rotate_planes(seen, w, h, angle, 0.0), 3));
            }
            letterboxes.push(letterbox);
        }
        let c = Tensor::from_data(TensorData::new(embedding.to_vec(), [1, k]), &self.device);
        let out = self.model.decode(c, Tensor::cat(inputs, 0));
        let logits = self.read(out.heatmap).await?;
        // The mirror search's margin, when it picks by appearance.
        let margin = self.mirror_margin.filter(|_| self.mirror);
        let looks = match out.cosines {
            Some(cosines) if self.appearance.is_some() || margin.is_some() => {
                Some(self.read(cost_volume::appearance(cosines, [h, w])).await?)
            }
            _ => None,
        };
        let visibility = match out.visibility {
            Some(v) => Some(self.read(v).await?),
            None => None,
        };
        let threshold = self.meta.found_threshold;
        let sigma = target_sigma(&self.config);
        let mut found = Vec::with_capacity(images.len());
        for (i, (maps, letterbox)) in logits
            .chunks_exact(w * h * searches.len())
            .zip(letterboxes)
            .enumerate()
        {
            // The most confident detection of each side of the mirror, with how much it
            // looks like the annotation (when the mirror search picks by appearance).
            let mut best: [Option<(Detection, f32)>; 2] = [None, None];
            for (j, (map, &(angle, mirrored))) in
                maps.chunks_exact(w * h).zip(&searches).enumerate()
            {
                // Back into the image's frame; what the rotated input did not cover is as
                // unlikely as the least likely pixel (and looks like nothing).
                let upright = |map: &[f32], fill: f32| {
                    let turned = rotation::rotate_plane(map, w, h, -angle, fill);
                    if mirrored {
                        rotation::mirror_planes(&turned, w)
                    } else {
                        turned
                    }
                };
                let low = map.iter().copied().fold(f32::INFINITY, f32::min);
                let mut candidate = detection(&upright(map, low), letterbox, sigma)?;
                let looks = looks.as_ref().map(|looks| {
                    let k = i * searches.len() + j;
                    upright(&looks[k * w * h..(k + 1) * w * h], -1.0)
                });
                if let (Some(looks), Some(settings)) = (&looks, self.appearance) {
                    candidate.refine(looks, settings, sigma)?;
                }
                let look = match (&looks, margin) {
                    (Some(looks), Some(_)) => candidate.look(looks, sigma),
                    _ => 0.0,
                };
                candidate.mirrored = mirrored;
                (candidate.presence, candidate.hidden) =
                    presence_of(visibility.as_deref(), i * searches.len() + j, self.hidden);
                candidate.found = candidate.presence.zip(threshold).map(|(v, t)| v >= t);
                let side = &mut best[usize::from(mirrored)];
                if side.as_ref().is_none_or(|(b, _)| candidate.score > b.score) {
                    *side = Some((candidate, look));
                }
            }
            let [plain, flipped] = best;
            let (plain, plain_look) = plain.expect("at least one unmirrored search");
            let unmirrored = plain.point;
            let mut pick = match (flipped, margin) {
                (Some((f, look)), Some(margin)) if look > plain_look + margin => f,
                (Some((f, _)), None) if f.score > plain.score => f,
                _ => plain,
            };
            pick.unmirrored = unmirrored;
            found.push(pick);
        }
        Ok(found)
    }

    async fn read<const D: usize>(&self, t: Tensor<D>) -> Result<Vec<f32>, DetectError> {
        let fail = |message: String| DetectError::Backend {
            backend: self.backend.clone(),
            message,
        };
        t.into_data_async()
            .await
            .map_err(|e| fail(format!("{e:?}")))?
            .try_to_vec::<f32>()
            .map_err(|e| fail(format!("{e:?}")))
    }
}

/// The detection from the model-input logits: the heatmap is cropped to the letterbox's image
/// area, the soft-argmax taken there and mapped to the image's pixels.
fn detection(logits: &[f32], letterbox: Letterbox, sigma: f32) -> Result<Detection, DetectError> {
    let (cw, ch) = letterbox.scaled;
    let (ox, oy) = letterbox.offset;
    let cropped = letterbox.image_part(logits);
    let heatmap = Heatmap::new(cw, ch, cropped).map_err(|e| DetectError::Backend {
        backend: "model".into(),
        message: e.to_string(),
    })?;
    let (x, y) = heatmap.soft_argmax();
    let score = score_at(&heatmap, x, y, sigma);
    let point = letterbox.to_source(Point2::new(x + ox as f64, y + oy as f64));
    Ok(Detection {
        point,
        score,
        heatmap,
        letterbox,
        mirrored: false,
        unmirrored: point,
        presence: None,
        hidden: None,
        found: None,
    })
}

/// Image `i`'s presence and hidden probabilities from the presence head's logits, two per image
/// ([`crate::model::visibility::FOUND`], [`crate::model::visibility::HIDDEN`]); the hidden one
/// only when it is to be reported.
fn presence_of(logits: Option<&[f32]>, i: usize, hidden: bool) -> (Option<f64>, Option<f64>) {
    use crate::model::visibility::{FOUND, HIDDEN};
    match logits {
        Some(v) => (
            Some(sigmoid(v[2 * i + FOUND])),
            hidden.then(|| sigmoid(v[2 * i + HIDDEN])),
        ),
        None => (None, None),
    }
}

/// Whether appearance settings are usable: a finite weight ≥ 0, a radius ≥ 0 (infinite: the
/// whole view), a gate that a cosine can reach.
fn valid(a: &Appearance) -> bool {
    a.weight.is_finite() && a.weight >= 0.0 && a.radius >= 0.0 && (-1.0..=1.0).contains(&a.gate)
}

impl Detection {
    /// How much this detection looks like the annotation: the best of `looks` (the appearance
    /// map at the model input, upright like the logits) within 2 target σ of the point.
    fn look(&self, looks: &[f32], sigma: f32) -> f32 {
        let (w, h) = self.letterbox.target;
        let p = self.letterbox.to_model(self.point);
        crate::heatmap::disc(w, h, p.x, p.y, 2.0 * f64::from(sigma))
            .into_iter()
            .map(|k| looks[k])
            .fold(-1.0, f32::max)
    }

    /// [`Detector::with_appearance`] on this detection: `looks` is the appearance map at the
    /// model input, upright like the logits its heatmap came from.
    fn refine(
        &mut self,
        looks: &[f32],
        settings: Appearance,
        sigma: f32,
    ) -> Result<(), DetectError> {
        let (w, _) = self.letterbox.target;
        let (cw, ch) = self.letterbox.scaled;
        let (ox, oy) = self.letterbox.offset;
        let fused: Vec<f32> = (0..ch)
            .flat_map(|y| (0..cw).map(move |x| (x, y)))
            .zip(self.heatmap.logits())
            .map(|((x, y), &p)| p + settings.weight * looks[(oy + y) * w + ox + x])
            .collect();
        let fused = Heatmap::new(cw, ch, fused).map_err(|e| DetectError::Backend {
            backend: "model".into(),
            message: e.to_string(),
        })?;
        let (x0, y0) = self.heatmap.soft_argmax();
        let radius = f64::from(settings.radius) * f64::from(sigma);
        let best = crate::heatmap::disc(cw, ch, x0, y0, radius)
            .into_iter()
            .map(|k| looks[(oy + k / cw) * w + ox + k % cw])
            .fold(f32::NEG_INFINITY, f32::max);
        if best < settings.gate {
            return Ok(());
        }
        let (x, y) = fused.soft_argmax_within(x0, y0, radius);
        self.score = score_at(&self.heatmap, x, y, sigma);
        self.point = self
            .letterbox
            .to_source(Point2::new(x + ox as f64, y + oy as f64));
        self.unmirrored = self.point;
        Ok(())
    }
}

/// The paper's detection score at `(x, y)`: the heatmap's probability within 2σ of it.
fn score_at(heatmap: &Heatmap, x: f64, y: f64, sigma: f32) -> f64 {
    let width = heatmap.width();
    let radius = 2.0 * f64::from(sigma);
    heatmap
        .softmax()
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            let (dx, dy) = ((k % width) as f64 - x, (k / width) as f64 - y);
            dx * dx + dy * dy <= radius * radius
        })
        .map(|(_, p)| f64::from(*p))
        .sum()
}

/// `1 / (1 + e^{−x})`, in f64.
fn sigmoid(logit: f32) -> f64 {
    1.0 / (1.0 + (-f64::from(logit)).exp())
}

#[cfg(test)]
mod tests {
    use super::image::tests::gradient;
    use super::*;
    use crate::model::tests::tiny_config;

    fn block<T>(f: impl std::future::Future<Output = T>) -> T {
        futures_lite::future::block_on(f)
    }

    fn detector() -> Detector {
        let dev = Device::flex();
        let config = tiny_config();
        let model = config.init(&dev).unwrap();
        let bytes = weights::to_bytes(&model, &config, &WeightsMeta::default()).unwrap();
        Detector::from_weights(&bytes, dev, "flex").unwrap()
    }

    #[test]
    fn found_is_the_presence_against_the_weights_threshold() {
        // The same weights with a presence head: no threshold says nothing, a threshold of 0
        // finds every point, one above 1 none; the point and score do not depend on it. The
        // hidden probability is there where the weights report it, or where asked for.
        let dev = Device::flex();
        let config = TackConfig::new()
            .with_trunk(crate::model::Trunk::Objectron)
            .with_width(64)
            .with_height(48)
            .with_base_channels(8)
            .with_mlp_hidden(16)
            .with_visibility(true);
        let model = config.init(&dev).unwrap();
        let image = gradient(80, 60);
        let detect_with = |threshold: Option<f64>, reports_hidden: bool, asked: bool| {
            let meta = WeightsMeta {
                found_threshold: threshold,
                reports_hidden,
                ..WeightsMeta::default()
            };
            let bytes = weights::to_bytes(&model, &config, &meta).unwrap();
            let mut det = Detector::from_weights(&bytes, dev.clone(), "flex").unwrap();
            if asked {
                det = det.with_hidden(true);
            }
            let embedding = block(det.embed(&[Annotation {
                image: &image,
                x: 40.0,
                y: 30.0,
            }]))
            .unwrap();
            block(det.detect(&embedding, &image)).unwrap()
        };
        let detect = |threshold| detect_with(threshold, true, false);
        let (none, all, nothing) = (detect(None), detect(Some(0.0)), detect(Some(1.01)));
        for p in [none.presence.unwrap(), none.hidden.unwrap()] {
            assert!((0.0..=1.0).contains(&p), "{p}");
        }
        let quiet = detect_with(None, false, false);
        assert_eq!((quiet.presence, quiet.hidden), (none.presence, None));
        assert_eq!(detect_with(None, false, true).hidden, none.hidden);
        assert_eq!(
            (none.found, all.found, nothing.found),
            (None, Some(true), Some(false))
        );
        assert_eq!((all.point, all.score), (nothing.point, nothing.score));
        assert_eq!(nothing.record().found, Some(false));
        // Weights without a head cannot tell.
        assert_eq!(detect_without_head(), (None, None));
    }

    fn detect_without_head() -> (Option<f64>, Option<bool>) {
        let det = detector();
        let image = gradient(80, 60);
        let embedding = block(det.embed(&[Annotation {
            image: &image,
            x: 40.0,
            y: 30.0,
        }]))
        .unwrap();
        let d = block(det.detect(&embedding, &image)).unwrap();
        (d.presence, d.found)
    }

    #[test]
    fn with_rotations_a_quarter_turned_image_gives_the_quarter_turned_answer() {
        // A square model input, so a quarter turn permutes pixels exactly.
        // Seeded, with an MLP wide enough that the embedding varies with the input.
        let dev = Device::flex();
        dev.seed(7);
        let config = tiny_config()
            .with_width(16)
            .with_height(16)
            .with_mlp_hidden(32);
        let model = config.init(&dev).unwrap();
        let plain = Detector::new(
            model.clone(),
            config.clone(),
            WeightsMeta::default(),
            dev.clone(),
            "flex",
        );
        let turned =
            Detector::new(model, config, WeightsMeta::default(), dev, "flex").with_rotations(4);
        let image = gradient(16, 16);
        // The image turned a quarter clockwise: (x, y) → (15 − y, x).
        let mut planar = vec![0.0; 3 * 256];
        for c in 0..3 {
            for y in 0..16 {
                for x in 0..16 {
                    planar[c * 256 + x * 16 + (15 - y)] = image.planar()[c * 256 + y * 16 + x];
                }
            }
        }
        let quarter = PlanarRgb::from_planar(16, 16, planar).unwrap();
        let at = |det: &Detector, img: &PlanarRgb, x: f64, y: f64| {
            block(det.embed(&[Annotation { image: img, x, y }])).unwrap()
        };
        let e = at(&turned, &image, 4.0, 11.0);
        let e_quarter = at(&turned, &quarter, 15.0 - 11.0, 4.0);
        for (a, b) in e.iter().zip(&e_quarter) {
            assert!((a - b).abs() < 1e-4, "{e:?} vs {e_quarter:?}");
        }
        assert_ne!(e, at(&plain, &image, 4.0, 11.0));
        let d = block(turned.detect(&e, &image)).unwrap();
        let d_quarter = block(turned.detect(&e, &quarter)).unwrap();
        let expected = Point2::new(15.0 - d.point.y, d.point.x);
        assert!(
            (d_quarter.point - expected).norm() < 1e-3,
            "{} vs {expected}",
            d_quarter.point
        );
        assert!((d.score - d_quarter.score).abs() < 1e-4);
        // One rotation is the plain pipeline.
        let one = Detector::new(
            tiny_config().init(&Device::flex()).unwrap(),
            tiny_config(),
            WeightsMeta::default(),
            Device::flex(),
            "flex",
        );
        let img = gradient(20, 15);
        let e1 = at(&one, &img, 3.0, 4.0);
        let same = Detector::new(
            one.model.clone(),
            tiny_config(),
            WeightsMeta::default(),
            Device::flex(),
            "flex",
        )
        .with_rotations(1);
        assert_eq!(e1, at(&same, &img, 3.0, 4.0));
        assert_eq!(
            block(one.detect(&e1, &img)).unwrap().point,
            block(same.detect(&e1, &img)).unwrap().point
        );
    }

    #[test]
    fn with_mirror_a_mirrored_image_gives_the_mirrored_answer() {
        // The search covers the image and its mirror image, so searching the mirrored image
        // covers the same two and must find the mirrored point, flagged the other way.
        let dev = Device::flex();
        dev.seed(11);
        let config = tiny_config().with_mlp_hidden(32);
        let model = config.init(&dev).unwrap();
        let det = Detector::new(model, config, WeightsMeta::default(), dev, "flex");
        let det = det.with_mirror(true);
        let image = gradient(20, 15);
        let flipped =
            PlanarRgb::from_planar(20, 15, rotation::mirror_planes(image.planar(), 20)).unwrap();
        let e = block(det.embed(&[Annotation {
            image: &image,
            x: 5.0,
            y: 7.0,
        }]))
        .unwrap();
        let d = block(det.detect(&e, &image)).unwrap();
        let d_flipped = block(det.detect(&e, &flipped)).unwrap();
        let expected = Point2::new(19.0 - d.point.x, d.point.y);
        assert!(
            (d_flipped.point - expected).norm() < 1e-3,
            "{} vs {expected}",
            d_flipped.point
        );
        assert!((d.score - d_flipped.score).abs() < 1e-5);
        assert_ne!(d.mirrored, d_flipped.mirrored);
        // Without the mirror, no detection is flagged.
        let plain = Detector::new(
            det.model.clone(),
            det.config.clone(),
            WeightsMeta::default(),
            Device::flex(),
            "flex",
        );
        let as_is = block(plain.detect(&e, &image)).unwrap();
        assert!(!as_is.mirrored);
        assert_eq!(as_is.unmirrored, as_is.point);
        // The search remembers what the plain pipeline finds.
        assert_eq!(d.unmirrored, as_is.point);
    }

    #[test]
    fn with_crop_detections_are_in_the_whole_images_pixels() {
        // Whatever window the untrained segmentation picks, a detection is a point of the whole
        // image with a heatmap over all of it, of the size the plain pipeline gives.
        let dev = Device::flex();
        dev.seed(3);
        let config = tiny_config().with_mlp_hidden(32);
        let model = config.init(&dev).unwrap();
        let plain = Detector::new(model, config, WeightsMeta::default(), dev, "flex");
        let cropping = Detector::new(
            plain.model.clone(),
            plain.config.clone(),
            WeightsMeta::default(),
            Device::flex(),
            "flex",
        )
        .with_crop(true);
        let image = gradient(120, 90);
        let click = Annotation {
            image: &image,
            x: 30.0,
            y: 60.0,
        };
        for det in [&plain, &cropping] {
            let e = block(det.embed(&[click])).unwrap();
            let d = block(det.detect(&e, &image)).unwrap();
            assert!((-0.5..=119.5).contains(&d.point.x) && (-0.5..=89.5).contains(&d.point.y));
            let r = d.record();
            assert_eq!((r.image_width, r.image_height), (120, 90));
            assert_eq!((r.width, r.height), (20, 15));
        }
    }

    #[test]
    fn detections_come_back_in_the_images_own_pixels() {
        let det = detector();
        let embedding = block(det.embed(&[Annotation {
            image: &gradient(40, 30),
            x: 10.0,
            y: 20.0,
        }]))
        .unwrap();
        assert_eq!(embedding.len(), 4);
        // A tall image letterboxes into the 20×15 input with bars left and right.
        let tall = gradient(30, 90);
        let d = block(det.detect(&embedding, &tall)).unwrap();
        assert_eq!(d.letterbox.scaled, (5, 15));
        assert_eq!((d.heatmap.width(), d.heatmap.height()), (5, 15));
        let (mx, my) = d.heatmap.soft_argmax();
        let back = d.letterbox.to_source(Point2::new(mx + 7.0, my));
        assert!((back - d.point).norm() < 1e-9);
        assert!((-0.5..=29.5).contains(&d.point.x) && (-0.5..=89.5).contains(&d.point.y));
        assert!((0.0..=1.0 + 1e-9).contains(&d.score));
        let overlay = d.overlay();
        assert_eq!(overlay.len(), 75);
        assert!((overlay.iter().copied().fold(0.0, f32::max) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn averaging_annotations_is_the_mean_of_single_embeddings() {
        let det = detector();
        let (a, b) = (gradient(40, 30), gradient(64, 48));
        let one =
            |image: &PlanarRgb, x, y| block(det.embed(&[Annotation { image, x, y }])).unwrap();
        let ea = one(&a, 5.0, 5.0);
        let eb = one(&b, 50.0, 40.0);
        let both = block(det.embed(&[
            Annotation {
                image: &a,
                x: 5.0,
                y: 5.0,
            },
            Annotation {
                image: &b,
                x: 50.0,
                y: 40.0,
            },
        ]))
        .unwrap();
        for k in 0..4 {
            assert!((both[k] - (ea[k] + eb[k]) / 2.0).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let det = detector();
        let img = gradient(40, 30);
        let err = block(det.embed(&[])).unwrap_err();
        assert_eq!(err, DetectError::NoAnnotations);
        for (x, y) in [(-1.0, 5.0), (40.0, 5.0), (5.0, 29.6), (f64::NAN, 1.0)] {
            let err = block(det.embed(&[Annotation { image: &img, x, y }])).unwrap_err();
            assert!(err.to_string().contains("outside the 40×30 image"), "{err}");
        }
        let err = block(det.detect(&[0.0; 3], &img)).unwrap_err();
        assert!(err.to_string().contains("has 3 values"), "{err}");
        let err = block(det.detect(&[0.0, f32::INFINITY, 0.0, 0.0], &img)).unwrap_err();
        assert_eq!(err, DetectError::EmbeddingNotFinite);
        let err = Detector::from_weights(b"garbage", Device::flex(), "flex").unwrap_err();
        assert!(matches!(err, DetectError::Weights(_)), "{err}");
    }

    /// The smallest network with a cost volume: 64×48 on the Objectron trunk.
    fn cost_volume_config() -> TackConfig {
        TackConfig::new()
            .with_trunk(crate::model::Trunk::Objectron)
            .with_width(64)
            .with_height(48)
            .with_base_channels(8)
            .with_mlp_hidden(8)
            .with_cost_volume(6)
    }

    /// A seeded random network of [`cost_volume_config`], as weights-file bytes to load.
    fn cost_volume_weights(seed: u64) -> (Device, Vec<u8>) {
        let dev = Device::flex();
        dev.seed(seed);
        let config = cost_volume_config();
        let model = config.init(&dev).unwrap();
        let bytes = weights::to_bytes(&model, &config, &WeightsMeta::default()).unwrap();
        (dev, bytes)
    }

    #[test]
    fn the_appearance_refinement_adds_the_weighted_cosine_map_to_the_logits() {
        // A 64×48 network with a cost volume. Over the whole view, the refined point is the
        // soft-argmax of the decoder's logits plus the weight times the appearance map computed
        // from the same model; within a radius of 0 it is the decoder's nearest pixel. The
        // weights' own settings are the default, and bad settings are refused.
        let dev = Device::flex();
        dev.seed(11);
        let config = cost_volume_config();
        let model = config.init(&dev).unwrap();
        let image = gradient(64, 48);
        let with_meta = |appearance| {
            let meta = WeightsMeta {
                appearance,
                ..WeightsMeta::default()
            };
            let bytes = weights::to_bytes(&model, &config, &meta).unwrap();
            Detector::from_weights(&bytes, dev.clone(), "flex").unwrap()
        };
        let plain = with_meta(None);
        assert_eq!(plain.appearance(), None);
        let whole = Appearance {
            weight: 7.5,
            radius: f32::MAX,
            gate: -1.0,
        };
        let own = with_meta(Some(whole));
        assert_eq!(own.appearance(), Some(whole));
        let embedding = embed_one(&plain, &image, 20.0, 30.0);
        assert_eq!(embedding.len(), config.embedding_len());
        let before = block(plain.detect(&embedding, &image)).unwrap();
        let refined = block(own.detect(&embedding, &image)).unwrap();
        let c = Tensor::from_data(TensorData::new(embedding.clone(), [1, 22]), &dev);
        let input = TensorData::new(image.planar().to_vec(), [1, 3, 48, 64]);
        let out = model.decode(c, Tensor::from_data(input, &dev));
        let looks = cost_volume::appearance(out.cosines.unwrap(), [48, 64]);
        let looks: Vec<f32> = looks.into_data().try_to_vec().unwrap();
        assert!(looks.iter().all(|a| (-1.0 - 1e-5..=1.0 + 1e-5).contains(a)));
        let fused: Vec<f32> = before
            .heatmap
            .logits()
            .iter()
            .zip(&looks)
            .map(|(p, a)| p + 7.5 * a)
            .collect();
        let (x, y) = Heatmap::new(64, 48, fused).unwrap().soft_argmax();
        assert!(
            (refined.point - Point2::new(x, y)).norm() < 1e-3,
            "{:?}",
            refined.point
        );
        assert_eq!(refined.heatmap, before.heatmap);
        let pinned = plain.with_appearance(7.5, 0.0, -1.0).unwrap();
        let p = block(pinned.detect(&embedding, &image)).unwrap().point;
        assert_eq!(
            p,
            Point2::new(before.point.x.round(), before.point.y.round())
        );
        // Told 0, it is the decoder alone again.
        let off = own.with_appearance(0.0, 1.0, 0.0).unwrap();
        // A gate above every cosine leaves the decoder's point where it was.
        let shut = with_meta(None).with_appearance(7.5, 100.0, 1.0).unwrap();
        assert_eq!(
            block(shut.detect(&embedding, &image)).unwrap().point,
            before.point
        );
        assert_eq!(
            block(off.detect(&embedding, &image)).unwrap().point,
            before.point
        );
        assert_eq!(
            detector().with_appearance(1.0, 2.0, 0.0).unwrap_err(),
            DetectError::NoAppearancePath
        );
        for (weight, radius, gate) in [
            (-1.0, 2.0, 0.0),
            (f32::NAN, 2.0, 0.0),
            (1.0, -1.0, 0.0),
            (1.0, f32::NAN, 0.0),
            (1.0, 2.0, 1.5),
            (1.0, 2.0, f32::NAN),
        ] {
            assert!(matches!(
                with_meta(None).with_appearance(weight, radius, gate),
                Err(DetectError::AppearanceSettings { .. })
            ));
        }
    }

    #[test]
    fn the_mirror_search_by_appearance_keeps_the_mirrored_view_past_the_margin() {
        // Cosines lie in [−1, 1], so a margin of −2 always keeps the mirrored detection and one
        // of +2 never does: then the point is the plain search's. Margins that are not numbers,
        // and weights without a cost volume, are refused; `None` is the score as before.
        let (dev, bytes) = cost_volume_weights(5);
        let load = || Detector::from_weights(&bytes, dev.clone(), "flex").unwrap();
        let image = gradient(64, 48);
        let plain = load();
        let embedding = embed_one(&plain, &image, 20.0, 30.0);
        let as_is = block(plain.detect(&embedding, &image)).unwrap();
        let mirror = || load().with_mirror(true);
        let pick = |margin| {
            let det = mirror().with_mirror_by_appearance(margin).unwrap();
            block(det.detect(&embedding, &image)).unwrap()
        };
        let always = pick(Some(-2.0));
        assert!(always.mirrored);
        assert_eq!(always.unmirrored, as_is.point);
        let never = pick(Some(2.0));
        assert!(!never.mirrored);
        assert_eq!(never.point, as_is.point);
        let by_score = pick(None);
        let flipped = always.score > as_is.score;
        assert_eq!(by_score.mirrored, flipped);
        // Weights with a cost volume pick by appearance at the default margin unless told.
        let default = block(mirror().detect(&embedding, &image)).unwrap();
        assert_eq!(default, pick(Some(MIRROR_MARGIN)));
        assert!(matches!(
            mirror().with_mirror_by_appearance(Some(f32::NAN)),
            Err(DetectError::MirrorMargin(_))
        ));
        assert_eq!(
            detector().with_mirror_by_appearance(Some(0.0)).unwrap_err(),
            DetectError::NoAppearancePath
        );
        assert!(detector().with_mirror_by_appearance(None).is_ok());
    }

    #[test]
    fn the_best_of_annotations_keeps_each_query_and_one_annotation_is_the_mean() {
        let (dev, bytes) = cost_volume_weights(6);
        let config = cost_volume_config();
        let load = || Detector::from_weights(&bytes, dev.clone(), "flex").unwrap();
        let plain = load();
        let best = load().with_best_of_annotations(true).unwrap();
        let (a, b) = (gradient(64, 48), gradient(48, 64));
        // One annotation: its mean is itself, so the embedding is the plain one to the bit.
        assert_eq!(
            embed_one(&best, &a, 20.0, 30.0),
            embed_one(&plain, &a, 20.0, 30.0)
        );
        let two = [
            Annotation {
                image: &a,
                x: 20.0,
                y: 30.0,
            },
            Annotation {
                image: &b,
                x: 10.0,
                y: 50.0,
            },
        ];
        let kept = block(best.embed(&two)).unwrap();
        let (k, q) = (config.embedding_size, 3 * config.cost_volume);
        assert_eq!(kept.len(), k + 2 * q);
        // Its queries are each annotation's own; its K numbers their mean.
        let first = embed_one(&plain, &a, 20.0, 30.0);
        let second = embed_one(&plain, &b, 10.0, 50.0);
        for i in 0..q {
            assert!((kept[k + i] - first[k + i]).abs() < 1e-5);
            assert!((kept[k + q + i] - second[k + i]).abs() < 1e-5);
        }
        for i in 0..k {
            assert!((kept[i] - 0.5 * (first[i] + second[i])).abs() < 1e-5);
        }
        // Any detector of these weights takes it; a length that is no whole number of queries
        // is refused, as are the best of annotations without a cost volume.
        let d = block(plain.detect(&kept, &a)).unwrap();
        assert!(d.point.x.is_finite() && d.point.y.is_finite());
        let odd = vec![0.0; k + q + 1];
        assert!(matches!(
            block(plain.detect(&odd, &a)),
            Err(DetectError::EmbeddingSize { .. })
        ));
        assert_eq!(
            detector().with_best_of_annotations(true).unwrap_err(),
            DetectError::NoAppearancePath
        );
    }

    fn embed_one(det: &Detector, image: &PlanarRgb, x: f64, y: f64) -> Vec<f32> {
        block(det.embed(&[Annotation { image, x, y }])).unwrap()
    }

    #[test]
    fn detecting_many_images_at_once_is_detecting_each() {
        let det = detector();
        let a = gradient(40, 30);
        let embedding = embed_one(&det, &a, 12.0, 7.0);
        let (b, c) = (gradient(30, 90), gradient(64, 48));
        let many = block(det.detect_many(&embedding, &[&a, &b, &c])).unwrap();
        for (image, d) in [&a, &b, &c].into_iter().zip(&many) {
            let one = block(det.detect(&embedding, image)).unwrap();
            assert!((one.point - d.point).norm() < 1e-4, "{one:?} {d:?}");
            assert_eq!(one.letterbox, d.letterbox);
        }
        assert!(block(det.detect_many(&embedding, &[])).unwrap().is_empty());
    }

    #[test]
    fn a_record_gives_back_the_point_and_heatmap() {
        let det = detector();
        let embedding = embed_one(&det, &gradient(40, 30), 3.0, 4.0);
        let d = block(det.detect(&embedding, &gradient(80, 30))).unwrap();
        let record = d.record();
        assert_eq!((record.image_width, record.image_height), (80, 30));
        let camera = |width, height| {
            let k = crate::geometry::Intrinsics {
                fx: 50.0,
                fy: 50.0,
                cx: 39.5,
                cy: 14.5,
            };
            Camera::new(k, width, height, nalgebra::Isometry3::identity()).unwrap()
        };
        let camera = camera(80, 30);
        let (point, heatmap) = record.parts_in(&camera).unwrap();
        assert_eq!(point, d.point);
        let (x, y) = heatmap.soft_argmax();
        let (x0, y0) = d.heatmap.soft_argmax();
        assert!((x - x0).abs() < 1e-4 && (y - y0).abs() < 1e-4);
        let err = |bad: &DetectionRecord| bad.parts_in(&camera).unwrap_err().to_string();
        let mut bad = record.clone();
        bad.heatmap.pop();
        assert!(err(&bad).contains("needs"), "{}", err(&bad));
        let mut bad = record.clone();
        bad.x = f64::NAN;
        assert!(err(&bad).contains("not finite"));
        let mut bad = record.clone();
        bad.heatmap[0] = -1.0;
        assert!(err(&bad).contains("not a probability"));
        bad.image_width = 81;
        assert!(err(&bad).contains("calibrated for 80×30"), "{}", err(&bad));
    }
}
