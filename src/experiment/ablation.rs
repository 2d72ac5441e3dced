//! The trained experiments (the paper's appendix "Conditioning the Decoder", "Choosing the
//! Embedding Size", Section IV-A's loss ablation, and the Dense Object Nets comparison):
//! variants of one training recipe, each trained from scratch for the same budget of training
//! minutes and measured on the same held-out tasks at evenly spaced points of that budget.
//!
//! The budget is the trainer's own clock (training wall time, resumes included), so an
//! experiment killed at any moment resumes where it stopped: every run lives in
//! `DIR/runs/NAME/` and every measurement is appended to its `measurements.jsonl` as soon as it
//! is taken. The paper trains each variant on 1 M tasks on a GPU; a budget of minutes on two CPU
//! cores compares how fast each variant learns, not where it ends, and every figure says so.

use std::path::{Path, PathBuf};

use burn::module::Module as _;
use serde::{Deserialize, Serialize};

use crate::data::source::DataSource;
use crate::data::task::TaskSampler;
use crate::detect::Detector;
use crate::eval::{ErrorStats, EvalError, evaluate};
use crate::io::atomic::write_atomically;
use crate::io::json_lines;
use crate::model::{Conditioning, TackConfig, Trunk};
use crate::train::run::{Start, TrainError, Until, read_config, train};
use crate::train::{LossWeights, TrainConfig};

use crate::chart::{Chart, Reference, Series};

/// One variant: a training config and a name; `seed` sets its initial parameters and data.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// What the variant is, e.g. `film`.
    pub name: String,
    /// Seed of the run (0, 1, 2 …).
    pub seed: u64,
    /// Its training.
    pub config: TrainConfig,
}

impl Variant {
    /// The run's folder name: `NAME-sSEED`.
    pub fn run_name(&self) -> String {
        format!("{}-s{}", self.name, self.seed)
    }
}

/// The recipe every variant changes one thing of: the first stage of the shipped weights (the
/// training study's `shared` run, `docs/training.md`): the shared-trunk network at 40×30, base 8,
/// 3 stages, batch 16, Adam with the learning rate log-linear from 1e-3 to 1e-4 over a
/// 20 000-step schedule that no budget here reaches, on `data` (upright black views by default).
/// `seed` changes the initial parameters and the training tasks.
pub fn recipe(data: &DataSource, seed: u64) -> TrainConfig {
    let model = TackConfig::small()
        .with_width(40)
        .with_height(30)
        .with_stages(3)
        .with_trunk(Trunk::Shared);
    TrainConfig {
        data: data.clone(),
        batch_tasks: 16,
        lr_start: 1e-3,
        lr_end: 1e-4,
        checkpoint_every: 20,
        keep_checkpoints: 2,
        init_seed: seed,
        data_seed: seed * 100_000_000,
        ..TrainConfig::new(model, 20_000)
    }
}

/// The trained experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ablation {
    /// Concat vs Gate vs FiLM.
    Conditioning,
    /// L_adapt + L_auto-enc vs either alone.
    Losses,
    /// K = 1, 2, 4, 8, 16.
    EmbeddingSize,
    /// TACK against a Dense Object Nets baseline: the recipe's network beside a dense
    /// descriptor network of the same U-Net trained with the pixelwise contrastive loss.
    BaselineDon,
}

/// The descriptor size of the DON baseline: DON's usual D = 3 (its descriptors are shown as
/// RGB), one below TACK's K = 4.
pub const DON_DESCRIPTOR_SIZE: usize = 3;

/// Surface points per render the dense DON variant matches across views besides the keypoint
/// (`--correspondences`): DON trains on many matches per image pair, drawn from depth.
pub const DON_CORRESPONDENCES: usize = 16;

