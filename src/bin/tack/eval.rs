//! `tack eval`: RMS pixel error of a weights file over a fixed, seeded set of tasks.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;

use tack::data::source::DataSource;
use tack::detect::Detector;
use tack::eval::{ErrorStats, detection_grid, evaluate, found};
use tack::model::weights::{self, WeightsMeta};
use tack::model::{TackConfig, Trunk, feature_match, objectron};

use crate::backend::{BackendArg, device};
use crate::search::SearchArgs;

/// Options of `tack eval`. The data options are `tack train`'s, but on the held-out shoes
/// unless `--split train` is given.
#[derive(Args)]
#[command(mut_arg("split", |a| a.default_value("eval")))]
pub struct EvalArgs {
    /// Weights file (.tack).
    #[arg(long, required_unless_present = "nearest_neighbour")]
    weights: Option<PathBuf>,
    /// Instead of weights: nearest-neighbour matching of the pretrained trunk's features, no
    /// training (the baseline of `--trunk objectron`), at this model input, WIDTHxHEIGHT
    /// (multiples of 16).
    #[arg(long, conflicts_with = "weights", value_name = "WIDTHxHEIGHT")]
    nearest_neighbour: Option<String>,
    /// Number of tasks.
    #[arg(long, default_value_t = 500)]
    tasks: usize,
    /// Annotated views per task (L).
    #[arg(long, default_value_t = DataSource::default().conditioning_views)]
    annotations: usize,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// PNG of the first tasks: target blue, prediction red (default eval-<split>.png).
    #[arg(long)]
    figure: Option<PathBuf>,
    /// Tasks shown in the figure.
    #[arg(long, default_value_t = 8)]
    figure_tasks: usize,
    /// Write the threshold this evaluation chose for "found" (the highest-recall presence with
    /// a precision of 0.95; evaluate with --absent-share so that some views lack the point) into
    /// the weights file, which every front end then uses to say "not found" (needs weights with
    /// a presence head: `tack train --visibility`).
    #[arg(long, requires = "weights")]
    set_found_threshold: bool,
    /// With --set-found-threshold, choose instead the most precise threshold that still calls
    /// this share of the views that show the point found (e.g. 0.9: "not found" on a tenth of
    /// them at most, however many absent views pass).
    #[arg(long, requires = "set_found_threshold")]
    found_recall: Option<f64>,
    /// Write the appearance refinement this evaluation ran with (--appearance,
    /// --appearance-radius) into the weights file, which every front end then uses by default
    /// (needs weights with a cost volume).
    #[arg(long, requires_all = ["weights", "appearance"])]
    set_appearance: bool,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
    #[command(flatten)]
    search: SearchArgs,
    #[command(flatten)]
    data: DataSource,
}

/// One line of a "found" test: `label`, the curve's ROC AUC, and its threshold at
/// [`found::MIN_PRECISION`] (of `from`, the score it thresholds) where one reaches it.
fn print_found(label: &str, curve: &found::FoundCurve, from: &str) {
    print!("{label}: ROC AUC {:.3}; ", curve.auc);
    match curve.threshold {
        Some(o) => println!(
            "{from} ≥ {:.3} gives precision {:.3} at recall {:.3}",
            o.threshold, o.precision, o.recall
        ),
        None => println!("no threshold reaches precision {}", found::MIN_PRECISION),
    }
}

