//! The task sampler of Section III-B: one keypoint on one shoe, seen in several random views.
//!
//! A task picks a shoe and a point on its surface (area-weighted), optionally moved off the
//! surface by `N(0, σ²)` per axis. Each view places the shoe in front of the camera so that it
//! spans 20–60 % of the image width, with an orientation drawn around the task's own
//! (`q ~ N(q_τ, 0.2²)`, normalised) and a random roll about the optical axis, and keeps the view
//! only if the keypoint projects into the image (it may be hidden). Targets are the Gaussian
//! heatmap at the projected point, the shoe's mask, the point itself and its visibility. The
//! paper's augmentation pads each image by 8 pixels and crops it back at a random offset.

use nalgebra::{
    Isometry3, Matrix3, Point2, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion,
    Vector3,
};
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use super::absent;
use super::mesh::{Appearance, Mesh, MeshError, Texture};
use super::photometric::CameraEffects;
use super::raster::{Frame, Light};
use super::skin;
use crate::geometry::{Camera, Intrinsics};
use crate::heatmap::{TARGET_SIGMA, gaussian_target};

/// What lies behind the shoe.
#[derive(Debug, Clone, PartialEq)]
pub enum Background {
    /// Black, as in the paper.
    Black,
    /// White, as a product photo's.
    White,
    /// A random plain colour, gradient, noise or stripe pattern per view.
    Random,
    /// Random crops of these images (display RGB, any size).
    Images(Vec<BackgroundImage>),
    /// The training mix, a fresh draw per view: black, plain greys from black to white, plain
    /// colours, gradients, textures (stripes, noise, checks, clouds), and crops of these
    /// photographs in 30 % of the views when there are any.
    Mixed(Vec<BackgroundImage>),
}

/// How a scene is lit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Lighting {
    /// White ambient light and one white light from the camera's side (the first renders).
    #[default]
    Simple,
    /// A key light from any side (behind the shoe included), a fill light in half the views,
    /// ambient from dim to bright, and a warm or cool tint.
    Varied,
}

/// An image to crop backgrounds from.
#[derive(Debug, Clone, PartialEq)]
pub struct BackgroundImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Display RGB in `[0, 1]`, row-major.
    pub pixels: Vec<[f32; 3]>,
}

/// Everything the sampler draws from; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskConfig {
    /// Image width (paper: 160).
    pub width: usize,
    /// Image height (paper: 120).
    pub height: usize,
    /// Horizontal field of view, degrees.
    pub fov_deg: f64,
    /// Views whose annotations condition the task (paper: L = 3).
    pub conditioning_views: usize,
    /// Novel views to detect in (paper: 1).
    pub validation_views: usize,
    /// Target heatmap σ in pixels (paper: 5).
    pub sigma: f32,
    /// Range of the shoe's rendered width as a fraction of the image width (paper: 0.2–0.6).
    pub size_fraction: (f64, f64),
    /// σ of the per-view quaternion noise around the task's orientation (paper: 0.2).
    pub orientation_sigma: f64,
    /// Largest in-plane rotation about the optical axis, degrees (paper: 180, any roll). Smaller
    /// values make easier tasks, for a training curriculum.
    pub max_roll_deg: f64,
    /// σ (metres, per axis) of the keypoint's offset from the surface; `None` keeps it on the
    /// surface (the paper's off-surface experiment uses 0.05).
    pub off_surface_sigma: Option<f64>,
    /// Padding of the pad-and-crop augmentation, pixels (paper: 8; 0 disables).
    pub pad: usize,
    /// Background of each view.
    pub background: Background,
    /// Up to this many distractor objects per view, which may occlude the shoe.
    pub max_distractors: usize,
    /// How each view is lit.
    pub lighting: Lighting,
    /// Colour jitter, blur, sensor noise and JPEG compression on every view
    /// ([`CameraEffects::random`]).
    pub camera_effects: bool,
    /// Tasks drawn from one rendered set of views, each with its own keypoint: task `s` is
    /// keypoint `s mod k` of render `⌊s / k⌋`, so consecutive tasks share their images and each
    /// render feeds `k` tasks' gradients. 1 (the paper) renders every task anew.
    pub keypoints_per_render: usize,
    /// Surface points per render besides the keypoints, each with its pixel in every view where
    /// it is visible ([`View::correspondences`]): the dense matches the Dense Object Nets
    /// baseline trains on. Drawn from a stream of their own, so a render's keypoints and views
    /// are the same with or without them; 0 (the default) draws none.
    pub correspondences: usize,
    /// Views a fixed turn apart round an upright shoe instead of the paper's random
    /// orientations, and keypoints seen in every view: the `scanned` evaluation's pairs.
    pub pairs: Option<ViewPairs>,
    /// With `pairs`, the share of renders that are pairs (the rest are the paper's); 1 (the
    /// default) makes every render one. Drawn from a stream of its own, so at 1 the renders are
    /// the same as without the option.
    pub pair_share: f64,
    /// The share of renders whose painted shoe wears a skin ([`skin::wear`]): a crop of one of
    /// the background's photographs, or a pattern, mirror-symmetric across the shoe's length,
    /// so its parts look like something as a real shoe's do. Drawn from a stream of its own; 0
    /// (the default) keeps the paint.
    pub skins: f64,
    /// The share of novel views in which the point cannot be found ([`super::absent`]): half
    /// show no shoe at all (the background, maybe a few distractor boxes), half the shoe zoomed
    /// in with the point outside the frame. Drawn per task from a stream of its own; 0 (the
    /// default) keeps every view. They teach and measure the presence head.
    pub absent_share: f64,
    /// The share of novel views that still show the point which are zoomed in on it as the
    /// absent close-ups are (1.3–3.3×, [`absent::in_frame_window`]), the point kept in the
    /// frame: without them only absent views are ever zoomed, and a presence head can learn
    /// "a big shoe" for "not here". Zoomed views are drawn again through the zoomed camera, so
    /// blur tells it nothing either. Drawn from a stream of its own; 0 (the default) keeps
    /// every view.
    pub close_up_share: f64,
    /// Annotate only points the annotated views show, as a person clicks what they see: each
    /// render's keypoints are drawn among the surface points in sight in all of its annotated
    /// views (on the surface, whatever [`Self::off_surface_sigma`] says), and the novel views
    /// may show them or not. The paper annotates hidden points too; then a novel view close
    /// to the annotated ones hides its point exactly when they do, and whether it is hidden
    /// there says nothing about the view. False (the default) keeps the paper's draw.
    pub annotate_in_sight: bool,
}

/// Controlled viewpoints, for measuring what appearance tells apart: the shoe stands upright
/// (its object z axis up, as the procedural shoes and `scripts/import-scans`' scans have it),
/// each camera looks at it from 10–40° above the ground, and each view is a fixed turn round
/// the shoe from the one before. Every keypoint is a surface point in sight in all the views, so
/// its pixel in each is an exact correspondence from the mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ViewPairs {
    /// Each view 45° round from the one before, either way.
    Near,
    /// The shoe's two sides: the first view within 30° of square on to one side, each next one
    /// 180° round, where a mirror image of the first side is what a shape prior expects.
    Sides,
    /// Near or the two sides, a coin toss per render (for training).
    Any,
}

impl ViewPairs {
    /// The azimuth of view 0 and the turn from each view to the next, radians (azimuth 0 looks
    /// at the toe, π/2 at the shoe's left side).
    fn azimuths(self, rng: &mut Xoshiro256PlusPlus) -> (f64, f64) {
        use std::f64::consts::{FRAC_PI_2, PI, TAU};
        match self {
            Self::Near => {
                let turn = if rng.random_bool(0.5) {
                    PI / 4.0
                } else {
                    -PI / 4.0
                };
                (rng.random_range(0.0..TAU), turn)
            }
            Self::Sides => {
                let side = if rng.random_bool(0.5) {
                    FRAC_PI_2
                } else {
                    -FRAC_PI_2
                };
                (side + rng.random_range(-PI / 6.0..PI / 6.0), PI)
            }
            Self::Any => {
                let pairs = if rng.random_bool(0.5) {
                    Self::Near
                } else {
                    Self::Sides
                };
                pairs.azimuths(rng)
            }
        }
    }
}

/// The rotation of a view: drawn around the task's (the paper's), or an upright shoe seen from
/// a given direction ([`ViewPairs`]); either way with a random roll about the optical axis.
#[derive(Debug, Clone, Copy)]
enum Orientation<'a> {
    Around(&'a Quaternion<f64>),
    Upright { azimuth: f64, elevation: f64 },
}

/// The camera-from-object rotation of a camera that looks at an upright object (z up) from
/// `azimuth` round it (0 in front of +x, π/2 in front of +y) and `elevation` above the ground,
/// radians: its optical axis through the object's centre, the object's up pointing up the image.
pub fn looking_at_upright(azimuth: f64, elevation: f64) -> UnitQuaternion<f64> {
    let up = Vector3::z();
    let towards_camera = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
    let forward = -(towards_camera * elevation.cos() + up * elevation.sin());
    let down = towards_camera * elevation.sin() - up * elevation.cos();
    let right = down.cross(&forward);
    let rows = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rows))
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            width: 160,
            height: 120,
            fov_deg: 60.0,
            conditioning_views: 3,
            validation_views: 1,
            sigma: TARGET_SIGMA,
            size_fraction: (0.2, 0.6),
            orientation_sigma: 0.2,
            max_roll_deg: 180.0,
            off_surface_sigma: None,
            pad: 8,
            background: Background::Black,
            max_distractors: 0,
            lighting: Lighting::Simple,
            camera_effects: false,
            keypoints_per_render: 1,
            correspondences: 0,
            pairs: None,
            pair_share: 1.0,
            skins: 0.0,
            annotate_in_sight: false,
            absent_share: 0.0,
            close_up_share: 0.0,
        }
    }
}

/// Why a sampler cannot be built or a task cannot be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    /// No shoes to sample from.
    #[error("the task sampler needs at least one mesh")]
    NoMeshes,
    /// A mesh is malformed.
    #[error("mesh {index}: {source}")]
    Mesh {
        /// Index of the mesh.
        index: usize,
        /// What is wrong.
        source: MeshError,
    },
    /// A mesh has no area to sample points from.
    #[error("mesh {index} has zero surface area")]
    NoArea {
        /// Index of the mesh.
        index: usize,
    },
    /// A config value is out of range.
    #[error("invalid task config: {0}")]
    Config(&'static str),
    /// The worker thread of a [`TaskStream`] stopped (it panicked).
    #[error("the task generator thread stopped")]
    WorkerStopped,
    /// No valid view was found in many tries (the keypoint kept leaving the image, or with
    /// [`ViewPairs`] too few surface points were in sight in every view).
    #[error("no view with the keypoint in the image after {tries} tries")]
    NoView {
        /// Tries made.
        tries: usize,
    },
}

