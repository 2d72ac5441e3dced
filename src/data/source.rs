//! Where tasks come from: the one declaration of the data options. [`DataSource`] is both the
//! `--split`, `--meshes`, `--background`… options that `tack data preview`, `train` and `eval`
//! flatten into their own, and the `data` of a run's config.json, so a run records its data and
//! rebuilds the same sampler on resume. A new option is one field here plus its use in
//! [`DataSource::sampler`]; its default lives in [`DataSource::default`].

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::load::{MeshLoadError, load_background_images, load_mesh_dir};
use super::shoe::{ShoeDetail, Split};
use super::task::{Background, Lighting, TaskConfig, TaskError, TaskSampler, ViewPairs};

/// What lies behind the shoe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum BackgroundKind {
    /// Black, as in the paper.
    Black,
    /// White, as a product photo's.
    White,
    /// A random plain colour, gradient, noise or stripe pattern per view.
    Random,
    /// The training mix: black, greys to white, colours, gradients, textures, and the
    /// --backgrounds photographs in 30 % of the views.
    Mixed,
}

/// The range of the shoe's rendered width as a fraction of the image width, written `LO-HI`
/// (`0.2-0.9`); JSON `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShoeWidth(pub f64, pub f64);

impl std::str::FromStr for ShoeWidth {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("expected LO-HI with 0 < LO ≤ HI < 2 (e.g. 0.2-0.9), not {s:?}");
        let (lo, hi) = s.split_once('-').ok_or_else(bad)?;
        let (lo, hi): (f64, f64) = (
            lo.trim().parse().map_err(|_| bad())?,
            hi.trim().parse().map_err(|_| bad())?,
        );
        (lo > 0.0 && lo <= hi && hi < 2.0)
            .then_some(Self(lo, hi))
            .ok_or_else(bad)
    }
}

impl std::fmt::Display for ShoeWidth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}-{}", self.0, self.1)
    }
}

/// The size of the rendered views, written `WxH` (`320x240`); JSON `[w, h]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ViewSize(pub usize, pub usize);

impl std::str::FromStr for ViewSize {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("expected WxH, each side 8 to 2048 (e.g. 320x240), not {s:?}");
        let (w, h) = s.split_once(['x', '×']).ok_or_else(bad)?;
        let (w, h): (usize, usize) = (
            w.trim().parse().map_err(|_| bad())?,
            h.trim().parse().map_err(|_| bad())?,
        );
        let side = 8..=2048;
        (side.contains(&w) && side.contains(&h))
            .then_some(Self(w, h))
            .ok_or_else(bad)
    }
}

