//! The wasm API's JS-facing entry points, called natively with anything JS could pass: RGBA
//! buffers of any claimed size, annotation coordinates and embeddings with NaN and infinities,
//! calibration text in any format, image lists to match, and detection records to triangulate.
#![no_main]

use std::sync::LazyLock;

use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;
use tack::calibration::{CalibrationFormat, parse_text};
use tack::detect::{
    Annotation, CameraDetection, DetectionRecord, Detector, ImageInfo, PlanarRgb, match_cameras,
    triangulate_detections,
};
use tack::geometry::TriangulationConfig;

static DETECTOR: LazyLock<Detector> = LazyLock::new(tack_fuzz::tiny_detector);

#[derive(Arbitrary, Debug)]
struct Input {
    width: u16,
    height: u16,
    rgba: Vec<u8>,
    points: Vec<(f64, f64)>,
    embedding: Vec<f32>,
    format: u8,
    cameras: String,
    images_text: Option<String>,
    images: Vec<(String, u32, u32)>,
    detections: Vec<Option<Record>>,
}

#[derive(Arbitrary, Debug)]
struct Record {
    x: f64,
    y: f64,
    heatmap: Vec<f32>,
    width: u8,
    height: u8,
    image_width: u16,
    image_height: u16,
}

fuzz_target!(|input: Input| {
    if let Ok(image) =
        PlanarRgb::from_rgba8(input.width.into(), input.height.into(), &input.rgba)
    {
        let annotations: Vec<Annotation<'_>> = input
            .points
            .iter()
            .take(4)
            .map(|&(x, y)| Annotation { image: &image, x, y })
            .collect();
        if let Ok(embedding) = futures_lite::future::block_on(DETECTOR.embed(&annotations)) {
            assert!(embedding.iter().all(|v| v.is_finite()));
        }
        if let Ok(found) = futures_lite::future::block_on(DETECTOR.detect(&input.embedding, &image)) {
            assert!(found.point.x.is_finite() && found.point.y.is_finite());
        }
    }
    let format = match input.format % 4 {
        0 => None,
        1 => Some(CalibrationFormat::Tack),
        2 => Some(CalibrationFormat::Transforms),
        _ => Some(CalibrationFormat::Colmap),
    };
    let Ok(calibration) = parse_text(&input.cameras, format, input.images_text.as_deref()) else {
        return;
    };
    tack_fuzz::check_calibration(&calibration);
    let images: Vec<ImageInfo> = input
        .images
        .into_iter()
        .map(|(name, width, height)| ImageInfo { name, width, height })
        .collect();
    let _ = match_cameras(&calibration, &images);
    let records: Vec<Option<DetectionRecord>> = input
        .detections
        .into_iter()
        .map(|d| {
            d.map(|r| DetectionRecord {
                x: r.x,
                y: r.y,
                score: 0.0,
                heatmap: r.heatmap,
                width: r.width.into(),
                height: r.height.into(),
                image_width: r.image_width.into(),
                image_height: r.image_height.into(),
            })
        })
        .collect();
    let parts: Vec<_> = records
        .iter()
        .zip(&calibration.cameras)
        .map(|(r, c)| r.as_ref().and_then(|r| r.parts_in(&c.camera).ok()))
        .collect();
    let views: Vec<Option<CameraDetection<'_>>> = parts
        .iter()
        .zip(&calibration.cameras)
        .map(|(p, c)| {
            p.as_ref().map(|(point, heatmap)| CameraDetection {
                camera: &c.camera,
                heatmap,
                point: *point,
            })
        })
        .collect();
    if let Ok(t) = triangulate_detections(&views, &TriangulationConfig::default()) {
        assert!(t.point.iter().all(|v| v.is_finite()), "{t:?}");
    }
});
