//! The browser API (wasm32 only): a thin wasm-bindgen layer over [`crate::detect`],
//! [`crate::calibration`] and (cameras from photos, `cameras.rs`) [`crate::sfm`]; JS values are
//! read and written through their serde shapes. Every failure is a JS `Error` with a message (a
//! rejected promise for the async methods); Rust panics, which would kill the module, are not part of any path here, and
//! `console_error_panic_hook` prints one if a bug ever causes it.
//!
//! The ES module `js/index.js` wraps this with URL loading and a progress callback.

mod cameras;

pub use cameras::{CameraEstimator, cameras_to_colmap, cameras_to_tack_json, scale_cameras};

use js_sys::{Float32Array, Uint8Array};
use serde::{Deserialize, Serialize};
use wasm_bindgen::prelude::*;

use crate::calibration::{Calibration, CalibrationFormat, CalibrationRecord, CameraRecord};
use crate::detect::footwear::FootwearDetector;
use crate::detect::track::{TrackConfig, Tracker};
use crate::detect::{
    Annotation, CameraDetection, DetectError, DetectionRecord, Detector, ImageInfo, PlanarRgb,
    match_cameras, triangulate_detections, vote,
};
use crate::geometry::{Camera, TriangulationConfig};

#[wasm_bindgen(start)]
fn start() {
    console_error_panic_hook::set_once();
}

/// A JS `Error` carrying `message`.
fn error(message: impl std::fmt::Display) -> JsError {
    JsError::new(&message.to_string())
}

/// `value` read into `T` by its serde shape; `what` names it in the error.
fn from_js<T: serde::de::DeserializeOwned>(value: JsValue, what: &str) -> Result<T, JsError> {
    serde_wasm_bindgen::from_value(value).map_err(|e| error(format!("{what}: {e}")))
}

/// `value` as a plain JS value (objects, arrays, `null` for `None`).
fn to_js<T: Serialize>(value: &T) -> Result<JsValue, JsError> {
    value
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(error)
}

/// An `ImageData`-like `{width, height, data}` with RGBA bytes in `data`.
#[derive(Deserialize)]
struct Pixels {
    width: usize,
    height: usize,
    #[serde(with = "serde_wasm_bindgen::preserve")]
    data: JsValue,
}

/// An image from JS: an `ImageData`-like `{width, height, data}` (RGBA bytes), or the bytes of a
/// PNG/JPEG/WebP file (`Uint8Array` or `ArrayBuffer`).
fn image_from_js(value: JsValue, what: &str) -> Result<PlanarRgb, JsError> {
    if value.is_instance_of::<Uint8Array>() || value.is_instance_of::<js_sys::ArrayBuffer>() {
        let bytes = Uint8Array::new(&value).to_vec();
        return PlanarRgb::decode(&bytes).map_err(|e| error(format!("{what}: {e}")));
    }
    let pixels: Pixels = from_js(
        value,
        &format!("{what} (ImageData {{width, height, data}} or the bytes of an image file)"),
    )?;
    let data = &pixels.data;
    if !(data.is_instance_of::<js_sys::Uint8ClampedArray>() || data.is_instance_of::<Uint8Array>())
    {
        return Err(error(format!("{what}: \"data\" must hold RGBA bytes")));
    }
    let rgba = Uint8Array::new(data).to_vec();
    PlanarRgb::from_rgba8(pixels.width, pixels.height, &rgba)
        .map_err(|e| error(format!("{what}: {e}")))
}

/// Whether this JS realm exposes `navigator.gpu`.
fn has_webgpu() -> bool {
    let global = js_sys::global();
    js_sys::Reflect::get(&global, &"navigator".into())
        .ok()
        .filter(|n| n.is_object())
        .and_then(|n| js_sys::Reflect::get(&n, &"gpu".into()).ok())
        .is_some_and(|gpu| gpu.is_object())
}