impl std::fmt::Display for ViewSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.0, self.1)
    }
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
    /// Background behind every view; --backgrounds replaces it, except in the mix.
    #[arg(long, value_enum, default_value_t = DataSource::default().background)]
    pub background: BackgroundKind,
    /// Crop backgrounds from the images (PNG, JPEG, WebP) in this folder: every view's, or
    /// 30 % of the views' with --background mixed.
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// How each view is lit.
    #[arg(long, value_enum, default_value_t = DataSource::default().lighting)]
    pub lighting: Lighting,
    /// Colour jitter, blur, sensor noise and JPEG compression on every view.
    #[arg(long)]
    pub camera_effects: bool,
    /// The shoe's rendered width as a fraction of the image width, LO-HI (paper: 0.2-0.6).
    #[arg(long, default_value_t = DataSource::default().shoe_width)]
    pub shoe_width: ShoeWidth,
    /// Paint of the procedural shoes: classic, or sided (inner and outer sides, toe and heel
    /// painted apart).
    #[arg(long, value_enum, default_value_t = DataSource::default().shoe_detail)]
    pub shoe_detail: ShoeDetail,
    /// Up to this many occluding distractor objects per view.
    #[arg(long, default_value_t = DataSource::default().distractors)]
    pub distractors: usize,
    /// Move keypoints off the surface by N(0, σ²) per axis, metres.
    #[arg(long)]
    pub off_surface: Option<f64>,
    /// Conditioning views per task (paper: 3); `tack eval --annotations` sets it.
    #[arg(skip = DataSource::default().conditioning_views)]
    pub conditioning_views: usize,
    /// Novel views per task, each decoded with the annotations' embedding (paper: 1; more give
    /// the presence head more views to learn from per step).
    #[arg(long = "novel-views", default_value_t = DataSource::default().validation_views)]
    pub validation_views: usize,
    /// σ of each view's orientation noise around the task's (paper: 0.2); smaller is easier.
    #[arg(long, default_value_t = DataSource::default().orientation_sigma)]
    pub orientation_sigma: f64,
    /// Largest in-plane rotation of a view, degrees (paper: 180); smaller is easier.
    #[arg(long = "max-roll", default_value_t = DataSource::default().max_roll_deg)]
    pub max_roll_deg: f64,
    /// Tasks drawn from each rendered set of views, each with its own keypoint (paper: 1).
    #[arg(long, default_value_t = DataSource::default().keypoints_per_render)]
    pub keypoints_per_render: usize,
    /// Surface points per render matched across its views, for the Dense Object Nets
    /// baseline's dense correspondences (0: none).
    #[arg(long, default_value_t = DataSource::default().correspondences)]
    pub correspondences: usize,
    /// Views a fixed turn apart round the upright shoe, keypoints in sight in all of them:
    /// near (45° apart) or sides (the shoe's two sides); the `scanned` evaluation's pairs.
    #[arg(long, value_enum)]
    pub pairs: Option<ViewPairs>,
    /// With --pairs, the share of renders that are pairs; the rest are the paper's (for
    /// training on both).
    #[arg(long, default_value_t = DataSource::default().pair_share)]
    pub pair_share: f64,
    /// The share of renders whose painted shoe wears a skin: a crop of a --backgrounds photo or
    /// a pattern, mirror-symmetric across its length as a real shoe's sides nearly are.
    #[arg(long, default_value_t = DataSource::default().skins)]
    pub skins: f64,
    /// The share of novel views that do not show the point: half without a shoe, half the shoe
    /// zoomed in with the point outside the frame (for the presence head, `--visibility`).
    #[arg(long, default_value_t = DataSource::default().absent_share)]
    pub absent_share: f64,
    /// The share of the novel views that still show the point which are zoomed in on it
    /// (1.3–3.3×, as the absent close-ups are, and like them drawn through the zoomed camera,
    /// not upsampled), the point kept in the frame: so that a close-up says nothing to the
    /// presence head of whether the point is in it.
    #[arg(long, default_value_t = DataSource::default().close_up_share)]
    pub close_up_share: f64,
    /// Annotate only points in sight in the annotated views, as a person clicks what they see
    /// (the paper annotates hidden ones too); the novel views may show them or not.
    #[arg(long)]
    pub annotate_in_sight: bool,
    /// Size of the rendered views, WxH (paper: 160x120); the target's σ scales with the width.
    #[arg(long, default_value_t = DataSource::default().view_size)]
    pub view_size: ViewSize,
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
            lighting: task.lighting,
            camera_effects: task.camera_effects,
            shoe_width: ShoeWidth(task.size_fraction.0, task.size_fraction.1),
            shoe_detail: ShoeDetail::Classic,
            distractors: task.max_distractors,
            off_surface: task.off_surface_sigma,
            conditioning_views: task.conditioning_views,
            validation_views: task.validation_views,
            orientation_sigma: task.orientation_sigma,
            max_roll_deg: task.max_roll_deg,
            keypoints_per_render: task.keypoints_per_render,
            correspondences: task.correspondences,
            pairs: task.pairs,
            pair_share: task.pair_share,
            skins: task.skins,
            absent_share: task.absent_share,
            close_up_share: task.close_up_share,
            annotate_in_sight: task.annotate_in_sight,
            view_size: ViewSize(task.width, task.height),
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
    /// Builds the sampler, at the paper's 160×120 resolution unless `view_size` says otherwise.
    pub fn sampler(&self) -> Result<Sampled, SourceError> {
        let photos = self
            .backgrounds
            .as_ref()
            .map(|dir| load_background_images(dir))
            .transpose()?;
        let background = match (photos, self.background) {
            (photos, BackgroundKind::Mixed) => Background::Mixed(photos.unwrap_or_default()),
            (Some(photos), _) => Background::Images(photos),
            (None, BackgroundKind::Black) => Background::Black,
            (None, BackgroundKind::White) => Background::White,
            (None, BackgroundKind::Random) => Background::Random,
        };
        let config = TaskConfig {
            background,
            lighting: self.lighting,
            camera_effects: self.camera_effects,
            size_fraction: (self.shoe_width.0, self.shoe_width.1),
            keypoints_per_render: self.keypoints_per_render,
            correspondences: self.correspondences,
            max_distractors: self.distractors,
            off_surface_sigma: self.off_surface,
            conditioning_views: self.conditioning_views,
            validation_views: self.validation_views,
            orientation_sigma: self.orientation_sigma,
            max_roll_deg: self.max_roll_deg,
            pairs: self.pairs,
            pair_share: self.pair_share,
            skins: self.skins,
            absent_share: self.absent_share,
            close_up_share: self.close_up_share,
            annotate_in_sight: self.annotate_in_sight,
            width: self.view_size.0,
            height: self.view_size.1,
            sigma: TaskConfig::default().sigma * self.view_size.0 as f32
                / TaskConfig::default().width as f32,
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
                let meshes = (0..split.len())
                    .map(|i| split.shoe_with(i, self.shoe_detail).1)
                    .collect();
                let detail = format!("{:?}", self.shoe_detail).to_lowercase();
                (
                    meshes,
                    format!("procedural {} split ({detail} paint)", split.name()),
                )
            }
        };
        let kind = format!("{:?}", self.background).to_lowercase();
        let description = format!(
            "{from} at {}; background {}; {} lighting{}; shoe width {}; distractors ≤ {}; off-surface σ {}; {}; roll ≤ {}°; {} keypoint(s) per render{}{}{}{}{}",
            self.view_size,
            match (&self.backgrounds, self.background) {
                (Some(d), BackgroundKind::Mixed) =>
                    format!("mixed with photos from {}", d.display()),
                (Some(d), _) => d.display().to_string(),
                (None, _) => kind,
            },
            format!("{:?}", self.lighting).to_lowercase(),
            if self.camera_effects {
                ", camera effects"
            } else {
                ""
            },
            self.shoe_width,
            self.distractors,
            self.off_surface
                .map_or("none (on the surface)".to_string(), |s| format!("{s} m")),
            match (self.pairs, self.pair_share) {
                (None, _) => format!("orientation σ {}", self.orientation_sigma),
                (Some(pairs), share) => {
                    let pairs = match pairs {
                        ViewPairs::Near => "upright views 45° apart",
                        ViewPairs::Sides => "upright views of the two sides",
                        ViewPairs::Any => "upright views 45° apart or of the two sides",
                    };
                    if share >= 1.0 {
                        pairs.to_string()
                    } else {
                        format!(
                            "{pairs} in {share} of the renders, else orientation σ {}",
                            self.orientation_sigma
                        )
                    }
                }
            },
            self.max_roll_deg,
            self.keypoints_per_render,
            if self.skins > 0.0 {
                format!("; skins on {} of the renders", self.skins)
            } else {
                String::new()
            },
            if self.absent_share > 0.0 {
                format!(
                    "; the point absent from {} of the novel views",
                    self.absent_share
                )
            } else {
                String::new()
            },
            if self.close_up_share > 0.0 {
                format!(
                    "; {} of the novel views that show the point zoomed in on it",
                    self.close_up_share
                )
            } else {
                String::new()
            },
            if self.annotate_in_sight {
                "; annotated points in sight"
            } else {
                ""
            },
            match self.correspondences {
                0 => String::new(),
                n => format!("; {n} correspondence points per render"),
            },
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
        let parsed = Cli::try_parse_from([
            "tack",
            "--background",
            "mixed",
            "--lighting",
            "varied",
            "--camera-effects",
            "--shoe-width",
            "0.2-0.9",
            "--shoe-detail",
            "sided",
            "--keypoints-per-render",
            "4",
        ])
        .unwrap();
        let d = parsed.data;
        assert_eq!(d.background, BackgroundKind::Mixed);
        assert_eq!((d.lighting, d.camera_effects), (Lighting::Varied, true));
        assert_eq!(d.shoe_width, ShoeWidth(0.2, 0.9));
        assert_eq!(
            (d.shoe_detail, d.keypoints_per_render),
            (ShoeDetail::Sided, 4)
        );
        let config = d.sampler().unwrap().sampler.config().clone();
        assert_eq!(config.size_fraction, (0.2, 0.9));
        assert_eq!(config.background, Background::Mixed(Vec::new()));
        let parsed = Cli::try_parse_from(["tack", "--view-size", "320x240"]).unwrap();
        let config = parsed.data.sampler().unwrap().sampler.config().clone();
        assert_eq!((config.width, config.height), (320, 240));
        assert_eq!(config.sigma, 2.0 * TaskConfig::default().sigma);
        for bad in ["320", "4x240", "ax240", "320x240x3"] {
            let err = Cli::try_parse_from(["tack", "--view-size", bad])
                .err()
                .unwrap();
            assert!(err.to_string().contains("expected WxH"), "{bad}: {err}");
        }
        for bad in ["0.9-0.2", "0.2", "a-b", "0-0.5", "0.2-2.5"] {
            let err = Cli::try_parse_from(["tack", "--shoe-width", bad])
                .err()
                .unwrap();
            assert!(err.to_string().contains("expected LO-HI"), "{bad}: {err}");
        }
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
        assert!(serde_json::from_str::<DataSource>("{\"background\":\"purple\"}").is_err());
        // A run's config.json written before the options were enums reads the same.
        let old: DataSource =
            serde_json::from_str("{\"split\":\"eval\",\"background\":\"random\"}").unwrap();
        assert_eq!(
            (old.split, old.background),
            (Split::Eval, BackgroundKind::Random)
        );
        let round = DataSource {
            shoe_width: ShoeWidth(0.25, 0.85),
            shoe_detail: ShoeDetail::Sided,
            lighting: Lighting::Varied,
            ..DataSource::default()
        };
        let text = serde_json::to_string(&round).unwrap();
        assert!(text.contains("\"shoe_width\":[0.25,0.85]"), "{text}");
        assert_eq!(serde_json::from_str::<DataSource>(&text).unwrap(), round);
    }
}
