//! The training loop over a run folder (layout in [`super`]): start, checkpoint, resume.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};

use super::TrainConfig;
use super::checkpoint::{self, CheckpointError, RunState};
use super::loss::Batch;
use super::metrics::{self, StepMetrics};
use super::mirror;
use super::plot::plot_curves;
use super::step_losses;
use crate::data::source::SourceError;
use crate::data::task::{Task, TaskError, TaskSampler, TaskStream};
use crate::io::atomic::write_atomically;
use crate::model::weights::{self, WeightsMeta};
use crate::model::widen::widen;
use crate::model::{Tack, TackConfig, Trunk, objectron};

/// Batches the task generator keeps ready ahead of the optimiser.
const PREFETCH: usize = 2;

/// Why a run cannot start or continue.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config is unusable.
    #[error(transparent)]
    Config(#[from] super::ConfigError),
    /// A new run would overwrite an existing one, or a resumed one does not exist.
    #[error("{0}")]
    RunFolder(String),
    /// The data cannot be made.
    #[error(transparent)]
    Data(#[from] SourceError),
    /// The generator failed mid-run.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// A checkpoint could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The loss became NaN or infinite; the last checkpoint is intact.
    #[error("the loss is not finite at step {step} ({total}); the last checkpoint is untouched")]
    Diverged {
        /// Step that diverged.
        step: u64,
        /// Its loss.
        total: f32,
    },
    /// The weights to start from cannot be used.
    #[error("{path}: {message}")]
    InitFrom {
        /// The weights file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// Writing the log, weights or plot failed.
    #[error("{path}: {message}")]
    Output {
        /// File.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// How to open a run folder.
#[derive(Debug, Clone)]
pub enum Start {
    /// Create a new run with this config; the folder must not hold one.
    New(Box<TrainConfig>),
    /// Continue the run in the folder from its newest checkpoint.
    Resume,
}

/// What a call to [`train`] did.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// State at the end (after the final checkpoint).
    pub state: RunState,
    /// Step the call started from.
    pub started_at: u64,
    /// Wall time of this call's steps, seconds.
    pub session_s: f64,
}

/// Adam as in the paper (no weight decay), with PyTorch's ε.
fn optimizer() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

/// The run's config file.
fn config_path(run: &Path) -> PathBuf {
    run.join("config.json")
}

/// Reads a run's config.
pub fn read_config(run: &Path) -> Result<TrainConfig, TrainError> {
    let path = config_path(run);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        TrainError::RunFolder(format!("{}: no run to resume ({e})", path.display()))
    })?;
    serde_json::from_str(&text).map_err(|e| TrainError::Output {
        path,
        message: format!("not a training config: {e}"),
    })
}

/// Where a call of [`train`] stops, if before the run's last step. The last step done is always
/// checkpointed, so the run resumes from there.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Until {
    /// Once this many steps of the run are done.
    pub step: Option<u64>,
    /// Once the run's training clock (`elapsed_s`: training wall time, resumes included) reaches
    /// this many seconds: a budget of training minutes that survives being killed and resumed.
    pub training_s: Option<f64>,
}

impl Until {
    /// The run's last step.
    pub const END: Until = Until {
        step: None,
        training_s: None,
    };

    /// Once `step` steps are done.
    pub fn step(step: u64) -> Self {
        Until {
            step: Some(step),
            training_s: None,
        }
    }
}

