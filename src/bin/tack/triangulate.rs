//! `tack triangulate`: one 3D point from 2D observations in calibrated cameras. Also the options
//! and calibration reading that `tack detect` shares.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use nalgebra::Point2;

use tack::calibration::{Calibration, load_calibration};
use tack::detect::{read_points, triangulate_observations};
use tack::geometry::{Camera, TriangulationConfig};

/// Options of `tack triangulate`.
#[derive(Args)]
pub struct TriangulateArgs {
    /// Calibration: tack JSON, a COLMAP text model (folder, cameras.txt or images.txt) or a
    /// NeRF transforms.json.
    #[arg(long)]
    cameras: PathBuf,
    /// Observations: {"observations":[{"camera":"cam0","x":…,"y":…}]}, in pixels of each
    /// camera's full image (centre of the top-left pixel at 0,0).
    #[arg(long)]
    points: PathBuf,
    #[command(flatten)]
    rays: RayArgs,
}

/// The robust triangulation's options (`triangulate` and `detect`).
#[derive(Args)]
pub struct RayArgs {
    /// Reprojection error (pixels) under which a camera agrees with the point.
    #[arg(long, default_value_t = TriangulationConfig::default().inlier_threshold_px)]
    inlier_px: f64,
    /// Rays closer to parallel than this many degrees do not define a point.
    #[arg(long, default_value_t = TriangulationConfig::default().min_ray_angle_deg)]
    min_angle_deg: f64,
}

impl RayArgs {
    /// The options, checked.
    pub fn config(&self) -> Result<TriangulationConfig> {
        if !(self.inlier_px > 0.0 && (0.0..90.0).contains(&self.min_angle_deg)) {
            bail!("--inlier-px must be positive and --min-angle-deg within [0, 90)");
        }
        Ok(TriangulationConfig {
            min_ray_angle_deg: self.min_angle_deg,
            inlier_threshold_px: self.inlier_px,
        })
    }
}

/// Reads a calibration, printing what it read but does not use.
pub fn calibration_at(path: &Path) -> Result<Calibration> {
    let calibration = load_calibration(path)?;
    crate::warn_all(&calibration.warnings);
    Ok(calibration)
}

/// Runs `tack triangulate`: the result's per-view lists follow the points file's order, and
/// cameras are named.
pub fn run(args: &TriangulateArgs) -> Result<()> {
    let config = args.rays.config()?;
    let calibration = calibration_at(&args.cameras)?;
    let points = &args.points;
    let text = std::fs::read_to_string(points)
        .with_context(|| format!("{}: cannot read", points.display()))?;
    let observed = read_points(&text, &calibration).with_context(|| {
        format!(
            "{} (cameras from {})",
            points.display(),
            args.cameras.display()
        )
    })?;
    let pairs: Vec<(&Camera, Point2<f64>)> = observed
        .iter()
        .map(|(c, p)| (&calibration.cameras[*c].camera, *p))
        .collect();
    let result = triangulate_observations(&pairs, &config)
        .with_context(|| format!("{}: cannot triangulate", points.display()))?;
    let named = result.named(|i| calibration.cameras[observed[i].0].name.clone());
    println!("{}", serde_json::to_string(&named)?);
    Ok(())
}