/// One rendered view of a task, with its targets.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// RGB in `[0, 1]`, planar `[3, H, W]`.
    pub image: Vec<f32>,
    /// Gaussian target heatmap at `point`, `[H, W]`, peak 1.
    pub heatmap: Vec<f32>,
    /// The shoe's segmentation mask, `[H, W]`, 1 on the shoe.
    pub mask: Vec<f32>,
    /// The keypoint's projection, pixels.
    pub point: Point2<f64>,
    /// Whether the keypoint is unoccluded in this view (never in a view without it).
    pub visible: bool,
    /// Whether the keypoint is in this view at all: in the frame, on this shoe
    /// ([`TaskConfig::absent_share`]). Without it, `heatmap` is zero and `point` is where the
    /// point would be (outside the frame, or where the shoe stood), not a target.
    pub present: bool,
    /// The camera of this (cropped) image; its pose is the world frame's identity.
    pub camera: Camera,
    /// Where the shoe is: object to world (= camera) coordinates.
    pub world_from_object: Isometry3<f64>,
    /// The pixel of each of the render's correspondence points ([`TaskConfig::correspondences`])
    /// where it is in the image and unoccluded; the same points, in the same order, in every
    /// view of the task.
    pub correspondences: Vec<Option<Point2<f64>>>,
}

/// One task: a keypoint and the views that show it.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Index of the mesh in the sampler.
    pub mesh: usize,
    /// The keypoint in the object frame.
    pub keypoint: Point3<f64>,
    /// The surface point it was drawn around (equal to `keypoint` for on-surface tasks).
    pub surface_point: Point3<f64>,
    /// `conditioning_views` views, then `validation_views` views.
    pub views: Vec<View>,
}

struct Shoe {
    mesh: Mesh,
    /// Cumulative triangle areas, for area-weighted sampling.
    area_cdf: Vec<f64>,
    /// Centre of the mesh's bounding box, which placement puts at the chosen position.
    centre: Vector3<f64>,
}

/// Draws tasks from a set of meshes; deterministic given a task seed.
pub struct TaskSampler {
    config: TaskConfig,
    shoes: Vec<Shoe>,
}

