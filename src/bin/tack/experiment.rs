//! `tack experiment NAME`: one of the paper's experiments into a folder (results.json, a PNG
//! figure, commands.txt).

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};

use tack::data::source::DataSource;
use tack::data::task::TaskSampler;
use tack::detect::Detector;
use tack::experiment::ablation::{self, Ablation, Budget, Progress};
use tack::experiment::{
    annotations, embedding_map, interpolation, off_surface, saliency, write_outputs,
};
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
    /// Keypoints off the surface (--off-surface σ, default 0.05 m): the error by distance to
    /// the surface for --weights (and --trained-off-surface) and the closest-surface-point
    /// oracle, visible and hidden points apart.
    OffSurface(OffSurface),
    /// Concat vs Gate vs FiLM conditioning, each trained from scratch for the same budget.
    Conditioning(Trained),
    /// L_adapt + L_auto-enc vs either alone, each trained from scratch for the same budget.
    Losses(Trained),
    /// Embedding sizes K = 1, 2, 4, 8, 16, each trained from scratch for the same budget.
    EmbeddingSize(Trained),
    /// TACK against a Dense Object Nets baseline (a dense descriptor network trained with the
    /// pixelwise contrastive loss, detection at the nearest descriptor), each trained from
    /// scratch for the same budget on the same data.
    BaselineDon(Trained),
}

/// Options of `tack experiment off-surface`.
#[derive(Args)]
pub struct OffSurface {
    #[command(flatten)]
    measured: Measured,
    /// Weights trained on off-surface points (e.g. `tack train --init weights/tack.tack
    /// --off-surface 0.05 …`), measured beside --weights.
    #[arg(long)]
    trained_off_surface: Option<PathBuf>,
}

/// Options of the experiments that train: every variant is trained from scratch on the data
/// options (training shoes) and measured on held-out shoes of the same distribution. Calling the
/// same command again resumes every unfinished run in --out.
#[derive(Args)]
#[command(mut_arg("orientation_sigma", |a| a.default_value("0.1")))]
#[command(mut_arg("max_roll_deg", |a| a.default_value("30")))]
pub struct Trained {
    /// Output folder (results.json, NAME.png, commands.txt, and runs/ with every run).
    #[arg(long)]
    out: PathBuf,
    /// Training minutes of each run (the trainer's clock: resumes add up, evaluation is not
    /// counted).
    #[arg(long, default_value_t = 10.0)]
    budget_minutes: f64,
    /// Runs of each variant, with different initial parameters and data.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Measurements of each run, evenly spaced over its budget.
    #[arg(long, default_value_t = 3)]
    measurements: usize,
    /// Held-out tasks per measurement.
    #[arg(long, default_value_t = 200)]
    tasks: usize,
    /// Tasks per training step (the recipe's: 16).
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[command(flatten)]
    data: DataSource,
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
        ExperimentCommand::OffSurface(args) => run_off_surface(args),
        ExperimentCommand::Conditioning(args) => run_trained(Ablation::Conditioning, args),
        ExperimentCommand::Losses(args) => run_trained(Ablation::Losses, args),
        ExperimentCommand::EmbeddingSize(args) => run_trained(Ablation::EmbeddingSize, args),
        ExperimentCommand::BaselineDon(args) => run_trained(Ablation::BaselineDon, args),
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

fn run_trained(experiment: Ablation, args: &Trained) -> Result<()> {
    if !(args.budget_minutes.is_finite() && args.budget_minutes > 0.0) {
        bail!("--budget-minutes must be a positive number");
    }
    if args.seeds == 0 || args.measurements == 0 || args.tasks < 2 {
        bail!("--seeds and --measurements must be positive and --tasks at least 2");
    }
    let train_data = DataSource {
        split: tack::data::shoe::Split::Train,
        ..args.data.clone()
    };
    let (eval, description) = crate::sampler_of(&DataSource {
        split: tack::data::shoe::Split::Eval,
        ..args.data.clone()
    })?;
    let mut variants = experiment.variants(&train_data, args.seeds);
    for v in &mut variants {
        v.config.batch_tasks = args.batch;
    }
    let budget = Budget {
        minutes: args.budget_minutes,
        measurements: args.measurements,
        tasks: args.tasks,
    };
    let bar = indicatif::ProgressBar::new(variants.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} runs  {msg}")
            .expect("valid template"),
    );
    let mut current = String::new();
    let result = ablation::run(
        &args.out,
        experiment,
        &variants,
        budget,
        &eval,
        &mut |p| match p {
            Progress::Training(name, minutes, of) => {
                if current != name {
                    if !current.is_empty() {
                        bar.inc(1);
                    }
                    current = name.to_string();
                }
                bar.set_message(format!("{name}: training {minutes:.1} of {of} min"));
            }
            Progress::Measuring(name, index) => {
                bar.set_message(format!("{name}: measurement {index}"))
            }
        },
    )?;
    bar.finish_and_clear();
    write_outputs(&args.out, &result, &invocation())
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    let note = format!(
        "each run trained from scratch for {} min on 2 CPU cores (paper: 1 M tasks on a GPU); {} held-out tasks; {description}",
        args.budget_minutes, args.tasks
    );
    let figure = args.out.join(format!("{}.png", experiment.name()));
    result.chart(&note).draw(&figure).map_err(|e| anyhow!(e))?;
    println!(
        "{:<16} {:>4} {:>8} {:>7} {:>12} {:>8} {:>10} {:>14} {:>9}",
        "variant",
        "seed",
        "minutes",
        "steps",
        "adapt RMS px",
        "median",
        "visible px",
        "autoenc RMS px",
        "floor px"
    );
    for run in &result.runs {
        if let Some(m) = run.measurements.last() {
            println!(
                "{:<16} {:>4} {:>8.1} {:>7} {:>12.2} {:>8.2} {:>10.2} {:>14.2} {:>9.2}",
                run.name,
                run.seed,
                m.minutes,
                m.steps,
                m.adapt.rms_px,
                m.adapt.median_px,
                m.adapt_visible.rms_px,
                m.autoenc.rms_px,
                m.floor.rms_px
            );
        }
    }
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}

