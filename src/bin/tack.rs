//! The `tack` command-line tool.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use tack::geometry::{Camera, TriangulationConfig, triangulate_points};
use tack::io::load_calibration;

#[derive(Parser)]
#[command(
    name = "tack",
    version,
    about = "Few-shot 3D keypoint detection (TACK)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Triangulate one 3D point from 2D observations in calibrated cameras, voting out cameras
    /// that disagree (prints JSON on stdout).
    Triangulate {
        /// Calibration: tack JSON, a COLMAP text model (folder, cameras.txt or images.txt) or a
        /// NeRF transforms.json.
        #[arg(long)]
        cameras: PathBuf,
        /// Observations: {"observations":[{"camera":"cam0","x":…,"y":…}]}, in pixels of each
        /// camera's full image (centre of the top-left pixel at 0,0).
        #[arg(long)]
        points: PathBuf,
        /// Reprojection error (pixels) under which a camera agrees with the point.
        #[arg(long, default_value_t = TriangulationConfig::default().inlier_threshold_px)]
        inlier_px: f64,
        /// Rays closer to parallel than this many degrees do not define a point.
        #[arg(long, default_value_t = TriangulationConfig::default().min_ray_angle_deg)]
        min_angle_deg: f64,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Observations {
    observations: Vec<Observation>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Observation {
    camera: String,
    x: f64,
    y: f64,
}

#[derive(Serialize)]
struct Triangulated {
    point: [f64; 3],
    cameras_used: Vec<String>,
    /// `null` for a camera that sees the point from behind.
    reprojection_px: BTreeMap<String, Option<f64>>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Triangulate {
            cameras,
            points,
            inlier_px,
            min_angle_deg,
        } => triangulate(&cameras, &points, inlier_px, min_angle_deg),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tack: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

fn triangulate(
    cameras: &std::path::Path,
    points: &std::path::Path,
    inlier_px: f64,
    min_angle_deg: f64,
) -> Result<()> {
    if !(inlier_px > 0.0 && (0.0..90.0).contains(&min_angle_deg)) {
        bail!("--inlier-px must be positive and --min-angle-deg within [0, 90)");
    }
    let calibration = load_calibration(cameras)?;
    for warning in &calibration.warnings {
        eprintln!("tack: warning: {warning}");
    }
    let text = std::fs::read_to_string(points)
        .with_context(|| format!("{}: cannot read", points.display()))?;
    let parsed: Observations = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a points file", points.display()))?;
    let mut observed: Vec<(String, &Camera, Point2<f64>)> = Vec::new();
    for (i, o) in parsed.observations.iter().enumerate() {
        let at = || format!("{}: observations[{i}]", points.display());
        let camera = calibration.get(&o.camera).with_context(|| {
            let names: Vec<&str> = calibration
                .cameras
                .iter()
                .map(|c| c.name.as_str())
                .collect();
            format!(
                "{}: no camera named {:?} in {} (it has {})",
                at(),
                o.camera,
                cameras.display(),
                names.join(", ")
            )
        })?;
        if observed.iter().any(|(name, _, _)| *name == o.camera) {
            bail!("{}: camera {:?} is observed twice", at(), o.camera);
        }
        let pixel = Point2::new(o.x, o.y);
        if !camera.contains(&pixel) {
            bail!(
                "{}: ({}, {}) lies outside {:?}'s {}×{} image",
                at(),
                o.x,
                o.y,
                o.camera,
                camera.width,
                camera.height
            );
        }
        observed.push((o.camera.clone(), camera, pixel));
    }
    let config = TriangulationConfig {
        min_ray_angle_deg: min_angle_deg,
        inlier_threshold_px: inlier_px,
    };
    let pairs: Vec<(&Camera, Point2<f64>)> = observed.iter().map(|(_, c, p)| (*c, *p)).collect();
    let result = triangulate_points(&pairs, &config)
        .with_context(|| format!("{}: cannot triangulate", points.display()))?;
    let out = Triangulated {
        point: [result.point.x, result.point.y, result.point.z],
        cameras_used: result
            .cameras_used
            .iter()
            .map(|&i| observed[i].0.clone())
            .collect(),
        reprojection_px: observed
            .iter()
            .zip(&result.reprojection_px)
            .map(|((name, _, _), e)| (name.clone(), *e))
            .collect(),
    };
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