impl TaskSampler {
    /// A sampler over `meshes`, checking them and the config.
    pub fn new(config: TaskConfig, meshes: Vec<Mesh>) -> Result<Self, TaskError> {
        if meshes.is_empty() {
            return Err(TaskError::NoMeshes);
        }
        if config.width < 8 || config.height < 8 {
            return Err(TaskError::Config("images must be at least 8×8"));
        }
        if config.conditioning_views + config.validation_views == 0 {
            return Err(TaskError::Config("a task needs at least one view"));
        }
        let (lo, hi) = config.size_fraction;
        if !(lo > 0.0 && lo <= hi && hi < 2.0) {
            return Err(TaskError::Config(
                "size_fraction must satisfy 0 < lo ≤ hi < 2",
            ));
        }
        if !(config.fov_deg > 1.0 && config.fov_deg < 170.0) {
            return Err(TaskError::Config("fov_deg must lie in (1, 170)"));
        }
        if !(config.orientation_sigma >= 0.0 && config.orientation_sigma <= 10.0) {
            return Err(TaskError::Config("orientation_sigma must lie in [0, 10]"));
        }
        if !(config.max_roll_deg >= 0.0 && config.max_roll_deg <= 180.0) {
            return Err(TaskError::Config("max_roll_deg must lie in [0, 180]"));
        }
        if config.max_distractors > 8 {
            return Err(TaskError::Config("at most 8 distractors"));
        }
        if !(1..=64).contains(&config.keypoints_per_render) {
            return Err(TaskError::Config("keypoints_per_render must lie in 1..=64"));
        }
        if config.correspondences > MAX_CORRESPONDENCES {
            return Err(TaskError::Config("correspondences must lie in 0..=256"));
        }
        if ![
            config.pair_share,
            config.skins,
            config.absent_share,
            config.close_up_share,
        ]
        .iter()
        .all(|share| (0.0..=1.0).contains(share))
        {
            return Err(TaskError::Config(
                "pair_share, skins, absent_share and close_up_share must lie in [0, 1]",
            ));
        }
        if (config.pairs.is_some() || config.annotate_in_sight)
            && (config.off_surface_sigma.is_some() || config.correspondences > 0)
        {
            return Err(TaskError::Config(
                "view pairs and points annotated in sight take surface keypoints and no correspondence points",
            ));
        }
        let shoes = meshes
            .into_iter()
            .enumerate()
            .map(|(index, mesh)| {
                mesh.validate()
                    .map_err(|source| TaskError::Mesh { index, source })?;
                let mut total = 0.0;
                let area_cdf = mesh
                    .triangles
                    .iter()
                    .map(|t| {
                        let [a, b, c] = t.map(|i| mesh.positions[i as usize].coords.cast::<f64>());
                        total += 0.5 * (b - a).cross(&(c - a)).norm();
                        total
                    })
                    .collect::<Vec<f64>>();
                if total.is_nan() || total <= 0.0 {
                    return Err(TaskError::NoArea { index });
                }
                let (lo, hi) = mesh.bounds();
                let centre = (lo.coords + hi.coords).cast::<f64>() / 2.0;
                Ok(Shoe {
                    mesh,
                    area_cdf,
                    centre,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self { config, shoes })
    }

    /// Mesh `index` (a task's `mesh`) in its object frame, as the tasks' keypoints are.
    pub fn mesh(&self, index: usize) -> Option<&Mesh> {
        self.shoes.get(index).map(|s| &s.mesh)
    }

    /// The configuration.
    pub fn config(&self) -> &TaskConfig {
        &self.config
    }

    /// The camera every view is rendered with before cropping: at the world origin, looking
    /// along +z.
    pub fn camera(&self) -> Camera {
        let (w, h) = (self.config.width as f64, self.config.height as f64);
        let f = 0.5 * w / (0.5 * self.config.fov_deg.to_radians()).tan();
        let k = Intrinsics {
            fx: f,
            fy: f,
            cx: 0.5 * w - 0.5,
            cy: 0.5 * h - 0.5,
        };
        Camera::new(k, w as u32, h as u32, Isometry3::identity()).expect("checked config")
    }

    /// Draws the tasks numbered `seeds`, in parallel on all cores (each render once); the
    /// result is the same as drawing them one by one.
    pub fn sample_many(&self, seeds: std::ops::Range<u64>) -> Result<Vec<Task>, TaskError> {
        use rayon::prelude::*;
        if seeds.is_empty() {
            return Ok(Vec::new());
        }
        let k = self.config.keypoints_per_render as u64;
        let first = seeds.start / k;
        let renders = (first..=(seeds.end - 1) / k)
            .into_par_iter()
            .map(|r| self.render(r))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(seeds
            .map(|s| self.task_of(&renders[(s / k - first) as usize], s))
            .collect())
    }

    /// Draws task number `seed`.
    pub fn sample(&self, seed: u64) -> Result<Task, TaskError> {
        let k = self.config.keypoints_per_render as u64;
        Ok(self.task_of(&self.render(seed / k)?, seed))
    }

    /// Task `seed` of its `render`, with its absent views and close-ups.
    fn task_of(&self, render: &Render, seed: u64) -> Task {
        let k = self.config.keypoints_per_render as u64;
        let task = render.task((seed % k) as usize, self.config.sigma);
        let task = self.with_absent_views(task, render, seed);
        self.with_close_ups(task, render, seed)
    }

    /// Task `seed` with [`TaskConfig::absent_share`] of its novel views replaced by views that
    /// do not show its point. A view too small to zoom away from its point shows no shoe instead.
    fn with_absent_views(&self, mut task: Task, render: &Render, seed: u64) -> Task {
        let share = self.config.absent_share;
        if share <= 0.0 {
            return task;
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ ABSENT_STREAM);
        let first_novel = self.config.conditioning_views.min(task.views.len());
        for (view, drawn) in task.views.iter_mut().zip(&render.views).skip(first_novel) {
            if !rng.random_bool(share) {
                continue;
            }
            let zoomed = if rng.random_bool(0.5) {
                self.out_of_frame(view, render, &drawn.scene, &mut rng)
            } else {
                None
            };
            *view = zoomed.unwrap_or_else(|| self.no_shoe(view, &mut rng));
        }
        task
    }

    /// Task `seed` with [`TaskConfig::close_up_share`] of the novel views that still show its
    /// point zoomed in on it (a view whose point is too near its edge stays as it is).
    fn with_close_ups(&self, mut task: Task, render: &Render, seed: u64) -> Task {
        let share = self.config.close_up_share;
        if share <= 0.0 {
            return task;
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ CLOSE_UP_STREAM);
        let first_novel = self.config.conditioning_views.min(task.views.len());
        for (view, drawn) in task.views.iter_mut().zip(&render.views).skip(first_novel) {
            if view.present
                && rng.random_bool(share)
                && let Some(close) = self.close_up(view, render, &drawn.scene, &mut rng)
            {
                *view = close;
            }
        }
        task
    }

    /// `view` zoomed in so that its point is out of the frame by at least two target σ.
    fn out_of_frame(
        &self,
        view: &View,
        render: &Render,
        scene: &Scene,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Option<View> {
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let margin = 2.0 * f64::from(self.config.sigma);
        let window = absent::out_of_frame_window(&view.mask, w, h, view.point, margin, rng)?;
        Some(self.zoomed(view, render, scene, &window, rng))
    }

    /// `view` zoomed in as [`Self::out_of_frame`] does, its point kept two target σ inside the
    /// frame ([`TaskConfig::close_up_share`]).
    fn close_up(
        &self,
        view: &View,
        render: &Render,
        scene: &Scene,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Option<View> {
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let margin = 2.0 * f64::from(self.config.sigma);
        let window = absent::in_frame_window(w, h, view.point, margin, rng)?;
        Some(self.zoomed(view, render, scene, &window, rng))
    }

    /// The `window` of `view` as the view's size, through the camera of the zoomed image: its
    /// render's shoe and the view's `scene` drawn again through that camera, so the close-up is
    /// as sharp as the view (only the background photo is upsampled, as a near focus blurs a
    /// real one), and camera effects drawn anew. The point is still shown (its target redrawn at
    /// the configured σ) if it lands in the frame, and the correspondences that land there are
    /// kept.
    fn zoomed(
        &self,
        view: &View,
        render: &Render,
        scene: &Scene,
        window: &absent::Window,
        rng: &mut Xoshiro256PlusPlus,
    ) -> View {
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let s = window.width / w as f64;
        let k = view.camera.intrinsics;
        // Zooming is a new principal point and focal length: the camera of the zoomed image.
        let zoomed = Intrinsics {
            fx: k.fx / s,
            fy: k.fy / s,
            cx: (k.cx - window.x + 0.5) / s - 0.5,
            cy: (k.cy - window.y + 0.5) / s - 0.5,
        };
        let camera = Camera::new(zoomed, w as u32, h as u32, Isometry3::identity())
            .expect("a positive focal length");
        let point = window.to_zoomed(view.point, w);
        let present = view.present && camera.contains(&point);
        let correspondences = view
            .correspondences
            .iter()
            .map(|c| {
                c.map(|p| window.to_zoomed(p, w))
                    .filter(|p| camera.contains(p))
            })
            .collect();
        let shoe = render.skinned.as_ref().unwrap_or(&self.shoes[render.mesh]);
        let mut frame = Frame::new(w, h, [0.0; 3]);
        frame
            .draw(
                &shoe.mesh,
                &view.world_from_object,
                &camera,
                &scene.light,
                1,
            )
            .expect("validated mesh, matching camera");
        draw_distractors(&mut frame, &scene.distractors, &camera, &scene.light);
        let (mut image, objects) = shift(&frame.rgb, &frame.object, w, h, 0, 0);
        if let Some(background) = &scene.background {
            composite(&mut image, &objects, &zoom_pixels(background, w, h, window));
        }
        if self.config.camera_effects {
            CameraEffects::random(rng).apply(&mut image, w, h, rng);
        }
        View {
            image,
            heatmap: if present {
                gaussian_target(w, h, point.x as f32, point.y as f32, self.config.sigma)
            } else {
                vec![0.0; w * h]
            },
            mask: shoe_mask(&objects),
            point,
            visible: present && view.visible,
            present,
            camera,
            world_from_object: view.world_from_object,
            correspondences,
        }
    }

    /// A view of the same camera showing no shoe: the configured background, up to three
    /// distractor boxes where the shoe was, lit and processed as a shoe's view is.
    fn no_shoe(&self, view: &View, rng: &mut Xoshiro256PlusPlus) -> View {
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let background = background_pixels(&self.config.background, w, h, rng);
        let mut frame = Frame::with_background(w, h, background).expect("w · h pixels");
        let light = random_light(self.config.lighting, rng);
        let depth = view.world_from_object.translation.vector.z;
        let distractors: Vec<_> = (0..rng.random_range(0..=3u8))
            .map(|_| distractor(&view.camera, depth, rng))
            .collect();
        draw_distractors(&mut frame, &distractors, &view.camera, &light);
        let (mut image, _) = shift(&frame.rgb, &frame.object, w, h, 0, 0);
        if self.config.camera_effects {
            CameraEffects::random(rng).apply(&mut image, w, h, rng);
        }
        View {
            image,
            heatmap: vec![0.0; w * h],
            mask: vec![0.0; w * h],
            point: view.point,
            visible: false,
            present: false,
            camera: view.camera.clone(),
            world_from_object: view.world_from_object,
            correspondences: vec![None; view.correspondences.len()],
        }
    }

    /// Render number `seed`: a shoe, its keypoints, and views that show all of them.
    fn render(&self, seed: u64) -> Result<Render, TaskError> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mesh = rng.random_range(0..self.shoes.len());
        // Skins and the pair share draw from their own stream, so that without them every
        // render is what it was before they existed.
        let mut own = Xoshiro256PlusPlus::seed_from_u64(seed ^ SKIN_STREAM);
        let skinned = self.skinned(&self.shoes[mesh], &mut own);
        let shoe = skinned.as_ref().unwrap_or(&self.shoes[mesh]);
        let mut render = self.render_shoe(mesh, shoe, seed, &mut rng, &mut own)?;
        render.skinned = skinned;
        Ok(render)
    }

    /// The keypoints and views of render `seed` of `shoe` (mesh number `mesh`, maybe skinned).
    fn render_shoe(
        &self,
        mesh: usize,
        shoe: &Shoe,
        seed: u64,
        rng: &mut Xoshiro256PlusPlus,
        own: &mut Xoshiro256PlusPlus,
    ) -> Result<Render, TaskError> {
        let share = self.config.pair_share;
        if let Some(pairs) = self.config.pairs
            && (share >= 1.0 || (share > 0.0 && own.random_bool(share)))
        {
            return self.render_pairs(mesh, shoe, pairs, rng, own);
        }
        if self.config.annotate_in_sight {
            return self.render_in_sight(mesh, shoe, rng);
        }
        let keypoints: Vec<(Point3<f64>, Point3<f64>)> = (0..self.config.keypoints_per_render)
            .map(|_| {
                let surface_point = sample_surface(shoe, rng);
                let keypoint = match self.config.off_surface_sigma {
                    Some(sigma) => surface_point + Vector3::from_fn(|_, _| normal(rng) * sigma),
                    None => surface_point,
                };
                (keypoint, surface_point)
            })
            .collect();
        let q_task = random_quaternion(rng);
        let points: Vec<Point3<f64>> = keypoints.iter().map(|(k, _)| *k).collect();
        let mut correspondence_rng =
            Xoshiro256PlusPlus::seed_from_u64(seed ^ CORRESPONDENCE_STREAM);
        let correspondences: Vec<Point3<f64>> = (0..self.config.correspondences)
            .map(|_| sample_surface(shoe, &mut correspondence_rng))
            .collect();
        let count = self.config.conditioning_views + self.config.validation_views;
        let views = (0..count)
            .map(|_| {
                let orientation = Orientation::Around(&q_task);
                self.view(shoe, &points, &correspondences, orientation, rng)
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Render {
            mesh,
            skinned: None,
            keypoints,
            views,
        })
    }

    /// A render of [`TaskConfig::annotate_in_sight`]: the annotated views first, around the
    /// task's orientation, then the keypoints among surface points that all of them show
    /// (area-weighted, given that), then the novel views, which show each keypoint's pixel in
    /// the frame, in sight or not. Annotated views that share too few points are drawn again.
    fn render_in_sight(
        &self,
        mesh: usize,
        shoe: &Shoe,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Result<Render, TaskError> {
        const TRIES: usize = 20;
        let k = self.config.keypoints_per_render;
        let annotated = self.config.conditioning_views.max(1);
        let count = self.config.conditioning_views + self.config.validation_views;
        let q_task = random_quaternion(rng);
        for _ in 0..TRIES {
            let candidates: Vec<Point3<f64>> =
                (0..32 * k).map(|_| sample_surface(shoe, rng)).collect();
            let mut views = (0..annotated.min(count))
                .map(|_| self.view(shoe, &[], &candidates, Orientation::Around(&q_task), rng))
                .collect::<Result<Vec<_>, _>>()?;
            let Some(seen) = seen_in_all(&mut views, candidates.len(), k) else {
                continue;
            };
            let keypoints: Vec<Point3<f64>> = seen.iter().map(|&c| candidates[c]).collect();
            for _ in views.len()..count {
                let orientation = Orientation::Around(&q_task);
                let mut novel = self.view(shoe, &keypoints, &[], orientation, rng)?;
                novel.correspondences = Vec::new();
                views.push(novel);
            }
            return Ok(Render {
                mesh,
                skinned: None,
                keypoints: keypoints.iter().map(|&p| (p, p)).collect(),
                views,
            });
        }
        Err(TaskError::NoView { tries: TRIES })
    }

    /// A render of [`ViewPairs`]: the views first, then the keypoints among surface points
    /// that all of them show (area-weighted, given that). A render whose views share too few
    /// points is drawn again.
    fn render_pairs(
        &self,
        mesh: usize,
        shoe: &Shoe,
        pairs: ViewPairs,
        rng: &mut Xoshiro256PlusPlus,
        own: &mut Xoshiro256PlusPlus,
    ) -> Result<Render, TaskError> {
        const TRIES: usize = 20;
        let k = self.config.keypoints_per_render;
        let annotated = self.config.conditioning_views.max(1);
        let count = self.config.conditioning_views + self.config.validation_views;
        for _ in 0..TRIES {
            let (first, turn) = pairs.azimuths(rng);
            let candidates: Vec<Point3<f64>> =
                (0..32 * k).map(|_| sample_surface(shoe, rng)).collect();
            let mut views = (0..count)
                .map(|i| {
                    // The annotated views look from about the same side (each after the first
                    // up to 20° off it), and each novel view a turn further round.
                    let azimuth = match i {
                        0 => first,
                        i if i < annotated => first + own.random_range(-20f64..20.0).to_radians(),
                        i => first + (i + 1 - annotated) as f64 * turn,
                    };
                    let orientation = Orientation::Upright {
                        azimuth,
                        elevation: rng.random_range(10f64..40.0).to_radians(),
                    };
                    self.view(shoe, &[], &candidates, orientation, rng)
                })
                .collect::<Result<Vec<_>, _>>()?;
            let Some(seen) = seen_in_all(&mut views, candidates.len(), k) else {
                continue;
            };
            return Ok(Render {
                mesh,
                skinned: None,
                keypoints: seen
                    .iter()
                    .map(|&c| (candidates[c], candidates[c]))
                    .collect(),
                views,
            });
        }
        Err(TaskError::NoView { tries: TRIES })
    }

    /// `shoe` wearing a skin, in [`TaskConfig::skins`] of the renders: a pattern or a crop of
    /// one of the background's photographs, over the paint at an opacity of 0.5 to 1.
    fn skinned(&self, shoe: &Shoe, rng: &mut Xoshiro256PlusPlus) -> Option<Shoe> {
        let share = self.config.skins;
        if !(share > 0.0 && rng.random_bool(share)) {
            return None;
        }
        let (width, height) = (64, 48);
        let photos = match &self.config.background {
            Background::Images(photos) | Background::Mixed(photos) => photos.as_slice(),
            _ => &[],
        };
        let texels = if !photos.is_empty() && rng.random_bool(0.5) {
            photo_crop(photos, 0.1..0.4, width, height, rng)
        } else {
            pattern(1..6, width, height, rng)
        };
        let texture = Texture {
            width,
            height,
            texels,
        };
        let opacity = rng.random_range(0.5..=1.0f32);
        Some(Shoe {
            mesh: skin::wear(&shoe.mesh, &texture, opacity),
            area_cdf: shoe.area_cdf.clone(),
            centre: shoe.centre,
        })
    }

    fn view(
        &self,
        shoe: &Shoe,
        keypoints: &[Point3<f64>],
        correspondences: &[Point3<f64>],
        orientation: Orientation<'_>,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Result<RenderedView, TaskError> {
        const TRIES: usize = 200;
        let camera = self.camera();
        let (w, h) = (self.config.width, self.config.height);
        for _ in 0..TRIES {
            let Some(rotation) = self.orientation(orientation, rng) else {
                continue;
            };
            let Some(pose) = self.place(shoe, rotation, &camera, rng) else {
                continue;
            };
            let pad = self.config.pad as i64;
            let (dx, dy) = if pad > 0 {
                (rng.random_range(-pad..=pad), rng.random_range(-pad..=pad))
            } else {
                (0, 0)
            };
            // Shifting the image by (dx, dy) is the crop of the padded image at (pad − dx, pad − dy).
            let shifted = camera
                .cropped(-dx, -dy, w as u32, h as u32)
                .expect("same intrinsics, same size");
            // Every keypoint projects into the image (it may be hidden).
            let Some(pixels) = keypoints
                .iter()
                .map(|k| {
                    let p = shifted.project(&(pose * k))?;
                    (!p.is_behind() && shifted.contains(&p.pixel)).then_some(p.pixel)
                })
                .collect::<Option<Vec<_>>>()
            else {
                continue;
            };
            let background = match &self.config.background {
                Background::Black => None,
                background => Some(background_pixels(background, w, h, rng)),
            };
            let mut frame = Frame::new(w, h, [0.0; 3]);
            let light = random_light(self.config.lighting, rng);
            frame
                .draw(&shoe.mesh, &pose, &camera, &light, 1)
                .expect("validated mesh, matching camera");
            let shoe_depth = pose.translation.vector.z;
            let distractors: Vec<_> = (0..rng.random_range(0..=self.config.max_distractors))
                .map(|_| distractor(&camera, shoe_depth, rng))
                .collect();
            draw_distractors(&mut frame, &distractors, &camera, &light);
            // Visibility uses the unshifted render, where the point projects without the shift.
            let points = keypoints
                .iter()
                .zip(pixels)
                .map(|(k, pixel)| (pixel, frame.is_visible(&camera, &(pose * k), 0.005)))
                .collect();
            let correspondences = correspondences
                .iter()
                .map(|c| {
                    let world = pose * c;
                    let p = shifted.project(&world)?;
                    (!p.is_behind()
                        && shifted.contains(&p.pixel)
                        && frame.is_visible(&camera, &world, 0.005))
                    .then_some(p.pixel)
                })
                .collect();
            let (mut image, objects) = shift(&frame.rgb, &frame.object, w, h, dx, dy);
            // The background goes behind the shifted objects, so the pad-and-crop border is
            // background too, not a black frame around a light picture.
            if let Some(background) = &background {
                composite(&mut image, &objects, background);
            }
            if self.config.camera_effects {
                CameraEffects::random(rng).apply(&mut image, w, h, rng);
            }
            let mask = shoe_mask(&objects);
            return Ok(RenderedView {
                image,
                mask,
                points,
                camera: shifted,
                world_from_object: pose,
                correspondences,
                scene: Scene {
                    light,
                    distractors,
                    background,
                },
            });
        }
        Err(TaskError::NoView { tries: TRIES })
    }

    /// A view's rotation, camera from object: `None` for a degenerate draw.
    fn orientation(
        &self,
        orientation: Orientation<'_>,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Option<UnitQuaternion<f64>> {
        let q = match orientation {
            Orientation::Around(q_task) => {
                let sigma = self.config.orientation_sigma;
                let noisy = q_task
                    + Quaternion::from_vector(nalgebra::Vector4::from_fn(|_, _| {
                        normal(rng) * sigma
                    }));
                UnitQuaternion::try_new(noisy, 1e-9)?
            }
            Orientation::Upright { azimuth, elevation } => looking_at_upright(azimuth, elevation),
        };
        let max_roll = self.config.max_roll_deg.to_radians();
        let roll = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            rng.random_range(-max_roll..=max_roll),
        );
        Some(roll * q)
    }

    /// A random pose with this rotation whose rendered width is within the configured fraction
    /// of the image.
    fn place(
        &self,
        shoe: &Shoe,
        rotation: UnitQuaternion<f64>,
        camera: &Camera,
        rng: &mut Xoshiro256PlusPlus,
    ) -> Option<Isometry3<f64>> {
        // Centre the mesh's bounding box on the origin before rotating.
        let centre = shoe.centre;
        let rotated: Vec<Vector3<f64>> = shoe
            .mesh
            .positions
            .iter()
            .map(|p| rotation * (p.coords.cast::<f64>() - centre))
            .collect();
        let (min_x, max_x) = rotated
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v.x), b.max(v.x))
            });
        let (lo_f, hi_f) = self.config.size_fraction;
        let fraction = rng.random_range(lo_f..=hi_f);
        let (fx, w) = (camera.intrinsics.fx, f64::from(camera.width));
        // Width on screen ≈ fx · extent / depth.
        let depth = fx * (max_x - min_x) / (fraction * w);
        // The shoe's centre lands in the middle 60 % of the image, so most of it stays in view.
        let px = w * rng.random_range(0.2..0.8);
        let py = f64::from(camera.height) * rng.random_range(0.2..0.8);
        let k = camera.intrinsics;
        let t = Vector3::new(
            (px - k.cx) * depth / k.fx,
            (py - k.cy) * depth / k.fy,
            depth,
        );
        let pose = Isometry3::from_parts(Translation3::from(t - rotation * centre), rotation);
        // Measure the real rendered width (perspective varies across the shoe).
        let (mut left, mut right) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in &rotated {
            let p = v + t;
            if p.z <= 1e-3 {
                return None;
            }
            let x = k.fx * p.x / p.z + k.cx;
            left = left.min(x);
            right = right.max(x);
        }
        let measured = (right - left) / w;
        (lo_f..=hi_f).contains(&measured).then_some(pose)
    }
}

/// The first `k` of `candidates` correspondence points that every one of `views` shows, made
/// those views' keypoints (each in sight) in place of their correspondences; `None`, the views
/// untouched, when fewer than `k` are.
fn seen_in_all(views: &mut [RenderedView], candidates: usize, k: usize) -> Option<Vec<usize>> {
    let seen: Vec<usize> = (0..candidates)
        .filter(|&c| views.iter().all(|v| v.correspondences[c].is_some()))
        .take(k)
        .collect();
    if seen.len() < k {
        return None;
    }
    for v in views {
        v.points = seen
            .iter()
            .map(|&c| (v.correspondences[c].expect("seen in every view"), true))
            .collect();
        v.correspondences = Vec::new();
    }
    Some(seen)
}

/// One set of rendered views of a shoe with several keypoints: the tasks of one render.
struct Render {
    mesh: usize,
    /// The mesh as it was drawn, where it wore a skin ([`TaskConfig::skins`]).
    skinned: Option<Shoe>,
    /// Each keypoint and the surface point it was drawn around.
    keypoints: Vec<(Point3<f64>, Point3<f64>)>,
    views: Vec<RenderedView>,
}

/// One rendered view and where each of its render's keypoints is in it.
struct RenderedView {
    image: Vec<f32>,
    mask: Vec<f32>,
    /// Projection and visibility of each keypoint.
    points: Vec<(Point2<f64>, bool)>,
    camera: Camera,
    world_from_object: Isometry3<f64>,
    /// Where each correspondence point is seen, if it is.
    correspondences: Vec<Option<Point2<f64>>>,
    /// What else went into the picture, so that a zoomed view can be drawn again.
    scene: Scene,
}

/// What a view was drawn with besides the shoe, its pose and camera: enough to draw it again
/// through a zoomed camera, sharp as a real close-up is, where upsampling the view would blur
/// it and so tell a presence head which views are zoomed.
struct Scene {
    light: Light,
    /// The distractor boxes and where they stood.
    distractors: Vec<(Mesh, Isometry3<f64>)>,
    /// The picture behind the objects, row-major; `None` for black.
    background: Option<Vec<[f32; 3]>>,
}

impl Render {
    /// The task of keypoint `index`, with target heatmaps of `sigma`.
    fn task(&self, index: usize, sigma: f32) -> Task {
        let (keypoint, surface_point) = self.keypoints[index];
        let views = self
            .views
            .iter()
            .map(|v| {
                let (point, visible) = v.points[index];
                let (w, h) = (v.camera.width as usize, v.camera.height as usize);
                View {
                    image: v.image.clone(),
                    heatmap: gaussian_target(w, h, point.x as f32, point.y as f32, sigma),
                    mask: v.mask.clone(),
                    point,
                    visible,
                    present: true,
                    camera: v.camera.clone(),
                    world_from_object: v.world_from_object,
                    correspondences: v.correspondences.clone(),
                }
            })
            .collect();
        Task {
            mesh: self.mesh,
            keypoint,
            surface_point,
            views,
        }
    }
}

/// Batches of tasks made ahead of time on a worker thread (each batch in parallel with rayon),
/// so a training loop takes a ready batch instead of waiting for the renderer. Batch `b` holds
/// tasks `first_seed + b·batch_size …`, the same tasks whatever the timing.
pub struct TaskStream {
    receiver: std::sync::mpsc::Receiver<Result<Vec<Task>, TaskError>>,
    _worker: std::thread::JoinHandle<()>,
}

impl TaskStream {
    /// Starts making batches of `batch_size` tasks from seed `first_seed` on, keeping up to
    /// `ahead` batches ready.
    pub fn new(
        sampler: std::sync::Arc<TaskSampler>,
        first_seed: u64,
        batch_size: usize,
        ahead: usize,
    ) -> Self {
        let (sender, receiver) = std::sync::mpsc::sync_channel(ahead.max(1));
        let worker = std::thread::spawn(move || {
            let mut seed = first_seed;
            loop {
                let batch = sampler.sample_many(seed..seed + batch_size as u64);
                seed += batch_size as u64;
                // The receiver is gone: training stopped, so stop too.
                if sender.send(batch).is_err() {
                    return;
                }
            }
        });
        Self {
            receiver,
            _worker: worker,
        }
    }

