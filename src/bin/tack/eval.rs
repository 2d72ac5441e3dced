//! `tack eval`: RMS pixel error of a weights file over a fixed, seeded set of tasks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use tack::data::source::DataSource;
use tack::eval::{ErrorStats, detection_grid, evaluate};
use tack::model::weights;

use crate::backend::{BackendArg, device};

/// Options of `tack eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Weights file (.tack).
    #[arg(long)]
    weights: PathBuf,
    /// Procedural shoes: eval (held out) or train.
    #[arg(long, default_value = "eval")]
    split: String,
    /// Evaluate on real meshes instead: a folder with one sub-folder (e.g. NAME/meshes/model.obj)
    /// or mesh file per object.
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Number of tasks.
    #[arg(long, default_value_t = 500)]
    tasks: usize,
    /// Annotated views per task (L).
    #[arg(long, default_value_t = 3)]
    annotations: usize,
    /// Move keypoints off the surface by N(0, σ²) per axis, metres.
    #[arg(long)]
    off_surface: Option<f64>,
    /// σ of each view's orientation noise (paper: 0.2); the shipped numbers use the default.
    #[arg(long, default_value_t = DataSource::default().orientation_sigma)]
    orientation_sigma: f64,
    /// Largest in-plane rotation of a view, degrees (paper: 180).
    #[arg(long, default_value_t = DataSource::default().max_roll_deg)]
    max_roll: f64,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// PNG of the first tasks: target blue, prediction red (default eval-<split>.png).
    #[arg(long)]
    figure: Option<PathBuf>,
    /// Tasks shown in the figure.
    #[arg(long, default_value_t = 8)]
    figure_tasks: usize,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
}

/// Runs `tack eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    if args.tasks == 0 || !(1..=64).contains(&args.annotations) {
        bail!("--tasks must be positive and --annotations 1 to 64");
    }
    let bytes = std::fs::read(&args.weights)
        .with_context(|| format!("{}: cannot read", args.weights.display()))?;
    let device = device(args.backend)?;
    let (model, config, meta) = weights::from_bytes(&bytes, &device)
        .with_context(|| format!("{}", args.weights.display()))?;
    let source = DataSource {
        split: args.split.clone(),
        meshes: args.meshes.clone(),
        off_surface: args.off_surface,
        conditioning_views: args.annotations,
        validation_views: 1,
        orientation_sigma: args.orientation_sigma,
        max_roll_deg: args.max_roll,
        ..DataSource::default()
    };
    let (sampler, description) = crate::sampler_of(&source)?;
    let bar = indicatif::ProgressBar::new(args.tasks as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} tasks, {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let mut shown = Vec::new();
    let report = evaluate(
        &model,
        &config,
        &sampler,
        args.tasks,
        args.annotations,
        &device,
        &mut |i, task, dets| {
            if i < args.figure_tasks {
                shown.push((task.clone(), dets.to_vec()));
            }
            bar.inc(1);
        },
    )?;
    bar.finish_and_clear();
    let figure = args.figure.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "eval-{}.png",
            if args.meshes.is_some() {
                "meshes"
            } else {
                &args.split
            }
        ))
    });
    detection_grid(&shown, &config, 2)
        .save(&figure)
        .with_context(|| format!("{}: cannot write", figure.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} ({} steps) on {description}: {} tasks, L = {}, pixels of {}×{}",
            args.weights.display(),
            meta.steps,
            report.tasks,
            report.annotations,
            report.frame.0,
            report.frame.1
        );
        println!(
            "{:<28} {:>8} {:>8} {:>8} {:>7}",
            "setting", "RMS px", "median", "≤5 px", "views"
        );
        let row = |name: &str, s: &ErrorStats| {
            println!(
                "{name:<28} {:>8.2} {:>8.2} {:>7.1}% {:>7}",
                s.rms_px,
                s.median_px,
                100.0 * s.within_5px,
                s.count
            )
        };
        row("task adaptation", &report.adapt);
        row("  point visible", &report.adapt_visible);
        row("  point occluded", &report.adapt_occluded);
        row("autoencoder", &report.autoenc);
        row("another task's embedding", &report.other_embedding);
    }
    eprintln!("tack: wrote {}", figure.display());
    Ok(())
}
