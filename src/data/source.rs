//! Where tasks come from: a serialisable description of a task sampler, so a training run can
//! record its data and rebuild the same sampler on resume, and the CLI commands share one meaning
//! for `--split`, `--meshes`, `--background`, `--distractors` and `--off-surface`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::load::{MeshLoadError, load_background_images, load_mesh_dir};
use super::shoe::Split;
use super::task::{Background, TaskConfig, TaskError, TaskSampler};

/// The data a sampler draws: shoes, backgrounds, distractors and keypoint placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSource {
    /// Procedural shoes: `"train"` or `"eval"`.
    #[serde(default = "default_split")]
    pub split: String,
    /// Real meshes instead: a folder with one sub-folder or mesh file per object.
    #[serde(default)]
    pub meshes: Option<PathBuf>,
    /// `"black"` (the paper) or `"random"`; `backgrounds` overrides it.
    #[serde(default = "default_background")]
    pub background: String,
    /// Crop backgrounds from the images in this folder.
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
    /// Up to this many occluding distractor objects per view.
    #[serde(default)]
    pub distractors: usize,
    /// Keypoint offset from the surface, N(0, σ²) per axis in metres; `None` keeps it on it.
    #[serde(default)]
    pub off_surface: Option<f64>,
    /// Conditioning views per task (paper: 3).
    #[serde(default = "default_conditioning")]
    pub conditioning_views: usize,
    /// Validation views per task (paper: 1).
    #[serde(default = "default_validation")]
    pub validation_views: usize,
    /// σ of each view's quaternion noise around the task's orientation (paper: 0.2).
    #[serde(default = "default_orientation_sigma")]
    pub orientation_sigma: f64,
    /// Largest in-plane rotation of a view, degrees (paper: 180).
    #[serde(default = "default_max_roll")]
    pub max_roll_deg: f64,
}

fn default_split() -> String {
    "train".into()
}
fn default_background() -> String {
    "black".into()
}
fn default_conditioning() -> usize {
    3
}
fn default_validation() -> usize {
    1
}
fn default_orientation_sigma() -> f64 {
    TaskConfig::default().orientation_sigma
}
fn default_max_roll() -> f64 {
    TaskConfig::default().max_roll_deg
}

impl Default for DataSource {
    fn default() -> Self {
        Self {
            split: default_split(),
            meshes: None,
            background: default_background(),
            backgrounds: None,
            distractors: 0,
            off_surface: None,
            conditioning_views: default_conditioning(),
            validation_views: default_validation(),
            orientation_sigma: default_orientation_sigma(),
            max_roll_deg: default_max_roll(),
        }
    }
}

/// Why a [`DataSource`] cannot make a sampler.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// An option has a value outside its choices.
    #[error("{option} must be {expected}, not {got:?}")]
    Choice {
        /// Option name.
        option: &'static str,
        /// The allowed values.
        expected: &'static str,
        /// What was given.
        got: String,
    },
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
        let background = match (&self.backgrounds, self.background.as_str()) {
            (Some(dir), _) => Background::Images(load_background_images(dir)?),
            (None, "black") => Background::Black,
            (None, "random") => Background::Random,
            (None, other) => {
                return Err(SourceError::Choice {
                    option: "background",
                    expected: "black or random",
                    got: other.into(),
                });
            }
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
                let split = Split::from_name(&self.split).ok_or_else(|| SourceError::Choice {
                    option: "split",
                    expected: "train or eval",
                    got: self.split.clone(),
                })?;
                let meshes = (0..split.len()).map(|i| split.shoe(i).1).collect();
                (meshes, format!("procedural {} split", self.split))
            }
        };
        let description = format!(
            "{from}; background {}; distractors ≤ {}; off-surface σ {}; orientation σ {}; roll ≤ {}°",
            self.backgrounds
                .as_ref()
                .map_or(self.background.clone(), |d| d.display().to_string()),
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

    #[test]
    fn bad_choices_are_named() {
        let bad = DataSource {
            split: "test".into(),
            ..DataSource::default()
        };
        let msg = bad.sampler().err().unwrap().to_string();
        assert_eq!(msg, "split must be train or eval, not \"test\"");
        let bad = DataSource {
            background: "white".into(),
            ..DataSource::default()
        };
        assert!(
            bad.sampler()
                .err()
                .unwrap()
                .to_string()
                .contains("black or random")
        );
    }

    #[test]
    fn json_defaults_are_the_paper() {
        let parsed: DataSource = serde_json::from_str("{}").unwrap();
        assert_eq!(parsed, DataSource::default());
        assert!(serde_json::from_str::<DataSource>("{\"splt\":\"eval\"}").is_err());
    }
}
