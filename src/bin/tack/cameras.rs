//! `tack cameras`: cameras estimated from the photos themselves, with no calibration file
//! (`tack detect --cameras` takes the result); and `tack eval-cameras`: the same path measured
//! on rendered photo sets whose cameras are known.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Serialize;

use futures_lite::future::block_on;
use nalgebra::{Point2, Point3};

use tack::calibration::{Calibration, NamedCamera, load_calibration, to_tack_json};
use tack::data::photo_set::{PhotoSetConfig, photo_set};
use tack::detect::{
    Annotation, CameraDetection, Detection, Detector, PlanarRgb, Triangulation,
    triangulate_detections, triangulate_observations, vote,
};
use tack::geometry::{Camera, TriangulationConfig};
use tack::io::atomic::write_atomically;

use tack::sfm::accuracy::{centre_errors, keypoint_errors_m, median, pose_errors};
use tack::sfm::exif::focal_length;
use tack::sfm::photos::{
    FeatureConfig, PhotoFeatures, estimate_cameras, name_photos, photo_features,
};
use tack::sfm::reconstruct::{PlacedPhotos, ReconstructConfig};
use tack::sfm::shoe_size::ShoeLength;
use tack::sfm::xfeat::{MatchConfig, WEIGHTS, XFeat};

use crate::backend::{BackendArg, device};
use crate::detect::{AnnotationArg, load_detector, parse_annotation};

/// How photos are matched and cameras estimated (`cameras` and `eval-cameras`).
#[derive(Args)]
pub struct EstimateArgs {
    /// Horizontal field of view assumed for a photo whose file gives no focal length, degrees
    /// (refined by the bundle adjustment).
    #[arg(long, default_value_t = ReconstructConfig::default().default_fov_deg)]
    fov_deg: f64,
    /// Inlier threshold of the relative poses and registrations, pixels of the photo.
    #[arg(long, default_value_t = ReconstructConfig::default().threshold_px)]
    threshold_px: f64,
    /// Fewest agreeing matches that relate two photos or register one.
    #[arg(long, default_value_t = ReconstructConfig::default().min_inliers)]
    min_inliers: usize,
    /// Longest side a photo is brought to (reduced or enlarged) for finding keypoints, pixels.
    #[arg(long, default_value_t = FeatureConfig::default().side)]
    side: usize,
    /// Most keypoints per photo.
    #[arg(long, default_value_t = FeatureConfig::default().top_k)]
    keypoints: usize,
    /// Lowe's ratio test on matches (1: off).
    #[arg(long, default_value_t = MatchConfig::default().max_ratio)]
    ratio: f32,
    /// Also describe each photo's keypoints in the photo turned this many degrees each way, and
    /// match each pair at the turn that matches the most (0: as they are only). Walking round
    /// a shoe turns the floor in the frame, and XFeat's descriptors do not turn with it.
    #[arg(long, default_value_t = FeatureConfig::default().turn_deg)]
    turn_deg: f32,
    /// Compute backend of the feature network.
    #[arg(long, value_enum, default_value = "flex")]
    backend: BackendArg,
    /// Print each decision of the reconstruction to stderr, photos by name: every pair's
    /// check, the start, each photo placed or left out.
    #[arg(long)]
    verbose: bool,
}

impl EstimateArgs {
    fn configs(&self) -> Result<(FeatureConfig, ReconstructConfig)> {
        if !(self.fov_deg > 1.0 && self.fov_deg < 170.0) {
            bail!("--fov-deg must lie between 1 and 170");
        }
        if !(self.threshold_px > 0.0 && self.threshold_px.is_finite()) || self.min_inliers < 8 {
            bail!("--threshold-px must be positive and --min-inliers at least 8");
        }
        if self.side < 64 || self.keypoints == 0 || !(self.ratio > 0.0 && self.ratio <= 1.0) {
            bail!("--side at least 64, --keypoints positive, --ratio within (0, 1]");
        }
        if !(0.0..180.0).contains(&self.turn_deg) {
            bail!("--turn-deg must lie within [0, 180)");
        }
        let features = FeatureConfig {
            side: self.side,
            top_k: self.keypoints,
            turn_deg: self.turn_deg,
            matching: MatchConfig {
                max_ratio: self.ratio,
                ..MatchConfig::default()
            },
            ..FeatureConfig::default()
        };
        let reconstruct = ReconstructConfig {
            default_fov_deg: self.fov_deg,
            threshold_px: self.threshold_px,
            min_inliers: self.min_inliers,
            ..ReconstructConfig::default()
        };
        Ok((features, reconstruct))
    }