/// Runs `tack eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    if args.tasks == 0 || !(1..=64).contains(&args.annotations) {
        bail!("--tasks must be positive and --annotations 1 to 64");
    }
    let device = device(args.backend)?;
    let (model, config, meta, name) = match (&args.weights, &args.nearest_neighbour) {
        (Some(path), _) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
            let (model, config, meta) = weights::from_bytes(&bytes, &device)
                .with_context(|| format!("{}", path.display()))?;
            (model, config, meta, path.display().to_string())
        }
        (None, Some(size)) => {
            let (w, h) = crate::parse_size(size)?;
            let config = TackConfig::new()
                .with_trunk(Trunk::ObjectronNearest)
                .with_embedding_size(feature_match::DESCRIPTOR_SIZE)
                .with_width(w)
                .with_height(h);
            let model = config.init_pretrained(objectron::PRETRAINED, &device)?;
            let meta = WeightsMeta {
                note: "nearest-neighbour matching of the pretrained trunk's features".into(),
                ..WeightsMeta::default()
            };
            (model, config, meta, format!("nearest neighbour at {w}×{h}"))
        }
        (None, None) => bail!("give --weights or --nearest-neighbour"),
    };
    if args
        .found_recall
        .is_some_and(|r| !(r.is_finite() && r > 0.0 && r <= 1.0))
    {
        bail!("--found-recall must lie in (0, 1]");
    }
    if args.set_found_threshold && !config.visibility {
        bail!(
            "--set-found-threshold needs weights with a visibility head (tack train --visibility)"
        );
    }
    let steps = meta.steps;
    let kept_meta = meta.clone();
    // The hidden probability is measured whatever the weights report.
    let detector = args
        .search
        .apply(Detector::new(model, config, meta, device, args.backend.name()).with_hidden(true))?;
    let mirrored = detector.mirror();
    let detector_appearance = detector.appearance();
    let source = DataSource {
        conditioning_views: args.annotations,
        ..args.data.clone()
    };
    let (sampler, description) = crate::sampler_of(&source)?;
    let bar = indicatif::ProgressBar::new(args.tasks as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} tasks, {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let mut shown = Vec::new();
    let report = evaluate(
        &detector,
        &sampler,
        args.tasks,
        args.annotations,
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
            if args.data.meshes.is_some() {
                "meshes"
            } else {
                args.data.split.name()
            }
        ))
    });
    detection_grid(&shown, 2)
        .save(&figure)
        .with_context(|| format!("{}: cannot write", figure.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} ({} steps) on {description}: {} tasks, L = {}, pixels of {}×{}",
            name, steps, report.tasks, report.annotations, report.frame.0, report.frame.1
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
        let share = |s: &tack::eval::LengthStats| {
            format!(
                "{:.1}% / {:.1}% (median {:.1}%)",
                100.0 * s.within_5pct,
                100.0 * s.within_10pct,
                100.0 * s.median
            )
        };
        println!(
            "within 5% / 10% of the shoe's length: novel views {}, annotated views {}",
            share(&report.adapt_length),
            share(&report.autoenc_length)
        );
        let found = &report.found;
        print_found(
            &format!(
                "{} as \"point here\" ({} novel views with it, {} without)",
                report.found_from, found.positive, found.negative
            ),
            found,
            report.found_from,
        );
        let clear = &report.found_in_sight;
        print_found(
            &format!(
                "  the same, hidden points left out ({} in sight, {} without)",
                clear.positive, clear.negative
            ),
            clear,
            report.found_from,
        );
        for (kind, curve) in [
            ("no shoe at all", &report.found_against_no_shoe),
            ("the shoe but not the point", &report.found_against_shoe),
        ] {
            print_found(
                &format!(
                    "  against the views showing {kind} ({} with the point, {} without)",
                    curve.positive, curve.negative
                ),
                curve,
                report.found_from,
            );
        }
        let sight = &report.in_sight;
        println!(
            "{} as \"point in sight\" ({} in sight, {} hidden): ROC AUC {:.3}",
            if report.found_from == "presence" {
                "1 − hidden"
            } else {
                "score"
            },
            sight.positive,
            sight.negative,
            sight.auc
        );
        let right = &report.in_sight_where_right;
        println!(
            "  the same where the detection is within {:.0}% of the shoe's length ({} in sight, {} hidden): ROC AUC {:.3}",
            100.0 * tack::eval::RIGHT_SHARE,
            right.positive,
            right.negative,
            right.auc
        );
        if mirrored {
            row("  without the mirror search", &report.adapt_unmirrored);
            println!(
                "mirrored search won {:.1}% of the novel views",
                100.0 * report.mirror_wins
            );
        }
    }
    eprintln!("tack: wrote {}", figure.display());
    let mut meta = kept_meta.clone();
    if args.set_appearance {
        meta.appearance = detector_appearance;
    }
    if args.set_found_threshold {
        let path = args.weights.as_ref().expect("clap requires --weights");
        let chosen = match args.found_recall {
            Some(recall) => report.found.at_recall(recall).with_context(|| {
                format!(
                    "no view on these tasks shows the point; {} is unchanged",
                    path.display()
                )
            })?,
            None => report.found.threshold.with_context(|| {
                format!(
                    "no presence threshold reaches precision {} on these tasks; {} is unchanged",
                    found::MIN_PRECISION,
                    path.display()
                )
            })?,
        };
        meta.found_threshold = Some(chosen.threshold);
        meta.reports_hidden = report.in_sight.auc >= found::MIN_HIDDEN_AUC;
        eprintln!(
            "tack: {}: \"found\" at presence ≥ {:.3} (precision {:.3}, recall {:.3} here); \
             hidden {} (in sight vs hidden ROC AUC {:.3}, bar {})",
            path.display(),
            chosen.threshold,
            chosen.precision,
            chosen.recall,
            if meta.reports_hidden {
                "reported"
            } else {
                "not reported"
            },
            report.in_sight.auc,
            found::MIN_HIDDEN_AUC
        );
    }
    if meta != kept_meta {
        let path = args.weights.as_ref().expect("clap requires --weights");
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let bytes = weights::with_meta(&bytes, &meta)?;
        tack::io::atomic::write_atomically(path, &bytes)
            .with_context(|| format!("{}: cannot write", path.display()))?;
        if args.set_appearance {
            match meta.appearance {
                Some(a) => eprintln!(
                    "tack: {}: appearance refinement by default, weight {} within {} σ",
                    path.display(),
                    a.weight,
                    a.radius
                ),
                None => eprintln!("tack: {}: no appearance refinement", path.display()),
            }
        }
    }
    Ok(())
}
