//! Cameras from a person's own photos in the browser ([`crate::sfm::photos`]), their metric
//! scale from the shoe's length, and their export as tack JSON and COLMAP text.
//!
//! A photo is reduced to its keypoints as it is added, so the page never holds a set of
//! 12-megapixel photos for the estimate; the page may also hand over a smaller copy of a photo
//! with the photo's own size, and gets cameras for the photo's pixels.

use js_sys::Uint8Array;
use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};
use wasm_bindgen::prelude::*;

use super::{calibration_from_js, error, from_js, image_from_js, to_js};
use crate::calibration::{CalibrationRecord, to_colmap_text, to_tack_json};
use crate::sfm::exif::focal_length;
use crate::sfm::photos::{
    FeatureConfig, PhotoFeatures, estimate_cameras, name_photos, photo_features,
};
use crate::sfm::reconstruct::ReconstructConfig;
use crate::sfm::shoe_size::ShoeLength;
use crate::sfm::xfeat::XFeat;

/// Camera estimation from photos: XFeat loaded once, photos added one by one, then
/// [`Self::estimate`].
#[wasm_bindgen]
pub struct CameraEstimator {
    xfeat: XFeat,
    features: FeatureConfig,
    photos: Vec<(String, PhotoFeatures)>,
}

/// `addPhoto`'s options: the photo's file (for its EXIF focal length) and its own size when
/// `image` is a reduced copy of it.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct PhotoOptions {
    #[serde(default, with = "serde_wasm_bindgen::preserve")]
    file: JsValue,
    width: Option<u32>,
    height: Option<u32>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct PhotoSummary<'a> {
    name: &'a str,
    width: u32,
    height: u32,
    keypoints: usize,
    focal_px: Option<f64>,
}

/// `estimate`'s options.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
struct EstimateOptions {
    fov_deg: Option<f64>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Estimate {
    /// The placed photos' cameras, named by photo (what `triangulate` and `matchCameras` take).
    calibration: CalibrationRecord,
    placed: Vec<String>,
    unplaced: Vec<String>,
    /// "arbitrary": distances are right up to one factor ([`scale_cameras`] makes them metres).
    units: &'static str,
    rms_px: f64,
    points: usize,
}

#[wasm_bindgen]
impl CameraEstimator {
    /// Loads XFeat from its safetensors bytes (the package's `weights/xfeat.safetensors`); it
    /// runs on the CPU build's flex backend.
    pub fn load(weights: Uint8Array) -> Result<CameraEstimator, JsError> {
        let xfeat = XFeat::from_safetensors(&weights.to_vec(), &burn::tensor::Device::flex())
            .map_err(|e| error(format!("XFeat weights: {e}")))?;
        Ok(Self {
            xfeat,
            features: FeatureConfig::default(),
            photos: Vec::new(),
        })
    }

    /// Adds a photo under `name` (names must differ: cameras are named by them). `image`: an
    /// `ImageData`-like `{width, height, data}` or the bytes of a PNG/JPEG/WebP file.
    /// `options`: `{file}` the file's bytes where `image` is pixels (for its EXIF focal
    /// length), `{width, height}` the photo's own size where `image` is a reduced copy.
    /// Returns `{name, width, height, keypoints, focalPx}`.
    #[wasm_bindgen(js_name = addPhoto)]
    pub fn add_photo(
        &mut self,
        name: String,
        image: JsValue,
        options: JsValue,
    ) -> Result<JsValue, JsError> {
        if self.photos.iter().any(|(n, _)| *n == name) {
            return Err(error(format!(
                "two photos are named {name}: the cameras are named by photo"
            )));
        }
        let options: PhotoOptions = if options.is_undefined() || options.is_null() {
            PhotoOptions::default()
        } else {
            from_js(options, "options ({file, width, height})")?
        };
        let file_bytes = if image.is_instance_of::<Uint8Array>()
            || image.is_instance_of::<js_sys::ArrayBuffer>()
        {
            Some(Uint8Array::new(&image).to_vec())
        } else if options.file.is_undefined() || options.file.is_null() {
            None
        } else {
            Some(Uint8Array::new(&options.file).to_vec())
        };
        let pixels = image_from_js(image, &name)?;
        let (w, h) = (pixels.width() as u32, pixels.height() as u32);
        let (width, height) = match (options.width, options.height) {
            (None, None) => (w, h),
            (Some(width), Some(height)) => {
                let aspect = |a: u32, b: u32| f64::from(a) / f64::from(b);
                if width < w
                    || height < h
                    || (aspect(width, height) / aspect(w, h) - 1.0).abs() > 0.01
                {
                    return Err(error(format!(
                        "{name}: a {w}×{h} copy cannot be of a {width}×{height} photo (same shape, not larger)"
                    )));
                }
                (width, height)
            }
            _ => {
                return Err(error(format!(
                    "{name}: give both width and height, or neither"
                )));
            }
        };
        let focal_px = file_bytes
            .as_deref()
            .and_then(|bytes| focal_length(bytes, width, height))
            .map(|f| f.pixels);
        let mut features = photo_features(&self.xfeat, &pixels, focal_px, &self.features);
        drop(pixels);
        if (width, height) != (w, h) {
            let (sx, sy) = (
                f64::from(width) / f64::from(w),
                f64::from(height) / f64::from(h),
            );
            for k in &mut features.keypoints {
                let p = Point2::new(
                    (f64::from(k.x) + 0.5) * sx - 0.5,
                    (f64::from(k.y) + 0.5) * sy - 0.5,
                );
                (k.x, k.y) = (p.x as f32, p.y as f32);
            }
            (features.width, features.height) = (width, height);
        }
        let summary = PhotoSummary {
            name: &name,
            width,
            height,
            keypoints: features.keypoints.len(),
            focal_px,
        };
        let out = to_js(&summary)?;
        self.photos.push((name, features));
        Ok(out)
    }

