//! `tack train`: start or resume a training run, with a progress bar.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::module::Module as _;
use clap::Args;

use tack::model::{Conditioning, Norm, TackConfig, Trunk};
use tack::train::run::{Start, Until, read_config, train};
use tack::train::{LocationNorm, LossWeights, TrainConfig};

use tack::data::source::DataSource;

use crate::backend::{BackendArg, device};

/// The model presets of `--preset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Preset {
    /// The paper's network: base 32, 5 stages, 160×120.
    Paper,
    /// Base 16, 4 stages, channels capped at 128, 160×120.
    Compact,
    /// Base 8, 4 stages, channels capped at 128, 80×60.
    Small,
}

/// The loss terms of `--losses`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Losses {
    /// L_adapt + L_auto-enc (the paper).
    #[value(name = "adapt+autoenc")]
    Both,
    /// L_adapt only.
    Adapt,
    /// L_auto-enc only.
    Autoenc,
    /// Only the presence head's cross-entropies (with --visibility): the head learns, the
    /// detector stays exactly as it is, and a step costs about a forward pass.
    Visibility,
}

/// Options of `tack train`. Unset options keep the value of `--config` (or its default).
#[derive(Args)]
pub struct TrainArgs {
    /// Run folder (config.json, checkpoints/, metrics.jsonl, curves.png, latest.tack).
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its newest checkpoint (its config.json rules; other
    /// options are refused).
    #[arg(long)]
    resume: bool,
    /// Start from this training config (JSON, as written to config.json).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Model preset (default small).
    #[arg(long, value_enum)]
    preset: Option<Preset>,
    /// Model input width.
    #[arg(long)]
    width: Option<usize>,
    /// Model input height.
    #[arg(long)]
    height: Option<usize>,
    /// Channels of the first level.
    #[arg(long)]
    base_channels: Option<usize>,
    /// Down/up-sampling stages.
    #[arg(long)]
    stages: Option<usize>,
    /// Cap on channels per level.
    #[arg(long)]
    max_channels: Option<usize>,
    /// Normalisation in the blocks.
    #[arg(long, value_enum)]
    norm: Option<Norm>,
    /// Stride of the first convolution (1, the paper's, or 2: e.g. an 80×60 input at about the
    /// cost of a 40×30 one).
    #[arg(long)]
    stem_stride: Option<usize>,
    /// Separate encoder and decoder (the paper's), one shared image trunk, or the dense
    /// descriptor baseline (Dense Object Nets, trained with the pixelwise contrastive loss).
    #[arg(long, value_enum)]
    trunk: Option<Trunk>,
    /// How the decoder sees the embedding (paper: film).
    #[arg(long, value_enum)]
    conditioning: Option<Conditioning>,
    /// Embedding size K (paper: 4).
    #[arg(long)]
    embedding_size: Option<usize>,
    /// Optimiser steps of the whole run.
    #[arg(long)]
    steps: Option<u64>,
    /// Tasks per step (paper: 32).
    #[arg(long)]
    batch: Option<usize>,
    /// Learning rate at the first step (paper: 1e-4).
    #[arg(long)]
    lr_start: Option<f64>,
    /// Learning rate at the last step (paper: 1e-5).
    #[arg(long)]
    lr_end: Option<f64>,
    /// Steps of linear learning-rate warm-up from zero (paper: none).
    #[arg(long)]
    warmup: Option<u64>,
    /// Checkpoint every N steps.
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Checkpoints to keep.
    #[arg(long)]
    keep: Option<usize>,
    /// Seed of the initial parameters.
    #[arg(long)]
    init_seed: Option<u64>,
    /// Seed of the first training task.
    #[arg(long)]
    data_seed: Option<u64>,
    /// Start from these weights instead of a seeded initialisation (the next stage of a
    /// curriculum, or fine-tuning); the model is theirs unless model options say otherwise
    /// (--width/--height may change: the layers do not depend on the input size).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Train the pretrained trunk's last N blocks with the head (--trunk objectron; default 0:
    /// the trunk frozen; at most 11, or 15 with --trunk-stride 32).
    #[arg(long, value_name = "N")]
    train_trunk_blocks: Option<usize>,
    /// The pretrained trunk's coarsest stride (--trunk objectron): 16, or 32 with its blocks
    /// 11–14 and a fourth decoder level; weights trained at 16 (--init) get them, the new
    /// level's output starting at zero so that they detect as before.
    #[arg(long, value_name = "16|32")]
    trunk_stride: Option<usize>,
    /// Give the decoder the appearance path (--trunk objectron, issue 40): a cost volume of the
    /// annotation's descriptor against every position of each view, D channels per level; from
    /// weights without one (--init) its gates start shut, so they detect as before.
    #[arg(long, value_name = "D")]
    cost_volume: Option<usize>,
    /// The cost volume also correlates each view's mirror image (the shoe's other side).
    #[arg(long)]
    cost_volume_mirror: bool,
    /// Give the decoder a presence head (--trunk objectron), which learns whether the point is
    /// in the view at all (train with --absent-share) and whether it is hidden behind the shoe,
    /// from the sampler's truth; started from weights without one, it is added untrained and
    /// the detector's heatmaps stay as they were (the head's inputs are detached).
    #[arg(long)]
    visibility: bool,
    /// Mirror-aware training: about half of each render's novel views are shown mirrored left
    /// to right, their targets with them (the annotated views never), so that the network
    /// cannot find a part by which way the shoe faces.
    #[arg(long)]
    mirror_views: bool,
    /// Loss terms (default adapt+autoenc, the paper's).
    #[arg(long, value_enum)]
    losses: Option<Losses>,
    /// Weight of L_loc, each view's soft-argmax distance from the keypoint in σ (not the
    /// paper's; default 0): it charges heatmap mass by how far it pulls the detection.
    #[arg(long, value_name = "W")]
    location_weight: Option<f32>,
    /// What L_loc charges for an offset of d σ: d (default) or d², the RMS error's own loss.
    #[arg(long, value_enum)]
    location_norm: Option<LocationNorm>,
    /// The share (0 to 1) of the presence head's gradient that reaches the detector's
    /// features, trained beside the detector's own losses (default 0: the head alone learns
    /// from it).
    #[arg(long, value_name = "SHARE")]
    visibility_gradient: Option<f32>,
    /// Stop after this many steps of the run are done (resume later to finish).
    #[arg(long)]
    stop_at: Option<u64>,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = BackendArg::Flex)]
    backend: BackendArg,
    #[command(flatten)]
    data: DataSource,
}

