//! Where tasks come from: the one declaration of the data options. [`DataSource`] is both the
//! `--split`, `--meshes`, `--background`… options that `tack data preview`, `train` and `eval`
//! flatten into their own, and the `data` of a run's config.json, so a run records its data and
//! rebuilds the same sampler on resume. A new option is one field here plus its use in
//! [`DataSource::sampler`]; its default lives in [`DataSource::default`].

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::load::{MeshLoadError, load_background_images, load_mesh_dir};
use super::shoe::Split;
use super::task::{Background, TaskConfig, TaskError, TaskSampler};

/// What lies behind the shoe when no `--backgrounds` folder is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackgroundKind {
    /// Black, as in the paper.
    Black,
    /// A random plain colour, gradient, noise or stripe pattern per view.
    Random,
}

/// The data a sampler draws: shoes, backgrounds, distractors, keypoint placement and viewpoints.
/// Fields missing from JSON take their defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct DataSource {
    /// Procedural shoes to draw from.
    #[arg(long, value_enum, default_value_t = DataSource::default().split)]
    pub split: Split,
    /// Draw from real meshes instead: a folder with one sub-folder (e.g. NAME/meshes/model.obj)
    /// or mesh file per object.
    #[arg(long)]
    pub meshes: Option<PathBuf>,
    /// Background behind every view; --backgrounds overrides it.
    #[arg(long, value_enum, default_value_t = DataSource::default().background)]
    pub background: BackgroundKind,
    /// Crop backgrounds from the images (PNG, JPEG, WebP) in this folder.
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// Up to this many occluding distractor objects per view.
    #[arg(long, default_value_t = DataSource::default().distractors)]
    pub distractors: usize,
    /// Move keypoints off the surface by N(0, σ²) per axis, metres.
    #[arg(long)]
    pub off_surface: Option<f64>,
    /// Conditioning views per task (paper: 3); `tack eval --annotations` sets it.
    #[arg(skip = DataSource::default().conditioning_views)]
    pub conditioning_views: usize,
    /// Validation views per task (paper: 1).
    #[arg(skip = DataSource::default().validation_views)]
    pub validation_views: usize,
    /// σ of each view's orientation noise around the task's (paper: 0.2); smaller is easier.
    #[arg(long, default_value_t = DataSource::default().orientation_sigma)]
    pub orientation_sigma: f64,
    /// Largest in-plane rotation of a view, degrees (paper: 180); smaller is easier.
    #[arg(long = "max-roll", default_value_t = DataSource::default().max_roll_deg)]
    pub max_roll_deg: f64,
}

impl Default for DataSource {
    /// The paper's data, from [`TaskConfig::default`], on the training shoes.
    fn default() -> Self {
        let task = TaskConfig::default();
        Self {
            split: Split::Train,
            meshes: None,
            background: BackgroundKind::Black,
            backgrounds: None,
            distractors: task.max_distractors,
            off_surface: task.off_surface_sigma,
            conditioning_views: task.conditioning_views,
            validation_views: task.validation_views,
            orientation_sigma: task.orientation_sigma,
            max_roll_deg: task.max_roll_deg,
        }
    }
}

/// Why a [`DataSource`] cannot make a sampler.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// A mesh or background folder could not be read.
    #[error(transparent)]
    Load(#[from] MeshLoadError),
    /// The sampler rejected the meshes or config.
    #[error(transparent)]
    Task(#[from] TaskError),
}

/// A sampler with a description of its data and the warnings met while loading it.
pub struct Sampled {
    /// The sampler.
    pub sampler: TaskSampler,
    /// One line saying what it draws from.
    pub description: String,
    /// Loader warnings (missing textures, rescaled meshes).
    pub warnings: Vec<String>,
}

impl DataSource {
    /// Builds the sampler at the paper's 160×120 resolution.
    pub fn sampler(&self) -> Result<Sampled, SourceError> {
        let background = match (&self.backgrounds, self.background) {
            (Some(dir), _) => Background::Images(load_background_images(dir)?),
            (None, BackgroundKind::Black) => Background::Black,
            (None, BackgroundKind::Random) => Background::Random,
        };
        let config = TaskConfig {
            background,
            max_distractors: self.distractors,
            off_surface_sigma: self.off_surface,
            conditioning_views: self.conditioning_views,
            validation_views: self.validation_views,
            orientation_sigma: self.orientation_sigma,
            max_roll_deg: self.max_roll_deg,
            ..TaskConfig::default()
        };
        let mut warnings = Vec::new();
        let (meshes, from) = match &self.meshes {
            Some(dir) => {
                let loaded = load_mesh_dir(dir)?;
                for (_, m) in &loaded {
                    warnings.extend(m.warnings.iter().cloned());
                }
                let from = format!("{} meshes from {}", loaded.len(), dir.display());
                (loaded.into_iter().map(|(_, m)| m.mesh).collect(), from)
            }
            None => {
                let split = self.split;
                let meshes = (0..split.len()).map(|i| split.shoe(i).1).collect();
                (meshes, format!("procedural {} split", split.name()))
            }
        };
        let description = format!(
            "{from}; background {}; distractors ≤ {}; off-surface σ {}; orientation σ {}; roll ≤ {}°",
            self.backgrounds
                .as_ref()
                .map_or(format!("{:?}", self.background).to_lowercase(), |d| {
                    d.display().to_string()
                }),
            self.distractors,
            self.off_surface
                .map_or("none (on the surface)".to_string(), |s| format!("{s} m")),
            self.orientation_sigma,
            self.max_roll_deg,
        );
        Ok(Sampled {
            sampler: TaskSampler::new(config, meshes)?,
            description,
            warnings,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        data: DataSource,
    }

    #[test]
    fn the_command_lines_defaults_are_the_structs() {
        let parsed = Cli::try_parse_from(["tack"]).unwrap();
        assert_eq!(parsed.data, DataSource::default());
        let parsed = Cli::try_parse_from([
            "tack",
            "--split",
            "eval",
            "--background",
            "random",
            "--max-roll",
            "30",
        ])
        .unwrap();
        assert_eq!(parsed.data.split, Split::Eval);
        assert_eq!(parsed.data.background, BackgroundKind::Random);
        assert_eq!(parsed.data.max_roll_deg, 30.0);
        let err = Cli::try_parse_from(["tack", "--split", "test"])
            .err()
            .unwrap();
        assert!(
            err.to_string().contains("possible values: train, eval"),
            "{err}"
        );
    }

    #[test]
    fn json_defaults_are_the_paper() {
        let parsed: DataSource = serde_json::from_str("{}").unwrap();
        assert_eq!(parsed, DataSource::default());
        assert!(serde_json::from_str::<DataSource>("{\"splt\":\"eval\"}").is_err());
        assert!(serde_json::from_str::<DataSource>("{\"background\":\"white\"}").is_err());
        // A run's config.json written before the options were enums reads the same.
        let old: DataSource =
            serde_json::from_str("{\"split\":\"eval\",\"background\":\"random\"}").unwrap();
        assert_eq!(
            (old.split, old.background),
            (Split::Eval, BackgroundKind::Random)
        );
    }
}
