//! `tack detect`: the browser demo's pipeline from the command line. Annotate a point in one or
//! more images, find it in others, and, given their calibration, triangulate it.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Serialize;

use tack::calibration::Calibration;
use tack::detect::footwear::FootwearDetector;
use tack::detect::{
    Annotation, CameraDetection, CameraMatch, Detection, Detector, ImageInfo, PlanarRgb,
    Triangulation, crop, match_cameras, triangulate_detections, vote,
};
use tack::figure::{
    PREDICTION, PREDICTION_MARK, REPROJECTION_MARK, TARGET_MARK, blend_heatmap, draw_cross, picture,
};

use crate::backend::{BackendArg, device};
use crate::search::SearchArgs;
use crate::triangulate::{RayArgs, calibration_at};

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
    #[command(flatten)]
    rays: RayArgs,
    /// Write a PNG per image into this folder: heatmap (red overlay), detection (red cross),
    /// annotation (blue), triangulated point reprojected (green).
    #[arg(long)]
    overlays: Option<PathBuf>,
    /// Compute backend.
    #[arg(long, value_enum, default_value = "flex")]
    backend: BackendArg,
    /// Look at whole photos (a side over 1000 px) whole too: without it they are cropped
    /// around the shoe as --crop does, as the page does.
    #[arg(long, conflicts_with = "crop")]
    no_crop: bool,
    #[command(flatten)]
    search: SearchArgs,
}

/// `--annotate IMAGE@X,Y`.
#[derive(Clone, Debug)]
pub struct AnnotationArg {
    pub image: PathBuf,
    pub x: f64,
    pub y: f64,
}

/// Reads `IMAGE@X,Y`.
pub fn parse_annotation(text: &str) -> Result<AnnotationArg, String> {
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
    /// Present with `--cameras`: per-view lists follow `detections`.
    #[serde(skip_serializing_if = "Option::is_none")]
    triangulation: Option<Triangulation<String>>,
    timing_ms: Timing,
}

#[derive(Serialize)]
struct DetectionOut {
    image: String,
    x: f64,
    y: f64,
    /// Heatmap mass within 2σ of the point: near 1 sharp, low unsure.
    score: f64,
    /// Probability that the point is here at all (weights with a presence head).
    #[serde(skip_serializing_if = "Option::is_none")]
    presence: Option<f64>,
    /// Probability that the point, if here, is hidden behind the shoe.
    #[serde(skip_serializing_if = "Option::is_none")]
    hidden: Option<f64>,
    /// `false`: "not found" (the presence is below the weights' threshold); `x, y` are the
    /// detector's guess all the same. Absent when the weights cannot tell.
    #[serde(skip_serializing_if = "Option::is_none")]
    found: Option<bool>,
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

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))
}

/// Every input image file's bytes, each read once: the header check, the decode for the
/// network and the overlay's decode all read them here. Compressed, they are a small fraction
/// of the decoded pixels, and a file that changes while tack runs cannot give a detection and
/// an overlay of two different pictures.
struct Files(BTreeMap<PathBuf, Vec<u8>>);

impl Files {
    fn read<'a>(paths: impl IntoIterator<Item = &'a PathBuf>) -> Result<Self> {
        let mut files = BTreeMap::new();
        for path in paths {
            if !files.contains_key(path) {
                files.insert(path.clone(), read_bytes(path)?);
            }
        }
        Ok(Self(files))
    }

    fn bytes(&self, path: &Path) -> &[u8] {
        &self.0[path]
    }

    fn decode(&self, path: &Path) -> Result<PlanarRgb> {
        PlanarRgb::decode(self.bytes(path)).with_context(|| format!("{}", path.display()))
    }
}

