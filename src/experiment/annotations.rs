//! The paper's "Number of Annotations" experiment (appendix): the error on novel views as the
//! number of annotated views grows, with no retraining. The paper samples 16 annotated and 4
//! novel views per point and embeds 1–16 of the annotated ones; here each task has
//! [`MAX_ANNOTATIONS`] annotated views and one novel view, and every count embeds the first
//! `L` of the same annotated views and is measured on the same novel view, so the counts
//! differ only in the annotations. The autoencoder setting decodes the `L` annotated views
//! themselves.

use serde::Serialize;

use crate::data::task::TaskSampler;
use crate::detect::Detector;
use crate::eval::{EVAL_SEED, ErrorStats, EvalError, detect_all, embed, task_images};

use crate::chart::{Chart, Reference, Series};

/// The annotation counts measured.
pub const COUNTS: [usize; 5] = [1, 2, 3, 5, 8];
/// Annotated views per task: the largest count.
pub const MAX_ANNOTATIONS: usize = 8;

/// One annotation count's errors.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CountResult {
    /// Annotated views embedded (L).
    pub annotations: usize,
    /// The novel view, pixels of 160×120.
    pub adapt: ErrorStats,
    /// The L annotated views decoded with their own embedding.
    pub autoenc: ErrorStats,
}

/// The experiment's numbers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnnotationsResult {
    /// Tasks measured (each count on the same tasks).
    pub tasks: usize,
    /// One entry per count, in [`COUNTS`] order.
    pub counts: Vec<CountResult>,
    /// The novel views decoded with the previous task's 3-annotation embedding: the error of
    /// a detector that ignores the annotation.
    pub floor: ErrorStats,
}

/// Measures `detector` on `tasks` tasks of `sampler`, whose tasks must have
/// [`MAX_ANNOTATIONS`] conditioning views and one novel view; `on_task` sees progress.
pub fn run(
    detector: &Detector,
    sampler: &TaskSampler,
    tasks: usize,
    on_task: &mut dyn FnMut(),
) -> Result<AnnotationsResult, EvalError> {
    let config = sampler.config();
    assert_eq!(
        (config.conditioning_views, config.validation_views),
        (MAX_ANNOTATIONS, 1),
        "the annotations experiment draws 8 annotated views and 1 novel view per task"
    );
    let mut adapt = vec![Vec::new(); COUNTS.len()];
    let mut autoenc = vec![Vec::new(); COUNTS.len()];
    let mut floor = Vec::new();
    let mut previous: Option<Vec<f32>> = None;
    const CHUNK: u64 = 16;
    let mut first = EVAL_SEED;
    while first < EVAL_SEED + tasks as u64 {
        let last = (first + CHUNK).min(EVAL_SEED + tasks as u64);
        for task in sampler.sample_many(first..last)? {
            let images = task_images(&task)?;
            let novel = &task.views[MAX_ANNOTATIONS];
            for (k, &count) in COUNTS.iter().enumerate() {
                let embedding = embed(detector, &images, &task, count)?;
                let mut shown: Vec<_> = images[..count].to_vec();
                shown.push(images[MAX_ANNOTATIONS].clone());
                let found = detect_all(detector, &embedding, &shown)?;
                for (view, d) in task.views[..count].iter().zip(&found) {
                    autoenc[k].push((d.point - view.point).norm());
                }
                adapt[k].push((found[count].point - novel.point).norm());
                if count == 3
                    && let Some(prev) = previous.replace(embedding)
                {
                    let wrong = detect_all(detector, &prev, &images[MAX_ANNOTATIONS..])?;
                    floor.push((wrong[0].point - novel.point).norm());
                }
            }
            on_task();
        }
        first = last;
    }
    Ok(AnnotationsResult {
        tasks,
        counts: COUNTS
            .iter()
            .zip(adapt.into_iter().zip(autoenc))
            .map(|(&annotations, (a, e))| CountResult {
                annotations,
                adapt: ErrorStats::of(a),
                autoenc: ErrorStats::of(e),
            })
            .collect(),
        floor: ErrorStats::of(floor),
    })
}

impl AnnotationsResult {
    /// The figure: RMS error against the number of annotations, both settings and the floor.
    pub fn chart(&self, note: &str) -> Chart {
        let line = |name: &str, pick: fn(&CountResult) -> f64| Series {
            name: name.into(),
            points: self
                .counts
                .iter()
                .map(|c| (c.annotations as f64, pick(c)))
                .collect(),
        };
        Chart {
            title: "Error on the novel view against the number of annotations".into(),
            note: note.into(),
            x_label: "annotated views averaged into the embedding (L)".into(),
            y_label: "RMS error, px of 160×120".into(),
            series: vec![
                line("task adaptation (novel view)", |c| c.adapt.rms_px),
                line("task adaptation, median", |c| c.adapt.median_px),
                line("autoencoder (annotated views)", |c| c.autoenc.rms_px),
            ],
            references: vec![Reference {
                name: format!(
                    "floor: another task's embedding ({:.1} px)",
                    self.floor.rms_px
                ),
                y: self.floor.rms_px,
            }],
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
    fn every_count_is_measured_on_the_same_novel_views() {
        let detector = crate::experiment::test_detector();
        let sampler = TaskSampler::new(
            TaskConfig {
                conditioning_views: MAX_ANNOTATIONS,
                validation_views: 1,
                ..TaskConfig::default()
            },
            vec![Split::Eval.shoe(0).1],
        )
        .unwrap();
        let mut seen = 0;
        let result = run(&detector, &sampler, 3, &mut || seen += 1).unwrap();
        assert_eq!(seen, 3);
        assert_eq!(result.counts.len(), COUNTS.len());
        for c in &result.counts {
            assert_eq!(c.adapt.count, 3);
            assert_eq!(c.autoenc.count, 3 * c.annotations);
            assert!(c.adapt.rms_px.is_finite());
        }
        assert_eq!(result.floor.count, 2);
        let dir = tempfile::tempdir().unwrap();
        result
            .chart("test")
            .draw(&dir.path().join("a.png"))
            .unwrap();
    }
}