    fn network(&self) -> Result<XFeat> {
        Ok(XFeat::from_safetensors(WEIGHTS, &device(self.backend)?)?)
    }
}

/// Options of `tack cameras`.
#[derive(Args)]
pub struct CamerasArgs {
    /// Photos of one object from different places (PNG, JPEG or WebP, any size; EXIF focal
    /// lengths are used where present).
    #[arg(required = true, num_args = 2..)]
    images: Vec<PathBuf>,
    /// Where to write the cameras (tack JSON; cameras named by the images' file names).
    #[arg(long)]
    out: PathBuf,
    /// The shoe's length toe to heel ("27cm", "270 mm", "10.6 in") or its size ("EU 42",
    /// "UK 8", "US men 9", "US women 10": its last plus 1.5 cm of sole), for cameras in
    /// metres: the world is scaled so that the toe and heel lie this far apart. Needs --toe
    /// and --heel.
    #[arg(long, requires_all = ["toe", "heel"])]
    shoe_length: Option<String>,
    /// The toe clicked in a photo, IMAGE@X,Y in its pixels (with --shoe-length). Clicked in
    /// two or more placed photos, it is triangulated from the clicks; clicked once, TACK
    /// finds it in every placed photo (less exact: see the README).
    #[arg(long, value_parser = parse_annotation, requires = "shoe_length")]
    toe: Vec<AnnotationArg>,
    /// The heel clicked in a photo, IMAGE@X,Y, as --toe.
    #[arg(long, value_parser = parse_annotation, requires = "shoe_length")]
    heel: Vec<AnnotationArg>,
    /// TACK weights that find the toe and heel (default: the shipped ones).
    #[arg(long, requires = "shoe_length")]
    weights: Option<PathBuf>,
    #[command(flatten)]
    estimate: EstimateArgs,
}

/// The metric scale of `tack cameras`: the shoe's toe and heel in the estimated world.
#[derive(Serialize)]
struct ShoeScale {
    /// The length the world was scaled to, metres.
    shoe_length_m: f64,
    /// What one unit of the estimate measured, metres.
    metres_per_unit: f64,
    /// The toe and heel in the scaled world, metres.
    toe: [f64; 3],
    heel: [f64; 3],
    /// How each point was placed: "clicks" or "detections", and the photos whose rays made it.
    toe_from: PointSource,
    heel_from: PointSource,
}

#[derive(Serialize)]
struct PointSource {
    by: &'static str,
    photos: Vec<String>,
}

#[derive(Serialize)]
struct CamerasOutput {
    cameras: PathBuf,
    /// Images whose camera was estimated, and those that could not be placed.
    registered: Vec<String>,
    unregistered: Vec<String>,
    /// The scale: "metres" with --shoe-length, else "arbitrary" (the cameras' distances are
    /// right up to one unknown factor).
    units: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    scale: Option<ShoeScale>,
    points: usize,
    rms_px: f64,
    focal_px: Vec<Option<f64>>,
    seconds: f64,
}

