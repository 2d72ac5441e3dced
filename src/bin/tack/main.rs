//! The `tack` command-line tool (native only: on wasm32 the crate is the browser library, and
//! this binary compiles to nothing). Each command lives in its own module; this file parses the
//! command line and prints errors.
#![cfg_attr(target_arch = "wasm32", no_main)]
#![cfg(not(target_arch = "wasm32"))]

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod backend;
mod cameras;
mod clip;
mod data;
mod detect;
mod eval;
mod experiment;
mod render;
mod samples;
mod search;
mod shoes;
mod study;
mod track;
mod train;
mod triangulate;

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
    Triangulate(triangulate::TriangulateArgs),
    /// Find an annotated point in images (and triangulate it, given their calibration): the
    /// demo page's pipeline. Prints JSON on stdout.
    Detect(Box<detect::DetectArgs>),
    /// Estimate the cameras of photos of one object from the photos themselves (no
    /// calibration file): writes tack JSON for `tack detect --cameras`, prints a summary.
    Cameras(Box<cameras::CamerasArgs>),
    /// Measure `tack cameras` on rendered photo sets with known cameras: rotation,
    /// camera-direction and keypoint errors, and how often it refuses.
    EvalCameras(Box<cameras::EvalCamerasArgs>),
    /// Compare estimated cameras with a published calibration of the same photos (any format
    /// tack reads): pairwise rotation and direction errors, and camera-centre errors after the
    /// best similarity.
    CompareCameras(cameras::CompareCamerasArgs),
    /// Find the shoes in photos with the pretrained footwear detector: each photo's boxes,
    /// best first (prints JSON on stdout).
    Shoes(shoes::ShoesArgs),
    /// Measure how well the shoe's box is found in rendered views: the footwear detector, and
    /// with --weights the network's own segmentation (recall at IoU 0.5, alarms without a shoe).
    EvalShoes(Box<shoes::EvalShoesArgs>),
    /// Render one mesh (OBJ, glTF/GLB, PLY, or a folder holding one) from a random view.
    Render(render::RenderArgs),
    /// Train a model (start a run in a folder, or resume it), checkpointing as it goes.
    // An option given twice takes its last value, so a script's fixed options can be
    // overridden by the caller's (scripts/study).
    #[command(args_override_self = true)]
    Train(Box<train::TrainArgs>),
    /// Measure a weights file: RMS pixel error in task adaptation and autoencoding.
    Eval(Box<eval::EvalArgs>),
    /// Write the demo's sample scenes: calibrated views of held-out shoes (PNG), their cameras
    /// (tack JSON) and the keypoint's true 3D point and projections, with an index.json.
    Samples(samples::SamplesArgs),
    /// Write a rendered video of a shoe turning and moving (.y4m, as Chromium's fake camera
    /// plays it), its first frame (PNG) and the keypoint's true track: the webcam tests' clip.
    Clip(clip::ClipArgs),
    /// Follow clicked keypoints through a video (.y4m), as the page's webcam mode does, and
    /// write the track (CSV or JSON); with a clip's truth.json, say how far it is from the truth.
    Track(Box<track::TrackArgs>),
    /// Draw the learning-efficiency study's figure from its runs' evals.jsonl logs.
    StudyPlot(study::StudyPlotArgs),
    /// Rerun one of the paper's experiments into a folder: results.json, a PNG figure and the
    /// command (docs/EXPERIMENTS.md).
    Experiment {
        #[command(subcommand)]
        command: experiment::ExperimentCommand,
    },
    /// Synthetic training data.
    Data {
        #[command(subcommand)]
        command: data::DataCommand,
    },
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Triangulate(args) => triangulate::run(&args),
        Command::Detect(args) => detect::run(&args),
        Command::Cameras(args) => cameras::run(&args),
        Command::EvalCameras(args) => cameras::run_eval(&args),
        Command::CompareCameras(args) => cameras::run_compare(&args),
        Command::Shoes(args) => shoes::run(&args),
        Command::EvalShoes(args) => shoes::run_eval(&args),
        Command::Render(args) => render::run(&args),
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Samples(args) => samples::run(&args),
        Command::Clip(args) => clip::run(&args),
        Command::Track(args) => track::run(&args),
        Command::StudyPlot(args) => study::run(&args),
        Command::Experiment { command } => experiment::run(&command),
        Command::Data { command } => data::run(&command),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tack: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

/// Prints warnings of a loader (a calibration's unused fields, a mesh's missing textures).
fn warn_all(warnings: &[String]) {
    for warning in warnings {
        eprintln!("tack: warning: {warning}");
    }
}

/// Builds a data source's sampler, printing the loader's warnings; with a one-line description.
fn sampler_of(
    source: &tack::data::source::DataSource,
) -> anyhow::Result<(tack::data::task::TaskSampler, String)> {
    let sampled = source.sampler()?;
    warn_all(&sampled.warnings);
    Ok((sampled.sampler, sampled.description))
}

/// A `WIDTHxHEIGHT` option, both positive.
fn parse_size(text: &str) -> anyhow::Result<(usize, usize)> {
    let parsed = text
        .split_once(['x', '×'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => anyhow::bail!("{text:?} is not a size WIDTHxHEIGHT, e.g. 320x240"),
    }
}
