//! The paper's off-surface experiment (Section IV-B): keypoints drawn around the surface
//! (`--off-surface σ`), the error on the novel view by the keypoint's distance to the surface,
//! for each detector measured and for the closest-surface-point oracle.
//!
//! The oracle knows the shoe and the cameras: it takes the surface point nearest the keypoint
//! and projects it into the novel view. Its error is the least that any tracker of surface
//! points (a dense descriptor, say) can reach; a detector that reasons about positions relative
//! to the shoe beats it far from the surface. The errors are also split by whether the keypoint
//! is visible in the novel view (an off-surface point inside the shoe never is).

use serde::Serialize;

use crate::data::task::TaskSampler;
use crate::detect::Detector;
use crate::eval::{EVAL_SEED, ErrorStats, detect_all, embed, task_images};
use crate::geometry::closest_point::closest_on_mesh;

use crate::chart::{Chart, Series};

/// Lower edges of the distance bins, centimetres (the last bin is open).
pub const BIN_EDGES_CM: [f64; 5] = [0.0, 2.0, 4.0, 8.0, 16.0];

/// Annotated views per task.
pub const ANNOTATIONS: usize = 3;

/// One method's errors on the novel views.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MethodResult {
    /// What was measured: a weights file, or the oracle.
    pub name: String,
    /// All novel views, pixels of 160×120.
    pub all: ErrorStats,
    /// By the keypoint's distance to the surface, one per bin of [`BIN_EDGES_CM`].
    pub by_distance: Vec<ErrorStats>,
    /// Novel views where the keypoint is visible.
    pub visible: ErrorStats,
    /// Novel views where it is hidden (behind or inside the shoe).
    pub occluded: ErrorStats,
}

/// The experiment's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OffSurfaceResult {
    /// Tasks measured.
    pub tasks: usize,
    /// The σ of the keypoints' offsets from the surface, metres per axis.
    pub sigma_m: f64,
    /// Tasks per distance bin.
    pub tasks_per_bin: Vec<usize>,
    /// The detectors, then the oracle.
    pub methods: Vec<MethodResult>,
}

/// Errors of one method, sorted as they come.
#[derive(Default)]
struct Errors {
    all: Vec<f64>,
    bins: Vec<Vec<f64>>,
    visible: Vec<f64>,
    occluded: Vec<f64>,
}

impl Errors {
    fn push(&mut self, bin: usize, visible: bool, error: f64) {
        self.bins.resize(BIN_EDGES_CM.len(), Vec::new());
        self.all.push(error);
        self.bins[bin].push(error);
        if visible {
            self.visible.push(error)
        } else {
            self.occluded.push(error)
        }
    }

    fn result(mut self, name: String) -> MethodResult {
        self.bins.resize(BIN_EDGES_CM.len(), Vec::new());
        MethodResult {
            name,
            all: ErrorStats::of(self.all),
            by_distance: self.bins.into_iter().map(ErrorStats::of).collect(),
            visible: ErrorStats::of(self.visible),
            occluded: ErrorStats::of(self.occluded),
        }
    }
}

/// The bin of a distance in metres.
fn bin_of(distance_m: f64) -> usize {
    let cm = distance_m * 100.0;
    BIN_EDGES_CM
        .iter()
        .rposition(|&edge| cm >= edge)
        .unwrap_or(0)
}