/// The device for a requested backend: `"cpu"` is the flex backend (with wasm SIMD), `"webgpu"`
/// Burn's wgpu runtime on the browser's WebGPU, and `"auto"` WebGPU where this build and the
/// browser have it, else the CPU. WebGPU is a feature of a separate, larger build (`pkg-webgpu/`,
/// loaded by the JS wrapper only when it is wanted), so the CPU build refuses `"webgpu"` with a
/// message that says so.
async fn device(requested: &str) -> Result<(burn::tensor::Device, &'static str), JsError> {
    match requested {
        "cpu" => Ok((burn::tensor::Device::flex(), "cpu")),
        "auto" if cfg!(feature = "webgpu") && has_webgpu() => match webgpu().await {
            Ok(device) => Ok((device, "webgpu")),
            Err(_) => Ok((burn::tensor::Device::flex(), "cpu")),
        },
        "auto" => Ok((burn::tensor::Device::flex(), "cpu")),
        "webgpu" if !has_webgpu() => Err(error("WebGPU is not available in this browser")),
        "webgpu" => webgpu()
            .await
            .map(|device| (device, "webgpu"))
            .map_err(|e| error(format!("WebGPU: {e}"))),
        other => Err(error(format!(
            "backend must be \"auto\", \"webgpu\" or \"cpu\", not {other:?}"
        ))),
    }
}

/// The WebGPU device, started once per module: Burn's runtime cannot be initialised twice, so
/// the first outcome (device or error) is kept for every later model. The JS wrapper loads
/// models one at a time, so no two first calls overlap.
#[cfg(feature = "webgpu")]
async fn webgpu() -> Result<burn::tensor::Device, String> {
    use burn::tensor::wgpu::WgpuBackend;
    use std::cell::RefCell;
    thread_local! {
        static STARTED: RefCell<Option<Result<burn::tensor::Device, String>>> =
            const { RefCell::new(None) };
    }
    if let Some(started) = STARTED.with_borrow(Clone::clone) {
        return started;
    }
    let started = burn::tensor::Device::wgpu_options()
        .graphics_api(WgpuBackend::WebGpu)
        .init_async()
        .await
        .map_err(|e| e.to_string());
    STARTED.set(Some(started.clone()));
    started
}

#[cfg(not(feature = "webgpu"))]
async fn webgpu() -> Result<burn::tensor::Device, String> {
    Err("this is the CPU build of tack; the WebGPU build is pkg-webgpu/ (Tack.load picks it for \"webgpu\" and \"auto\")".into())
}

/// A loaded TACK model.
#[wasm_bindgen]
pub struct Model {
    detector: Detector,
    /// The keypoints followed through video frames ([`Model::start_tracking`]); taken out while
    /// a frame is tracked, so a second frame sent meanwhile is refused, not run twice.
    tracker: std::cell::RefCell<Option<Tracker>>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct ModelInfo<'a> {
    backend: &'a str,
    input_width: usize,
    input_height: usize,
    embedding_size: usize,
    latent_size: usize,
    cost_volume: usize,
    base_channels: usize,
    stages: usize,
    steps: u64,
    tasks: u64,
    note: &'a str,
}

#[wasm_bindgen]
impl Model {
    /// Loads a `.tack` weights file on `backend` (`"auto"`, `"webgpu"` or `"cpu"`).
    pub async fn load(weights: Uint8Array, backend: String) -> Result<Model, JsError> {
        let (device, name) = device(&backend).await?;
        let detector = Detector::from_weights(&weights.to_vec(), device, name)
            .map_err(|e| error(format!("weights: {e}")))?;
        Ok(Model {
            detector,
            tracker: std::cell::RefCell::new(None),
        })
    }

