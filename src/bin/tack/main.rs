//! The `tack` command-line tool (native only: on wasm32 the crate is the browser library, and
//! this binary compiles to nothing).
#![cfg_attr(target_arch = "wasm32", no_main)]
#![cfg(not(target_arch = "wasm32"))]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use tack::data::dataset::write_dataset;
use tack::data::load::load_mesh;
use tack::data::preview::{plain_image, task_grid, view_image};
use tack::data::shoe::Split;
use tack::data::source::DataSource;
use tack::data::task::{TaskConfig, TaskSampler};
use tack::geometry::{Camera, TriangulationConfig, triangulate_points};
use tack::io::load_calibration;

mod backend;
mod detect;
mod eval;
mod train;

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
    /// Find an annotated point in images (and triangulate it, given their calibration): the
    /// demo page's pipeline. Prints JSON on stdout.
    Detect(Box<detect::DetectArgs>),
    /// Render one mesh (OBJ, glTF/GLB, PLY, or a folder holding one) from a random view.
    Render {
        /// Mesh file or folder (e.g. a Google Scanned Objects model folder).
        #[arg(long)]
        mesh: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the view.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Image width.
        #[arg(long, default_value_t = 320)]
        width: usize,
        /// Image height.
        #[arg(long, default_value_t = 240)]
        height: usize,
    },
    /// Train a model (start a run in a folder, or resume it), checkpointing as it goes.
    Train(Box<train::TrainArgs>),
    /// Measure a weights file: RMS pixel error in task adaptation and autoencoding.
    Eval(Box<eval::EvalArgs>),
    /// Write the demo's sample scenes: calibrated views of held-out shoes (PNG), their cameras
    /// (tack JSON) and the keypoint's true 3D point and projections, with an index.json.
    Samples {
        /// Output folder (the page reads www/samples).
        #[arg(long, default_value = "www/samples")]
        out: PathBuf,
        /// Number of scenes (one per evaluation shoe).
        #[arg(long, default_value_t = 3)]
        scenes: u64,
    },
    /// Synthetic training data.
    Data {
        #[command(subcommand)]
        command: DataCommand,
    },
}

#[derive(Subcommand)]
enum DataCommand {
    /// Write a PNG grid of tasks: each view with its target heatmap (blue) and keypoint (white
    /// cross, red when occluded), followed by its mask.
    Preview {
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the first task.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of tasks (rows).
        #[arg(long, default_value_t = 6)]
        tasks: u64,
        #[command(flatten)]
        source: SourceArgs,
    },
    /// Write a fixed set of tasks to a folder (manifest.json + shards), for reproducible
    /// evaluation.
    Write {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the first task.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of tasks.
        #[arg(long, default_value_t = 500)]
        tasks: usize,
        /// Tasks per shard file.
        #[arg(long, default_value_t = 256)]
        shard_size: usize,
        #[command(flatten)]
        source: SourceArgs,
    },
    /// Measure how many frames per second the task generator makes at 160×120.
    Bench {
        /// Number of tasks (4 views each) per measurement.
        #[arg(long, default_value_t = 64)]
        tasks: u64,
    },
}

/// Where tasks come from and how they look.
#[derive(Args)]
pub(crate) struct SourceArgs {
    /// Procedural shoes to draw from: train or eval.
    #[arg(long, default_value = "train")]
    split: String,
    /// Draw from real meshes instead: a folder with one sub-folder or mesh file per object.
    #[arg(long)]
    meshes: Option<PathBuf>,
    /// Background: black (the paper) or random; --backgrounds overrides both.
    #[arg(long, default_value = "black")]
    background: String,
    /// Crop backgrounds from the images (PNG, JPEG, WebP) in this folder.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// Up to this many occluding distractor objects per view.
    #[arg(long, default_value_t = 0)]
    distractors: usize,
    /// Move keypoints off the surface by N(0, σ²) per axis, metres.
    #[arg(long)]
    off_surface: Option<f64>,
    /// σ of each view's orientation noise around the task's (paper: 0.2); smaller is easier.
    #[arg(long, default_value_t = DataSource::default().orientation_sigma)]
    orientation_sigma: f64,
    /// Largest in-plane rotation of a view, degrees (paper: 180); smaller is easier.
    #[arg(long, default_value_t = DataSource::default().max_roll_deg)]
    max_roll: f64,
}