impl TrainArgs {
    /// Whether any option that shapes the config was given.
    fn shapes_config(&self) -> bool {
        self.config.is_some()
            || self.preset.is_some()
            || self.width.is_some()
            || self.height.is_some()
            || self.base_channels.is_some()
            || self.stages.is_some()
            || self.max_channels.is_some()
            || self.norm.is_some()
            || self.stem_stride.is_some()
            || self.trunk.is_some()
            || self.conditioning.is_some()
            || self.embedding_size.is_some()
            || self.warmup.is_some()
            || self.steps.is_some()
            || self.batch.is_some()
            || self.lr_start.is_some()
            || self.lr_end.is_some()
            || self.checkpoint_every.is_some()
            || self.keep.is_some()
            || self.init_seed.is_some()
            || self.data_seed.is_some()
            || self.losses.is_some()
            || self.location_weight.is_some()
            || self.location_norm.is_some()
            || self.visibility_gradient.is_some()
            || self.init.is_some()
            || self.train_trunk_blocks.is_some()
            || self.trunk_stride.is_some()
            || self.cost_volume.is_some()
            || self.cost_volume_mirror
            || self.mirror_views
            || self.visibility
            || self.data_given()
    }

    /// Whether any data option differs from its default.
    fn data_given(&self) -> bool {
        self.data != DataSource::default()
    }

