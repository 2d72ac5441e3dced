//! `tack detect`: the browser demo's pipeline from the command line. Annotate a point in one or
//! more images, find it in others, and, given their calibration, triangulate it.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use image::{Rgb, RgbImage as Picture};
use serde::Serialize;

use tack::data::preview::{PREDICTION, PREDICTION_MARK, TARGET_MARK, draw_cross};
use tack::detect::{
    Annotation, CameraDetection, Detection, Detector, RgbImage, triangulate_detections,
};
use tack::geometry::TriangulationConfig;
use tack::io::Calibration;

use super::backend::{BackendArg, device};
use super::{Triangulated, calibration_at, triangulation_config};

/// The shipped weights, so that `tack detect` works from any folder without a path.
const SHIPPED_WEIGHTS: &[u8] = include_bytes!("../../../weights/tack.tack");

/// Options of `tack detect`.
#[derive(Args)]
pub struct DetectArgs {
    /// Weights file (.tack); without it, the shipped `weights/tack.tack`, built into the tool.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// An annotated point, IMAGE@X,Y in that image's pixels (centre of the top-left pixel at
    /// 0,0). Repeat it with other views of the same point: their embeddings are averaged.
    #[arg(long = "annotate", required = true, value_parser = parse_annotation)]
    annotations: Vec<AnnotationArg>,
    /// Images to find the point in (PNG, JPEG or WebP, any size).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Calibration of the images (tack JSON, COLMAP text model, transforms.json): triangulate
    /// the point. Cameras are matched to images by file name or stem, else by order when the
    /// counts agree.
    #[arg(long)]
    cameras: Option<PathBuf>,
    /// Reprojection error (pixels) under which a camera agrees with the point.
    #[arg(long, default_value_t = TriangulationConfig::default().inlier_threshold_px)]
    inlier_px: f64,
    /// Rays closer to parallel than this many degrees do not define a point.
    #[arg(long, default_value_t = TriangulationConfig::default().min_ray_angle_deg)]
    min_angle_deg: f64,
    /// Write a PNG per image into this folder: heatmap (red overlay), detection (red cross),
    /// annotation (blue), triangulated point reprojected (green).
    #[arg(long)]
    overlays: Option<PathBuf>,
    /// Compute backend.
    #[arg(long, value_enum, default_value = "flex")]
    backend: BackendArg,
}

/// `--annotate IMAGE@X,Y`.
#[derive(Clone, Debug)]
struct AnnotationArg {
    image: PathBuf,
    x: f64,
    y: f64,
}

fn parse_annotation(text: &str) -> Result<AnnotationArg, String> {
    let bad = || format!("{text:?} is not IMAGE@X,Y (e.g. view0.png@75.5,92)");
    let (image, at) = text.rsplit_once('@').ok_or_else(bad)?;
    let (x, y) = at.split_once(',').ok_or_else(bad)?;
    let number = |s: &str| s.trim().parse::<f64>().map_err(|_| bad());
    if image.is_empty() {
        return Err(bad());
    }
    Ok(AnnotationArg {
        image: image.into(),
        x: number(x)?,
        y: number(y)?,
    })
}

#[derive(Serialize)]
struct Output {
    backend: String,
    /// The task embedding (mean over the annotations).
    embedding: Vec<f32>,
    detections: Vec<DetectionOut>,
    /// Present with `--cameras`.
    #[serde(skip_serializing_if = "Option::is_none")]
    triangulation: Option<Triangulated>,
    timing_ms: Timing,
}

#[derive(Serialize)]
struct DetectionOut {
    image: String,
    x: f64,
    y: f64,
    /// Heatmap mass within 2σ of the point: near 1 sharp, low unsure.
    score: f64,
    width: usize,
    height: usize,
    /// The matched camera's name, with `--cameras`.
    #[serde(skip_serializing_if = "Option::is_none")]
    camera: Option<String>,
}

#[derive(Serialize)]
struct Timing {
    load: f64,
    embed: f64,
    detect_per_view: f64,
}