    /// The backend that runs this model: `"webgpu"` or `"cpu"`.
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.detector.backend().into()
    }

    /// The network and its training: `{backend, inputWidth, inputHeight, embeddingSize
    /// (an embedding's length), latentSize (TACK's K), costVolume (its query's channels per
    /// level, 0: none), baseChannels, stages, steps, tasks, note}`.
    pub fn info(&self) -> Result<JsValue, JsError> {
        let c = self.detector.config();
        let m = self.detector.meta();
        let info = ModelInfo {
            backend: self.detector.backend(),
            input_width: c.width,
            input_height: c.height,
            embedding_size: c.embedding_len(),
            latent_size: c.embedding_size,
            cost_volume: c.cost_volume,
            base_channels: c.base_channels,
            stages: c.stages,
            steps: m.steps,
            tasks: m.tasks,
            note: &m.note,
        };
        to_js(&info)
    }

    /// Starts following keypoints through video frames: `embeddings`, an array with one
    /// `Float32Array` (from [`Model::embed`]) per keypoint. `clicks` (optional): for each
    /// keypoint `null` or where it was clicked, `{image, x, y}`; where that image is a frame of
    /// the video (its size), the track starts from the click itself. Replaces earlier tracking.
    #[wasm_bindgen(js_name = startTracking)]
    pub fn start_tracking(
        &self,
        embeddings: js_sys::Array,
        clicks: Option<js_sys::Array>,
    ) -> Result<(), JsError> {
        let embeddings: Vec<Vec<f32>> = embeddings
            .iter()
            .enumerate()
            .map(|(i, e)| {
                e.dyn_into::<Float32Array>()
                    .map(|e| e.to_vec())
                    .map_err(|_| error(format!("embedding {i} is not a Float32Array")))
            })
            .collect::<Result<_, _>>()?;
        if embeddings.is_empty() {
            return Err(error("give at least one embedding to track"));
        }
        let k = self.detector.config().embedding_len();
        if let Some(i) = embeddings.iter().position(|e| e.len() != k) {
            return Err(error(format!(
                "embedding {i} has {} values; this model's have {k}",
                embeddings[i].len()
            )));
        }
        let n = embeddings.len();
        let mut tracker = Tracker::new(embeddings, TrackConfig::default());
        let clicks = clicks.map(|c| c.to_vec()).unwrap_or_default();
        if clicks.len() > n {
            return Err(error(format!(
                "{} clicks for {n} embeddings: give one (or null) per keypoint",
                clicks.len()
            )));
        }
        for (i, click) in clicks.into_iter().enumerate() {
            if click.is_null() || click.is_undefined() {
                continue;
            }
            let what = format!("click {i}");
            let click: AnnotationJs = from_js(click, &format!("{what} (null or {{image, x, y}})"))?;
            let image = image_from_js(click.image, &what)?;
            let at = Annotation {
                image: &image,
                x: click.x,
                y: click.y,
            };
            tracker.clicked(i, &at).map_err(error)?;
        }
        *self.tracker.borrow_mut() = Some(tracker);
        Ok(())
    }

    /// Finds the tracked keypoints in the next video frame `image` (an `ImageData`-like),
    /// seen at `timeMs`: one `{t, x, y, rawX, rawY, score, presence, hidden, found, followed,
    /// wholeFrame, heatmap, width, height}` per keypoint, `x, y` smoothed, `found: false` for a
    /// point not in sight (draw none). `heatmap` (and its size) only in the frames the network
    /// looked at: while optical flow follows every point it looks at one in
    /// [`DETECT_EVERY`](crate::detect::track::DETECT_EVERY) (one in
    /// [`SEARCH_EVERY`](crate::detect::track::SEARCH_EVERY) while some points are lost), and
    /// score, presence and hidden are its last look's. One frame at a time: drop frames that arrive meanwhile.
    #[wasm_bindgen(js_name = trackFrame)]
    pub async fn track_frame(&self, image: JsValue, time_ms: f64) -> Result<JsValue, JsError> {
        let frame = image_from_js(image, "frame")?;
        let mut tracker = self.tracker.borrow_mut().take().ok_or_else(|| {
            error("no tracking started (startTracking), or a frame is being tracked already")
        })?;
        let result = tracker.frame(&self.detector, &frame, time_ms / 1e3).await;
        *self.tracker.borrow_mut() = Some(tracker);
        let tracked = result.map_err(error)?;
        let out = js_sys::Array::new();
        for (point, detection) in tracked {
            let item = to_js(&point)?;
            let set = |key: &str, value: JsValue| {
                js_sys::Reflect::set(&item, &key.into(), &value)
                    .map(|_| ())
                    .map_err(|_| error("cannot build the result"))
            };
            if let Some(detection) = detection {
                set(
                    "heatmap",
                    Float32Array::from(detection.overlay().as_slice()).into(),
                )?;
                set("width", detection.heatmap.width().into())?;
                set("height", detection.heatmap.height().into())?;
            }
            out.push(&item);
        }
        Ok(out.into())
    }

    /// The task embedding of one or more annotations `[{image, x, y}]` of the same keypoint
    /// (the mean of their encodings); `x, y` are pixels of each image.
    pub async fn embed(&self, annotations: JsValue) -> Result<Float32Array, JsError> {
        let list: Vec<AnnotationJs> =
            from_js(annotations, "annotations (an array of {image, x, y})")?;
        let images: Vec<PlanarRgb> = list
            .iter()
            .enumerate()
            .map(|(i, a)| image_from_js(a.image.clone(), &format!("annotation {i}")))
            .collect::<Result<_, _>>()?;
        let annotations: Vec<Annotation<'_>> = images
            .iter()
            .zip(&list)
            .map(|(image, a)| Annotation {
                image,
                x: a.x,
                y: a.y,
            })
            .collect();
        let embedding = self.detector.embed(&annotations).await.map_err(error)?;
        Ok(Float32Array::from(embedding.as_slice()))
    }

    /// Crops each image around its shoe before detecting in it, from now on: around the
    /// footwear detector's best box (`weights`: the bytes of `weights/footwear-ssd.safetensors`),
    /// else the network's segmentation of the shoe. For whole photos where the shoe is small.
    #[wasm_bindgen(js_name = useFootwear)]
    pub fn use_footwear(&mut self, weights: Uint8Array) -> Result<(), JsError> {
        let footwear = FootwearDetector::new(&weights.to_vec(), self.detector.device().clone())
            .map_err(error)?;
        self.detector.crop_by(footwear);
        Ok(())
    }

    /// The shoes in `image` by the footwear detector (after [`Model::use_footwear`]): `[{box:
    /// [x0, y0, x1, y1], score}]`, edges in the image's pixels, best first; empty: no shoe.
    #[wasm_bindgen(js_name = findShoes)]
    pub async fn find_shoes(&self, image: JsValue) -> Result<JsValue, JsError> {
        let image = image_from_js(image, "image")?;
        let footwear = self
            .detector
            .footwear()
            .ok_or_else(|| error("no footwear detector: call useFootwear first"))?;
        let found = footwear.find(&[&image]).await.map_err(error)?;
        let boxes: Vec<ShoeJs> = found[0]
            .iter()
            .map(|b| ShoeJs {
                r#box: b.edges,
                score: b.score,
            })
            .collect();
        to_js(&boxes)
    }

    /// Finds the embedded keypoint in `image`: `{x, y, score, heatmap, width, height,
    /// imageWidth, imageHeight, presence?, hidden?, found?}` with `x, y` in the image's pixels and
    /// `heatmap` (a `Float32Array`, peak 1, `width × height`, row-major) covering the whole
    /// image. `found: false` is "not found" (weights with a presence head and a threshold);
    /// `x, y` and `score` are still given. `click` (`{x, y}`, optional): where this image was
    /// annotated, so that with the crop ([`Model::use_footwear`]) its window holds the click.
    pub async fn detect(
        &self,
        embedding: Float32Array,
        image: JsValue,
        click: JsValue,
    ) -> Result<JsValue, JsError> {
        let image = image_from_js(image, "image")?;
        let click = if click.is_undefined() || click.is_null() {
            None
        } else {
            let p: ClickJs = serde_wasm_bindgen::from_value(click)
                .map_err(|e| error(format!("click must be {{x, y}}: {e}")))?;
            Some(nalgebra::Point2::new(p.x, p.y))
        };
        let d = self
            .detector
            .detect_many_near(&embedding.to_vec(), &[&image], &[click])
            .await
            .map_err(error)?
            .remove(0);
        let mut record = d.record();
        // The heatmap goes across as one typed array (what the page draws from and posts
        // around), not through serde: element by element, a 320×240 map is 76 800 calls into
        // the module, seconds in a build whose every export first runs its constructors.
        let heatmap = Float32Array::from(std::mem::take(&mut record.heatmap).as_slice());
        let out = to_js(&record)?;
        js_sys::Reflect::set(&out, &"heatmap".into(), &heatmap)
            .map_err(|_| error("cannot build the result"))?;
        Ok(out)
    }
}

