//! `tack shoes` (where the shoes are in photos) and `tack eval-shoes` (how well each way of
//! finding the shoe's box does on rendered views: issue 42's choice of the crop's region).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use futures_lite::future::block_on;
use serde_json::json;

use tack::data::source::DataSource;
use tack::detect::footwear::{FootwearDetector, MIN_SCORE, ShoeBox};
use tack::detect::{Detector, PlanarRgb};
use tack::eval::boxes::{BoxReport, Truth, box_report, truth_of};
use tack::eval::found::{self, found_curve};
use tack::eval::{EVAL_SEED, embed, task_images};
use tack::model::weights;

use crate::backend::{BackendArg, device};

/// Options of `tack shoes`.
#[derive(Args)]
pub struct ShoesArgs {
    /// Photos (PNG, JPEG or WebP).
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Least footwear score of a box.
    #[arg(long, default_value_t = MIN_SCORE)]
    min_score: f32,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
}

fn boxes_json(boxes: &[ShoeBox]) -> serde_json::Value {
    boxes
        .iter()
        .map(|b| json!({"box": b.edges, "score": b.score}))
        .collect()
}

/// Runs `tack shoes`: prints each photo's shoe boxes (edges in its pixels, best first) as JSON.
pub fn run(args: &ShoesArgs) -> Result<()> {
    if !(0.0..=1.0).contains(&args.min_score) {
        bail!("--min-score must be in [0, 1]");
    }
    let finder =
        FootwearDetector::pretrained(device(args.backend)?)?.with_min_score(args.min_score);
    let mut out = Vec::new();
    for path in &args.images {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let image = PlanarRgb::decode(&bytes).with_context(|| format!("{}", path.display()))?;
        let found = block_on(finder.find(&[&image]))?;
        out.push(json!({
            "image": path.display().to_string(),
            "width": image.width(),
            "height": image.height(),
            "shoes": boxes_json(&found[0]),
        }));
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// Options of `tack eval-shoes`. The data options are `tack train`'s, on the held-out shoes
/// unless `--split train` is given; every view of every task is judged (annotated and novel).
#[derive(Args)]
#[command(mut_arg("split", |a| a.default_value("eval")))]
pub struct EvalShoesArgs {
    /// Number of tasks.
    #[arg(long, default_value_t = 100)]
    tasks: usize,
    /// Least footwear score of the detector's boxes.
    #[arg(long, default_value_t = MIN_SCORE)]
    min_score: f32,
    /// Also judge the network's own segmentation (the crop's first pass before the footwear
    /// detector) of these weights, conditioned on each task's first view.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// With --weights, also judge the segmentation run on 3×3 overlapping tiles of each view,
    /// each half its size: the box of the tile with the most shoe (`Detector::tiled_boxes`).
    #[arg(long, requires = "weights")]
    tiles: bool,
    /// With --weights (with a cost volume), also judge the region around the cost volume's
    /// peak: the cells connected to it whose cosine to the annotation is within each of these
    /// drops of the peak's (`Detector::correlation_boxes`).
    #[arg(long, value_delimiter = ',', requires = "weights")]
    correlation: Vec<f32>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    json: bool,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
    #[command(flatten)]
    data: DataSource,
}

/// Runs `tack eval-shoes`.
pub fn run_eval(args: &EvalShoesArgs) -> Result<()> {
    if args.tasks == 0 || !(0.0..=1.0).contains(&args.min_score) {
        bail!("--tasks must be positive and --min-score in [0, 1]");
    }
    if args
        .correlation
        .iter()
        .any(|d| !(d.is_finite() && *d >= 0.0))
    {
        bail!("--correlation takes drops of cosine ≥ 0");
    }
    let device = device(args.backend)?;
    // Every box, however unsure: its best score is the "any shoe here" test's.
    let finder = FootwearDetector::pretrained(device.clone())?.with_min_score(0.0);
    let segmenter = match &args.weights {
        Some(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
            let (model, config, meta) = weights::from_bytes(&bytes, &device)
                .with_context(|| format!("{}", path.display()))?;
            Some(Detector::new(
                model,
                config,
                meta,
                device.clone(),
                args.backend.name(),
            ))
        }
        None => None,
    };
    let (sampler, description) = crate::sampler_of(&args.data)?;
    let bar = indicatif::ProgressBar::new(args.tasks as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} tasks, {per_sec}, ETA {eta}")
            .expect("valid template"),
    );
    let (mut by_detector, mut by_segmentation, mut by_both) = (Vec::new(), Vec::new(), Vec::new());
    let mut by_tiles = Vec::new();
    let mut by_correlation = vec![Vec::new(); args.correlation.len()];
    let mut any_shoe = Vec::new();
    let (mut seconds, mut views) = (0.0, 0usize);
    for seed in EVAL_SEED..EVAL_SEED + args.tasks as u64 {
        let task = sampler.sample(seed)?;
        let images = task_images(&task)?;
        let truths: Vec<Truth> = task
            .views
            .iter()
            .map(|v| truth_of(&v.mask, v.camera.width as usize))
            .collect();
        let refs: Vec<&PlanarRgb> = images.iter().collect();
        let start = Instant::now();
        let found = block_on(finder.find(&refs))?;
        seconds += start.elapsed().as_secs_f64();
        views += refs.len();
        let best: Vec<Option<[f64; 4]>> = found
            .iter()
            .map(|f| {
                f.first()
                    .filter(|b| b.score >= args.min_score)
                    .map(|b| b.edges)
            })
            .collect();
        for (truth, f) in truths.iter().zip(&found) {
            let score = f.first().map_or(0.0, |b| f64::from(b.score));
            match truth {
                Truth::Shoe(_) => any_shoe.push((score, true)),
                Truth::NoShoe => any_shoe.push((score, false)),
                Truth::Sliver => {}
            }
        }
        by_detector.extend(truths.iter().copied().zip(best.iter().copied()));
        if let Some(detector) = &segmenter {
            let embedding = embed(detector, &images, &task, 1)?;
            let boxes = block_on(detector.segmented_boxes(&embedding, &refs))?;
            by_both.extend(
                truths
                    .iter()
                    .zip(best.iter().zip(&boxes))
                    .map(|(t, (ssd, seg))| (*t, ssd.or(*seg))),
            );
            by_segmentation.extend(truths.iter().copied().zip(boxes));
            if args.tiles {
                let tiled = block_on(detector.tiled_boxes(&embedding, &refs))?;
                by_tiles.extend(truths.iter().copied().zip(tiled));
            }
            if !args.correlation.is_empty() {
                let regions =
                    block_on(detector.correlation_boxes(&embedding, &refs, &args.correlation))?;
                for (judged, boxes) in by_correlation.iter_mut().zip(regions) {
                    judged.extend(truths.iter().copied().zip(boxes));
                }
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let detector = box_report(&by_detector);
    let segmentation = segmenter.as_ref().map(|_| box_report(&by_segmentation));
    let both = segmenter.as_ref().map(|_| box_report(&by_both));
    let tiled = (segmenter.is_some() && args.tiles).then(|| box_report(&by_tiles));
    let correlation: Vec<(f32, BoxReport)> = match segmenter {
        Some(_) => args
            .correlation
            .iter()
            .copied()
            .zip(by_correlation.iter().map(|judged| box_report(judged)))
            .collect(),
        None => Vec::new(),
    };
    let mut shoe_here = found_curve(&any_shoe);
    shoe_here.curve.clear();
    let per_view_ms = 1e3 * seconds / views.max(1) as f64;
    if args.json {
        println!(
            "{}",
            json!({
                "tasks": args.tasks,
                "data": description,
                "footwear_detector": detector,
                "footwear_ms_per_view": per_view_ms,
                "segmentation": segmentation,
                "detector_else_segmentation": both,
                "segmentation_on_tiles": tiled,
                "correlation_region": correlation
                    .iter()
                    .map(|(drop, r)| json!({"drop": drop, "boxes": r}))
                    .collect::<Vec<_>>(),
                "shoe_here": shoe_here,
            })
        );
        return Ok(());
    }
    println!(
        "{} tasks ({views} views) on {description}; a box is right at IoU ≥ {}",
        args.tasks,
        tack::eval::boxes::MIN_IOU
    );
    println!(
        "{:<34} {:>8} {:>10} {:>16}",
        "finder", "recall", "median IoU", "no-shoe alarms"
    );
    let row = |name: &str, r: &BoxReport| {
        println!(
            "{name:<34} {:>7.1}% {:>10.3} {:>9} of {:<5}  ({} views with a shoe)",
            100.0 * r.recall,
            r.median_iou,
            r.false_alarms,
            r.without_shoe,
            r.with_shoe
        );
    };
    row(
        &format!("footwear detector (score ≥ {})", args.min_score),
        &detector,
    );
    if let (Some(s), Some(b)) = (&segmentation, &both) {
        row("the network's segmentation", s);
        row("the detector, else the segmentation", b);
    }
    if let Some(t) = &tiled {
        row("the segmentation on 3×3 half tiles", t);
    }
    for (drop, r) in &correlation {
        row(&format!("the cost volume's peak, drop {drop}"), r);
    }
    print!(
        "the detector's best score as \"a shoe here\" ({} views with one, {} without): ROC AUC {:.3}; ",
        shoe_here.positive, shoe_here.negative, shoe_here.auc
    );
    match shoe_here.threshold {
        Some(o) => println!(
            "score ≥ {:.3} gives precision {:.3} at recall {:.3}",
            o.threshold, o.precision, o.recall
        ),
        None => println!("no threshold reaches precision {}", found::MIN_PRECISION),
    }
    println!(
        "footwear detector: {per_view_ms:.0} ms a view ({})",
        args.backend.name()
    );
    Ok(())
}