    /// How many photos have been added.
    #[wasm_bindgen(getter)]
    pub fn count(&self) -> usize {
        self.photos.len()
    }

    /// Forgets every photo.
    pub fn clear(&mut self) {
        self.photos.clear();
    }

    /// Estimates the cameras of the photos added (`options`: `{fovDeg}`, the field of view
    /// assumed where a photo's file gives no focal length, default 60). Returns `{calibration,
    /// placed, unplaced, units: "arbitrary", rmsPx, points}`; too few shared features, too
    /// little parallax or photos that share nothing are an error naming the photos.
    pub fn estimate(&self, options: JsValue) -> Result<JsValue, JsError> {
        let options: EstimateOptions = if options.is_undefined() || options.is_null() {
            EstimateOptions::default()
        } else {
            from_js(options, "options ({fovDeg})")?
        };
        let mut config = ReconstructConfig::default();
        if let Some(fov) = options.fov_deg {
            if !(fov > 1.0 && fov < 170.0) {
                return Err(error("fovDeg must lie between 1 and 170"));
            }
            config.default_fov_deg = fov;
        }
        let names: Vec<String> = self.photos.iter().map(|(n, _)| n.clone()).collect();
        if self.photos.len() < 2 {
            return Err(error(format!(
                "cameras need 2 or more photos of the object from different places; {} given",
                self.photos.len()
            )));
        }
        let features: Vec<PhotoFeatures> = self.photos.iter().map(|(_, f)| f.clone()).collect();
        let reconstruction =
            estimate_cameras(&features, &self.features.matching, &config, &mut Vec::new())
                .map_err(|e| error(name_photos(&e, &names)))?;
        let named = reconstruction.calibration(&names);
        to_js(&Estimate {
            calibration: named.calibration.to_record(),
            placed: named.placed,
            unplaced: named.unplaced,
            units: "arbitrary",
            rms_px: reconstruction.rms_px,
            points: reconstruction.points.len(),
        })
    }
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Scaled {
    calibration: CalibrationRecord,
    metres_per_unit: f64,
    length_m: f64,
}

/// `cameras` (a calibration known up to scale) in metres: scaled so that the points `a` and
/// `b` (say the shoe's toe and heel, triangulated in those cameras) lie `length` apart, a length
/// ("27 cm", "270 mm", "10.6 in") or a shoe size ("EU 42", "UK 8", "US men 9", "US women 10",
/// its last plus 1.5 cm of sole). Returns `{calibration, metresPerUnit, lengthM}`.
#[wasm_bindgen(js_name = scaleCameras)]
pub fn scale_cameras(
    cameras: JsValue,
    a: Vec<f64>,
    b: Vec<f64>,
    length: &str,
) -> Result<JsValue, JsError> {
    let calibration = calibration_from_js(cameras)?;
    let length_m = ShoeLength::parse(length)
        .and_then(ShoeLength::metres)
        .map_err(error)?;
    let point = |p: &[f64], what: &str| match p {
        [x, y, z] if p.iter().all(|v| v.is_finite()) => Ok(Point3::new(*x, *y, *z)),
        _ => Err(error(format!("{what} must be [x, y, z], finite"))),
    };
    let apart = (point(&a, "the first point")? - point(&b, "the second point")?).norm();
    let metres_per_unit = length_m / apart;
    let scaled = calibration
        .scaled(metres_per_unit)
        .ok_or_else(|| error("the two points coincide: they give no scale"))?;
    to_js(&Scaled {
        calibration: scaled.to_record(),
        metres_per_unit,
        length_m,
    })
}

/// `cameras` as tack's JSON text (what `tack detect --cameras` and `parseCameras` read).
#[wasm_bindgen(js_name = camerasToTackJson)]
pub fn cameras_to_tack_json(cameras: JsValue) -> Result<String, JsError> {
    Ok(to_tack_json(&calibration_from_js(cameras)?))
}

#[derive(Serialize)]
struct ColmapFiles {
    cameras: String,
    images: String,
}

/// `cameras` as a COLMAP text model: `{cameras, images}`, the texts of `cameras.txt` and
/// `images.txt` (one PINHOLE camera per photo).
#[wasm_bindgen(js_name = camerasToColmap)]
pub fn cameras_to_colmap(cameras: JsValue) -> Result<JsValue, JsError> {
    let text = to_colmap_text(&calibration_from_js(cameras)?).map_err(error)?;
    to_js(&ColmapFiles {
        cameras: text.cameras,
        images: text.images,
    })
}
