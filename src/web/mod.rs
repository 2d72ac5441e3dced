//! The browser API (wasm32 only): a thin wasm-bindgen layer over [`crate::detect`] and
//! [`crate::io`]. Every failure is a JS `Error` with a message (a rejected promise for the async
//! methods); Rust panics, which would kill the module, are not part of any path here, and
//! `console_error_panic_hook` prints one if a bug ever causes it.
//!
//! The ES module `js/tack.js` wraps this with URL loading and a progress callback.

use js_sys::{Array, Float32Array, Object, Reflect, Uint8Array};
use nalgebra::Point2;
use serde::Serialize;
use wasm_bindgen::prelude::*;

use crate::detect::{
    Annotation, CameraDetection, Detection, Detector, RgbImage, triangulate_detections,
};
use crate::geometry::{Camera, TriangulationConfig};
use crate::heatmap::Heatmap;
use crate::io::{self, Calibration};

#[wasm_bindgen(start)]
fn start() {
    console_error_panic_hook::set_once();
}

/// A JS `Error` carrying `message`.
fn error(message: impl std::fmt::Display) -> JsError {
    JsError::new(&message.to_string())
}

fn get(object: &JsValue, key: &str) -> Result<JsValue, JsError> {
    Reflect::get(object, &JsValue::from_str(key)).map_err(|_| error(format!("cannot read {key:?}")))
}

fn number(object: &JsValue, key: &str, what: &str) -> Result<f64, JsError> {
    get(object, key)?
        .as_f64()
        .ok_or_else(|| error(format!("{what}: {key:?} must be a number")))
}

/// An image from JS: an `ImageData`-like `{width, height, data}` (RGBA bytes), or the bytes of a
/// PNG/JPEG/WebP file (`Uint8Array` or `ArrayBuffer`).
fn image_from_js(value: &JsValue, what: &str) -> Result<RgbImage, JsError> {
    let bytes = if value.is_instance_of::<Uint8Array>() {
        Some(Uint8Array::from(value.clone()).to_vec())
    } else if value.is_instance_of::<js_sys::ArrayBuffer>() {
        Some(Uint8Array::new(value).to_vec())
    } else {
        None
    };
    if let Some(bytes) = bytes {
        return RgbImage::decode(&bytes).map_err(|e| error(format!("{what}: {e}")));
    }
    if !value.is_object() {
        return Err(error(format!(
            "{what}: expected ImageData {{width, height, data}} or the bytes of an image file"
        )));
    }
    let width = number(value, "width", what)?;
    let height = number(value, "height", what)?;
    let data = get(value, "data")?;
    if !(data.is_instance_of::<js_sys::Uint8ClampedArray>() || data.is_instance_of::<Uint8Array>())
    {
        return Err(error(format!("{what}: \"data\" must hold RGBA bytes")));
    }
    let rgba = Uint8Array::new(&data).to_vec();
    let size = |v: f64| (v.fract() == 0.0 && v >= 0.0).then_some(v as usize);
    let (Some(w), Some(h)) = (size(width), size(height)) else {
        return Err(error(format!(
            "{what}: width and height must be whole numbers"
        )));
    };
    RgbImage::from_rgba8(w, h, &rgba).map_err(|e| error(format!("{what}: {e}")))
}

