//! Detection on a user's own images: annotated points → task embedding, any image → heatmap,
//! point and score in that image's own pixels.
//!
//! This is the one path the browser build and the command line share. Images of any size and
//! aspect go through a [`Letterbox`] into the model input; points come back through it. Reading
//! results off the device is `async` because WebGPU allows no synchronous read-back; native
//! callers block on the future (flex finishes it at once).

use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::{Point2, Point3};

use crate::geometry::{
    Camera, HeatmapView, TriangulationConfig, TriangulationError, triangulate_heatmaps,
};
use crate::heatmap::{Heatmap, TARGET_SIGMA, gaussian_target};
use crate::model::input::Letterbox;
use crate::model::weights::{self, WeightsError, WeightsMeta};
use crate::model::{Tack, TackConfig};

/// The largest image side accepted, pixels: beyond it decoding alone would exhaust a page's
/// memory, and the model sees at most its input size anyway.
pub const MAX_IMAGE_SIDE: usize = 16_384;

/// Why an annotation or detection could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The bytes are not an image of a supported format.
    #[error("not a readable PNG, JPEG or WebP image: {0}")]
    Decode(String),
    /// The image has no pixels, is too large, or its buffer does not match its size.
    #[error("bad image: {0}")]
    Image(String),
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
    /// The weights file is unusable.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The backend failed to compute or read back a result.
    #[error("the {backend} backend failed: {message}")]
    Backend {
        /// Which backend.
        backend: String,
        /// Its message.
        message: String,
    },
}

/// An RGB image in `[0, 1]`, planar `[3, height, width]`, as the model takes it.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    width: usize,
    height: usize,
    planar: Vec<f32>,
}