/// Why the experiment cannot run.
#[derive(Debug, thiserror::Error)]
pub enum OffSurfaceError {
    /// The sampler draws surface points only.
    #[error("the data must have off-surface keypoints (--off-surface SIGMA, e.g. 0.05)")]
    OnSurface,
    /// A task could not be drawn.
    #[error(transparent)]
    Task(#[from] crate::data::task::TaskError),
    /// The detector refused a task's views.
    #[error(transparent)]
    Detect(#[from] crate::detect::DetectError),
}

/// Measures each of `detectors` (named) and the oracle on `tasks` held-out tasks of `sampler`,
/// whose tasks have [`ANNOTATIONS`] annotated views and novel views after them; `on_task` sees
/// progress.
pub fn run(
    detectors: &[(String, &Detector)],
    sampler: &TaskSampler,
    tasks: usize,
    on_task: &mut dyn FnMut(),
) -> Result<OffSurfaceResult, OffSurfaceError> {
    let sigma = sampler
        .config()
        .off_surface_sigma
        .ok_or(OffSurfaceError::OnSurface)?;
    let mut errors: Vec<Errors> = (0..=detectors.len()).map(|_| Errors::default()).collect();
    let mut tasks_per_bin = vec![0; BIN_EDGES_CM.len()];
    const CHUNK: u64 = 16;
    let mut first = EVAL_SEED;
    while first < EVAL_SEED + tasks as u64 {
        let last = (first + CHUNK).min(EVAL_SEED + tasks as u64);
        for task in sampler.sample_many(first..last)? {
            let mesh = sampler
                .mesh(task.mesh)
                .expect("a task's mesh is the sampler's");
            let closest = closest_on_mesh(&task.keypoint, &mesh.positions, &mesh.triangles)
                .expect("validated meshes have triangles");
            let bin = bin_of((task.keypoint - closest).norm());
            tasks_per_bin[bin] += 1;
            let images = task_images(&task)?;
            let novel = &task.views[ANNOTATIONS..];
            for (k, (_, detector)) in detectors.iter().enumerate() {
                let embedding = embed(detector, &images, &task, ANNOTATIONS)?;
                let found = detect_all(detector, &embedding, &images[ANNOTATIONS..])?;
                for (view, d) in novel.iter().zip(&found) {
                    errors[k].push(bin, view.visible, (d.point - view.point).norm());
                }
            }
            for view in novel {
                // Where the closest surface point is seen; it is on the shoe, in front of the
                // camera, so it always projects.
                if let Some(p) = view.camera.project(&(view.world_from_object * closest)) {
                    errors[detectors.len()].push(bin, view.visible, (p.pixel - view.point).norm());
                }
            }
            on_task();
        }
        first = last;
    }
    let mut names: Vec<String> = detectors.iter().map(|(name, _)| name.clone()).collect();
    names.push("closest surface point (oracle)".into());
    Ok(OffSurfaceResult {
        tasks,
        sigma_m: sigma,
        tasks_per_bin,
        methods: errors
            .into_iter()
            .zip(names)
            .map(|(e, name)| e.result(name))
            .collect(),
    })
}

impl OffSurfaceResult {
    /// The figure: RMS error against distance to the surface (bin centres; the open last bin
    /// at 1.5× its edge), one line per method.
    pub fn chart(&self, note: &str) -> Chart {
        let centres: Vec<f64> = BIN_EDGES_CM
            .iter()
            .enumerate()
            .map(|(i, &lo)| match BIN_EDGES_CM.get(i + 1) {
                Some(&hi) => 0.5 * (lo + hi),
                None => 1.5 * lo,
            })
            .collect();
        Chart {
            title: "Off-surface keypoints: error on the novel view by distance to the surface"
                .into(),
            note: note.into(),
            x_label: "distance of the keypoint to the surface (cm, bin centres)".into(),
            y_label: "RMS error, px of 160×120".into(),
            series: self
                .methods
                .iter()
                .map(|m| Series {
                    name: m.name.clone(),
                    points: centres
                        .iter()
                        .zip(&m.by_distance)
                        .filter(|(_, s)| s.count > 0)
                        .map(|(&x, s)| (x, s.rms_px))
                        .collect(),
                })
                .collect(),
            references: Vec::new(),
            // The paper's figure of this experiment gives no numbers.
            paper: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;
    use crate::data::task::TaskConfig;

    #[test]
    fn distances_fall_in_their_bins() {
        assert_eq!(bin_of(0.0), 0);
        assert_eq!(bin_of(0.019), 0);
        assert_eq!(bin_of(0.02), 1);
        assert_eq!(bin_of(0.05), 2);
        assert_eq!(bin_of(0.1), 3);
        assert_eq!(bin_of(0.5), 4);
    }

    #[test]
    fn the_oracle_is_exact_on_the_surface_and_every_method_is_measured() {
        let detector = crate::experiment::test_detector();
        let sampler = |sigma| {
            TaskSampler::new(
                TaskConfig {
                    conditioning_views: ANNOTATIONS,
                    validation_views: 1,
                    off_surface_sigma: sigma,
                    ..TaskConfig::default()
                },
                vec![Split::Eval.shoe(0).1],
            )
            .unwrap()
        };
        assert!(matches!(
            run(&[], &sampler(None), 1, &mut || {}),
            Err(OffSurfaceError::OnSurface)
        ));
        // σ = 0: the keypoints are on the surface, so the closest surface point is the
        // keypoint itself and the oracle's error is nothing.
        let on = run(&[], &sampler(Some(0.0)), 3, &mut || {}).unwrap();
        assert_eq!(on.tasks_per_bin[0], 3);
        assert!(on.methods[0].all.rms_px < 1e-6, "{:?}", on.methods[0].all);
        let mut seen = 0;
        let off = run(
            &[("test".into(), &detector)],
            &sampler(Some(0.08)),
            4,
            &mut || seen += 1,
        )
        .unwrap();
        assert_eq!(seen, 4);
        assert_eq!(off.methods.len(), 2);
        assert_eq!(off.tasks_per_bin.iter().sum::<usize>(), 4);
        for m in &off.methods {
            assert_eq!(m.all.count, 4);
            assert_eq!(m.visible.count + m.occluded.count, 4);
            assert_eq!(m.by_distance.iter().map(|s| s.count).sum::<usize>(), 4);
        }
        assert!(
            off.methods[1].all.rms_px > 0.0,
            "off the surface the oracle misses"
        );
        let dir = tempfile::tempdir().unwrap();
        off.chart("test").draw(&dir.path().join("off.png")).unwrap();
    }
}