/// Whether this JS realm exposes `navigator.gpu`.
fn has_webgpu() -> bool {
    let global = js_sys::global();
    Reflect::get(&global, &"navigator".into())
        .ok()
        .filter(|n| n.is_object())
        .and_then(|n| Reflect::get(&n, &"gpu".into()).ok())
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
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct ModelInfo<'a> {
    backend: &'a str,
    input_width: usize,
    input_height: usize,
    embedding_size: usize,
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
        Ok(Model { detector })
    }

    /// The backend that runs this model: `"webgpu"` or `"cpu"`.
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.detector.backend().into()
    }

    /// The network and its training: `{backend, inputWidth, inputHeight, embeddingSize,
    /// baseChannels, stages, steps, tasks, note}`.
    pub fn info(&self) -> Result<JsValue, JsError> {
        let c = self.detector.config();
        let m = self.detector.meta();
        let info = ModelInfo {
            backend: self.detector.backend(),
            input_width: c.width,
            input_height: c.height,
            embedding_size: c.embedding_size,
            base_channels: c.base_channels,
            stages: c.stages,
            steps: m.steps,
            tasks: m.tasks,
            note: &m.note,
        };
        serde_wasm_bindgen::to_value(&info).map_err(error)
    }

    /// The task embedding of one or more annotations `[{image, x, y}]` of the same keypoint
    /// (the mean of their encodings); `x, y` are pixels of each image.
    pub async fn embed(&self, annotations: JsValue) -> Result<Float32Array, JsError> {
        if !Array::is_array(&annotations) {
            return Err(error("annotations must be an array of {image, x, y}"));
        }
        let list = Array::from(&annotations);
        let mut images = Vec::with_capacity(list.length() as usize);
        let mut points = Vec::with_capacity(images.capacity());
        for (i, a) in list.iter().enumerate() {
            let what = format!("annotation {i}");
            if !a.is_object() {
                return Err(error(format!("{what}: expected {{image, x, y}}")));
            }
            images.push(image_from_js(&get(&a, "image")?, &what)?);
            points.push((number(&a, "x", &what)?, number(&a, "y", &what)?));
        }
        let annotations: Vec<Annotation<'_>> = images
            .iter()
            .zip(&points)
            .map(|(image, &(x, y))| Annotation { image, x, y })
            .collect();
        let embedding = self.detector.embed(&annotations).await.map_err(error)?;
        Ok(Float32Array::from(embedding.as_slice()))
    }

    /// Finds the embedded keypoint in `image`: `{x, y, score, heatmap, width, height,
    /// imageWidth, imageHeight}` with `x, y` in the image's pixels and `heatmap` (peak 1,
    /// `width × height`, row-major) covering the whole image.
    pub async fn detect(
        &self,
        embedding: Float32Array,
        image: JsValue,
    ) -> Result<JsValue, JsError> {
        let image = image_from_js(&image, "image")?;
        let d = self
            .detector
            .detect(&embedding.to_vec(), &image)
            .await
            .map_err(error)?;
        detection_to_js(&d)
    }
}

fn detection_to_js(d: &Detection) -> Result<JsValue, JsError> {
    let o = Object::new();
    let set = |k: &str, v: JsValue| {
        Reflect::set(&o, &k.into(), &v).map_err(|_| error("cannot build the result"))
    };
    set("x", d.point.x.into())?;
    set("y", d.point.y.into())?;
    set("score", d.score.into())?;
    set("heatmap", Float32Array::from(d.overlay().as_slice()).into())?;
    set("width", (d.heatmap.width() as u32).into())?;
    set("height", (d.heatmap.height() as u32).into())?;
    set("imageWidth", (d.letterbox.source.0 as u32).into())?;
    set("imageHeight", (d.letterbox.source.1 as u32).into())?;
    Ok(o.into())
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
    let no_sizes = |_: &str| None;
    let is_colmap = format == "colmap"
        || (format == "auto" && io::detect_format(text) == Some(io::Format::Colmap));
    if is_colmap && images_text.is_none() {
        return Err(error(
            "a COLMAP model is two files: pass images.txt as the third argument",
        ));
    }
    let colmap = || {
        let images = images_text.as_deref().unwrap_or_default();
        io::parse_colmap("cameras.txt", text, "images.txt", images)
    };
    let calibration = match format {
        "tack" => io::parse_tack_json("calibration", text),
        "transforms" => io::parse_transforms("transforms.json", text, &no_sizes),
        "colmap" => colmap(),
        "auto" => match io::detect_format(text) {
            Some(io::Format::Colmap) => colmap(),
            Some(_) => io::parse_json("calibration", text, &no_sizes),
            None => {
                return Err(error(
                    "calibration: not tack JSON, transforms.json or a COLMAP text model",
                ));
            }
        },
        other => {
            return Err(error(format!(
                "format must be \"auto\", \"tack\", \"transforms\" or \"colmap\", not {other:?}"
            )));
        }
    }
    .map_err(error)?;
    calibration_to_js(&calibration)
}

fn calibration_to_js(calibration: &Calibration) -> Result<JsValue, JsError> {
    let mut value: serde_json::Value =
        serde_json::from_str(&io::to_tack_json(calibration)).map_err(error)?;
    value["warnings"] = calibration.warnings.clone().into();
    value
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(error)
}