impl SourceArgs {
    /// Whether any option differs from the default data.
    fn given(&self) -> bool {
        self.source() != DataSource::default()
    }

    /// The data these options describe.
    fn source(&self) -> DataSource {
        DataSource {
            split: self.split.clone(),
            meshes: self.meshes.clone(),
            background: self.background.clone(),
            backgrounds: self.backgrounds.clone(),
            distractors: self.distractors,
            off_surface: self.off_surface,
            orientation_sigma: self.orientation_sigma,
            max_roll_deg: self.max_roll,
            ..DataSource::default()
        }
    }

    /// The sampler these options describe, and a one-line description of it.
    fn sampler(&self) -> Result<(TaskSampler, String)> {
        sampler_of(&self.source())
    }
}

/// Builds a source's sampler, printing the loader's warnings.
fn sampler_of(source: &DataSource) -> Result<(TaskSampler, String)> {
    let sampled = source.sampler()?;
    for warning in &sampled.warnings {
        eprintln!("tack: warning: {warning}");
    }
    Ok((sampled.sampler, sampled.description))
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
        Command::Detect(args) => detect::run(&args),
        Command::Render {
            mesh,
            out,
            seed,
            width,
            height,
        } => render(&mesh, &out, seed, width, height),
        Command::Samples { out, scenes } => samples(&out, scenes),
        Command::Train(args) => train::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Data { command } => match command {
            DataCommand::Preview {
                out,
                seed,
                tasks,
                source,
            } => preview(&out, seed, tasks, &source),
            DataCommand::Write {
                out,
                seed,
                tasks,
                shard_size,
                source,
            } => write(&out, seed, tasks, shard_size, &source),
            DataCommand::Bench { tasks } => bench(tasks),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tack: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}

fn samples(out: &std::path::Path, scenes: u64) -> Result<()> {
    use tack::data::scene::scene;
    if !(1..=Split::Eval.len()).contains(&scenes) {
        bail!("--scenes must be 1 to {}", Split::Eval.len());
    }
    let write = |path: PathBuf, bytes: &[u8]| {
        tack::io::atomic::write_atomically(&path, bytes)
            .with_context(|| format!("{}: cannot write", path.display()))
    };
    let mut index = Vec::new();
    for i in 0..scenes {
        let s = scene(i)?;
        let name = format!("scene{i}");
        let dir = out.join(&name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let mut views = Vec::new();
        for (k, v) in s.views.iter().enumerate() {
            let file = format!("view{k}.png");
            let img = plain_image(v);
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
            write(dir.join(&file), &png)?;
            views.push(format!("{name}/{file}"));
        }
        write(
            dir.join("cameras.json"),
            tack::io::to_tack_json(&s.calibration).as_bytes(),
        )?;
        write(
            dir.join("truth.json"),
            serde_json::to_string_pretty(&s.truth)?.as_bytes(),
        )?;
        index.push(serde_json::json!({
            "name": name,
            "shoe": format!("evaluation shoe {i}"),
            "views": views,
            "cameras": format!("{name}/cameras.json"),
            "truth": format!("{name}/truth.json"),
        }));
    }
    let text = serde_json::to_string_pretty(&serde_json::json!({ "scenes": index }))?;
    write(out.join("index.json"), text.as_bytes())?;
    eprintln!("tack: wrote {scenes} scenes to {}", out.display());
    Ok(())
}

/// `--inlier-px` and `--min-angle-deg` of `triangulate` and `detect`, checked.
fn triangulation_config(inlier_px: f64, min_angle_deg: f64) -> Result<TriangulationConfig> {
    if !(inlier_px > 0.0 && (0.0..90.0).contains(&min_angle_deg)) {
        bail!("--inlier-px must be positive and --min-angle-deg within [0, 90)");
    }
    Ok(TriangulationConfig {
        min_ray_angle_deg: min_angle_deg,
        inlier_threshold_px: inlier_px,
    })
}

/// Reads a calibration, printing what it read but does not use.
fn calibration_at(path: &std::path::Path) -> Result<tack::io::Calibration> {
    let calibration = load_calibration(path)?;
    for warning in &calibration.warnings {
        eprintln!("tack: warning: {warning}");
    }
    Ok(calibration)
}

fn triangulate(
    cameras: &std::path::Path,
    points: &std::path::Path,
    inlier_px: f64,
    min_angle_deg: f64,
) -> Result<()> {
    let config = triangulation_config(inlier_px, min_angle_deg)?;
    let calibration = calibration_at(cameras)?;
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

fn render(
    mesh: &std::path::Path,
    out: &std::path::Path,
    seed: u64,
    width: usize,
    height: usize,
) -> Result<()> {
    let loaded = load_mesh(mesh)?;
    for warning in &loaded.warnings {
        eprintln!("tack: warning: {warning}");
    }
    let config = TaskConfig {
        width,
        height,
        conditioning_views: 1,
        validation_views: 0,
        pad: 0,
        ..TaskConfig::default()
    };
    let sampler = TaskSampler::new(config, vec![loaded.mesh])?;
    let task = sampler.sample(seed)?;
    view_image(&task.views[0])
        .save(out)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    eprintln!("tack: wrote {}", out.display());
    Ok(())
}

fn preview(out: &std::path::Path, seed: u64, tasks: u64, source: &SourceArgs) -> Result<()> {
    if !(1..=64).contains(&tasks) {
        bail!("--tasks must be 1 to 64");
    }
    let (sampler, _) = source.sampler()?;
    let drawn = sampler.sample_many(seed..seed + tasks)?;
    task_grid(&drawn, 2)
        .save(out)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    eprintln!("tack: wrote {} ({} tasks)", out.display(), drawn.len());
    Ok(())
}

fn write(
    out: &std::path::Path,
    seed: u64,
    tasks: usize,
    shard_size: usize,
    source: &SourceArgs,
) -> Result<()> {
    if tasks == 0 || shard_size == 0 {
        bail!("--tasks and --shard-size must be positive");
    }
    let (sampler, description) = source.sampler()?;
    let bar = indicatif::ProgressBar::new(tasks as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} tasks, {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let manifest = write_dataset(
        out,
        &sampler,
        seed,
        tasks,
        shard_size,
        &description,
        |done| bar.set_position(done as u64),
    )?;
    bar.finish();
    eprintln!(
        "tack: wrote {} tasks of {} views to {}",
        manifest.tasks,
        manifest.views,
        out.display()
    );
    Ok(())
}

fn bench(tasks: u64) -> Result<()> {
    if tasks == 0 {
        bail!("--tasks must be positive");
    }
    let meshes = (0..Split::Train.len())
        .map(|i| Split::Train.shoe(i).1)
        .collect();
    let sampler = TaskSampler::new(TaskConfig::default(), meshes)?;
    let views = tasks * sampler.config().conditioning_views as u64
        + tasks * sampler.config().validation_views as u64;
    // Warm up caches and the thread pool.
    sampler.sample_many(0..4)?;
    let start = std::time::Instant::now();
    for seed in 0..tasks {
        sampler.sample(seed)?;
    }
    let serial = start.elapsed().as_secs_f64();
    let start = std::time::Instant::now();
    sampler.sample_many(0..tasks)?;
    let parallel = start.elapsed().as_secs_f64();
    println!(
        "{{\"tasks\":{tasks},\"frames\":{views},\"frames_per_s_1_thread\":{:.1},\"frames_per_s_all_threads\":{:.1},\"threads\":{}}}",
        views as f64 / serial,
        views as f64 / parallel,
        rayon::current_num_threads()
    );
    Ok(())
}