impl RgbImage {
    /// Decodes PNG, JPEG or WebP bytes (alpha is dropped).
    pub fn decode(bytes: &[u8]) -> Result<Self, DetectError> {
        let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| DetectError::Decode(e.to_string()))?;
        let (w, h) = reader
            .into_dimensions()
            .map_err(|e| DetectError::Decode(e.to_string()))?;
        check_size(w as usize, h as usize)?;
        let decoded = image::load_from_memory(bytes)
            .map_err(|e| DetectError::Decode(e.to_string()))?
            .into_rgb8();
        let (w, h) = (decoded.width() as usize, decoded.height() as usize);
        Self::from_interleaved(w, h, decoded.as_raw(), 3)
    }

    /// From 8-bit RGBA pixels, row-major (a canvas's `ImageData`); alpha is dropped.
    pub fn from_rgba8(width: usize, height: usize, rgba: &[u8]) -> Result<Self, DetectError> {
        check_size(width, height)?;
        Self::from_interleaved(width, height, rgba, 4)
    }

    /// From planar RGB in `[0, 1]`, `[3, height, width]` (the renderer's format).
    pub fn from_planar(width: usize, height: usize, planar: Vec<f32>) -> Result<Self, DetectError> {
        check_size(width, height)?;
        if planar.len() != 3 * width * height {
            return Err(DetectError::Image(format!(
                "{width}×{height} RGB needs {} values, got {}",
                3 * width * height,
                planar.len()
            )));
        }
        if planar.iter().any(|v| !v.is_finite()) {
            return Err(DetectError::Image("a pixel value is not finite".into()));
        }
        Ok(Self {
            width,
            height,
            planar,
        })
    }

    fn from_interleaved(
        width: usize,
        height: usize,
        pixels: &[u8],
        channels: usize,
    ) -> Result<Self, DetectError> {
        let plane = width * height;
        if pixels.len() != channels * plane {
            return Err(DetectError::Image(format!(
                "{width}×{height} with {channels} channels needs {} bytes, got {}",
                channels * plane,
                pixels.len()
            )));
        }
        let mut planar = vec![0.0f32; 3 * plane];
        for (k, px) in pixels.chunks_exact(channels).enumerate() {
            for c in 0..3 {
                planar[c * plane + k] = f32::from(px[c]) / 255.0;
            }
        }
        Ok(Self {
            width,
            height,
            planar,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Planar RGB in `[0, 1]`.
    pub fn planar(&self) -> &[f32] {
        &self.planar
    }
}

fn check_size(width: usize, height: usize) -> Result<(), DetectError> {
    if width == 0 || height == 0 {
        return Err(DetectError::Image(format!(
            "the image is empty ({width}×{height})"
        )));
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(DetectError::Image(format!(
            "{width}×{height} is larger than {MAX_IMAGE_SIDE} pixels on a side"
        )));
    }
    Ok(())
}

/// One annotated point: the pixel of `image` (pixel-centre convention) where the keypoint is.
#[derive(Debug, Clone, Copy)]
pub struct Annotation<'a> {
    /// The annotated image.
    pub image: &'a RgbImage,
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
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
}

impl Detection {
    /// The heatmap's probabilities scaled so the peak is 1, row-major: an overlay.
    pub fn overlay(&self) -> Vec<f32> {
        let p = self.heatmap.softmax();
        let max = p
            .iter()
            .copied()
            .fold(0.0f32, f32::max)
            .max(f32::MIN_POSITIVE);
        p.iter().map(|v| v / max).collect()
    }
}

/// A trained model ready to embed annotations and detect points.
#[derive(Debug)]
pub struct Detector {
    model: Tack,
    config: TackConfig,
    meta: WeightsMeta,
    device: Device,
    backend: String,
}

impl Detector {
    /// Loads a `.tack` weights file onto `device`; `backend` names it in error messages.
    pub fn from_weights(bytes: &[u8], device: Device, backend: &str) -> Result<Self, DetectError> {
        let (model, config, meta) = weights::from_bytes(bytes, &device)?;
        Ok(Self {
            model,
            config,
            meta,
            device,
            backend: backend.into(),
        })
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

    /// The model's target σ in model pixels: the paper's σ of a 160×120 image, scaled.
    fn model_sigma(&self) -> f32 {
        TARGET_SIGMA * self.config.width as f32 / 160.0
    }

    fn image_tensor(&self, image: &RgbImage) -> (Tensor<4>, Letterbox) {
        let letterbox = Letterbox::fit((image.width, image.height), self.input());
        let (w, h) = self.input();
        (
            Tensor::from_data(
                TensorData::new(letterbox.rgb(&image.planar), [1, 3, h, w]),
                &self.device,
            ),
            letterbox,
        )
    }

    /// The task embedding of one or more annotations of the same keypoint: the mean of their
    /// encodings (Eq. 1), `K` values.
    pub async fn embed(&self, annotations: &[Annotation<'_>]) -> Result<Vec<f32>, DetectError> {
        if annotations.is_empty() {
            return Err(DetectError::NoAnnotations);
        }
        let (w, h) = self.input();
        let mut images = Vec::with_capacity(annotations.len());
        let mut targets = Vec::with_capacity(annotations.len());
        for (index, a) in annotations.iter().enumerate() {
            let (width, height) = (a.image.width, a.image.height);
            let inside = a.x.is_finite()
                && a.y.is_finite()
                && (-0.5..=width as f64 - 0.5).contains(&a.x)
                && (-0.5..=height as f64 - 0.5).contains(&a.y);
            if !inside {
                return Err(DetectError::PointOutside {
                    index,
                    x: a.x,
                    y: a.y,
                    width,
                    height,
                });
            }
            let (image, letterbox) = self.image_tensor(a.image);
            let p = letterbox.to_model(Point2::new(a.x, a.y));
            let target = gaussian_target(w, h, p.x as f32, p.y as f32, self.model_sigma());
            images.push(image);
            targets.push(Tensor::from_data(
                TensorData::new(target, [1, 1, h, w]),
                &self.device,
            ));
        }
        let embedding = self
            .model
            .task_embedding(Tensor::cat(images, 0), Tensor::cat(targets, 0));
        self.read(embedding).await
    }

    /// Finds the embedded keypoint in `image`.
    pub async fn detect(
        &self,
        embedding: &[f32],
        image: &RgbImage,
    ) -> Result<Detection, DetectError> {
        let k = self.config.embedding_size;
        if embedding.len() != k {
            return Err(DetectError::EmbeddingSize {
                expected: k,
                got: embedding.len(),
            });
        }
        if embedding.iter().any(|v| !v.is_finite()) {
            return Err(DetectError::EmbeddingNotFinite);
        }
        let (input, letterbox) = self.image_tensor(image);
        let c = Tensor::from_data(TensorData::new(embedding.to_vec(), [1, k]), &self.device);
        let logits = self.read(self.model.decode(c, input).heatmap).await?;
        detection(logits, letterbox, self.model_sigma())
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
fn detection(logits: Vec<f32>, letterbox: Letterbox, sigma: f32) -> Result<Detection, DetectError> {
    let (w, _) = letterbox.target;
    let (cw, ch) = letterbox.scaled;
    let (ox, oy) = letterbox.offset;
    let cropped: Vec<f32> = (0..ch)
        .flat_map(|y| {
            logits[(oy + y) * w + ox..(oy + y) * w + ox + cw]
                .iter()
                .copied()
        })
        .collect();
    let heatmap = Heatmap::new(cw, ch, cropped).map_err(|e| DetectError::Backend {
        backend: "model".into(),
        message: e.to_string(),
    })?;
    let (x, y) = heatmap.soft_argmax();
    let probabilities = heatmap.softmax();
    let radius = 2.0 * f64::from(sigma);
    let score = probabilities
        .iter()
        .enumerate()
        .filter(|(k, _)| {
            let (dx, dy) = ((k % cw) as f64 - x, (k / cw) as f64 - y);
            dx * dx + dy * dy <= radius * radius
        })
        .map(|(_, p)| f64::from(*p))
        .sum();
    let in_model = Point2::new(x + ox as f64, y + oy as f64);
    Ok(Detection {
        point: letterbox.to_source(in_model),
        score,
        heatmap,
        letterbox,
    })
}

/// One camera's detection, for [`triangulate_detections`].
#[derive(Debug, Clone, Copy)]
pub struct CameraDetection<'a> {
    /// The calibrated camera of the image (its size must be the image's).
    pub camera: &'a Camera,
    /// The decoder's logits stretched over the whole image ([`Detection::heatmap`]).
    pub heatmap: &'a Heatmap,
    /// The detection in the image's pixels ([`Detection::point`]).
    pub point: Point2<f64>,
}

/// A triangulated keypoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Triangulated {
    /// World coordinates.
    pub point: Point3<f64>,
    /// Indices of the cameras whose rays made the point.
    pub cameras_used: Vec<usize>,
    /// The paper's detection score S of the chosen subset (0 to the number of cameras).
    pub score: f64,
    /// Per camera: where the point reprojects, in the image's pixels (`None` behind it).
    pub reprojected: Vec<Option<Point2<f64>>>,
    /// Per camera: pixel distance between the reprojection and the detection.
    pub reprojection_px: Vec<Option<f64>>,
}

/// The paper's robust triangulation of detections made on full-size images: each heatmap is
/// matched with its camera resized to the heatmap's size, every subset of two or more cameras
/// proposes a point and all cameras vote ([`triangulate_heatmaps`]); reprojections are then
/// reported in each image's own pixels.
pub fn triangulate_detections(
    views: &[CameraDetection<'_>],
    config: &TriangulationConfig,
) -> Result<Triangulated, TriangulationError> {
    // A heatmap is never empty, so resizing fails only for a camera that is not finite.
    let resized: Vec<Camera> = views
        .iter()
        .enumerate()
        .map(|(index, v)| {
            v.camera
                .resized(v.heatmap.width() as u32, v.heatmap.height() as u32)
                .map_err(|_| TriangulationError::NonFinite { index })
        })
        .collect::<Result<_, _>>()?;
    let heatmap_views: Vec<HeatmapView<'_>> = views
        .iter()
        .zip(&resized)
        .map(|(v, camera)| HeatmapView {
            camera,
            heatmap: v.heatmap,
        })
        .collect();
    let robust = triangulate_heatmaps(&heatmap_views, config)?;
    let reprojected: Vec<Option<Point2<f64>>> = views
        .iter()
        .map(|v| {
            v.camera
                .project(&robust.point)
                .filter(|p| !p.is_behind())
                .map(|p| p.pixel)
        })
        .collect();
    let reprojection_px = reprojected
        .iter()
        .zip(views)
        .map(|(r, v)| r.map(|p| (p - v.point).norm()))
        .collect();
    Ok(Triangulated {
        point: robust.point,
        cameras_used: robust.cameras_used,
        score: robust.score,
        reprojected,
        reprojection_px,
    })
}

#[cfg(test)]
mod tests {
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

    fn gradient(width: usize, height: usize) -> RgbImage {
        let rgba: Vec<u8> = (0..width * height)
            .flat_map(|k| {
                let (x, y) = (k % width, k / width);
                [(x * 255 / width) as u8, (y * 255 / height) as u8, 128, 255]
            })
            .collect();
        RgbImage::from_rgba8(width, height, &rgba).unwrap()
    }

    #[test]
    fn images_decode_from_png_and_rgba_alike() {
        let img = gradient(7, 5);
        let mut png = Vec::new();
        let rgb = image::RgbImage::from_fn(7, 5, |x, y| {
            image::Rgb([(x * 255 / 7) as u8, (y * 255 / 5) as u8, 128])
        });
        rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert_eq!(RgbImage::decode(&png).unwrap(), img);
        assert!(matches!(
            RgbImage::decode(b"not an image"),
            Err(DetectError::Decode(_))
        ));
        assert!(matches!(
            RgbImage::decode(&png[..png.len() / 2]),
            Err(DetectError::Decode(_))
        ));
        assert!(RgbImage::from_rgba8(0, 5, &[]).is_err());
        assert!(RgbImage::from_rgba8(2, 2, &[0; 15]).is_err());
        assert!(RgbImage::from_rgba8(MAX_IMAGE_SIDE + 1, 1, &[]).is_err());
        assert!(RgbImage::from_planar(1, 1, vec![0.0, f32::NAN, 0.0]).is_err());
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
        let one = |image: &RgbImage, x, y| block(det.embed(&[Annotation { image, x, y }])).unwrap();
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

    /// Gaussian logits (σ in heatmap pixels) at the point where `camera` sees `world`, on a
    /// `w × h` heatmap covering the camera's whole image.
    fn heatmap_at(camera: &Camera, world: &Point3<f64>, w: usize, h: usize) -> Heatmap {
        let small = camera.resized(w as u32, h as u32).unwrap();
        let p = small.project(world).unwrap().pixel;
        let logits = (0..w * h)
            .map(|k| {
                let (dx, dy) = ((k % w) as f64 - p.x, (k / w) as f64 - p.y);
                (-(dx * dx + dy * dy) / (2.0 * 1.5f64.powi(2))) as f32
            })
            .collect();
        Heatmap::new(w, h, logits).unwrap()
    }

    #[test]
    fn triangulation_votes_out_a_wrong_camera_and_reports_in_image_pixels() {
        use crate::geometry::Intrinsics;
        use nalgebra::Vector3;
        let truth = Point3::new(0.05, -0.02, 0.1);
        let k = Intrinsics {
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
        };
        let cameras: Vec<Camera> = [
            (1.0, 0.0, 0.2),
            (0.0, 1.0, 0.3),
            (-1.0, 0.1, 0.2),
            (0.1, -1.0, 0.5),
        ]
        .iter()
        .map(|&(x, y, z)| {
            Camera::look_at(
                k,
                640,
                480,
                Point3::new(x, y, z),
                Point3::origin(),
                Vector3::z(),
            )
            .unwrap()
        })
        .collect();
        let mut heatmaps: Vec<Heatmap> = cameras
            .iter()
            .map(|c| heatmap_at(c, &truth, 80, 60))
            .collect();
        // Camera 2 detects something else, 0.3 m away.
        heatmaps[2] = heatmap_at(&cameras[2], &Point3::new(0.3, 0.2, 0.0), 80, 60);
        let points: Vec<Point2<f64>> = cameras
            .iter()
            .zip(&heatmaps)
            .map(|(c, h)| {
                let (x, y) = h.soft_argmax();
                let small = c.resized(80, 60).unwrap();
                // Heatmap pixels back to image pixels: x = (x' + ½)/s − ½.
                Point2::new(
                    (x + 0.5) * 640.0 / f64::from(small.width) - 0.5,
                    (y + 0.5) * 480.0 / f64::from(small.height) - 0.5,
                )
            })
            .collect();
        let views: Vec<CameraDetection<'_>> = (0..4)
            .map(|i| CameraDetection {
                camera: &cameras[i],
                heatmap: &heatmaps[i],
                point: points[i],
            })
            .collect();
        let t = triangulate_detections(&views, &TriangulationConfig::default()).unwrap();
        assert_eq!(t.cameras_used, vec![0, 1, 3]);
        assert!((t.point - truth).norm() < 2e-3, "{:?}", t.point);
        for i in [0, 1, 3] {
            let e = t.reprojection_px[i].unwrap();
            assert!(e < 2.0, "camera {i}: {e} px");
            let want = cameras[i].project(&truth).unwrap().pixel;
            assert!((t.reprojected[i].unwrap() - want).norm() < 2.0);
        }
        assert!(t.reprojection_px[2].unwrap() > 50.0);
    }
}