/// The cameras of a [`parse_cameras`] result (or its `cameras` array).
fn cameras_from_js(cameras: &JsValue) -> Result<Vec<Camera>, JsError> {
    let list = if Array::is_array(cameras) {
        cameras.clone()
    } else {
        get(cameras, "cameras")?
    };
    let value: serde_json::Value =
        serde_wasm_bindgen::from_value(list).map_err(|e| error(format!("cameras: {e}")))?;
    let text = serde_json::json!({ "cameras": value }).to_string();
    let calibration = io::parse_tack_json("cameras", &text).map_err(error)?;
    Ok(calibration.cameras.into_iter().map(|c| c.camera).collect())
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct TriangulatedJs {
    point: [f64; 3],
    cameras_used: Vec<usize>,
    score: f64,
    reprojected: Vec<Option<[f64; 2]>>,
    reprojection_px: Vec<Option<f64>>,
}

/// Triangulates one keypoint from `detections` (as [`Model::detect`] returns them; `null` for an
/// image without one) in `cameras` (as [`parse_cameras`] returns them, same order), with the
/// paper's robust subset selection. Returns `{point, camerasUsed, score, reprojected,
/// reprojectionPx}`; indices and reprojections refer to the given order, `null` where a camera
/// had no detection or sees the point from behind.
#[wasm_bindgen]
pub fn triangulate(detections: JsValue, cameras: JsValue) -> Result<JsValue, JsError> {
    if !Array::is_array(&detections) {
        return Err(error("detections must be an array"));
    }
    let detections = Array::from(&detections);
    let cameras = cameras_from_js(&cameras)?;
    if detections.length() as usize != cameras.len() {
        return Err(error(format!(
            "{} detections for {} cameras: give one per camera (null where there is none)",
            detections.length(),
            cameras.len()
        )));
    }
    let mut kept = Vec::new();
    for (i, (d, camera)) in detections.iter().zip(&cameras).enumerate() {
        if d.is_null() || d.is_undefined() {
            continue;
        }
        let what = format!("detection {i}");
        let whole = |k: &str| -> Result<usize, JsError> {
            let v = number(&d, k, &what)?;
            (v.fract() == 0.0 && v >= 1.0)
                .then_some(v as usize)
                .ok_or_else(|| error(format!("{what}: {k:?} must be a positive whole number")))
        };
        let (w, h) = (whole("width")?, whole("height")?);
        let (iw, ih) = (whole("imageWidth")?, whole("imageHeight")?);
        if (iw, ih) != (camera.width as usize, camera.height as usize) {
            return Err(error(format!(
                "{what}: the image is {iw}×{ih} but camera {i} is calibrated for {}×{}",
                camera.width, camera.height
            )));
        }
        let map = get(&d, "heatmap")?;
        if !map.is_instance_of::<Float32Array>() {
            return Err(error(format!("{what}: \"heatmap\" must be a Float32Array")));
        }
        // The overlay is exp(p − max p); its log is the logits up to a constant, which the
        // triangulation's score ignores.
        let logits: Vec<f32> = Float32Array::from(map)
            .to_vec()
            .iter()
            .map(|v| v.max(1e-30).ln())
            .collect();
        let heatmap = Heatmap::new(w, h, logits).map_err(|e| error(format!("{what}: {e}")))?;
        let point = Point2::new(number(&d, "x", &what)?, number(&d, "y", &what)?);
        kept.push((i, heatmap, point));
    }
    let views: Vec<CameraDetection<'_>> = kept
        .iter()
        .map(|(i, heatmap, point)| CameraDetection {
            camera: &cameras[*i],
            heatmap,
            point: *point,
        })
        .collect();
    let t = triangulate_detections(&views, &TriangulationConfig::default()).map_err(error)?;
    let mut reprojected = vec![None; cameras.len()];
    let mut reprojection_px = vec![None; cameras.len()];
    for (k, (i, _, _)) in kept.iter().enumerate() {
        reprojected[*i] = t.reprojected[k].map(|p| [p.x, p.y]);
        reprojection_px[*i] = t.reprojection_px[k];
    }
    let result = TriangulatedJs {
        point: [t.point.x, t.point.y, t.point.z],
        cameras_used: t.cameras_used.iter().map(|&k| kept[k].0).collect(),
        score: t.score,
        reprojected,
        reprojection_px,
    };
    result
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(error)
}