    /// The config: `--config` or the small preset, with the given options applied.
    fn config(&self) -> Result<TrainConfig> {
        let mut c = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                serde_json::from_str(&text)
                    .with_context(|| format!("{}: not a training config", path.display()))?
            }
            None => TrainConfig::new(TackConfig::small(), 20_000),
        };
        if let Some(path) = &self.init {
            let bytes =
                std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
            let (config, _) = tack::model::weights::read_header(&bytes)
                .with_context(|| format!("{}", path.display()))?;
            c.model = config;
            c.init_from = Some(path.clone());
        }
        if let Some(p) = self.preset {
            c.model = match p {
                Preset::Paper => TackConfig::paper(),
                Preset::Compact => TackConfig::compact(),
                Preset::Small => TackConfig::small(),
            };
        }
        let m = &mut c.model;
        m.width = self.width.unwrap_or(m.width);
        m.height = self.height.unwrap_or(m.height);
        m.base_channels = self.base_channels.unwrap_or(m.base_channels);
        m.stages = self.stages.unwrap_or(m.stages);
        m.max_channels = self.max_channels.unwrap_or(m.max_channels);
        m.norm = self.norm.unwrap_or(m.norm);
        m.stem_stride = self.stem_stride.unwrap_or(m.stem_stride);
        m.trunk = self.trunk.unwrap_or(m.trunk);
        m.conditioning = self.conditioning.unwrap_or(m.conditioning);
        m.embedding_size = self.embedding_size.unwrap_or(m.embedding_size);
        m.visibility |= self.visibility;
        m.trunk_stride = self.trunk_stride.unwrap_or(m.trunk_stride);
        m.cost_volume = self.cost_volume.unwrap_or(m.cost_volume);
        m.cost_volume_mirror |= self.cost_volume_mirror;
        c.steps = self.steps.unwrap_or(c.steps);
        c.batch_tasks = self.batch.unwrap_or(c.batch_tasks);
        c.lr_start = self.lr_start.unwrap_or(c.lr_start);
        c.lr_end = self.lr_end.unwrap_or(c.lr_end);
        c.warmup_steps = self.warmup.unwrap_or(c.warmup_steps);
        c.checkpoint_every = self.checkpoint_every.unwrap_or(c.checkpoint_every);
        c.keep_checkpoints = self.keep.unwrap_or(c.keep_checkpoints);
        c.init_seed = self.init_seed.unwrap_or(c.init_seed);
        c.data_seed = self.data_seed.unwrap_or(c.data_seed);
        c.trained_trunk_blocks = self.train_trunk_blocks.unwrap_or(c.trained_trunk_blocks);
        c.mirror_views |= self.mirror_views;
        if let Some(l) = self.losses {
            let d = LossWeights::default();
            c.loss = match l {
                Losses::Both => d,
                Losses::Adapt => LossWeights { autoenc: 0.0, ..d },
                Losses::Autoenc => LossWeights { adapt: 0.0, ..d },
                Losses::Visibility => LossWeights {
                    adapt: 0.0,
                    autoenc: 0.0,
                    segmentation: 0.0,
                    ..d
                },
            };
        }
        c.loss.location = self.location_weight.unwrap_or(c.loss.location);
        c.loss.location_norm = self.location_norm.unwrap_or(c.loss.location_norm);
        c.loss.visibility_gradient = self
            .visibility_gradient
            .unwrap_or(c.loss.visibility_gradient);
        if self.data_given() || self.config.is_none() {
            c.data = DataSource {
                conditioning_views: c.data.conditioning_views,
                ..self.data.clone()
            };
        }
        c.validate()?;
        Ok(c)
    }
}

/// Runs `tack train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let start = if args.resume {
        if args.shapes_config() {
            bail!(
                "--resume continues the run's own config.json; drop the other options (except --stop-at and --backend)"
            );
        }
        Start::Resume
    } else {
        Start::New(Box::new(args.config()?))
    };
    let config = match &start {
        Start::New(c) => (**c).clone(),
        Start::Resume => read_config(&args.out)?,
    };
    let end = args.stop_at.map_or(config.steps, |s| s.min(config.steps));
    let params = config
        .model
        .init(&burn::tensor::Device::flex())?
        .num_params();
    eprintln!(
        "tack: training {}×{} base {} stages {} cap {} {:?} trunk{}{} stem stride {} ({params} parameters), batch {} tasks, steps → {end} of {}; data: {}{}",
        config.model.width,
        config.model.height,
        config.model.base_channels,
        config.model.stages,
        config.model.max_channels,
        config.model.trunk,
        match (config.trained_trunk_blocks, config.model.trunk_stride) {
            (0, 16) => String::new(),
            (0, s) => format!(" to stride {s}"),
            (n, 16) => format!(" (its last {n} blocks trained)"),
            (n, s) => format!(" to stride {s} (its last {n} blocks trained)"),
        },
        match (config.model.cost_volume, config.model.cost_volume_mirror) {
            (0, _) => String::new(),
            (d, false) => format!(", a cost volume of {d} channels a level"),
            (d, true) => format!(", a cost volume of {d} channels a level with mirror channels"),
        },
        config.model.stem_stride,
        config.batch_tasks,
        config.steps,
        config.data.split.name(),
        if config.mirror_views {
            ", half the novel views mirrored"
        } else {
            ""
        }
    );
    let bar = indicatif::ProgressBar::new(end).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  ETA {eta}")
            .expect("valid template"),
    );
    let mut first = true;
    let outcome = train(
        &args.out,
        start,
        &device(args.backend)?,
        Until {
            step: args.stop_at,
            training_s: None,
        },
        &mut |m, _| {
            if first {
                bar.set_position(m.step);
                bar.reset_eta();
                first = false;
            }
            bar.set_position(m.step + 1);
            bar.set_message(format!(
                "adapt {:.3} autoenc {:.3} seg {:.3} vis {:.3} loc {:.3} lr {:.1e} {:.2} tasks/s",
                m.adapt, m.autoenc, m.segmentation, m.visibility, m.location, m.lr, m.tasks_per_s
            ));
        },
    )?;
    bar.finish();
    let s = &outcome.state;
    eprintln!(
        "tack: run {} at step {}/{} ({} tasks, {:.0} s in total, {:.0} s now); weights in {}",
        args.out.display(),
        s.step,
        s.config.steps,
        s.tasks,
        s.elapsed_s,
        outcome.session_s,
        args.out.join("latest.tack").display()
    );
    Ok(())
}