    /// The next batch, waiting for it if it is not ready yet.
    pub fn next_batch(&self) -> Result<Vec<Task>, TaskError> {
        self.receiver.recv().map_err(|_| TaskError::WorkerStopped)?
    }
}

/// Most correspondence points per render.
const MAX_CORRESPONDENCES: usize = 256;

/// Salt of the correspondence points' random stream (any constant: it only has to differ from
/// the render seeds' own streams).
const CORRESPONDENCE_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;
/// The stream of [`TaskConfig::skins`] and [`TaskConfig::pair_share`]'s draws, and the jitter
/// of a pair's annotated views.
const SKIN_STREAM: u64 = 0x2545_f491_4f6c_dd1d;
/// The stream of [`TaskConfig::absent_share`]'s views.
const ABSENT_STREAM: u64 = 0x6a09_e667_f3bc_c909;
/// The stream of [`TaskConfig::close_up_share`]'s views.
const CLOSE_UP_STREAM: u64 = 0xbb67_ae85_84ca_a73b;

/// A standard normal sample (Box–Muller).
fn normal(rng: &mut Xoshiro256PlusPlus) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A uniformly random rotation: a normalised 4D Gaussian.
fn random_quaternion(rng: &mut Xoshiro256PlusPlus) -> Quaternion<f64> {
    loop {
        let q = Quaternion::new(normal(rng), normal(rng), normal(rng), normal(rng));
        if q.norm() > 1e-6 {
            return q.normalize();
        }
    }
}

/// An area-weighted random point on the mesh surface.
fn sample_surface(shoe: &Shoe, rng: &mut Xoshiro256PlusPlus) -> Point3<f64> {
    let total = *shoe.area_cdf.last().expect("non-empty mesh");
    let r = rng.random_range(0.0..total);
    let index = shoe
        .area_cdf
        .partition_point(|&c| c <= r)
        .min(shoe.area_cdf.len() - 1);
    let [a, b, c] =
        shoe.mesh.triangles[index].map(|i| shoe.mesh.positions[i as usize].cast::<f64>());
    // Uniform on the triangle: reflect the unit square's upper half.
    let (mut s, mut t) = (rng.random_range(0.0..1.0), rng.random_range(0.0..1.0));
    if s + t > 1.0 {
        s = 1.0 - s;
        t = 1.0 - t;
    }
    a + (b - a) * s + (c - a) * t
}

/// The light of one view.
fn random_light(lighting: Lighting, rng: &mut Xoshiro256PlusPlus) -> Light {
    match lighting {
        Lighting::Simple => {
            let direction = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..0.5),
                rng.random_range(-1.0..-0.2),
            );
            Light::key(
                direction,
                rng.random_range(0.25..0.5),
                rng.random_range(0.5..0.9),
            )
        }
        Lighting::Varied => {
            let mut direction = || Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let (direction, fill_direction) = (direction(), direction());
            let ambient = rng.random_range(0.2..0.6);
            let diffuse = rng.random_range(0.3..1.1);
            let fill = if rng.random_bool(0.5) {
                rng.random_range(0.1..0.5)
            } else {
                0.0
            };
            // Warm (reddish) to cool (bluish), the brightest channel at 1.
            let tint = rng.random_range(-0.2..0.2f32);
            let colour = [1.0 + tint, 1.0, 1.0 - tint];
            let max = colour.iter().cloned().fold(0.0, f32::max);
            Light {
                direction,
                ambient,
                diffuse,
                fill_direction,
                fill,
                colour: colour.map(|c| c / max),
            }
        }
    }
}