/// Where an image was annotated, as [`Model::detect`] takes it.
#[derive(Deserialize)]
struct ClickJs {
    x: f64,
    y: f64,
}

/// A shoe's box as [`Model::find_shoes`] gives it.
#[derive(Serialize)]
struct ShoeJs {
    r#box: [f64; 4],
    score: f32,
}

/// One annotation `{image, x, y}`: the image stays a JS value until [`image_from_js`] reads it.
#[derive(Deserialize)]
struct AnnotationJs {
    #[serde(with = "serde_wasm_bindgen::preserve")]
    image: JsValue,
    x: f64,
    y: f64,
}

/// A [`DetectionRecord`] as JS gives it back: the heatmap stays a JS value until it is copied
/// out whole ([`DetectionJs::into_record`]), for the reason [`Model::detect`] gives.
#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct DetectionJs {
    x: f64,
    y: f64,
    #[serde(default)]
    score: f64,
    #[serde(with = "serde_wasm_bindgen::preserve")]
    heatmap: JsValue,
    width: usize,
    height: usize,
    image_width: usize,
    image_height: usize,
    #[serde(default)]
    presence: Option<f64>,
    #[serde(default)]
    hidden: Option<f64>,
    #[serde(default)]
    found: Option<bool>,
}

impl DetectionJs {
    /// The record, its heatmap (a typed array or an array of numbers) copied in one call;
    /// `i` names the detection in the error.
    fn into_record(self, i: usize) -> Result<DetectionRecord, JsError> {
        if !(js_sys::ArrayBuffer::is_view(&self.heatmap) || js_sys::Array::is_array(&self.heatmap))
        {
            return Err(error(format!(
                "detection {i}: heatmap must be a Float32Array or an array of numbers"
            )));
        }
        Ok(DetectionRecord {
            x: self.x,
            y: self.y,
            score: self.score,
            heatmap: Float32Array::new(&self.heatmap).to_vec(),
            width: self.width,
            height: self.height,
            image_width: self.image_width,
            image_height: self.image_height,
            presence: self.presence,
            hidden: self.hidden,
            found: self.found,
        })
    }
}