impl Ablation {
    /// The experiment's name on the command line and in file names.
    pub fn name(self) -> &'static str {
        match self {
            Ablation::Conditioning => "conditioning",
            Ablation::Losses => "losses",
            Ablation::EmbeddingSize => "embedding-size",
            Ablation::BaselineDon => "baseline-don",
        }
    }

    /// Its variants, `seeds` runs each, on `data`.
    pub fn variants(self, data: &DataSource, seeds: u64) -> Vec<Variant> {
        let changes: Vec<(String, Change)> = match self {
            Ablation::Conditioning => [
                ("film", Conditioning::Film),
                ("gate", Conditioning::Gate),
                ("concat", Conditioning::Concat),
            ]
            .map(|(name, kind)| (name.to_string(), Change::Conditioning(kind)))
            .to_vec(),
            Ablation::Losses => {
                let d = LossWeights::default();
                [
                    ("adapt+autoenc", d),
                    ("adapt", LossWeights { autoenc: 0.0, ..d }),
                    ("autoenc", LossWeights { adapt: 0.0, ..d }),
                ]
                .map(|(name, loss)| (name.to_string(), Change::Loss(loss)))
                .to_vec()
            }
            Ablation::EmbeddingSize => [1, 2, 4, 8, 16]
                .map(|k| (format!("K={k}"), Change::EmbeddingSize(k)))
                .to_vec(),
            Ablation::BaselineDon => vec![
                ("tack".to_string(), Change::Nothing),
                ("don".to_string(), Change::Descriptors(DON_DESCRIPTOR_SIZE)),
                (
                    "don-dense".to_string(),
                    Change::DenseDescriptors(DON_DESCRIPTOR_SIZE, DON_CORRESPONDENCES),
                ),
            ],
        };
        changes
            .iter()
            .flat_map(|(name, change)| {
                (0..seeds).map(move |seed| Variant {
                    name: name.clone(),
                    seed,
                    config: change.apply(recipe(data, seed)),
                })
            })
            .collect()
    }

    /// What the paper reports, for the figure's note and the results.
    pub fn paper_claim(self) -> &'static str {
        match self {
            Ablation::Conditioning => "paper: FiLM has the best average over 3 seeds",
            Ablation::Losses => {
                "paper: both losses together train best; adapt alone is slower, autoenc alone \
                 fits the annotated views but not new ones"
            }
            Ablation::EmbeddingSize => "paper: K < 3 too small, 4 to 32 stable; K = 4 used",
            Ablation::BaselineDon => {
                "paper (64 keypoints, 8 shoes): TACK 3.9 px, DON 13.9 px, about 3 times worse"
            }
        }
    }

    /// The paper's values for the figure's dashed lines.
    fn paper_references(self) -> Vec<Reference> {
        match self {
            Ablation::BaselineDon => vec![
                Reference {
                    name: "paper: TACK 3.9 px".into(),
                    y: 3.9,
                },
                Reference {
                    name: "paper: DON 13.9 px".into(),
                    y: 13.9,
                },
            ],
            _ => Vec::new(),
        }
    }
}

/// What a variant changes of the recipe.
#[derive(Debug, Clone, Copy)]
enum Change {
    Nothing,
    Conditioning(Conditioning),
    Loss(LossWeights),
    EmbeddingSize(usize),
    /// The DON baseline with descriptors of this size.
    Descriptors(usize),
    /// The same trained on this many correspondence points per render besides the keypoint.
    DenseDescriptors(usize, usize),
}

impl Change {
    fn apply(self, mut config: TrainConfig) -> TrainConfig {
        match self {
            Change::Nothing => {}
            Change::Conditioning(kind) => config.model.conditioning = kind,
            Change::Loss(loss) => config.loss = loss,
            Change::EmbeddingSize(k) => config.model.embedding_size = k,
            Change::DenseDescriptors(k, points) => {
                config = Change::Descriptors(k).apply(config);
                config.data.correspondences = points;
            }
            Change::Descriptors(k) => {
                config.model.trunk = Trunk::Descriptor;
                config.model.embedding_size = k;
            }
        }
        config
    }
}

/// The budget of each run and how it is measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// Training minutes per run.
    pub minutes: f64,
    /// Measurements per run, evenly spaced in training time (the last at the budget's end).
    pub measurements: usize,
    /// Held-out tasks per measurement.
    pub tasks: usize,
}

/// One measurement of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    /// Which of the budget's measurements (1 ..= measurements).
    pub index: usize,
    /// Training minutes behind the weights measured.
    pub minutes: f64,
    /// Optimiser steps behind them.
    pub steps: u64,
    /// Training tasks behind them.
    pub tasks_seen: u64,
    /// Task adaptation (novel views), pixels of 160×120.
    pub adapt: ErrorStats,
    /// The same on the novel views where the point is unoccluded (all a descriptor can find).
    #[serde(default)]
    pub adapt_visible: ErrorStats,
    /// The annotated views decoded with their own embedding (the autoencoder setting).
    pub autoenc: ErrorStats,
    /// Novel views decoded with another task's embedding.
    pub floor: ErrorStats,
}