/// Background pixels for one view.
fn background_pixels(
    background: &Background,
    w: usize,
    h: usize,
    rng: &mut Xoshiro256PlusPlus,
) -> Vec<[f32; 3]> {
    match background {
        Background::Black => vec![[0.0; 3]; w * h],
        Background::White => vec![[1.0; 3]; w * h],
        Background::Random => pattern(0..4, w, h, rng),
        Background::Images(images) => photo_crop(images, 0.5..1.0, w, h, rng),
        Background::Mixed(images) => {
            if !images.is_empty() && rng.random_bool(0.3) {
                return photo_crop(images, 0.5..1.0, w, h, rng);
            }
            match rng.random_range(0..10) {
                0..=1 => vec![[0.0; 3]; w * h],
                2..=3 => {
                    // Any grey, white-ish in half of them (product photos).
                    let g = if rng.random_bool(0.5) {
                        rng.random_range(0.8..1.0)
                    } else {
                        rng.random_range(0.0..1.0)
                    };
                    vec![[g; 3]; w * h]
                }
                4 => pattern(0..1, w, h, rng),
                5 => pattern(1..2, w, h, rng),
                _ => pattern(2..6, w, h, rng),
            }
        }
    }
}

/// A two-colour pattern of a kind drawn from `kinds`: 0 plain, 1 gradient, 2 stripes, 3 value
/// noise, 4 checks, 5 clouds (three octaves of noise), at a random angle and scale.
fn pattern(
    kinds: std::ops::Range<u32>,
    w: usize,
    h: usize,
    rng: &mut Xoshiro256PlusPlus,
) -> Vec<[f32; 3]> {
    let mut colour = || {
        [
            rng.random_range(0.0..1.0f32),
            rng.random_range(0.0..1.0f32),
            rng.random_range(0.0..1.0f32),
        ]
    };
    let (a, b) = (colour(), colour());
    let kind = rng.random_range(kinds);
    let angle: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let period: f32 = rng.random_range(4.0..40.0);
    let noise_seed: u32 = rng.random();
    let (cos, sin) = (angle.cos(), angle.sin());
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let along = x * cos + y * sin;
            let across = y * cos - x * sin;
            let t = match kind {
                0 => 0.0,
                1 => (along / (w.max(h) as f32)).clamp(-1.0, 1.0) * 0.5 + 0.5,
                2 => f32::from(u8::from((along / period).rem_euclid(2.0) < 1.0)),
                3 => value_noise(x / period, y / period, noise_seed),
                4 => f32::from(u8::from(
                    ((along / period).floor() + (across / period).floor()).rem_euclid(2.0) < 1.0,
                )),
                _ => {
                    (0..3)
                        .map(|o| {
                            let f = (1 << o) as f32 / period;
                            value_noise(x * f, y * f, noise_seed.wrapping_add(o)) / (1 << o) as f32
                        })
                        .sum::<f32>()
                        / 1.75
                }
            };
            std::array::from_fn(|k| a[k] * (1.0 - t) + b[k] * t)
        })
        .collect()
}

/// A random crop of one of `images`, a random share `scale` of its sides, resampled to
/// nearest pixels.
fn photo_crop(
    images: &[BackgroundImage],
    scale: std::ops::Range<f64>,
    w: usize,
    h: usize,
    rng: &mut Xoshiro256PlusPlus,
) -> Vec<[f32; 3]> {
    let img = &images[rng.random_range(0..images.len())];
    let scale = rng.random_range(scale);
    let cw = (img.width as f64 * scale).max(1.0);
    let ch = (img.height as f64 * scale).max(1.0);
    let x0 = rng.random_range(0.0..=(img.width as f64 - cw));
    let y0 = rng.random_range(0.0..=(img.height as f64 - ch));
    (0..w * h)
        .map(|i| {
            let sx = (x0 + ((i % w) as f64 + 0.5) * cw / w as f64) as usize;
            let sy = (y0 + ((i / w) as f64 + 0.5) * ch / h as f64) as usize;
            img.pixels[sy.min(img.height - 1) * img.width + sx.min(img.width - 1)]
        })
        .collect()
}

/// Smooth value noise in `[0, 1]` on an integer lattice.
fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let lattice = |i: i32, j: i32| {
        let mut h =
            (i as u32).wrapping_mul(0x8DA6_B343) ^ (j as u32).wrapping_mul(0xD816_3841) ^ seed;
        h ^= h >> 13;
        h = h.wrapping_mul(0x85EB_CA6B);
        h ^= h >> 16;
        (h & 0xFFFF) as f32 / 65535.0
    };
    let (i, j) = (x.floor() as i32, y.floor() as i32);
    let (fx, fy) = (x - x.floor(), y - y.floor());
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let top = lattice(i, j) * (1.0 - sx) + lattice(i + 1, j) * sx;
    let bottom = lattice(i, j + 1) * (1.0 - sx) + lattice(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// A random box between the camera and the shoe, near the shoe's line of sight.
fn distractor(
    camera: &Camera,
    shoe_depth: f64,
    rng: &mut Xoshiro256PlusPlus,
) -> (Mesh, Isometry3<f64>) {
    let size = Vector3::from_fn(|_, _| rng.random_range(0.03..0.15));
    let colour = [
        rng.random_range(0.0..1.0f32),
        rng.random_range(0.0..1.0f32),
        rng.random_range(0.0..1.0f32),
    ];
    let depth = shoe_depth * rng.random_range(0.5..1.1);
    let k = camera.intrinsics;
    let px = rng.random_range(0.0..f64::from(camera.width));
    let py = rng.random_range(0.0..f64::from(camera.height));
    let t = Vector3::new(
        (px - k.cx) * depth / k.fx,
        (py - k.cy) * depth / k.fy,
        depth,
    );
    let rotation = UnitQuaternion::from_quaternion(random_quaternion(rng));
    (
        box_mesh(size, colour),
        Isometry3::from_parts(Translation3::from(t), rotation),
    )
}

/// Draws `distractors` (mesh, world from object) into `frame`, the `d`-th with object id 2 + d.
fn draw_distractors(
    frame: &mut Frame,
    distractors: &[(Mesh, Isometry3<f64>)],
    camera: &Camera,
    light: &Light,
) {
    for (d, (mesh, at)) in distractors.iter().enumerate() {
        frame
            .draw(mesh, at, camera, light, 2 + d as u8)
            .expect("generated mesh, matching camera");
    }
}

/// The `window` of a row-major `w × h` picture zoomed back to `w × h` ([`absent::zoom`]).
fn zoom_pixels(pixels: &[[f32; 3]], w: usize, h: usize, window: &absent::Window) -> Vec<[f32; 3]> {
    let planar: Vec<f32> = (0..3)
        .flat_map(|c| pixels.iter().map(move |p| p[c]))
        .collect();
    let zoomed = absent::zoom(&planar, 3, w, h, window);
    let n = w * h;
    (0..n)
        .map(|i| [zoomed[i], zoomed[n + i], zoomed[2 * n + i]])
        .collect()
}

/// A closed box centred on the origin.
fn box_mesh(size: Vector3<f64>, colour: [f32; 3]) -> Mesh {
    let h = (size / 2.0).cast::<f32>();
    let positions = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            )
        })
        .collect();
    let triangles = vec![
        [0, 2, 3],
        [0, 3, 1],
        [4, 5, 7],
        [4, 7, 6],
        [0, 1, 5],
        [0, 5, 4],
        [2, 6, 7],
        [2, 7, 3],
        [0, 4, 6],
        [0, 6, 2],
        [1, 3, 7],
        [1, 7, 5],
    ];
    Mesh {
        positions,
        triangles,
        appearance: Appearance::Flat(colour),
    }
}