/// Parses a calibration. `format`: `"auto"` (told apart by content), `"tack"` (our JSON),
/// `"transforms"` (NeRF `transforms.json`, with `w`/`h`) or `"colmap"`; a COLMAP text model is
/// two files, so pass `cameras.txt` as `text` and `images.txt` as `imagesText`. Returns
/// `{cameras: [{name, width, height, fx, fy, cx, cy, world_from_camera}], warnings}`.
#[wasm_bindgen(js_name = parseCameras)]
pub fn parse_cameras(
    text: &str,
    format: &str,
    #[wasm_bindgen(js_name = imagesText)] images_text: Option<String>,
) -> Result<JsValue, JsError> {
    let format: Option<CalibrationFormat> = match format {
        "auto" => None,
        name => Some(from_js(
            JsValue::from_str(name),
            "format (\"auto\", \"tack\", \"transforms\" or \"colmap\")",
        )?),
    };
    let calibration =
        crate::calibration::parse_text(text, format, images_text.as_deref()).map_err(error)?;
    let record = calibration.to_record();
    // The file format leaves an empty list of warnings out; the API always gives the list.
    #[derive(serde::Serialize)]
    struct Parsed<'a> {
        cameras: &'a [CameraRecord],
        warnings: &'a [String],
    }
    to_js(&Parsed {
        cameras: &record.cameras,
        warnings: &record.warnings,
    })
}