/// Trains the run in `run` on `device` (autodiff is added here) until its last step, or until
/// `until` says so first. `on_step` sees every step's metrics.
///
/// Killing the process loses at most the steps since the last checkpoint; [`Start::Resume`]
/// then continues as if nothing happened.
pub fn train(
    run: &Path,
    start: Start,
    device: &Device,
    until: Until,
    on_step: &mut dyn FnMut(&StepMetrics, &TrainConfig),
) -> Result<Outcome, TrainError> {
    let output = |path: &Path, e: &dyn std::fmt::Display| TrainError::Output {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let device = device.clone().autodiff();
    let checkpoints = run.join("checkpoints");
    let metrics_path = run.join("metrics.jsonl");
    let (config, model, mut optim, mut state) = match start {
        Start::New(config) => {
            let config = *config;
            config.validate()?;
            if config_path(run).exists() {
                return Err(TrainError::RunFolder(format!(
                    "{} already holds a run; resume it or choose another folder",
                    run.display()
                )));
            }
            std::fs::create_dir_all(run).map_err(|e| output(run, &e))?;
            let text = serde_json::to_string_pretty(&config).map_err(|e| output(run, &e))?;
            write_atomically(&config_path(run), text.as_bytes())
                .map_err(|e| output(&config_path(run), &e))?;
            let _ = std::fs::remove_file(&metrics_path);
            let (model, optim, state) = fresh(&config, &device)?;
            (config, model, optim, state)
        }
        Start::Resume => {
            let config = read_config(run)?;
            config.validate()?;
            match checkpoint::list(&checkpoints)?.last() {
                Some((_, path)) => {
                    let ck = checkpoint::load(path, &device, optimizer())?;
                    if ck.state.config != config {
                        return Err(TrainError::RunFolder(format!(
                            "{}: checkpoint was made by another config than {}",
                            path.display(),
                            config_path(run).display()
                        )));
                    }
                    (config, ck.model, ck.optimizer, ck.state)
                }
                // Killed before the first checkpoint: start over.
                None => {
                    let (model, optim, state) = fresh(&config, &device)?;
                    (config, model, optim, state)
                }
            }
        }
    };
    let mut model = model
        .with_trained_trunk_blocks(config.trained_trunk_blocks)
        .with_visibility_gradient(config.loss.visibility_gradient);
    if config.loss.visibility_only() {
        // Nothing else may track gradients: a branch of the graph that the backward pass never
        // reaches is never freed (24 GB after 84 steps, when the rest still required them).
        model = model.with_only_the_visibility_head_trained();
    }
    metrics::truncate_from(&metrics_path, state.step).map_err(|e| output(&metrics_path, &e))?;
    let end = until.step.map_or(config.steps, |s| s.min(config.steps));
    let over_budget = |elapsed_s: f64| until.training_s.is_some_and(|budget| elapsed_s >= budget);
    let started_at = state.step;
    let session = Instant::now();
    let base_elapsed = state.elapsed_s;
    if state.step < end && !over_budget(state.elapsed_s) {
        let sampled = config.data.sampler()?;
        let sigma = sampled.sampler.config().sigma;
        let mut source = Tasks::new(sampled.sampler, &config, state.step)?;
        let input = (config.model.width, config.model.height);
        while state.step < end && !over_budget(state.elapsed_s) {
            let step = state.step;
            let t0 = Instant::now();
            let mut tasks = source.batch(&config, step)?;
            if config.mirror_views {
                tasks = mirror::mirror_novel_views(
                    tasks,
                    &config.batch_seeds(step),
                    config.data.keypoints_per_render,
                    config.data.conditioning_views,
                );
            }
            let lr = config.learning_rate(step);
            let batch = Batch::from_tasks(
                &tasks,
                config.data.conditioning_views,
                input,
                sigma,
                &device,
            );
            let l = step_losses(&model, &batch, &config.loss);
            let [adapt, autoenc, segmentation, visibility, location, total] = [
                &l.adapt,
                &l.autoenc,
                &l.segmentation,
                &l.visibility,
                &l.location,
                &l.total,
            ]
            .map(scalar);
            if !total.is_finite() {
                return Err(TrainError::Diverged { step, total });
            }
            let mut grads = l.total.backward();
            // The visibility head, the stride-32 level and the cost volume first, each at its
            // own rate; what is left is the rest's.
            let head = model
                .visibility_head()
                .map(|p| GradientsParams::from_module(&mut grads, p));
            let level = model
                .stride32_level()
                .map(|p| GradientsParams::from_module(&mut grads, p));
            let cost_volume = model
                .cost_volume()
                .map(|p| GradientsParams::from_module(&mut grads, p));
            for (grads, factor) in [
                (head, config.visibility_lr_factor),
                (level, config.stride32_lr_factor),
                (cost_volume, config.cost_volume_lr_factor),
            ] {
                if let Some(grads) = grads {
                    model = optim.step(lr * factor, model, grads);
                }
            }
            let grads = GradientsParams::from_grads(grads, &model);
            model = optim.step(lr, model, grads);
            state.step += 1;
            state.tasks += tasks.len() as u64;
            state.elapsed_s = base_elapsed + session.elapsed().as_secs_f64();
            let m = StepMetrics {
                step,
                lr,
                adapt,
                autoenc,
                segmentation,
                visibility,
                location,
                total,
                tasks_per_s: tasks.len() as f64 / t0.elapsed().as_secs_f64(),
                elapsed_s: state.elapsed_s,
            };
            metrics::append(&metrics_path, &m).map_err(|e| output(&metrics_path, &e))?;
            on_step(&m, &config);
            if state.step % config.checkpoint_every == 0
                || state.step == end
                || over_budget(state.elapsed_s)
            {
                save_all(run, &state, &model, &optim)?;
            }
        }
    }
    Ok(Outcome {
        state,
        started_at,
        session_s: session.elapsed().as_secs_f64(),
    })
}

/// Where batches come from: the generator's worker thread, or a small pool rendered once.
enum Tasks {
    Stream(TaskStream),
    Pool(Vec<Task>),
}

impl Tasks {
    fn new(sampler: TaskSampler, config: &TrainConfig, step: u64) -> Result<Self, TrainError> {
        Ok(match config.task_pool {
            Some(pool) => {
                Tasks::Pool(sampler.sample_many(config.data_seed..config.data_seed + pool)?)
            }
            None => Tasks::Stream(TaskStream::new(
                Arc::new(sampler),
                config.first_task(step),
                config.batch_tasks,
                PREFETCH,
            )),
        })
    }

    /// The tasks of batch `step` (the stream yields them in order, starting at the resume step).
    fn batch(&mut self, config: &TrainConfig, step: u64) -> Result<Vec<Task>, TrainError> {
        Ok(match self {
            Tasks::Stream(stream) => stream.next_batch()?,
            Tasks::Pool(pool) => config
                .batch_seeds(step)
                .into_iter()
                .map(|seed| pool[(seed - config.data_seed) as usize].clone())
                .collect(),
        })
    }
}

/// A new model (seeded, or read from `init_from`), a fresh optimiser and step 0.
fn fresh(
    config: &TrainConfig,
    device: &Device,
) -> Result<(Tack, ModuleOptimizer, RunState), TrainError> {
    device.seed(config.init_seed);
    let model = match &config.init_from {
        None if config.model.trunk == Trunk::Objectron => config
            .model
            .init_pretrained(objectron::PRETRAINED, device)
            .map_err(|e| super::ConfigError(e.to_string()))?,
        None => config
            .model
            .init(device)
            .map_err(|e| super::ConfigError(e.to_string()))?,
        Some(path) => initial_weights(path, &config.model, device)?,
    };
    let state = RunState {
        step: 0,
        tasks: 0,
        elapsed_s: 0.0,
        config: config.clone(),
    };
    Ok((model, optimizer(), state))
}

/// The model stored in `path`, which must be of architecture `expected`.
fn initial_weights(
    path: &Path,
    expected: &TackConfig,
    device: &Device,
) -> Result<Tack, TrainError> {
    let refuse = |message: String| TrainError::InitFrom {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|e| refuse(format!("cannot read: {e}")))?;
    let (model, config, _) =
        weights::from_bytes(&bytes, device).map_err(|e| refuse(e.to_string()))?;
    if same_layers(&config, expected) {
        return Ok(model);
    }
    if expected.visibility && same_layers(&config.clone().with_visibility(true), expected) {
        // A trained detector learning to say whether its point is in sight.
        return Ok(model.with_visibility_head(expected, device));
    }
    if expected.trunk_stride == 32 && same_layers(&config.clone().with_trunk_stride(32), expected) {
        // A trained detector given the trunk's stride-32 blocks and a fourth level.
        return model
            .with_trunk_stride32(expected, objectron::PRETRAINED, device)
            .map_err(|e| refuse(e.to_string()));
    }
    let with_cost_volume = config
        .clone()
        .with_cost_volume(expected.cost_volume)
        .with_cost_volume_mirror(expected.cost_volume_mirror);
    if config.cost_volume == 0
        && expected.cost_volume > 0
        && same_layers(&with_cost_volume, expected)
    {
        // A trained detector given the appearance path, its gates shut.
        return Ok(model.with_cost_volume(expected, device));
    }
    if expected.embedding_size > config.embedding_size
        && same_layers(
            &config.clone().with_embedding_size(expected.embedding_size),
            expected,
        )
    {
        // A trained detector given a longer embedding, the new numbers unheard at first.
        return model
            .with_embedding_size(expected, device)
            .map_err(|e| refuse(e.to_string()));
    }
    widen(&model, &config, expected, device).map_err(|e| {
        refuse(format!(
            "the weights are for another architecture ({config:?}), the run's model is \
             {expected:?}, and {e}"
        ))
    })
}

/// Whether two configs build the same layers. Neither the input size nor the stem's stride is
/// one of them: every layer is a convolution or follows a global pool, so weights learnt at one
/// resolution can start a run at another (training at 40×30, then fine-tuning at 80×60 with a
/// stride-2 stem).
fn same_layers(a: &TackConfig, b: &TackConfig) -> bool {
    a.clone()
        .with_width(b.width)
        .with_height(b.height)
        .with_stem_stride(b.stem_stride)
        == *b
}

/// Checkpoint, `latest.tack` and `curves.png`.
fn save_all(
    run: &Path,
    state: &RunState,
    model: &Tack,
    optim: &ModuleOptimizer,
) -> Result<(), TrainError> {
    checkpoint::save(
        &run.join("checkpoints"),
        state,
        model,
        optim,
        state.config.keep_checkpoints,
    )?;
    let latest = run.join("latest.tack");
    let meta = WeightsMeta {
        steps: state.step,
        tasks: state.tasks,
        note: format!("run {}", run.display()),
        ..WeightsMeta::default()
    };
    let bytes = weights::to_bytes(&model.valid(), &state.config.model, &meta).map_err(|e| {
        TrainError::Output {
            path: latest.clone(),
            message: e.to_string(),
        }
    })?;
    write_atomically(&latest, &bytes).map_err(|e| TrainError::Output {
        path: latest.clone(),
        message: e.to_string(),
    })?;
    let metrics_path = run.join("metrics.jsonl");
    let curves = run.join("curves.png");
    let all = metrics::read(&metrics_path).map_err(|e| TrainError::Output {
        path: metrics_path,
        message: e.to_string(),
    })?;
    let title = run
        .file_name()
        .map_or("run".into(), |n| n.to_string_lossy().into_owned());
    plot_curves(&all, &title, &curves).map_err(|message| TrainError::Output {
        path: curves,
        message,
    })
}

fn scalar(t: &Tensor<1>) -> f32 {
    t.clone()
        .into_data()
        .try_to_vec::<f32>()
        .map_or(f32::NAN, |v| v[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::source::DataSource;
    use crate::detect::Detector;
    use crate::eval::detect_task;
    use crate::model::TackConfig;
    use burn::tensor::{Distribution, Tensor, TensorData};

    /// A model small enough to train in a test: 40×30 input from the 160×120 tasks.
    fn tiny_config(steps: u64) -> TrainConfig {
        let model = TackConfig::new()
            .with_width(40)
            .with_height(30)
            .with_base_channels(8)
            .with_stages(2)
            .with_max_channels(16)
            .with_mlp_hidden(16);
        TrainConfig {
            data: DataSource {
                split: crate::data::shoe::Split::Eval,
                ..DataSource::default()
            },
            batch_tasks: 2,
            checkpoint_every: 2,
            keep_checkpoints: 2,
            ..TrainConfig::new(model, steps)
        }
    }

    /// Heatmap logits of `model` on fixed inputs (no global RNG: tests run in parallel).
    fn outputs(model: &Tack) -> Vec<f32> {
        let dev = Device::flex();
        let wave = |n: usize, f: f32| -> Vec<f32> {
            (0..n).map(|i| 0.5 + 0.5 * (i as f32 * f).sin()).collect()
        };
        let images = Tensor::<4>::from_data(
            TensorData::new(wave(2 * 3 * 30 * 40, 0.37), [2, 3, 30, 40]),
            &dev,
        );
        let targets = Tensor::<4>::from_data(
            TensorData::new(wave(2 * 30 * 40, 0.11), [2, 1, 30, 40]),
            &dev,
        );
        let c = model.encode(images.clone(), targets);
        model
            .decode(c, images)
            .heatmap
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    }

    fn load(run: &Path) -> Tack {
        let bytes = std::fs::read(run.join("latest.tack")).unwrap();
        weights::from_bytes(&bytes, &Device::flex()).unwrap().0
    }

    #[test]
    fn a_training_time_budget_stops_and_checkpoints_the_run_and_spans_resumes() {
        // A budget already spent at the first step: one step is done, checkpointed, and a resume
        // with the same budget trains nothing; a larger one goes on to the run's end.
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let dev = Device::flex();
        let spent = Until {
            step: None,
            training_s: Some(1e-9),
        };
        let config = TrainConfig {
            checkpoint_every: 100,
            ..tiny_config(3)
        };
        let first = train(
            &run,
            Start::New(Box::new(config)),
            &dev,
            spent,
            &mut |_, _| {},
        )
        .unwrap();
        assert_eq!(first.state.step, 1);
        assert_eq!(checkpoint::list(&run.join("checkpoints")).unwrap().len(), 1);
        let again = train(&run, Start::Resume, &dev, spent, &mut |_, _| {}).unwrap();
        assert_eq!(again.state.step, 1);
        let ample = Until {
            step: None,
            training_s: Some(1e9),
        };
        let rest = train(&run, Start::Resume, &dev, ample, &mut |_, _| {}).unwrap();
        assert_eq!(rest.state.step, 3);
        assert!(rest.state.elapsed_s >= first.state.elapsed_s);
    }

    #[test]
    fn resumed_runs_match_uninterrupted_ones() {
        // Parameter init draws from Burn's global RNG, which parallel tests share, so both runs
        // start from one checkpoint: `a` then trains steps 1–4 in one go, `b` stops after step 2
        // and resumes in a new call.
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        let config = tiny_config(4);
        let dev = Device::flex();
        train(
            &a,
            Start::New(Box::new(config.clone())),
            &dev,
            Until::step(1),
            &mut |_, _| {},
        )
        .unwrap();
        std::fs::create_dir_all(b.join("checkpoints")).unwrap();
        for f in [
            "config.json",
            "metrics.jsonl",
            "checkpoints/step-00000001.ckpt",
        ] {
            std::fs::copy(a.join(f), b.join(f)).unwrap();
        }
        train(&a, Start::Resume, &dev, Until::END, &mut |_, _| {}).unwrap();
        let half = train(&b, Start::Resume, &dev, Until::step(2), &mut |_, _| {}).unwrap();
        assert_eq!(half.state.step, 2);
        let rest = train(&b, Start::Resume, &dev, Until::END, &mut |_, _| {}).unwrap();
        assert_eq!(
            (rest.started_at, rest.state.step, rest.state.tasks),
            (2, 4, 8)
        );
        assert_eq!(outputs(&load(&a)), outputs(&load(&b)));
        // Each step is logged once.
        let logged: Vec<u64> = metrics::read(&b.join("metrics.jsonl"))
            .unwrap()
            .iter()
            .map(|m| m.step)
            .collect();
        assert_eq!(logged, vec![0, 1, 2, 3]);
        assert!(b.join("curves.png").exists());
        // Only the newest checkpoints are kept.
        let kept: Vec<u64> = checkpoint::list(&b.join("checkpoints"))
            .unwrap()
            .iter()
            .map(|(s, _)| *s)
            .collect();
        assert_eq!(kept, vec![2, 4]);
    }

    #[test]
    fn a_run_can_start_from_earlier_weights_of_the_same_layers_at_any_input_size() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        let dev = Device::flex();
        train(
            &a,
            Start::New(Box::new(tiny_config(2))),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        let earlier = a.join("latest.tack");
        let config = tiny_config(2);
        let start = initial_weights(&earlier, &config.model, &dev).unwrap();
        assert_eq!(outputs(&start), outputs(&load(&a)));
        let next = TrainConfig {
            init_from: Some(earlier.clone()),
            ..tiny_config(1)
        };
        train(
            &b,
            Start::New(Box::new(next)),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        assert_ne!(
            outputs(&load(&b)),
            outputs(&start),
            "it trained on from there"
        );
        let other = config.model.clone().with_base_channels(4);
        let err = initial_weights(&earlier, &other, &dev)
            .unwrap_err()
            .to_string();
        assert!(err.contains("another architecture"), "{err}");
        let larger = config.model.clone().with_width(40).with_height(30);
        let rescaled = initial_weights(&earlier, &larger, &dev).unwrap();
        assert_eq!(
            outputs(&rescaled),
            outputs(&start),
            "same layers, same weights"
        );
        let err = initial_weights(&dir.path().join("none.tack"), &config.model, &dev)
            .unwrap_err()
            .to_string();
        assert!(err.contains("cannot read"), "{err}");
    }

    #[test]
    fn shared_trunk_weights_start_a_wider_run_computing_the_same_detections() {
        let dir = tempfile::tempdir().unwrap();
        let dev = Device::flex();
        let shared = |base: usize| {
            let mut config = tiny_config(2);
            config.model = config
                .model
                .with_trunk(crate::model::Trunk::Shared)
                .with_base_channels(base);
            config
        };
        train(
            dir.path(),
            Start::New(Box::new(shared(4))),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        let earlier = dir.path().join("latest.tack");
        let wide = initial_weights(&earlier, &shared(8).model, &dev).unwrap();
        let (before, after) = (outputs(&load(dir.path())), outputs(&wide));
        let max_diff = before
            .iter()
            .zip(&after)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            max_diff < 1e-4,
            "the widened net detects as before: {max_diff}"
        );
        let stride_two = shared(4).model.with_stem_stride(2);
        assert!(
            initial_weights(&earlier, &stride_two, &dev).is_ok(),
            "a stride-2 stem has the same layers"
        );
    }

    #[test]
    fn runs_refuse_to_overwrite_and_name_bad_checkpoints() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("r");
        let dev = Device::flex();
        let err = train(&run, Start::Resume, &dev, Until::END, &mut |_, _| {}).unwrap_err();
        assert!(err.to_string().contains("no run to resume"), "{err}");
        train(
            &run,
            Start::New(Box::new(tiny_config(2))),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        let err = train(
            &run,
            Start::New(Box::new(tiny_config(2))),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap_err();
        assert!(err.to_string().contains("already holds a run"), "{err}");
        // A damaged newest checkpoint is reported, not trained over.
        let (_, newest) = checkpoint::list(&run.join("checkpoints"))
            .unwrap()
            .pop()
            .unwrap();
        let mut bytes = std::fs::read(&newest).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        std::fs::write(&newest, &bytes).unwrap();
        let err = train(&run, Start::Resume, &dev, Until::END, &mut |_, _| {}).unwrap_err();
        assert!(err.to_string().contains("corrupt"), "{err}");
    }

    /// Two steps of a 64×48 Objectron model with its trunk's last `trained_blocks` blocks
    /// trained: the imported model, the run's weights file, and a fixed image.
    fn objectron_run(trained_blocks: usize) -> (Tack, Tack, Tensor<4>) {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("objectron");
        let mut config = tiny_config(2);
        config.model = config
            .model
            .with_trunk(Trunk::Objectron)
            .with_width(64)
            .with_height(48);
        config.trained_trunk_blocks = trained_blocks;
        let dev = Device::flex();
        let imported = config
            .model
            .init_pretrained(objectron::PRETRAINED, &dev)
            .unwrap();
        train(
            &run,
            Start::New(Box::new(config.clone())),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        let trained = load(&run);
        let image = Tensor::<4>::from_data(
            TensorData::new(
                (0..3 * 48 * 64)
                    .map(|i| (i as f32 * 0.013).sin().abs())
                    .collect(),
                [1, 3, 48, 64],
            ),
            &dev,
        );
        (imported, trained, image)
    }

    fn trunk_features(model: &Tack, image: &Tensor<4>) -> [TensorData; 3] {
        let f = model.pretrained.as_ref().unwrap().features(image.clone());
        [f.stride4, f.stride8, f.stride16].map(Tensor::into_data)
    }

    #[test]
    fn a_pretrained_trunk_run_trains_the_head_and_keeps_the_trunk() {
        // The head moves; the trunk's features on a fixed image stay those of the imported
        // weights, in the run's weights file too.
        let (imported, trained, image) = objectron_run(0);
        assert_eq!(
            trunk_features(&trained, &image),
            trunk_features(&imported, &image)
        );
        let head = |m: &Tack| {
            let targets = Tensor::<4>::ones([1, 1, 48, 64], &image.device());
            m.encode(image.clone(), targets)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        assert_ne!(head(&trained), head(&imported));
    }

    /// [`objectron_run`]'s trained model written to `dir/trained.tack`, with its config, the
    /// file's path and the fixed image.
    fn trained_weights_file(dir: &Path) -> (Tack, TackConfig, PathBuf, Tensor<4>) {
        let (_, trained, image) = objectron_run(0);
        let path = dir.join("trained.tack");
        let config = TackConfig::new()
            .with_trunk(Trunk::Objectron)
            .with_width(64)
            .with_height(48)
            .with_base_channels(8)
            .with_stages(2)
            .with_max_channels(16)
            .with_mlp_hidden(16);
        write_weights(&path, &trained, &config);
        (trained, config, path, image)
    }

    /// Writes `model` built by `config` to `path` as a weights file.
    fn write_weights(path: &Path, model: &Tack, config: &TackConfig) {
        std::fs::write(
            path,
            weights::to_bytes(model, config, &WeightsMeta::default()).unwrap(),
        )
        .unwrap();
    }

    #[test]
    fn a_visibility_head_joins_trained_weights_and_changes_none_of_their_heatmaps() {
        // Weights trained without a head start a --visibility run: the head is new, the
        // decoder's heatmaps on a fixed image are the trained weights' own.
        let dir = tempfile::tempdir().unwrap();
        let (trained, config, path, image) = trained_weights_file(dir.path());
        let dev = Device::flex();
        let with_head =
            initial_weights(&path, &config.clone().with_visibility(true), &dev).unwrap();
        let embedding = Tensor::<2>::ones([1, 4], &dev);
        let old = trained.decode(embedding.clone(), image.clone());
        let new = with_head.decode(embedding, image);
        assert_eq!(new.heatmap.into_data(), old.heatmap.into_data());
        assert!(old.visibility.is_none());
        assert_eq!(new.visibility.unwrap().dims(), [1, 2]);
        // The other way round is another architecture.
        let head_path = dir.path().join("head.tack");
        let head_config = config.clone().with_visibility(true);
        write_weights(&head_path, &with_head, &head_config);
        assert!(initial_weights(&head_path, &config, &dev).is_err());
    }

    /// The weights after two steps of a run in `run` started from `init` with `model`, the
    /// trunk's last `trained_blocks` blocks trained.
    fn two_steps_from(init: &Path, model: TackConfig, trained_blocks: usize, run: &Path) -> Tack {
        let mut config = tiny_config(2);
        config.model = model;
        config.init_from = Some(init.to_path_buf());
        config.trained_trunk_blocks = trained_blocks;
        let dev = Device::flex();
        train(
            run,
            Start::New(Box::new(config)),
            &dev,
            Until::END,
            &mut |_, _| {},
        )
        .unwrap();
        load(run)
    }

    #[test]
    fn a_stride32_level_joins_trained_weights_and_changes_none_of_their_heatmaps() {
        // Weights trained to stride 16 start a --trunk-stride 32 run: the trunk gains the
        // pretrained blocks 11-14 and the decoder a level whose gate starts at zero, so the
        // heatmaps on a fixed image are the trained weights' own until a step opens it.
        let dir = tempfile::tempdir().unwrap();
        let (trained, config, path, image) = trained_weights_file(dir.path());
        let dev = Device::flex();
        let config32 = config.clone().with_trunk_stride(32);
        let deeper = initial_weights(&path, &config32, &dev).unwrap();
        let embedding = Tensor::<2>::ones([1, 4], &dev);
        let heatmap = |m: &Tack| {
            m.decode(embedding.clone(), image.clone())
                .heatmap
                .into_data()
        };
        assert_eq!(heatmap(&deeper), heatmap(&trained));
        let stride32 = |m: &Tack| {
            let f = m.pretrained.as_ref().unwrap().features(image.clone());
            f.stride32.unwrap()
        };
        // 48×64 is 3×4 at stride 16 and 2×2 at stride 32.
        assert_eq!(stride32(&deeper).dims(), [1, 192, 2, 2]);
        // Two steps with the four stride-32 blocks trained move the level and those blocks.
        let stepped = two_steps_from(&path, config32, 4, &dir.path().join("deeper"));
        assert_ne!(heatmap(&stepped), heatmap(&deeper));
        assert_ne!(
            stride32(&stepped).into_data(),
            stride32(&deeper).into_data()
        );
        assert_eq!(
            trunk_features(&stepped, &image),
            trunk_features(&deeper, &image)
        );
    }

    #[test]
    fn a_cost_volume_joins_trained_weights_and_changes_none_of_their_heatmaps() {
        // Weights trained without the appearance path start a --cost-volume run: its gates
        // start shut, so the heatmaps on a fixed image are the trained weights' own whatever
        // the query, and two steps open them without touching the frozen trunk.
        let dir = tempfile::tempdir().unwrap();
        let (trained, config, path, image) = trained_weights_file(dir.path());
        let dev = Device::flex();
        let with_cv = config
            .clone()
            .with_cost_volume(8)
            .with_cost_volume_mirror(true);
        assert_eq!(with_cv.embedding_len(), 4 + 3 * 8);
        let joined = initial_weights(&path, &with_cv, &dev).unwrap();
        let query = Tensor::<2>::random([1, 24], Distribution::Normal(0.0, 1.0), &dev);
        let embedding = Tensor::cat(vec![Tensor::<2>::ones([1, 4], &dev), query], 1);
        let heatmap = |m: &Tack, e: Tensor<2>| m.decode(e, image.clone()).heatmap.into_data();
        assert_eq!(
            heatmap(&joined, embedding.clone()),
            heatmap(&trained, Tensor::ones([1, 4], &dev))
        );
        let stepped = two_steps_from(&path, with_cv, 0, &dir.path().join("cost-volume"));
        assert_ne!(
            heatmap(&stepped, embedding.clone()),
            heatmap(&joined, embedding)
        );
        assert_eq!(
            trunk_features(&stepped, &image),
            trunk_features(&joined, &image)
        );
    }

    #[test]
    fn a_longer_embedding_joins_trained_weights_and_changes_none_of_their_outputs() {
        // Weights with K = 4, a cost volume and a visibility head start a run with K = 16: the
        // encoder's first 4 numbers and the query after them are the trained weights' own, and
        // whatever the 12 new numbers hold the heatmaps and visibility logits stay as they were
        // until two steps give the new numbers weight.
        let dir = tempfile::tempdir().unwrap();
        let (trained, config, _, image) = trained_weights_file(dir.path());
        let dev = Device::flex();
        let config = config
            .with_cost_volume(8)
            .with_cost_volume_mirror(true)
            .with_visibility(true);
        let trained = trained
            .with_cost_volume(&config, &dev)
            .with_visibility_head(&config, &dev);
        let path = dir.path().join("k4.tack");
        write_weights(&path, &trained, &config);
        // The file holds the trained weights in half precision: compare with them as read.
        let trained = initial_weights(&path, &config, &dev).unwrap();
        let longer = config.clone().with_embedding_size(16);
        assert_eq!(longer.embedding_len(), 16 + 3 * 8);
        let grown = initial_weights(&path, &longer, &dev).unwrap();

        let targets = Tensor::<4>::ones([1, 1, 48, 64], &dev).div_scalar(48.0 * 64.0);
        let old = trained.encode(image.clone(), targets.clone());
        let new = grown.encode(image.clone(), targets);
        let values = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
        let (old_values, new_values) = (values(old.clone()), values(new.clone()));
        assert_eq!(new_values.len(), 40);
        assert_eq!(new_values[..4], old_values[..4]);
        assert_eq!(new_values[16..], old_values[4..]);

        let extra = Tensor::<2>::random([1, 12], Distribution::Normal(0.0, 3.0), &dev);
        let longer_embedding = Tensor::cat(
            vec![
                old.clone().narrow(1, 0, 4),
                extra,
                old.clone().narrow(1, 4, 24),
            ],
            1,
        );
        let outputs = |m: &Tack, e: Tensor<2>| {
            let out = m.decode(e, image.clone());
            (out.heatmap.into_data(), out.visibility.unwrap().into_data())
        };
        assert_eq!(
            outputs(&grown, longer_embedding.clone()),
            outputs(&trained, old)
        );
        let stepped = two_steps_from(&path, longer, 0, &dir.path().join("k16"));
        assert_ne!(
            outputs(&stepped, longer_embedding.clone()).0,
            outputs(&grown, longer_embedding).0
        );
        // Shrinking is refused.
        let grown_path = dir.path().join("k16.tack");
        write_weights(&grown_path, &grown, &config.clone().with_embedding_size(16));
        assert!(initial_weights(&grown_path, &config, &dev).is_err());
    }

    #[test]
    fn trained_trunk_blocks_move_only_the_trunks_last_blocks() {
        // Blocks 9 and 10 (stride 16) train; the stride-4 and -8 features (blocks 2 and 4)
        // stay the imported weights'.
        let (imported, trained, image) = objectron_run(2);
        let [s4, s8, s16] = trunk_features(&trained, &image);
        let [i4, i8, i16] = trunk_features(&imported, &image);
        assert_eq!((s4, s8), (i4, i8));
        assert_ne!(s16, i16);
    }

    #[test]
    fn training_overfits_a_handful_of_tasks() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("overfit");
        let config = TrainConfig {
            task_pool: Some(4),
            batch_tasks: 4,
            lr_start: 2e-3,
            lr_end: 5e-4,
            checkpoint_every: 1000,
            ..tiny_config(150)
        };
        let dev = Device::flex();
        let sampler = config.data.sampler().unwrap().sampler;
        let pool = sampler.sample_many(0..4).unwrap();
        let error = |model: &Tack| {
            let detector = Detector::new(
                model.clone(),
                config.model.clone(),
                WeightsMeta::default(),
                dev.clone(),
                "flex",
            );
            let mut sq = 0.0;
            let mut n = 0;
            for task in &pool {
                let dets = detect_task(&detector, task, 3).unwrap();
                for (view, d) in task.views.iter().zip(dets) {
                    sq += (d.point - view.point).norm_squared();
                    n += 1;
                }
            }
            (sq / n as f64).sqrt()
        };
        dev.seed(config.init_seed);
        let before = error(&config.model.init(&dev).unwrap());
        let mut losses = Vec::new();
        train(
            &run,
            Start::New(Box::new(config.clone())),
            &dev,
            Until::END,
            &mut |m, _| losses.push(m.total),
        )
        .unwrap();
        let after = error(&load(&run));
        let head: f32 = losses[..10].iter().sum::<f32>() / 10.0;
        let tail: f32 = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
        assert!(tail < 0.6 * head, "loss {head} → {tail}");
        assert!(
            after < 0.4 * before,
            "RMS on the training tasks {before:.1} px → {after:.1} px"
        );
    }
}