/// Shifts a rendered image and its object ids by `(dx, dy)` pixels, filling with zeros (black,
/// no object): the pad-and-crop augmentation. Returns the image planar `[3, H, W]` and the ids
/// `[H, W]`.
fn shift(
    rgb: &[[f32; 3]],
    object: &[u8],
    w: usize,
    h: usize,
    dx: i64,
    dy: i64,
) -> (Vec<f32>, Vec<u8>) {
    let mut image = vec![0.0; 3 * w * h];
    let mut shifted = vec![0; w * h];
    for y in 0..h {
        let sy = y as i64 - dy;
        if !(0..h as i64).contains(&sy) {
            continue;
        }
        for x in 0..w {
            let sx = x as i64 - dx;
            if !(0..w as i64).contains(&sx) {
                continue;
            }
            let src = sy as usize * w + sx as usize;
            let dst = y * w + x;
            for c in 0..3 {
                image[c * w * h + dst] = rgb[src][c];
            }
            shifted[dst] = object[src];
        }
    }
    (image, shifted)
}

/// 1 where the shoe (object id 1) was drawn, 0 elsewhere.
fn shoe_mask(objects: &[u8]) -> Vec<f32> {
    objects
        .iter()
        .map(|&o| f32::from(u8::from(o == 1)))
        .collect()
}

