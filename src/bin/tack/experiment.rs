//! `tack experiment NAME`: one of the paper's experiments into a folder (results.json, a PNG
//! figure, commands.txt).

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};

use tack::data::source::DataSource;
use tack::data::task::TaskSampler;
use tack::detect::Detector;
use tack::experiment::{annotations, embedding_map, interpolation, saliency, write_outputs};
use tack::model::weights;

use crate::backend::{BackendArg, device};

/// The experiments.
#[derive(Subcommand)]
pub enum ExperimentCommand {
    /// Error on the novel view as 1, 2, 3, 5 and 8 annotated views are averaged (no retraining),
    /// with the autoencoder setting.
    Annotations(Measured),
    /// Per-pixel embeddings of held-out shoes as colours from several views, and how much
    /// closer a point's embeddings from different views are than different points'.
    EmbeddingMap(Measured),
    /// Paths decoded along straight lines between embeddings of point pairs on one shoe, drawn
    /// on several shoes (--tasks is the number of shoes).
    Interpolation(Measured),
    /// Input-gradient maps of the encoder and of the detected position, and their share on the
    /// shoe's outline, inside and background.
    Saliency(Measured),
}

/// Options of the experiments that measure a weights file; the data options are `tack eval`'s
/// (held-out shoes unless `--split train`).
#[derive(Args)]
#[command(mut_arg("split", |a| a.default_value("eval")))]
pub struct Measured {
    /// Weights file (.tack).
    #[arg(long)]
    weights: PathBuf,
    /// Output folder (results.json, NAME.png, commands.txt).
    #[arg(long)]
    out: PathBuf,
    /// Tasks measured.
    #[arg(long, default_value_t = 500)]
    tasks: usize,
    /// Tasks drawn in the figure.
    #[arg(long, default_value_t = 4)]
    figure_tasks: usize,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
    #[command(flatten)]
    data: DataSource,
}

/// Runs `tack experiment …`.
pub fn run(command: &ExperimentCommand) -> Result<()> {
    match command {
        ExperimentCommand::Annotations(args) => run_annotations(args),
        ExperimentCommand::EmbeddingMap(args) => run_embedding_map(args),
        ExperimentCommand::Interpolation(args) => run_interpolation(args),
        ExperimentCommand::Saliency(args) => run_saliency(args),
    }
}

impl Measured {
    fn bytes(&self) -> Result<Vec<u8>> {
        std::fs::read(&self.weights)
            .with_context(|| format!("{}: cannot read", self.weights.display()))
    }

    fn detector(&self) -> Result<Detector> {
        let device = device(self.backend)?;
        Detector::from_weights(&self.bytes()?, device, self.backend.name())
            .map_err(|e| anyhow!("{}: {e}", self.weights.display()))
    }

    /// The sampler of the data options with `conditioning` annotated views, `novel` novel views
    /// and `per_render` keypoints per render.
    fn sampler(
        &self,
        conditioning: usize,
        novel: usize,
        per_render: usize,
    ) -> Result<(TaskSampler, String)> {
        crate::sampler_of(&DataSource {
            conditioning_views: conditioning,
            validation_views: novel,
            keypoints_per_render: per_render,
            ..self.data.clone()
        })
    }

    /// The line under a figure's title: weights, their training, the paper's scale, the data.
    fn note(&self, trained_tasks: u64, description: &str) -> String {
        format!(
            "{}: trained on {trained_tasks} tasks on 2 CPU cores (paper: 1 M tasks on a GPU); {} tasks; {description}",
            self.weights.display(),
            self.tasks
        )
    }

    fn write(&self, name: &str, results: &impl serde::Serialize) -> Result<PathBuf> {
        write_outputs(&self.out, results, &invocation())
            .with_context(|| format!("{}: cannot write", self.out.display()))?;
        Ok(self.out.join(format!("{name}.png")))
    }
}

/// The command line that reproduces this run, for commands.txt.
fn invocation() -> String {
    let args: Vec<String> = std::env::args().skip(1).collect();
    format!("tack {}", args.join(" "))
}

fn progress(tasks: usize) -> indicatif::ProgressBar {
    indicatif::ProgressBar::new(tasks as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} tasks, {per_sec}, ETA {eta}")
            .expect("valid template"),
    )
}

fn run_annotations(args: &Measured) -> Result<()> {
    if args.tasks < 2 {
        bail!("--tasks must be at least 2 (the floor compares consecutive tasks)");
    }
    let detector = args.detector()?;
    let (sampler, description) = args.sampler(annotations::MAX_ANNOTATIONS, 1, 1)?;
    let bar = progress(args.tasks);
    let result = annotations::run(&detector, &sampler, args.tasks, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    let figure = args.write("annotations", &result)?;
    let note = args.note(detector.meta().tasks, &description);
    result.chart(&note).draw(&figure).map_err(|e| anyhow!(e))?;
    println!(
        "{:>11} {:>12} {:>8} {:>14}",
        "annotations", "adapt RMS px", "median", "autoenc RMS px"
    );
    for c in &result.counts {
        println!(
            "{:>11} {:>12.2} {:>8.2} {:>14.2}",
            c.annotations, c.adapt.rms_px, c.adapt.median_px, c.autoenc.rms_px
        );
    }
    println!(
        "floor (another task's embedding): {:.2} px",
        result.floor.rms_px
    );
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}

fn run_embedding_map(args: &Measured) -> Result<()> {
    if args.tasks < 2 {
        bail!("--tasks must be at least 2 (points are compared across tasks)");
    }
    let detector = args.detector()?;
    let (sampler, _) = args.sampler(3, 0, 1)?;
    let (result, figure) = embedding_map::run(&detector, &sampler, args.tasks, args.figure_tasks)?;
    let path = args.write("embedding-map", &result)?;
    figure
        .save(&path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    println!(
        "same point, different views: {:.4}; different points: {:.4}; ratio {:.3} (1 = no consistency)",
        result.within_point, result.between_points, result.ratio
    );
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}

fn run_interpolation(args: &Measured) -> Result<()> {
    if args.tasks == 0 {
        bail!("--tasks (shoes drawn) must be positive");
    }
    let detector = args.detector()?;
    let (sampler, _) = args.sampler(3, 1, 2 * interpolation::PAIRS)?;
    let (result, figure) = interpolation::run(&detector, &sampler, args.tasks)?;
    let path = args.write("interpolation", &result)?;
    figure
        .save(&path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    for (pair, [start, end]) in result.end_errors_px.iter().enumerate() {
        println!("pair {pair}: path ends {start:.1} px and {end:.1} px from the points");
    }
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}

fn run_saliency(args: &Measured) -> Result<()> {
    if args.tasks == 0 {
        bail!("--tasks must be positive");
    }
    let device = device(args.backend)?.autodiff();
    let (model, config, _) = weights::from_bytes(&args.bytes()?, &device)
        .map_err(|e| anyhow!("{}: {e}", args.weights.display()))?;
    let (sampler, _) = args.sampler(1, 0, 1)?;
    let (result, figure) = saliency::run(
        &model,
        &config,
        &device,
        &sampler,
        args.tasks,
        args.figure_tasks,
    )?;
    let path = args.write("saliency", &result)?;
    figure
        .save(&path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    for (name, s) in [
        ("encoder", result.encoder),
        ("decoder", result.decoder),
        ("pixels", result.area),
    ] {
        println!(
            "{name:<8} outline {:5.1} %  inside {:5.1} %  background {:5.1} %",
            100.0 * s.outline,
            100.0 * s.inside,
            100.0 * s.background
        );
    }
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}