/// The calibration of a [`parse_cameras`] result, or of its `cameras` array.
fn calibration_from_js(cameras: JsValue) -> Result<Calibration, JsError> {
    let record = if js_sys::Array::is_array(&cameras) {
        CalibrationRecord {
            cameras: from_js::<Vec<CameraRecord>>(cameras, "cameras")?,
            warnings: Vec::new(),
        }
    } else {
        from_js(cameras, "cameras")?
    };
    Calibration::from_record("cameras", record).map_err(error)
}

/// Pairs images `[{name, width, height}]` with the cameras of a [`parse_cameras`] result by the
/// rule `tack detect` uses (an exact file name, then the stem, else in order when no name agrees
/// and the counts do). Returns `{cameras: [index or null per image], byOrder}`; a camera claimed
/// by two images, or calibrated for another size than its image, is an error.
#[wasm_bindgen(js_name = matchCameras)]
pub fn match_cameras_js(images: JsValue, cameras: JsValue) -> Result<JsValue, JsError> {
    let images: Vec<ImageInfo> = from_js(images, "images (an array of {name, width, height})")?;
    let calibration = calibration_from_js(cameras)?;
    let matched = match_cameras(&calibration, &images).map_err(error)?;
    to_js(&matched)
}

/// Triangulates one keypoint from `detections` (as [`Model::detect`] returns them; `null` for an
/// image without one) in `cameras` (as [`parse_cameras`] returns them, same order), with the
/// paper's robust subset selection. Returns `{point, camerasUsed, score, reprojected,
/// reprojectionPx}`; indices and reprojections refer to the given order, `null` where a camera
/// had no detection or sees the point from behind.
#[wasm_bindgen]
pub fn triangulate(detections: JsValue, cameras: JsValue) -> Result<JsValue, JsError> {
    let detections: Vec<Option<DetectionJs>> = from_js(
        detections,
        "detections (an array of Model.detect results or null)",
    )?;
    let detections = detections
        .into_iter()
        .enumerate()
        .map(|(i, d)| d.map(|d| d.into_record(i)).transpose())
        .collect::<Result<Vec<_>, _>>()?;
    let calibration = calibration_from_js(cameras)?;
    let cameras: Vec<&Camera> = calibration.cameras.iter().map(|c| &c.camera).collect();
    if detections.len() != cameras.len() {
        return Err(error(format!(
            "{} detections for {} cameras: give one per camera (null where there is none)",
            detections.len(),
            cameras.len()
        )));
    }
    let parts = detections
        .iter()
        .zip(&cameras)
        .enumerate()
        .map(|(i, (d, camera))| {
            d.as_ref()
                .and_then(|d| Some((d, vote(d.found, d.hidden)?)))
                .map(|(d, weight)| Ok::<_, DetectError>((d.parts_in(camera)?, weight)))
                .transpose()
                .map_err(|e| error(format!("detection {i}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let views: Vec<Option<CameraDetection<'_>>> = parts
        .iter()
        .zip(&cameras)
        .map(|(p, camera)| {
            p.as_ref()
                .map(|((point, heatmap), weight)| CameraDetection {
                    camera,
                    heatmap,
                    point: *point,
                    weight: *weight,
                })
        })
        .collect();
    let t = triangulate_detections(&views, &TriangulationConfig::default()).map_err(error)?;
    to_js(&t)
}