/// Puts `background` wherever no object was drawn (id 0) in a planar `[3, H, W]` image.
fn composite(image: &mut [f32], objects: &[u8], background: &[[f32; 3]]) {
    let n = objects.len();
    for (i, (&o, b)) in objects.iter().zip(background).enumerate() {
        if o == 0 {
            for c in 0..3 {
                image[c * n + i] = b[c];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;

    fn sampler(config: TaskConfig) -> TaskSampler {
        let meshes = (0..4).map(|i| Split::Train.shoe(i).1).collect();
        TaskSampler::new(config, meshes).unwrap()
    }

    #[test]
    fn orientation_noise_and_roll_can_be_narrowed_for_a_curriculum() {
        let angle_spread = |config: TaskConfig| {
            let s = sampler(config);
            (0..6)
                .map(|seed| {
                    let task = s.sample(seed).unwrap();
                    let first = task.views[0].world_from_object.rotation;
                    task.views
                        .iter()
                        .map(|v| v.world_from_object.rotation.angle_to(&first))
                        .fold(0.0f64, f64::max)
                })
                .fold(0.0f64, f64::max)
        };
        let fixed = TaskConfig {
            orientation_sigma: 0.0,
            max_roll_deg: 0.0,
            ..TaskConfig::default()
        };
        assert!(
            angle_spread(fixed) < 1e-9,
            "all views share the task's rotation"
        );
        let rolled = TaskConfig {
            orientation_sigma: 0.0,
            max_roll_deg: 10.0,
            ..TaskConfig::default()
        };
        let spread = angle_spread(rolled);
        assert!(
            spread > 1e-3 && spread <= 20f64.to_radians() + 1e-9,
            "{spread}"
        );
        assert!(angle_spread(TaskConfig::default()) > 20f64.to_radians());
        for bad in [-1.0, 181.0, f64::NAN] {
            let config = TaskConfig {
                max_roll_deg: bad,
                ..TaskConfig::default()
            };
            assert!(TaskSampler::new(config, vec![Split::Train.shoe(0).1]).is_err());
        }
    }

    #[test]
    fn views_satisfy_the_papers_constraints() {
        let s = sampler(TaskConfig {
            pad: 0,
            ..TaskConfig::default()
        });
        let cam = s.camera();
        for seed in 0..12 {
            let task = s.sample(seed).unwrap();
            assert_eq!(task.views.len(), 4);
            for v in &task.views {
                // Keypoint in the field of view.
                assert!(v.camera.contains(&v.point), "{:?}", v.point);
                // Rendered width of the shoe within 20–60 % of the image width.
                let mesh = &s.shoes[task.mesh].mesh;
                let xs: Vec<f64> = mesh
                    .positions
                    .iter()
                    .map(|p| {
                        cam.project(&(v.world_from_object * p.cast::<f64>()))
                            .unwrap()
                            .pixel
                            .x
                    })
                    .collect();
                let width = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                    - xs.iter().cloned().fold(f64::INFINITY, f64::min);
                assert!((0.2 * 160.0..=0.6 * 160.0).contains(&width), "{width}");
                // The target heatmap peaks at the projected point.
                let peak = v
                    .heatmap
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .unwrap()
                    .0;
                let (px, py) = ((peak % 160) as f64, (peak / 160) as f64);
                assert!((px - v.point.x).abs() <= 0.5 && (py - v.point.y).abs() <= 0.5);
                // And the projection is the camera's.
                let p = v
                    .camera
                    .project(&(v.world_from_object * task.keypoint))
                    .unwrap()
                    .pixel;
                assert!((p - v.point).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn mask_covers_the_projected_vertices_and_visibility_is_consistent() {
        let s = sampler(TaskConfig {
            pad: 0,
            ..TaskConfig::default()
        });
        for seed in 0..6 {
            let task = s.sample(seed).unwrap();
            let mesh = &s.shoes[task.mesh].mesh;
            for v in &task.views {
                let (mut inside, mut covered) = (0, 0);
                for p in &mesh.positions {
                    let q = v
                        .camera
                        .project(&(v.world_from_object * p.cast::<f64>()))
                        .unwrap()
                        .pixel;
                    let (x, y) = (q.x.round(), q.y.round());
                    if x < 0.0 || y < 0.0 || x > 159.0 || y > 119.0 {
                        continue;
                    }
                    inside += 1;
                    // A vertex on the silhouette may fall on a pixel centre just outside a
                    // triangle: look at its 3×3 neighbourhood.
                    let hit = (-1..=1).any(|oy: i64| {
                        (-1..=1).any(|ox: i64| {
                            let (xx, yy) = (
                                (x as i64 + ox).clamp(0, 159) as usize,
                                (y as i64 + oy).clamp(0, 119) as usize,
                            );
                            v.mask[yy * 160 + xx] > 0.0
                        })
                    });
                    covered += usize::from(hit);
                }
                assert_eq!(covered, inside, "seed {seed}");
                if v.visible {
                    // A visible surface point lies on the shoe (or on its silhouette's edge).
                    let (x, y) = (v.point.x.round() as i64, v.point.y.round() as i64);
                    let near = (-1..=1).any(|oy| {
                        (-1..=1).any(|ox| {
                            let (xx, yy) = (
                                (x + ox).clamp(0, 159) as usize,
                                (y + oy).clamp(0, 119) as usize,
                            );
                            v.mask[yy * 160 + xx] == 1.0
                        })
                    });
                    assert!(near, "seed {seed}");
                }
            }
        }
    }

    #[test]
    fn pad_and_crop_keeps_image_heatmap_and_mask_aligned() {
        let plain = sampler(TaskConfig {
            pad: 0,
            ..TaskConfig::default()
        });
        let padded = sampler(TaskConfig::default());
        for seed in 0..8 {
            let a = plain.sample(seed).unwrap();
            let b = padded.sample(seed).unwrap();
            // Same draw of shoe and point; the views differ, so compare each view with itself:
            // the mask's shift equals the camera's principal-point shift.
            assert_eq!(a.mesh, b.mesh);
            for v in &b.views {
                let dx = (v.camera.intrinsics.cx - 79.5).round() as i64;
                let dy = (v.camera.intrinsics.cy - 59.5).round() as i64;
                assert!(dx.abs() <= 8 && dy.abs() <= 8);
                // Re-render the unshifted view and shift it: must equal what the sampler made.
                let cam = padded.camera();
                let mut frame = Frame::new(160, 120, [0.0; 3]);
                let light = Light::key(Vector3::z(), 1.0, 0.0);
                frame
                    .draw(
                        &padded.shoes[b.mesh].mesh,
                        &v.world_from_object,
                        &cam,
                        &light,
                        1,
                    )
                    .unwrap();
                let (_, objects) = shift(&frame.rgb, &frame.object, 160, 120, dx, dy);
                let mask: Vec<f32> = objects.iter().map(|&o| f32::from(o)).collect();
                assert_eq!(mask, v.mask, "seed {seed}");
                // The image moved with the mask: lit shoe pixels wherever the mask is set.
                let lit = |i: usize| (0..3).any(|c| v.image[c * 160 * 120 + i] > 0.0);
                assert!((0..160 * 120).filter(|&i| v.mask[i] > 0.0).all(lit));
                let peak = v
                    .heatmap
                    .iter()
                    .enumerate()
                    .max_by(|x, y| x.1.total_cmp(y.1))
                    .unwrap()
                    .0;
                assert!(((peak % 160) as f64 - v.point.x).abs() <= 0.5);
            }
        }
    }

    #[test]
    fn off_surface_points_move_by_sigma_and_seeds_repeat() {
        let s = sampler(TaskConfig {
            off_surface_sigma: Some(0.05),
            ..TaskConfig::default()
        });
        let offsets: Vec<f64> = (0..40)
            .map(|i| {
                let t = s.sample(i).unwrap();
                (t.keypoint - t.surface_point).norm()
            })
            .collect();
        // |N(0, σ²I₃)| has mean σ·2√(2/π) ≈ 0.08 m for σ = 0.05.
        let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
        assert!((0.055..0.11).contains(&mean), "{mean}");
        assert_eq!(s.sample(7).unwrap(), s.sample(7).unwrap());
        assert_eq!(s.sample_many(5..8).unwrap()[2], s.sample(7).unwrap());
    }

    #[test]
    fn the_stream_delivers_the_same_tasks_in_order() {
        let s = std::sync::Arc::new(sampler(TaskConfig::default()));
        let stream = TaskStream::new(s.clone(), 100, 3, 2);
        let first = stream.next_batch().unwrap();
        let second = stream.next_batch().unwrap();
        assert_eq!(first, s.sample_many(100..103).unwrap());
        assert_eq!(second[0], s.sample(103).unwrap());
        drop(stream);
    }

    #[test]
    fn backgrounds_and_distractors_render() {
        let img = BackgroundImage {
            width: 4,
            height: 3,
            pixels: vec![[0.2, 0.4, 0.6]; 12],
        };
        for background in [Background::Random, Background::Images(vec![img])] {
            let s = sampler(TaskConfig {
                background,
                max_distractors: 2,
                ..TaskConfig::default()
            });
            let t = s.sample(3).unwrap();
            let non_black = t.views[0].image.iter().filter(|&&v| v > 0.0).count();
            assert!(non_black > 3 * 160 * 120 / 2, "{non_black}");
        }
    }

    #[test]
    fn absent_views_replace_novel_views_only_and_say_where_the_point_went() {
        let config = TaskConfig {
            validation_views: 3,
            ..TaskConfig::default()
        };
        let plain = sampler(config.clone());
        let all = sampler(TaskConfig {
            absent_share: 1.0,
            ..config
        });
        let (mut zoomed, mut empty) = (0, 0);
        for seed in 0..8 {
            let (a, b) = (plain.sample(seed).unwrap(), all.sample(seed).unwrap());
            // The annotated views are the plain task's, and show their point.
            assert_eq!(a.views[..3], b.views[..3]);
            assert!(a.views.iter().all(|v| v.present));
            for (u, v) in a.views[3..].iter().zip(&b.views[3..]) {
                assert!(!v.present && !v.visible);
                assert!(v.heatmap.iter().all(|&t| t == 0.0));
                if v.mask.iter().all(|&m| m == 0.0) {
                    empty += 1;
                    continue;
                }
                zoomed += 1;
                // Zoomed in: the point is out of the frame by at least 2σ, and the zoomed
                // camera projects the keypoint where the view says it went.
                assert!(!v.camera.contains(&v.point));
                let (w, h) = (f64::from(v.camera.width), f64::from(v.camera.height));
                let margin = 2.0 * f64::from(TaskConfig::default().sigma);
                let p = v.point;
                assert!(p.x < -margin || p.y < -margin || p.x > w + margin || p.y > h + margin);
                let world = u.world_from_object * b.keypoint;
                let projected = v.camera.project(&world).unwrap().pixel;
                assert!((projected - p).norm() < 1e-6, "{projected} vs {p}");
            }
        }
        // Both kinds are drawn.
        assert!(zoomed > 0 && empty > 0, "{zoomed} zoomed, {empty} empty");
        // A share of 0 changes nothing.
        let none = sampler(TaskConfig {
            absent_share: 0.0,
            validation_views: 3,
            ..TaskConfig::default()
        });
        assert_eq!(none.sample(5).unwrap(), plain.sample(5).unwrap());
    }

    /// The sum of squared differences between pixels side by side in a planar picture `w`
    /// wide: an edge spread over n pixels gives 1/n of a sharp one's.
    fn gradient_energy(planar: &[f32], w: usize) -> f64 {
        planar
            .chunks(w)
            .flat_map(|row| row.windows(2))
            .map(|p| f64::from(p[1] - p[0]).powi(2))
            .sum()
    }

    #[test]
    fn close_ups_zoom_in_on_a_point_they_still_show() {
        let config = TaskConfig {
            validation_views: 3,
            ..TaskConfig::default()
        };
        let plain = sampler(config.clone());
        let close = sampler(TaskConfig {
            close_up_share: 1.0,
            ..config
        });
        let (mut zoomed, mut sharp, mut blurred) = (0, 0.0, 0.0);
        for seed in 0..8 {
            let (a, b) = (plain.sample(seed).unwrap(), close.sample(seed).unwrap());
            assert_eq!(a.views[..3], b.views[..3]);
            for (u, v) in a.views[3..].iter().zip(&b.views[3..]) {
                if u == v {
                    continue;
                }
                zoomed += 1;
                // Still shown, in sight as before, its target redrawn where it went.
                assert!(v.present && v.visible == u.visible);
                let (w, h) = (v.camera.width as usize, v.camera.height as usize);
                let margin = 2.0 * f64::from(TaskConfig::default().sigma);
                let p = v.point;
                assert!(p.x >= margin && p.y >= margin);
                assert!(p.x <= w as f64 - 1.0 - margin && p.y <= h as f64 - 1.0 - margin);
                let peak = v
                    .heatmap
                    .iter()
                    .enumerate()
                    .max_by(|x, y| x.1.total_cmp(y.1))
                    .unwrap()
                    .0;
                let q = Point2::new((peak % w) as f64, (peak / w) as f64);
                assert!((q - p).norm() <= 1.0, "peak {q} vs {p}");
                // Zoomed in: the shoe covers more of the frame, and the zoomed camera
                // projects the keypoint where the view says it went.
                let share = |m: &[f32]| m.iter().filter(|&&x| x > 0.5).count();
                assert!(share(&v.mask) > share(&u.mask));
                let world = u.world_from_object * b.keypoint;
                let projected = v.camera.project(&world).unwrap().pixel;
                assert!((projected - p).norm() < 1e-6, "{projected} vs {p}");
                // Drawn again through the zoomed camera: its mask is the plain view's zoomed
                // (but at the edges), its picture sharper than the plain one upsampled.
                let (ku, kv) = (u.camera.intrinsics, v.camera.intrinsics);
                let s = ku.fx / kv.fx;
                let window = absent::Window {
                    x: ku.cx + 0.5 - (kv.cx + 0.5) * s,
                    y: ku.cy + 0.5 - (kv.cy + 0.5) * s,
                    width: w as f64 * s,
                };
                let upsampled_mask = absent::zoom(&u.mask, 1, w, h, &window);
                let agree = v
                    .mask
                    .iter()
                    .zip(&upsampled_mask)
                    .filter(|(a, b)| (*a - *b).abs() < 0.5)
                    .count();
                assert!(agree as f64 > 0.97 * (w * h) as f64, "{agree} of {}", w * h);
                sharp += gradient_energy(&v.image, w);
                blurred += gradient_energy(&absent::zoom(&u.image, 3, w, h, &window), w);
            }
        }
        assert!(zoomed >= 16, "{zoomed} of 24 novel views zoomed");
        assert!(sharp > 1.5 * blurred, "{sharp} against {blurred} upsampled");
        // A share of 0 changes nothing.
        let none = sampler(TaskConfig {
            close_up_share: 0.0,
            validation_views: 3,
            ..TaskConfig::default()
        });
        assert_eq!(none.sample(5).unwrap(), plain.sample(5).unwrap());
    }

    #[test]
    fn correspondences_are_visible_surface_points_and_change_nothing_else() {
        let plain = sampler(TaskConfig::default());
        let dense = sampler(TaskConfig {
            correspondences: 32,
            ..TaskConfig::default()
        });
        let (mut seen, mut on_shoe) = (0, 0);
        for seed in 0..6 {
            let (a, mut b) = (plain.sample(seed).unwrap(), dense.sample(seed).unwrap());
            assert!(a.views.iter().all(|v| v.correspondences.is_empty()));
            for v in &mut b.views {
                assert_eq!(v.correspondences.len(), 32);
                let (w, h) = (v.camera.width as usize, v.camera.height as usize);
                for pixel in v.correspondences.iter().flatten() {
                    assert!(v.camera.contains(pixel));
                    seen += 1;
                    // An unoccluded surface point lands on the shoe's mask (or on its outline,
                    // within a pixel).
                    let (x, y) = (pixel.x.floor() as i64, pixel.y.floor() as i64);
                    let near_shoe = (-1..=1).any(|dy| {
                        (-1..=1).any(|dx| {
                            let (x, y) = (x + dx, y + dy);
                            (0..w as i64).contains(&x)
                                && (0..h as i64).contains(&y)
                                && v.mask[y as usize * w + x as usize] > 0.5
                        })
                    });
                    on_shoe += usize::from(near_shoe);
                }
                v.correspondences.clear();
            }
            assert_eq!(
                a, b,
                "seed {seed}: the same task besides its correspondences"
            );
        }
        // About half the surface faces away from any one camera.
        assert!(seen > 6 * 4 * 32 / 5, "{seen} points seen");
        assert_eq!(on_shoe, seen);
        let config = TaskConfig {
            correspondences: 257,
            ..TaskConfig::default()
        };
        assert!(TaskSampler::new(config, vec![Split::Train.shoe(0).1]).is_err());
    }

    #[test]
    fn a_render_feeds_several_keypoints_and_batches_equal_single_draws() {
        let s = sampler(TaskConfig {
            keypoints_per_render: 4,
            ..TaskConfig::default()
        });
        let batch = s.sample_many(6..14).unwrap();
        for (task, seed) in batch.iter().zip(6..) {
            assert_eq!(*task, s.sample(seed).unwrap(), "seed {seed}");
        }
        // Seeds 8–11 are render 2: the same images, four different keypoints, each with its
        // own projection, heatmap and visibility.
        let group = &batch[2..6];
        for t in group {
            assert_eq!(t.views[0].image, group[0].views[0].image);
            assert_eq!(
                t.views[3].world_from_object,
                group[0].views[3].world_from_object
            );
            for v in &t.views {
                assert!(v.camera.contains(&v.point));
                let p = v
                    .camera
                    .project(&(v.world_from_object * t.keypoint))
                    .unwrap();
                assert!((p.pixel - v.point).norm() < 1e-9);
            }
        }
        assert_ne!(group[0].keypoint, group[1].keypoint);
        assert_ne!(group[0].views[0].heatmap, group[1].views[0].heatmap);
        // Seed 7 belongs to the render before.
        assert_ne!(batch[1].views[0].image, group[0].views[0].image);
        // One keypoint per render is the paper's sampler: each seed its own render.
        let single = sampler(TaskConfig::default());
        assert_ne!(
            single.sample(8).unwrap().views[0].image,
            single.sample(9).unwrap().views[0].image
        );
        for bad in [0, 65] {
            let config = TaskConfig {
                keypoints_per_render: bad,
                ..TaskConfig::default()
            };
            assert!(TaskSampler::new(config, vec![Split::Train.shoe(0).1]).is_err());
        }
    }

    #[test]
    fn the_background_fills_the_pad_and_crop_border_too() {
        let s = sampler(TaskConfig {
            background: Background::White,
            ..TaskConfig::default()
        });
        for seed in 0..6 {
            for v in &s.sample(seed).unwrap().views {
                let n = 160 * 120;
                // No pixel is black outside the shoe: the shifted-in border is white as well.
                for i in 0..n {
                    if v.mask[i] == 0.0 {
                        assert!(
                            (0..3).all(|c| v.image[c * n + i] == 1.0),
                            "seed {seed} pixel {i}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn mixed_backgrounds_lighting_and_camera_effects_vary_and_repeat() {
        let photo = BackgroundImage {
            width: 8,
            height: 6,
            pixels: (0..48).map(|i| [i as f32 / 47.0, 0.5, 0.2]).collect(),
        };
        let s = sampler(TaskConfig {
            background: Background::Mixed(vec![photo]),
            lighting: Lighting::Varied,
            camera_effects: true,
            size_fraction: (0.2, 0.9),
            ..TaskConfig::default()
        });
        let tasks = s.sample_many(0..24).unwrap();
        assert_eq!(tasks[5], s.sample(5).unwrap());
        let n = 160 * 120;
        // Mean background brightness of each view: the mix spans dark to light.
        let means: Vec<f32> = tasks
            .iter()
            .flat_map(|t| &t.views)
            .map(|v| {
                let bg: Vec<usize> = (0..n).filter(|&i| v.mask[i] == 0.0).collect();
                bg.iter()
                    .map(|&i| v.image[i] + v.image[n + i] + v.image[2 * n + i])
                    .sum::<f32>()
                    / (3 * bg.len()) as f32
            })
            .collect();
        assert!(means.iter().any(|&m| m < 0.1), "{means:?}");
        assert!(means.iter().any(|&m| m > 0.75), "{means:?}");
        for t in &tasks {
            for v in &t.views {
                assert!(v.image.iter().all(|x| (0.0..=1.0).contains(x)));
            }
        }
        // Widths up to 90 % of the image: some views draw the shoe wider than the paper's 60 %.
        let wide = tasks
            .iter()
            .flat_map(|t| &t.views)
            .filter(|v| {
                let cols: Vec<usize> = (0..n)
                    .filter(|&i| v.mask[i] > 0.0)
                    .map(|i| i % 160)
                    .collect();
                cols.iter().max().unwrap_or(&0) - cols.iter().min().unwrap_or(&0) > 100
            })
            .count();
        assert!(wide > 0);
    }

    #[test]
    fn bad_configs_and_meshes_are_errors() {
        assert!(matches!(
            TaskSampler::new(TaskConfig::default(), vec![]),
            Err(TaskError::NoMeshes)
        ));
        let mut bad = Split::Train.shoe(0).1;
        bad.positions[0].x = f32::NAN;
        assert!(matches!(
            TaskSampler::new(TaskConfig::default(), vec![bad]),
            Err(TaskError::Mesh { index: 0, .. })
        ));
        let mesh = Split::Train.shoe(0).1;
        let config = TaskConfig {
            size_fraction: (0.7, 0.2),
            ..TaskConfig::default()
        };
        assert!(matches!(
            TaskSampler::new(config, vec![mesh.clone()]),
            Err(TaskError::Config(_))
        ));
        let config = TaskConfig {
            pairs: Some(ViewPairs::Near),
            off_surface_sigma: Some(0.05),
            ..TaskConfig::default()
        };
        assert!(matches!(
            TaskSampler::new(config, vec![mesh.clone()]),
            Err(TaskError::Config(_))
        ));
        for (pair_share, skins) in [(1.5, 0.0), (-0.1, 0.0), (1.0, 2.0), (1.0, f64::NAN)] {
            let config = TaskConfig {
                pair_share,
                skins,
                ..TaskConfig::default()
            };
            assert!(
                matches!(
                    TaskSampler::new(config, vec![mesh.clone()]),
                    Err(TaskError::Config(_))
                ),
                "{pair_share} {skins}"
            );
        }
    }

    #[test]
    fn skins_change_the_shoes_look_and_nothing_else() {
        let config = TaskConfig {
            background: Background::Mixed(vec![BackgroundImage {
                width: 4,
                height: 2,
                pixels: (0..8).map(|i| [i as f32 / 8.0, 0.3, 0.9]).collect(),
            }]),
            keypoints_per_render: 2,
            ..TaskConfig::default()
        };
        let plain = sampler(config.clone());
        let skinned = sampler(TaskConfig {
            skins: 1.0,
            ..config.clone()
        });
        let (mut changed, mut pixels) = (0, 0);
        for seed in 0..8 {
            let (a, b) = (plain.sample(seed).unwrap(), skinned.sample(seed).unwrap());
            assert_eq!((a.mesh, a.keypoint), (b.mesh, b.keypoint));
            for (u, v) in a.views.iter().zip(&b.views) {
                assert_eq!((&u.mask, u.point, u.visible), (&v.mask, v.point, v.visible));
                assert_eq!(u.world_from_object, v.world_from_object);
                changed += usize::from(u.image != v.image);
                // Off the shoe the picture is the same: the skin is on the shoe only.
                for (i, &m) in u.mask.iter().enumerate() {
                    if m == 0.0 {
                        let n = u.mask.len();
                        for k in 0..3 {
                            assert_eq!(u.image[k * n + i], v.image[k * n + i]);
                        }
                    } else {
                        pixels += 1;
                    }
                }
            }
        }
        assert_eq!(
            changed,
            8 * 4,
            "every view of a skinned shoe looks different"
        );
        assert!(pixels > 1000);
        // A share of 0 is the paint: the same renders to the bit.
        let none = sampler(TaskConfig {
            skins: 0.0,
            pair_share: 0.0,
            ..config
        });
        assert_eq!(none.sample(3).unwrap(), plain.sample(3).unwrap());
    }

    #[test]
    fn training_pairs_annotate_one_side_and_mix_with_the_papers_renders() {
        let base = TaskConfig {
            keypoints_per_render: 1,
            max_roll_deg: 10.0,
            ..TaskConfig::default()
        };
        // A pair share of 0 is the paper's renders; of 1 the pairs'.
        let paper = sampler(base.clone());
        let never = sampler(TaskConfig {
            pairs: Some(ViewPairs::Any),
            pair_share: 0.0,
            ..base.clone()
        });
        assert_eq!(never.sample(5).unwrap(), paper.sample(5).unwrap());
        let half = sampler(TaskConfig {
            pairs: Some(ViewPairs::Any),
            pair_share: 0.5,
            ..base
        });
        let azimuth = |v: &View| {
            let t = v.world_from_object.rotation.inverse() * -Vector3::z();
            t.y.atan2(t.x).to_degrees()
        };
        let apart = |a: f64, b: f64| (a - b + 540.0).rem_euclid(360.0) - 180.0;
        let (mut pairs, mut turns) = (0, std::collections::BTreeSet::new());
        for seed in 0..24 {
            let task = half.sample(seed).unwrap();
            let a: Vec<f64> = task.views.iter().map(azimuth).collect();
            let turn = apart(a[3], a[0]).abs();
            // A paper's render turns its novel view by exactly 45° or 180° with no chance.
            if [45.0, 180.0].iter().all(|t| (turn - t).abs() > 1e-6) {
                continue;
            }
            pairs += 1;
            turns.insert(turn.round() as i64);
            // The keypoint is in sight in every view, and the annotated views look from within
            // 20° of the first one's side.
            assert!(task.views.iter().all(|v| v.visible));
            for &b in &a[1..3] {
                assert!(apart(b, a[0]).abs() <= 20.0 + 1e-6, "{a:?}");
            }
        }
        assert!((6..=18).contains(&pairs), "{pairs} pairs in 24 renders");
        assert_eq!(turns.into_iter().collect::<Vec<_>>(), vec![45, 180]);
    }

    #[test]
    fn points_annotated_in_sight_are_seen_where_annotated_and_may_hide_in_novel_views() {
        let config = TaskConfig {
            annotate_in_sight: true,
            orientation_sigma: 0.6,
            validation_views: 2,
            keypoints_per_render: 3,
            ..TaskConfig::default()
        };
        let s = sampler(config.clone());
        let (mut hidden, mut seen) = (0, 0);
        for seed in 0..24 {
            let task = s.sample(seed).unwrap();
            assert_eq!(task.keypoint, task.surface_point);
            assert_eq!(task.views.len(), 5);
            for (i, v) in task.views.iter().enumerate() {
                // Every view puts the point where its camera projects it, in the frame.
                let projected = v
                    .camera
                    .project(&(v.world_from_object * task.keypoint))
                    .unwrap()
                    .pixel;
                assert!(
                    (projected - v.point).norm() < 1e-6,
                    "{projected} vs {}",
                    v.point
                );
                assert!(v.camera.contains(&v.point) && v.present);
                if i < 3 {
                    assert!(v.visible, "task {seed}: annotated view {i} hides its point");
                } else if v.visible {
                    seen += 1;
                } else {
                    hidden += 1;
                }
            }
        }
        // The paper's draw annotates hidden points; this one's novel views still hide some.
        assert!(hidden >= 3 && seen >= 3, "{hidden} hidden, {seen} in sight");
        let paper = sampler(TaskConfig {
            annotate_in_sight: false,
            ..config.clone()
        });
        let annotated_hidden = (0..24)
            .filter(|&seed| {
                paper.sample(seed).unwrap().views[..3]
                    .iter()
                    .any(|v| !v.visible)
            })
            .count();
        assert!(annotated_hidden > 0);
        // Off-surface keypoints cannot be drawn among points in sight.
        assert!(
            TaskSampler::new(
                TaskConfig {
                    off_surface_sigma: Some(0.01),
                    ..config
                },
                vec![Split::Train.shoe(0).1]
            )
            .is_err()
        );
    }

    #[test]
    fn an_upright_camera_sees_up_as_up_and_the_toe_where_it_stands() {
        use std::f64::consts::FRAC_PI_2;
        // In front of the toe, level: up is up the image (−y) and the toe (+x) comes nearer.
        let r = looking_at_upright(0.0, 0.0);
        assert!((r * Vector3::z() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((r * Vector3::x() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // On the shoe's left (+y), level: the toe points to the image's left.
        let r = looking_at_upright(FRAC_PI_2, 0.0);
        assert!((r * Vector3::x() - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((r * Vector3::y() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        // 30° above the ground: up leans towards the camera by sin 30°.
        let r = looking_at_upright(1.0, 30f64.to_radians());
        assert!(((r * Vector3::z()).z + 0.5).abs() < 1e-12);
        assert!((r.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn view_pairs_turn_round_the_upright_shoe_and_show_every_keypoint() {
        for (pairs, turn) in [(ViewPairs::Near, 45.0f64), (ViewPairs::Sides, 180.0)] {
            let s = sampler(TaskConfig {
                pairs: Some(pairs),
                conditioning_views: 1,
                validation_views: 1,
                keypoints_per_render: 3,
                max_roll_deg: 10.0,
                ..TaskConfig::default()
            });
            for seed in 0..6 {
                let task = s.sample(seed).unwrap();
                // The direction to each camera in the shoe's frame: its azimuth and elevation.
                let towards: Vec<Vector3<f64>> = task
                    .views
                    .iter()
                    .map(|v| v.world_from_object.rotation.inverse() * -Vector3::z())
                    .collect();
                for t in &towards {
                    let elevation = t.z.asin().to_degrees();
                    assert!(
                        (9.99..=40.01).contains(&elevation),
                        "{pairs:?}: {elevation}"
                    );
                }
                let (a, b) = (towards[0].xy().normalize(), towards[1].xy().normalize());
                let angle = a.perp(&b).atan2(a.dot(&b)).abs().to_degrees();
                assert!((angle - turn).abs() < 1e-6, "{pairs:?}: {angle}");
                if pairs == ViewPairs::Sides {
                    // Within 30° of square on to a side (±y).
                    assert!(a.y.abs() >= 30f64.to_radians().cos() - 1e-9, "{a}");
                }
                for v in &task.views {
                    assert!(v.visible);
                    let p = v
                        .camera
                        .project(&(v.world_from_object * task.keypoint))
                        .unwrap();
                    assert!((p.pixel - v.point).norm() < 1e-9);
                }
            }
        }
    }
}