/// Runs `tack detect`.
pub fn run(args: &DetectArgs) -> Result<()> {
    let config = args.rays.config()?;
    // Everything that can be wrong with the input is found before the network runs: every
    // image's header is read here. The images themselves are decoded one at a time as they
    // are used, so a dozen 12-megapixel photos never sit in memory together.
    let files = Files::read(
        args.images
            .iter()
            .chain(args.annotations.iter().map(|a| &a.image)),
    )?;
    let sizes: Vec<(usize, usize)> = args
        .images
        .iter()
        .chain(args.annotations.iter().map(|a| &a.image))
        .map(|p| PlanarRgb::probe(files.bytes(p)).with_context(|| format!("{}", p.display())))
        .collect::<Result<_>>()?;
    let whole = sizes
        .iter()
        .any(|&(w, h)| w.max(h) > crop::WHOLE_PHOTO_SIDE);
    let sizes = &sizes[..args.images.len()];
    let cameras = match &args.cameras {
        Some(path) => Some(match_images(path, &args.images, sizes)?),
        None => None,
    };

    let start = Instant::now();
    let backend = args.backend.name().to_owned();
    let detector = args
        .search
        .apply(load_detector(args.weights.as_deref(), args.backend)?)?;
    let detector = if whole && !args.no_crop && !detector.crop() {
        eprintln!(
            "tack: whole photos: each image is looked at again around its shoe (--no-crop: whole only)"
        );
        let footwear = FootwearDetector::pretrained(detector.device().clone())?;
        detector.with_crop(true).with_footwear(Some(footwear))
    } else {
        detector
    };
    let load = milliseconds(start);

    let start = Instant::now();
    let annotated: Vec<PlanarRgb> = args
        .annotations
        .iter()
        .map(|a| files.decode(&a.image))
        .collect::<Result<_>>()?;
    let annotations: Vec<Annotation<'_>> = args
        .annotations
        .iter()
        .zip(&annotated)
        .map(|(a, image)| Annotation {
            image,
            x: a.x,
            y: a.y,
        })
        .collect();
    let embedding = futures_lite::future::block_on(detector.embed(&annotations))
        .map_err(|e| annotation_error(e, &args.annotations))?;
    let embed = milliseconds(start);
    drop(annotations);
    drop(annotated);

    let start = Instant::now();
    let detections: Vec<Detection> = args
        .images
        .iter()
        .map(|path| {
            let image = files.decode(path)?;
            // An image annotated too is looked at around its (first) click with the crop.
            let click = args
                .annotations
                .iter()
                .find(|a| &a.image == path)
                .map(|a| nalgebra::Point2::new(a.x, a.y));
            let mut found = futures_lite::future::block_on(detector.detect_many_near(
                &embedding,
                &[&image],
                &[click],
            ))?;
            Ok(found.remove(0))
        })
        .collect::<Result<_>>()?;
    let detect_per_view = milliseconds(start) / args.images.len() as f64;

    let triangulation = match &cameras {
        Some((calibration, matched)) => {
            let views: Vec<Option<CameraDetection<'_>>> = matched
                .cameras
                .iter()
                .zip(&detections)
                .map(|(c, d)| {
                    Some(CameraDetection {
                        camera: &calibration.cameras[(*c)?].camera,
                        heatmap: &d.heatmap,
                        point: d.point,
                        weight: vote(d.found, d.hidden)?,
                    })
                })
                .collect();
            let t = triangulate_detections(&views, &config).context("cannot triangulate")?;
            Some(t.named(|i| camera_name(calibration, matched, i)))
        }
        None => None,
    };
    if let Some(dir) = &args.overlays {
        write_overlays(dir, args, &files, &detections, triangulation.as_ref())?;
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
                presence: d.presence,
                hidden: d.hidden,
                found: d.found,
                width: sizes[i].0,
                height: sizes[i].1,
                camera: cameras
                    .as_ref()
                    .map(|(c, matched)| camera_name(c, matched, i)),
            })
            .collect(),
        triangulation,
        timing_ms: Timing {
            load,
            embed,
            detect_per_view,
        },
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// The detector of a weights file, or of the shipped weights without one.
pub fn load_detector(weights: Option<&Path>, backend: BackendArg) -> Result<Detector> {
    let (bytes, shown): (Cow<'_, [u8]>, String) = match weights {
        Some(path) => (
            std::fs::read(path)
                .with_context(|| format!("{}: cannot read", path.display()))?
                .into(),
            path.display().to_string(),
        ),
        None => (SHIPPED_WEIGHTS.into(), "the built-in weights".into()),
    };
    Detector::from_weights(&bytes, device(backend)?, backend.name()).with_context(|| shown)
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

/// The name of image `i`'s camera (every image has one: [`match_images`] makes sure).
fn camera_name(calibration: &Calibration, matched: &CameraMatch, i: usize) -> String {
    matched.cameras[i].map_or_else(String::new, |c| calibration.cameras[c].name.clone())
}

/// The calibration and its cameras paired with the images ([`match_cameras`]'s rule, as the
/// page's); on the command line every image must find its camera.
fn match_images(
    path: &Path,
    paths: &[PathBuf],
    sizes: &[(usize, usize)],
) -> Result<(Calibration, CameraMatch)> {
    let calibration = calibration_at(path)?;
    let infos: Vec<ImageInfo> = paths
        .iter()
        .zip(sizes)
        .map(|(p, &(width, height))| ImageInfo {
            name: p.display().to_string(),
            width: width as u32,
            height: height as u32,
        })
        .collect();
    let matched =
        match_cameras(&calibration, &infos).with_context(|| format!("{}", path.display()))?;
    if matched.by_order {
        eprintln!(
            "tack: warning: no camera of {} is named like an image; pairing them in order",
            path.display()
        );
    }
    if matched.matched() < paths.len() {
        let missing: Vec<String> = paths
            .iter()
            .zip(&matched.cameras)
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
    }
    if matched.matched() < 2 {
        bail!("triangulation needs at least two calibrated images");
    }
    Ok((calibration, matched))
}

/// Draws each image's overlay, decoding the images again one at a time.
fn write_overlays(
    dir: &Path,
    args: &DetectArgs,
    files: &Files,
    detections: &[Detection],
    triangulation: Option<&Triangulation<String>>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    for (i, detection) in detections.iter().enumerate() {
        let image = files.decode(&args.images[i])?;
        let (w, h) = (image.width() as u32, image.height() as u32);
        let mut img = picture(w, h, image.planar());
        let size = (detection.heatmap.width(), detection.heatmap.height());
        blend_heatmap(&mut img, &detection.overlay(), size, PREDICTION);
        for a in args
            .annotations
            .iter()
            .filter(|a| a.image == args.images[i])
        {
            draw_cross(&mut img, a.x, a.y, TARGET_MARK);
        }
        if let Some([x, y]) = triangulation.and_then(|t| t.reprojected[i]) {
            draw_cross(&mut img, x, y, REPROJECTION_MARK);
        }
        // A point not found is not drawn, so nobody takes it for the answer.
        if detection.found != Some(false) {
            draw_cross(
                &mut img,
                detection.point.x,
                detection.point.y,
                PREDICTION_MARK,
            );
        }
        let stem = args.images[i]
            .file_stem()
            .map_or_else(|| format!("image{i}"), |s| s.to_string_lossy().into_owned());
        let path = dir.join(format!("{i:02}-{stem}.png"));
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        tack::io::atomic::write_atomically(&path, &png)
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    eprintln!(
        "tack: wrote {} overlays to {}",
        detections.len(),
        dir.display()
    );
    Ok(())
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