fn milliseconds(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn read_image(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    RgbImage::decode(&bytes).with_context(|| format!("{}", path.display()))
}

/// Runs `tack detect`.
pub fn run(args: &DetectArgs) -> Result<()> {
    let config = triangulation_config(args.inlier_px, args.min_angle_deg)?;
    // Everything that can be wrong with the input is found before the network runs.
    let images: Vec<RgbImage> = args
        .images
        .iter()
        .map(|p| read_image(p))
        .collect::<Result<_>>()?;
    // An annotated image that is also searched is decoded once.
    let annotated: Vec<Cow<'_, RgbImage>> = args
        .annotations
        .iter()
        .map(|a| match args.images.iter().position(|p| *p == a.image) {
            Some(i) => Ok(Cow::Borrowed(&images[i])),
            None => read_image(&a.image).map(Cow::Owned),
        })
        .collect::<Result<_>>()?;
    let cameras = match &args.cameras {
        Some(path) => Some(match_cameras(path, &args.images, &images)?),
        None => None,
    };

    let start = Instant::now();
    let (bytes, shown): (Cow<'_, [u8]>, String) = match &args.weights {
        Some(path) => (
            std::fs::read(path)
                .with_context(|| format!("{}: cannot read", path.display()))?
                .into(),
            path.display().to_string(),
        ),
        None => (SHIPPED_WEIGHTS.into(), "the built-in weights".into()),
    };
    let backend = args.backend.name().to_owned();
    let detector =
        Detector::from_weights(&bytes, device(args.backend)?, &backend).with_context(|| shown)?;
    let load = milliseconds(start);

    let start = Instant::now();
    let annotations: Vec<Annotation<'_>> = args
        .annotations
        .iter()
        .zip(&annotated)
        .map(|(a, image)| Annotation {
            image: image.as_ref(),
            x: a.x,
            y: a.y,
        })
        .collect();
    let embedding = futures_lite::future::block_on(detector.embed(&annotations))
        .map_err(|e| annotation_error(e, &args.annotations))?;
    let embed = milliseconds(start);

    let start = Instant::now();
    let detections: Vec<Detection> = images
        .iter()
        .zip(&args.images)
        .map(|(image, path)| {
            futures_lite::future::block_on(detector.detect(&embedding, image))
                .with_context(|| format!("{}", path.display()))
        })
        .collect::<Result<_>>()?;
    let detect_per_view = milliseconds(start) / images.len() as f64;

    let triangulation = match &cameras {
        Some((calibration, matched)) => {
            Some(triangulate(calibration, matched, &detections, &config)?)
        }
        None => None,
    };
    if let Some(dir) = &args.overlays {
        write_overlays(dir, args, &images, &detections, triangulation.as_ref())?;
    }
    let out = Output {
        backend,
        embedding,
        detections: detections
            .iter()
            .enumerate()
            .map(|(i, d)| DetectionOut {
                image: args.images[i].display().to_string(),
                x: d.point.x,
                y: d.point.y,
                score: d.score,
                width: images[i].width(),
                height: images[i].height(),
                camera: cameras
                    .as_ref()
                    .map(|(c, matched)| c.cameras[matched[i]].name.clone()),
            })
            .collect(),
        triangulation: triangulation.map(|(t, _)| t),
        timing_ms: Timing {
            load,
            embed,
            detect_per_view,
        },
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// Names the annotation (by its `--annotate` text) in an embedding error.
fn annotation_error(e: tack::detect::DetectError, annotations: &[AnnotationArg]) -> anyhow::Error {
    match &e {
        tack::detect::DetectError::PointOutside { index, .. } => {
            let a = &annotations[*index];
            anyhow::Error::new(e).context(format!(
                "--annotate {}@{},{}",
                a.image.display(),
                a.x,
                a.y
            ))
        }
        _ => anyhow::Error::new(e),
    }
}

/// The calibration and, per image, the index of its camera (whose size must be the image's).
fn match_cameras(
    path: &Path,
    paths: &[PathBuf],
    images: &[RgbImage],
) -> Result<(Calibration, Vec<usize>)> {
    let calibration = calibration_at(path)?;
    let by_name: Vec<Option<usize>> = paths
        .iter()
        .map(|p| calibration.for_image(&p.display().to_string()))
        .collect();
    let matched: Vec<usize> = if by_name.iter().all(Option::is_some) {
        by_name.into_iter().flatten().collect()
    } else if by_name.iter().all(Option::is_none) && calibration.cameras.len() == paths.len() {
        eprintln!(
            "tack: warning: no camera of {} is named like an image; pairing them in order",
            path.display()
        );
        (0..paths.len()).collect()
    } else {
        let missing: Vec<String> = paths
            .iter()
            .zip(&by_name)
            .filter(|(_, m)| m.is_none())
            .map(|(p, _)| p.display().to_string())
            .collect();
        let names: Vec<&str> = calibration
            .cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect();
        bail!(
            "{}: no camera for {} (its cameras are {})",
            path.display(),
            missing.join(", "),
            names.join(", ")
        );
    };
    for (i, &c) in matched.iter().enumerate() {
        if matched[..i].contains(&c) {
            bail!(
                "{}: camera {:?} matches two images",
                path.display(),
                calibration.cameras[c].name
            );
        }
        let camera = &calibration.cameras[c];
        let (w, h) = (images[i].width(), images[i].height());
        if (camera.camera.width as usize, camera.camera.height as usize) != (w, h) {
            bail!(
                "{}: camera {:?} is {}×{} but {} is {w}×{h}",
                path.display(),
                camera.name,
                camera.camera.width,
                camera.camera.height,
                paths[i].display()
            );
        }
    }
    if matched.len() < 2 {
        bail!("triangulation needs at least two calibrated images");
    }
    Ok((calibration, matched))
}

/// The paper's robust triangulation over the detections, and the reprojected point per image.
fn triangulate(
    calibration: &Calibration,
    matched: &[usize],
    detections: &[Detection],
    config: &TriangulationConfig,
) -> Result<(Triangulated, Vec<Option<nalgebra::Point2<f64>>>)> {
    let views: Vec<CameraDetection<'_>> = matched
        .iter()
        .zip(detections)
        .map(|(&c, d)| CameraDetection {
            camera: &calibration.cameras[c].camera,
            heatmap: &d.heatmap,
            point: d.point,
        })
        .collect();
    let t = triangulate_detections(&views, config).context("cannot triangulate")?;
    let name = |i: usize| calibration.cameras[matched[i]].name.clone();
    Ok((
        Triangulated {
            point: [t.point.x, t.point.y, t.point.z],
            cameras_used: t.cameras_used.iter().map(|&i| name(i)).collect(),
            reprojection_px: (0..matched.len())
                .map(|i| (name(i), t.reprojection_px[i]))
                .collect(),
        },
        t.reprojected,
    ))
}

fn write_overlays(
    dir: &Path,
    args: &DetectArgs,
    images: &[RgbImage],
    detections: &[Detection],
    triangulation: Option<&(Triangulated, Vec<Option<nalgebra::Point2<f64>>>)>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    for (i, (image, detection)) in images.iter().zip(detections).enumerate() {
        let mut picture = overlay(image, detection);
        for a in args
            .annotations
            .iter()
            .filter(|a| a.image == args.images[i])
        {
            draw_cross(&mut picture, a.x, a.y, TARGET_MARK);
        }
        if let Some(Some(p)) = triangulation.map(|(_, reprojected)| reprojected[i]) {
            draw_cross(&mut picture, p.x, p.y, [40, 220, 80]);
        }
        draw_cross(
            &mut picture,
            detection.point.x,
            detection.point.y,
            PREDICTION_MARK,
        );
        let stem = args.images[i]
            .file_stem()
            .map_or_else(|| format!("image{i}"), |s| s.to_string_lossy().into_owned());
        let path = dir.join(format!("{i:02}-{stem}.png"));
        let mut png = Vec::new();
        picture.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        tack::io::atomic::write_atomically(&path, &png)
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    eprintln!("tack: wrote {} overlays to {}", images.len(), dir.display());
    Ok(())
}

/// The image with the detection's heatmap (peak scaled to 1) blended in red, the heatmap
/// stretched over the whole image as [`Detection::heatmap`] lines up with it.
fn overlay(image: &RgbImage, detection: &Detection) -> Picture {
    let (w, h) = (image.width(), image.height());
    let heat = detection.overlay();
    let (hw, hh) = (detection.heatmap.width(), detection.heatmap.height());
    let plane = image.planar();
    Picture::from_fn(w as u32, h as u32, |x, y| {
        let (x, y) = (x as usize, y as usize);
        let hx = ((x * hw) / w).min(hw - 1);
        let hy = ((y * hh) / h).min(hh - 1);
        let t = 0.6 * heat[hy * hw + hx];
        let i = y * w + x;
        Rgb(std::array::from_fn(|c| {
            let v = plane[c * w * h + i] * (1.0 - t) + PREDICTION[c] * t;
            (v.clamp(0.0, 1.0) * 255.0).round() as u8
        }))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn annotations_parse_and_bad_ones_say_the_form() {
        let a = parse_annotation("shots/a@b.png@75.5, 92").unwrap();
        assert_eq!(a.image, PathBuf::from("shots/a@b.png"));
        assert_eq!((a.x, a.y), (75.5, 92.0));
        for bad in [
            "view0.png",
            "view0.png@1",
            "@1,2",
            "v.png@x,2",
            "v.png@1,2,3",
        ] {
            let err = parse_annotation(bad).unwrap_err();
            assert!(err.contains("IMAGE@X,Y"), "{bad}: {err}");
        }
    }
}