/// One run's results.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunResult {
    /// The variant's name.
    pub name: String,
    /// Its seed.
    pub seed: u64,
    /// Parameters of its network.
    pub parameters: usize,
    /// Training tasks per second over the whole run.
    pub tasks_per_s: f64,
    /// Its measurements, in order.
    pub measurements: Vec<Measurement>,
}

/// The whole experiment's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AblationResult {
    /// Which experiment.
    pub experiment: Ablation,
    /// The budget of every run.
    pub budget: Budget,
    /// What the paper found.
    pub paper: &'static str,
    /// Every run.
    pub runs: Vec<RunResult>,
}

/// Why an experiment could not run.
#[derive(Debug, thiserror::Error)]
pub enum AblationError {
    /// Training failed.
    #[error("{run}: {source}")]
    Train {
        /// The run folder.
        run: PathBuf,
        /// Why.
        source: TrainError,
    },
    /// A run folder holds another experiment's run.
    #[error("{0}: holds a run of another config; use another --out")]
    OtherRun(PathBuf),
    /// The folder's runs were measured under another budget.
    #[error(
        "{dir}: its runs have another budget ({earlier:?}); use another --out or the same options"
    )]
    OtherBudget {
        /// The experiment's folder.
        dir: PathBuf,
        /// The budget it was started with.
        earlier: Budget,
    },
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// What an experiment in progress reports.
pub enum Progress<'a> {
    /// A run trains (its name, the training minutes so far, the budget's minutes).
    Training(&'a str, f64, f64),
    /// A run's weights are being measured.
    Measuring(&'a str, usize),
}

/// Trains and measures every variant into `dir/runs/`, resuming whatever an earlier call left,
/// and returns every run's measurements. `eval` draws the held-out tasks (the same for all).
pub fn run(
    dir: &Path,
    experiment: Ablation,
    variants: &[Variant],
    budget: Budget,
    eval: &TaskSampler,
    on_progress: &mut dyn FnMut(Progress<'_>),
) -> Result<AblationResult, AblationError> {
    let device = burn::tensor::Device::flex();
    let file = |path: &Path, e: &dyn std::fmt::Display| AblationError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    // The budget is fixed once per folder: measurements already taken are of its points.
    let budget_path = dir.join("budget.json");
    match std::fs::read_to_string(&budget_path) {
        Ok(text) => {
            let earlier: Budget =
                serde_json::from_str(&text).map_err(|e| file(&budget_path, &e))?;
            if earlier != budget {
                return Err(AblationError::OtherBudget {
                    dir: dir.to_path_buf(),
                    earlier,
                });
            }
        }
        Err(_) => {
            std::fs::create_dir_all(dir).map_err(|e| file(dir, &e))?;
            let json = serde_json::to_vec_pretty(&budget).map_err(|e| file(&budget_path, &e))?;
            write_atomically(&budget_path, &json).map_err(|e| file(&budget_path, &e))?;
        }
    }
    let mut runs = Vec::new();
    for variant in variants {
        let name = variant.run_name();
        let folder = dir.join("runs").join(&name);
        if folder.join("config.json").exists() {
            let config = read_config(&folder).map_err(|source| AblationError::Train {
                run: folder.clone(),
                source,
            })?;
            if config != variant.config {
                return Err(AblationError::OtherRun(folder));
            }
        }
        let log = folder.join("measurements.jsonl");
        let mut measurements: Vec<Measurement> =
            json_lines::read(&log).map_err(|e| file(&log, &e))?;
        for index in measurements.len() + 1..=budget.measurements {
            let until_s = budget.minutes * 60.0 * index as f64 / budget.measurements as f64;
            let start = if folder.join("config.json").exists() {
                Start::Resume
            } else {
                Start::New(Box::new(variant.config.clone()))
            };
            let until = Until {
                step: None,
                training_s: Some(until_s),
            };
            let outcome = train(&folder, start, &device, until, &mut |m, _| {
                on_progress(Progress::Training(
                    &name,
                    m.elapsed_s / 60.0,
                    budget.minutes,
                ))
            })
            .map_err(|source| AblationError::Train {
                run: folder.clone(),
                source,
            })?;
            on_progress(Progress::Measuring(&name, index));
            let weights = folder.join("latest.tack");
            let bytes = std::fs::read(&weights).map_err(|e| file(&weights, &e))?;
            let detector = Detector::from_weights(&bytes, device.clone(), "flex")
                .map_err(|e| file(&weights, &e))?;
            let report = evaluate(
                &detector,
                eval,
                budget.tasks,
                variant.config.data.conditioning_views,
                &mut |_, _, _| {},
            )?;
            let m = Measurement {
                index,
                minutes: outcome.state.elapsed_s / 60.0,
                steps: outcome.state.step,
                tasks_seen: outcome.state.tasks,
                adapt: report.adapt,
                adapt_visible: report.adapt_visible,
                autoenc: report.autoenc,
                floor: report.other_embedding,
            };
            json_lines::append(&log, &m).map_err(|e| file(&log, &e))?;
            measurements.push(m);
        }
        let parameters = variant
            .config
            .model
            .init(&device)
            .map_err(|e| file(&folder, &e))?
            .num_params();
        let last = measurements.last();
        runs.push(RunResult {
            name: variant.name.clone(),
            seed: variant.seed,
            parameters,
            tasks_per_s: last.map_or(0.0, |m| m.tasks_seen as f64 / (m.minutes * 60.0).max(1e-9)),
            measurements,
        });
    }
    Ok(AblationResult {
        experiment,
        budget,
        paper: experiment.paper_claim(),
        runs,
    })
}

impl AblationResult {
    /// The figure: each variant's adapt RMS px against training minutes, the mean over its
    /// seeds at each measurement (each seed's values are in the results); for the loss
    /// ablation also the autoencoder setting; the mean floor as a dashed line.
    pub fn chart(&self, note: &str) -> Chart {
        let mut names: Vec<&str> = Vec::new();
        for run in &self.runs {
            if !names.contains(&run.name.as_str()) {
                names.push(&run.name);
            }
        }
        let curve = |name: &str, pick: &dyn Fn(&Measurement) -> f64| -> Vec<(f64, f64)> {
            let runs: Vec<&RunResult> = self.runs.iter().filter(|r| r.name == name).collect();
            (0..self.budget.measurements)
                .filter_map(|i| {
                    let at: Vec<&Measurement> =
                        runs.iter().filter_map(|r| r.measurements.get(i)).collect();
                    (!at.is_empty()).then(|| {
                        let n = at.len() as f64;
                        (
                            at.iter().map(|m| m.minutes).sum::<f64>() / n,
                            at.iter().map(|m| pick(m)).sum::<f64>() / n,
                        )
                    })
                })
                .collect()
        };
        let mut series: Vec<Series> = names
            .iter()
            .map(|name| Series {
                name: format!("{name}, novel view"),
                points: curve(name, &|m| m.adapt.rms_px),
            })
            .collect();
        if self.experiment == Ablation::Losses {
            series.extend(names.iter().map(|name| Series {
                name: format!("{name}, annotated views"),
                points: curve(name, &|m| m.autoenc.rms_px),
            }));
        }
        if self.experiment == Ablation::BaselineDon {
            series.extend(names.iter().map(|name| Series {
                name: format!("{name}, novel view, point visible"),
                points: curve(name, &|m| m.adapt_visible.rms_px),
            }));
        }
        let finals: Vec<f64> = self
            .runs
            .iter()
            .filter_map(|r| r.measurements.last())
            .map(|m| m.floor.rms_px)
            .collect();
        let mut references = self.experiment.paper_references();
        if !finals.is_empty() {
            references.push(Reference {
                name: "floor (another task's embedding)".into(),
                y: finals.iter().sum::<f64>() / finals.len() as f64,
            });
        }
        let seeds = self.runs.iter().map(|r| r.seed + 1).max().unwrap_or(0);
        Chart {
            title: format!(
                "{}: RMS error against training time (mean of {seeds} seeds)",
                self.experiment.name()
            ),
            note: format!("{note}; {}", self.paper),
            x_label: "training minutes (2 CPU cores)".into(),
            y_label: "RMS error (px of 160×120)".into(),
            series,
            references,
            paper: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variants_change_one_thing_of_the_recipe() {
        let data = DataSource::default();
        let conditioning = Ablation::Conditioning.variants(&data, 3);
        assert_eq!(conditioning.len(), 9);
        assert_eq!(conditioning[4].run_name(), "gate-s1");
        assert_eq!(
            conditioning[4].config.model.conditioning,
            Conditioning::Gate
        );
        let mut back = conditioning[4].config.clone();
        back.model.conditioning = Conditioning::Film;
        assert_eq!(back, recipe(&data, 1));
        assert_ne!(recipe(&data, 0).data_seed, recipe(&data, 1).data_seed);
        let losses = Ablation::Losses.variants(&data, 1);
        assert_eq!(losses[1].config.loss.autoenc, 0.0);
        assert_eq!(losses[2].config.loss.adapt, 0.0);
        let sizes: Vec<usize> = Ablation::EmbeddingSize
            .variants(&data, 1)
            .iter()
            .map(|v| v.config.model.embedding_size)
            .collect();
        assert_eq!(sizes, [1, 2, 4, 8, 16]);
        let don = Ablation::BaselineDon.variants(&data, 2);
        assert_eq!(don.len(), 6);
        assert_eq!(don[5].run_name(), "don-dense-s1");
        assert_eq!(don[5].config.data.correspondences, DON_CORRESPONDENCES);
        let mut sparse = don[5].config.clone();
        sparse.data.correspondences = 0;
        assert_eq!(
            sparse, don[3].config,
            "dense DON differs from DON in its matches only"
        );
        assert_eq!(don[0].config, recipe(&data, 0), "TACK is the recipe itself");
        assert_eq!(don[3].run_name(), "don-s1");
        assert_eq!(don[3].config.model.trunk, Trunk::Descriptor);
        assert_eq!(don[3].config.model.embedding_size, DON_DESCRIPTOR_SIZE);
        for v in conditioning.iter().chain(&losses).chain(&don) {
            v.config.validate().unwrap();
        }
    }

    #[test]
    fn a_tiny_experiment_trains_measures_resumes_and_draws() {
        // Two variants, a budget spent by the first step, two measurements: each run trains a
        // step per measurement, is measured on 2 tasks, and a second call only reads the logs.
        let dir = tempfile::tempdir().unwrap();
        let data = DataSource {
            split: crate::data::shoe::Split::Eval,
            ..DataSource::default()
        };
        let variants: Vec<Variant> = Ablation::Losses
            .variants(&data, 1)
            .into_iter()
            .take(2)
            .map(|mut v| {
                v.config.model = crate::model::tests::tiny_config();
                v.config.batch_tasks = 2;
                v
            })
            .collect();
        let budget = Budget {
            minutes: 1e-9,
            measurements: 2,
            tasks: 2,
        };
        let eval = data.sampler().unwrap().sampler;
        let mut measured = 0;
        let result = run(
            dir.path(),
            Ablation::Losses,
            &variants,
            budget,
            &eval,
            &mut |p| {
                if let Progress::Measuring(..) = p {
                    measured += 1
                }
            },
        )
        .unwrap();
        assert_eq!(measured, 4);
        assert_eq!(result.runs.len(), 2);
        for r in &result.runs {
            assert_eq!(r.measurements.len(), 2);
            assert_eq!(r.measurements[0].steps, 1);
            assert_eq!(r.measurements[1].steps, 1, "the budget was spent at step 1");
            assert!(r.measurements[1].adapt.rms_px.is_finite());
        }
        let again = run(
            dir.path(),
            Ablation::Losses,
            &variants,
            budget,
            &eval,
            &mut |_| panic!("nothing left to do"),
        )
        .unwrap();
        // Read back from the logs: the same measurements, numbers to JSON's precision.
        for (a, b) in again.runs.iter().zip(&result.runs) {
            assert_eq!(a.measurements.len(), b.measurements.len());
            for (x, y) in a.measurements.iter().zip(&b.measurements) {
                assert_eq!(x.steps, y.steps);
                assert!((x.adapt.rms_px - y.adapt.rms_px).abs() < 1e-9);
            }
        }
        let chart = result.chart("test");
        assert_eq!(
            chart.series.len(),
            4,
            "novel and annotated views of 2 variants"
        );
        chart.draw(&dir.path().join("losses.png")).unwrap();
        let mut other = variants[0].clone();
        other.config.lr_start = 0.5;
        let other_run = run(
            dir.path(),
            Ablation::Losses,
            &[other],
            budget,
            &eval,
            &mut |_| {},
        );
        assert!(matches!(other_run, Err(AblationError::OtherRun(_))));
        let longer = Budget {
            measurements: 3,
            ..budget
        };
        let other_budget = run(
            dir.path(),
            Ablation::Losses,
            &variants,
            longer,
            &eval,
            &mut |_| {},
        );
        assert!(matches!(
            other_budget,
            Err(AblationError::OtherBudget { .. })
        ));
    }
}