/// Runs `tack cameras`.
pub fn run(args: &CamerasArgs) -> Result<()> {
    let (features_config, config) = args.estimate.configs()?;
    let shoe_length = args
        .shoe_length
        .as_deref()
        .map(|text| ShoeLength::parse(text).and_then(ShoeLength::metres))
        .transpose()
        .context("--shoe-length")?;
    let start = Instant::now();
    let names: Vec<String> = args.images.iter().map(|p| file_name(p)).collect();
    for (i, name) in names.iter().enumerate() {
        if names[..i].contains(name) {
            bail!("two images are named {name}: the cameras are named by file name");
        }
    }
    let network = args.estimate.network()?;
    let bar = progress(args.images.len(), "photos");
    let mut photos = Vec::with_capacity(args.images.len());
    for path in &args.images {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let image = PlanarRgb::decode(&bytes).with_context(|| format!("{}", path.display()))?;
        let focal = focal_length(&bytes, image.width() as u32, image.height() as u32);
        photos.push(photo_features(
            &network,
            &image,
            focal.map(|f| f.pixels),
            &features_config,
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut steps = Vec::new();
    let reconstruction = estimate_cameras(&photos, &features_config.matching, &config, &mut steps);
    if args.estimate.verbose {
        for step in &steps {
            eprintln!(
                "tack: {}",
                step.describe(&|i| format!("{i} ({})", names[i]))
            );
        }
    }
    let reconstruction = reconstruction.map_err(|e| anyhow::anyhow!(name_photos(&e, &names)))?;
    let PlacedPhotos {
        mut calibration,
        placed: registered,
        unplaced: unregistered,
    } = reconstruction.calibration(&names);
    let scale = match shoe_length {
        Some(length) => {
            let placed: Vec<&Path> = args
                .images
                .iter()
                .zip(&reconstruction.cameras)
                .filter_map(|(path, camera)| camera.as_ref().map(|_| path.as_path()))
                .collect();
            let found = shoe_scale(args, &calibration, &placed, length)?;
            calibration = calibration
                .scaled(found.metres_per_unit)
                .context("the toe and heel coincide: no scale")?;
            Some(found)
        }
        _ => None,
    };
    std::fs::write(&args.out, to_tack_json(&calibration))
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    for name in &unregistered {
        eprintln!("tack: warning: {name} shares too little with the other photos to be placed");
    }
    let output = CamerasOutput {
        cameras: args.out.clone(),
        registered,
        unregistered,
        units: if scale.is_some() {
            "metres"
        } else {
            "arbitrary"
        },
        scale,
        points: reconstruction.points.len(),
        rms_px: reconstruction.rms_px,
        focal_px: reconstruction
            .cameras
            .iter()
            .map(|c| c.as_ref().map(|c| c.intrinsics.fx))
            .collect(),
        seconds: start.elapsed().as_secs_f64(),
    };
    println!("{}", serde_json::to_string(&output)?);
    Ok(())
}

/// The toe and heel in the estimated world, and the scale that puts them `length_m` apart.
/// `placed` are the photos of `calibration`'s cameras, in its order.
fn shoe_scale(
    args: &CamerasArgs,
    calibration: &Calibration,
    placed: &[&Path],
    length_m: f64,
) -> Result<ShoeScale> {
    let mut detector = None;
    let mut locate = |clicks: &[AnnotationArg], what: &str| {
        locate_point(args, calibration, placed, clicks, &mut detector)
            .with_context(|| format!("cannot place the {what} in 3D"))
    };
    let (toe, toe_by) = locate(&args.toe, "toe")?;
    let (heel, heel_by) = locate(&args.heel, "heel")?;
    let apart = (Point3::from(toe.point) - Point3::from(heel.point)).norm();
    if !(apart.is_finite() && apart > 0.0) {
        bail!("the toe and heel were found at one place: no scale");
    }
    let metres_per_unit = length_m / apart;
    let source = |t: &Triangulation, by| PointSource {
        by,
        photos: t
            .cameras_used
            .iter()
            .map(|&i| calibration.cameras[i].name.clone())
            .collect(),
    };
    Ok(ShoeScale {
        shoe_length_m: length_m,
        metres_per_unit,
        toe: toe.point.map(|v| v * metres_per_unit),
        heel: heel.point.map(|v| v * metres_per_unit),
        toe_from: source(&toe, toe_by),
        heel_from: source(&heel, heel_by),
    })
}

/// A clicked point in 3D: triangulated from the clicks where two or more are in placed photos
/// (exact but for the clicks' own error), else found by TACK in every placed photo from the
/// clicks' embedding (the detector loaded on first need). Triangulation indices follow
/// `calibration`.
fn locate_point(
    args: &CamerasArgs,
    calibration: &Calibration,
    placed: &[&Path],
    clicks: &[AnnotationArg],
    detector: &mut Option<Detector>,
) -> Result<(Triangulation, &'static str)> {
    let config = TriangulationConfig::default();
    let clicked: Vec<(&Camera, Point2<f64>)> = clicks
        .iter()
        .filter_map(|click| {
            let index = placed
                .iter()
                .position(|p| file_name(p) == file_name(&click.image))?;
            Some((
                &calibration.cameras[index].camera,
                Point2::new(click.x, click.y),
            ))
        })
        .collect();
    if clicked.len() >= 2 {
        // Indices of `clicked` back to the calibration's.
        let mut t = triangulate_observations(&clicked, &config)?;
        t.cameras_used = t
            .cameras_used
            .iter()
            .map(|&k| {
                calibration
                    .cameras
                    .iter()
                    .position(|c| std::ptr::eq(&c.camera, clicked[k].0))
                    .unwrap_or_else(|| unreachable!("a placed photo's camera"))
            })
            .collect();
        return Ok((t, "clicks"));
    }
    let detector = match detector {
        Some(d) => d,
        None => detector.insert(load_detector(
            args.weights.as_deref(),
            args.estimate.backend,
        )?),
    };
    let images = clicks
        .iter()
        .map(|click| {
            let bytes = std::fs::read(&click.image)
                .with_context(|| format!("{}: cannot read", click.image.display()))?;
            PlanarRgb::decode(&bytes).with_context(|| format!("{}", click.image.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let annotations: Vec<Annotation<'_>> = clicks
        .iter()
        .zip(&images)
        .map(|(click, image)| Annotation {
            image,
            x: click.x,
            y: click.y,
        })
        .collect();
    let embedding = block_on(detector.embed(&annotations))?;
    let bar = progress(placed.len(), "photos searched");
    let mut detections: Vec<Detection> = Vec::with_capacity(placed.len());
    for path in placed {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let image = PlanarRgb::decode(&bytes).with_context(|| format!("{}", path.display()))?;
        detections.extend(block_on(detector.detect_many(&embedding, &[&image]))?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let views: Vec<Option<CameraDetection<'_>>> = calibration
        .cameras
        .iter()
        .zip(&detections)
        .map(|(named, d)| {
            Some(CameraDetection {
                camera: &named.camera,
                heatmap: &d.heatmap,
                point: d.point,
                weight: vote(d.found, d.hidden)?,
            })
        })
        .collect();
    Ok((triangulate_detections(&views, &config)?, "detections"))
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn progress(len: usize, what: &str) -> indicatif::ProgressBar {
    indicatif::ProgressBar::new(len as u64).with_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:30}} {{pos}}/{{len}} {what}  {{msg}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    )
}

/// Options of `tack eval-cameras`.
#[derive(Args)]
pub struct EvalCamerasArgs {
    /// Photo sets to render and estimate (set `i` has `4 + i mod 9` photos: 4 to 12; with
    /// `--spacing wide`, `6 + i mod 5`).
    #[arg(long, default_value_t = 20)]
    sets: u64,
    /// First set's index.
    #[arg(long, default_value_t = 0)]
    first: u64,
    /// Photo size, WIDTHxHEIGHT.
    #[arg(long, default_value = "640x480", value_parser = crate::parse_size)]
    size: (usize, usize),
    /// Give the estimate every photo's true focal length, as EXIF would (else the default
    /// field of view, refined).
    #[arg(long)]
    known_focal: bool,
    /// How far apart the photos are: `standard`, 4 to 12 photos about 30° apart; `wide`, 6 to
    /// 10 photos 30–50° apart all round, as a person walking round a shoe takes them.
    #[arg(long, value_enum, default_value = "standard")]
    spacing: Spacing,
    /// Write results.json (one record per set and the summary) into this folder, and with
    /// `--photos` each set's photos, true cameras and estimated ones (setN/viewM.png,
    /// setN/cameras.json, setN/estimate.json: `tack compare-cameras` reads the two).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write the photos, their true cameras, and the shoe's toe and heel (shoe.json: in
    /// the world and in each photo's pixels) (needs `--out`).
    #[arg(long, requires = "out")]
    photos: bool,
    #[command(flatten)]
    estimate: EstimateArgs,
}

/// The photo sets of `tack eval-cameras --spacing`.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Spacing {
    Standard,
    Wide,
}

#[derive(Serialize)]
struct SetResult {
    set: u64,
    views: usize,
    registered: usize,
    /// Why the estimate refused, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    refused: Option<String>,
    rotation_deg: Option<f64>,
    /// The worst pair's rotation error: a photo placed wrong shows here, not in the median.
    worst_rotation_deg: Option<f64>,
    direction_deg: Option<f64>,
    keypoint_mm: Option<f64>,
    rms_px: Option<f64>,
    seconds: f64,
}

#[derive(Serialize)]
struct Summary {
    sets: usize,
    refused: usize,
    /// Medians over the sets that were not refused, of each set's median.
    rotation_deg: Option<f64>,
    /// The worst pair's rotation error over all the sets.
    worst_rotation_deg: Option<f64>,
    /// Sets with a pair more than [`WRONG_DEG`] off: a confident wrong answer.
    wrong_sets: usize,
    direction_deg: Option<f64>,
    keypoint_mm: Option<f64>,
    /// Photos placed, of those in sets that were not refused.
    registered: usize,
    photos: usize,
    seconds_per_set: f64,
}

/// A pair's rotation error above which a reconstruction is wrong, degrees (issue 41's bar).
const WRONG_DEG: f64 = 5.0;

/// Runs `tack eval-cameras`.
pub fn run_eval(args: &EvalCamerasArgs) -> Result<()> {
    let (features_config, config) = args.estimate.configs()?;
    let network = args.estimate.network()?;
    let bar = progress(args.sets as usize, "photo sets");
    let mut results = Vec::new();
    for set in args.first..args.first + args.sets {
        let start = Instant::now();
        let (w, h) = (args.size.0 as u32, args.size.1 as u32);
        let photo_config = match args.spacing {
            Spacing::Standard => PhotoSetConfig::benchmark(set, w, h),
            Spacing::Wide => PhotoSetConfig::wide(set, w, h),
        };
        let truth = photo_set(set, &photo_config)?;
        let set_dir = match (args.photos, &args.out) {
            (true, Some(dir)) => Some(dir.join(format!("set{set}"))),
            _ => None,
        };
        let names = match &set_dir {
            Some(dir) => save_set(dir, &truth, PhotoFormat::Png)?,
            None => Vec::new(),
        };
        let photos: Vec<PhotoFeatures> = truth
            .photos
            .iter()
            .zip(&truth.cameras)
            .map(|(frame, camera)| {
                let image = frame_image(frame);
                let focal = args.known_focal.then_some(camera.intrinsics.fx);
                photo_features(&network, &image, focal, &features_config)
            })
            .collect();
        let mut steps = Vec::new();
        let estimate = estimate_cameras(&photos, &features_config.matching, &config, &mut steps);
        if let (Some(dir), Ok(r)) = (&set_dir, &estimate) {
            let placed = Calibration {
                cameras: names
                    .iter()
                    .zip(&r.cameras)
                    .filter_map(|(name, camera)| {
                        Some(NamedCamera {
                            name: name.clone(),
                            camera: camera.clone()?,
                        })
                    })
                    .collect(),
                warnings: Vec::new(),
            };
            let path = dir.join("estimate.json");
            write_atomically(&path, to_tack_json(&placed).as_bytes())
                .with_context(|| format!("{}: cannot write", path.display()))?;
        }
        if args.estimate.verbose {
            for step in &steps {
                eprintln!("tack: set {set}: {step}");
            }
        }
        let result = match estimate {
            Err(e) => SetResult {
                set,
                views: photos.len(),
                registered: 0,
                refused: Some(e.to_string()),
                rotation_deg: None,
                worst_rotation_deg: None,
                direction_deg: None,
                keypoint_mm: None,
                rms_px: None,
                seconds: start.elapsed().as_secs_f64(),
            },
            Ok(r) => {
                let errors = pose_errors(&r.cameras, &truth.cameras);
                let keypoints = keypoint_errors_m(
                    &truth.surface_points,
                    &truth.toe,
                    &truth.heel,
                    &r.cameras,
                    &truth.cameras,
                );
                SetResult {
                    set,
                    views: photos.len(),
                    registered: r.cameras.iter().flatten().count(),
                    refused: None,
                    rotation_deg: median(&errors.rotation_deg),
                    worst_rotation_deg: errors.rotation_deg.iter().copied().reduce(f64::max),
                    direction_deg: median(&errors.direction_deg),
                    keypoint_mm: keypoints.and_then(|k| median(&k)).map(|m| m * 1e3),
                    rms_px: Some(r.rms_px),
                    seconds: start.elapsed().as_secs_f64(),
                }
            }
        };
        bar.set_message(format!(
            "set {set}: {}",
            match (&result.refused, result.rotation_deg) {
                (Some(_), _) => "refused".to_string(),
                (None, Some(r)) => format!("{r:.2}°"),
                (None, None) => "-".to_string(),
            }
        ));
        bar.inc(1);
        eprintln!("{}", serde_json::to_string(&result)?);
        results.push(result);
    }
    bar.finish_and_clear();
    let accepted: Vec<&SetResult> = results.iter().filter(|r| r.refused.is_none()).collect();
    let of = |f: fn(&SetResult) -> Option<f64>| {
        median(&accepted.iter().filter_map(|r| f(r)).collect::<Vec<_>>())
    };
    let summary = Summary {
        sets: results.len(),
        refused: results.len() - accepted.len(),
        rotation_deg: of(|r| r.rotation_deg),
        worst_rotation_deg: accepted
            .iter()
            .filter_map(|r| r.worst_rotation_deg)
            .reduce(f64::max),
        wrong_sets: accepted
            .iter()
            .filter(|r| r.worst_rotation_deg.is_some_and(|d| d > WRONG_DEG))
            .count(),
        direction_deg: of(|r| r.direction_deg),
        keypoint_mm: of(|r| r.keypoint_mm),
        registered: accepted.iter().map(|r| r.registered).sum(),
        photos: accepted.iter().map(|r| r.views).sum(),
        seconds_per_set: results.iter().map(|r| r.seconds).sum::<f64>()
            / results.len().max(1) as f64,
    };
    let json = serde_json::json!({ "sets": results, "summary": summary });
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let path = dir.join("results.json");
        std::fs::write(&path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// Options of `tack compare-cameras`.
#[derive(Args)]
pub struct CompareCamerasArgs {
    /// The estimated cameras (e.g. `tack cameras --out`), any calibration format tack reads.
    estimate: PathBuf,
    /// The published cameras of the same photos (tack JSON, COLMAP, transforms.json), matched
    /// to the estimate's by image name or stem.
    truth: PathBuf,
}

#[derive(Serialize)]
struct Comparison {
    /// Estimated cameras that the truth has, of those estimated.
    matched: usize,
    estimated: usize,
    truth: usize,
    rotation_deg: Spread,
    direction_deg: Spread,
    /// Camera-centre error after the best similarity, as a percentage of the true cameras'
    /// median distance from their centroid (the truth's own units are often arbitrary).
    centre_percent: Option<Spread>,
}

#[derive(Serialize)]
struct Spread {
    median: Option<f64>,
    max: Option<f64>,
}

impl Spread {
    fn of(values: &[f64]) -> Self {
        Self {
            median: median(values),
            max: values.iter().copied().reduce(f64::max),
        }
    }
}

/// Runs `tack compare-cameras`.
pub fn run_compare(args: &CompareCamerasArgs) -> Result<()> {
    let estimate = load_calibration(&args.estimate)?;
    let truth = load_calibration(&args.truth)?;
    let (estimated, true_cameras): (Vec<Option<Camera>>, Vec<Camera>) = estimate
        .cameras
        .iter()
        .filter_map(|e| {
            let t = truth.for_image(&e.name)?;
            Some((Some(e.camera.clone()), truth.cameras[t].camera.clone()))
        })
        .unzip();
    if estimated.len() < 2 {
        bail!(
            "{} of the estimate's {} cameras are named like one of the truth's {}: name them alike",
            estimated.len(),
            estimate.cameras.len(),
            truth.cameras.len()
        );
    }
    let errors = pose_errors(&estimated, &true_cameras);
    let centres: Vec<_> = true_cameras.iter().map(Camera::center).collect();
    let centroid = centres
        .iter()
        .map(|c| c.coords)
        .sum::<nalgebra::Vector3<f64>>()
        / centres.len() as f64;
    let radius = median(
        &centres
            .iter()
            .map(|c| (c.coords - centroid).norm())
            .collect::<Vec<_>>(),
    );
    let centre_percent = centre_errors(&estimated, &true_cameras)
        .zip(radius.filter(|r| *r > 0.0))
        .map(|(e, r)| Spread::of(&e.iter().map(|d| 100.0 * d / r).collect::<Vec<_>>()));
    let out = Comparison {
        matched: estimated.len(),
        estimated: estimate.cameras.len(),
        truth: truth.cameras.len(),
        rotation_deg: Spread::of(&errors.rotation_deg),
        direction_deg: Spread::of(&errors.direction_deg),
        centre_percent,
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

/// How [`save_set`] writes photos.
#[derive(Clone, Copy)]
pub enum PhotoFormat {
    /// Lossless, as rendered.
    Png,
    /// JPEG at quality 90, as a phone would (smaller, for the page's bundled sample).
    Jpeg,
}

/// A photo set's photos (`view{i}.png` or `.jpg`) and its true cameras as tack JSON
/// (`cameras.json`), named as `tack cameras` names them, so its output compares with them
/// directly, and the shoe's toe and heel (`shoe.json`). Returns the photos' file names.
pub fn save_set(
    dir: &Path,
    set: &tack::data::photo_set::PhotoSet,
    format: PhotoFormat,
) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut calibration = Calibration {
        cameras: Vec::new(),
        warnings: Vec::new(),
    };
    for (i, (frame, camera)) in set.photos.iter().zip(&set.cameras).enumerate() {
        let image = frame.picture();
        let (name, bytes) = match format {
            PhotoFormat::Png => {
                let mut bytes = Vec::new();
                image.write_to(
                    &mut std::io::Cursor::new(&mut bytes),
                    image::ImageFormat::Png,
                )?;
                (format!("view{i}.png"), bytes)
            }
            PhotoFormat::Jpeg => {
                let mut bytes = Vec::new();
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 90)
                    .encode_image(&image)?;
                (format!("view{i}.jpg"), bytes)
            }
        };
        let path = dir.join(&name);
        write_atomically(&path, &bytes)
            .with_context(|| format!("{}: cannot write", path.display()))?;
        calibration.cameras.push(NamedCamera {
            name,
            camera: camera.clone(),
        });
    }
    let path = dir.join("cameras.json");
    write_atomically(&path, to_tack_json(&calibration).as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    // Where the shoe's toe and heel tips are, in the world and in each photo (the points a
    // person clicks for `tack cameras --toe --heel`).
    let pixel =
        |camera: &Camera, p: &Point3<f64>| camera.project(p).map(|p| [p.pixel.x, p.pixel.y]);
    let shoe = serde_json::json!({
        "toe": [set.toe.x, set.toe.y, set.toe.z],
        "heel": [set.heel.x, set.heel.y, set.heel.z],
        "length_m": (set.toe - set.heel).norm(),
        "pixels": calibration.cameras.iter().map(|c| (c.name.clone(), serde_json::json!({
            "toe": pixel(&c.camera, &set.toe),
            "heel": pixel(&c.camera, &set.heel),
        }))).collect::<serde_json::Map<_, _>>(),
    });
    let path = dir.join("shoe.json");
    write_atomically(&path, serde_json::to_string_pretty(&shoe)?.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(calibration.cameras.into_iter().map(|c| c.name).collect())
}

/// A rendered photo as the image type the features take.
fn frame_image(frame: &tack::data::raster::Frame) -> PlanarRgb {
    let plane = frame.width * frame.height;
    let mut planar = vec![0.0; 3 * plane];
    for (i, px) in frame.rgb.iter().enumerate() {
        for c in 0..3 {
            planar[c * plane + i] = px[c];
        }
    }
    PlanarRgb::from_planar(frame.width, frame.height, planar)
        .unwrap_or_else(|_| unreachable!("a rendered frame"))
}