fn run_off_surface(args: &OffSurface) -> Result<()> {
    let m = &args.measured;
    if m.tasks == 0 {
        bail!("--tasks must be positive");
    }
    let mut detectors = vec![(m.weights.display().to_string(), m.detector()?)];
    if let Some(path) = &args.trained_off_surface {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let detector = Detector::from_weights(&bytes, device(m.backend)?, m.backend.name())
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
        detectors.push((path.display().to_string(), detector));
    }
    let data = DataSource {
        off_surface: m.data.off_surface.or(Some(0.05)),
        conditioning_views: off_surface::ANNOTATIONS,
        validation_views: 1,
        ..m.data.clone()
    };
    let (sampler, description) = crate::sampler_of(&data)?;
    let named: Vec<(String, &Detector)> = detectors.iter().map(|(n, d)| (n.clone(), d)).collect();
    let bar = progress(m.tasks);
    let result = off_surface::run(&named, &sampler, m.tasks, &mut || bar.inc(1))?;
    bar.finish_and_clear();
    let figure = m.write("off-surface", &result)?;
    let note = m.note(detectors[0].1.meta().tasks, &description);
    result.chart(&note).draw(&figure).map_err(|e| anyhow!(e))?;
    print!("{:<40} {:>9}", "method (RMS px by distance, cm)", "all");
    for (i, lo) in off_surface::BIN_EDGES_CM.iter().enumerate() {
        match off_surface::BIN_EDGES_CM.get(i + 1) {
            Some(hi) => print!(" {:>8}", format!("{lo}-{hi}")),
            None => print!(" {:>8}", format!("≥{lo}")),
        }
    }
    println!(" {:>8} {:>8}", "visible", "hidden");
    for method in &result.methods {
        print!("{:<40} {:>9.2}", method.name, method.all.rms_px);
        for s in &method.by_distance {
            match s.count {
                0 => print!(" {:>8}", "–"),
                _ => print!(" {:>8.2}", s.rms_px),
            }
        }
        println!(
            " {:>8.2} {:>8.2}",
            method.visible.rms_px, method.occluded.rms_px
        );
    }
    println!("tasks per bin: {:?}", result.tasks_per_bin);
    eprintln!("tack: wrote {}", m.out.display());
    Ok(())
}
