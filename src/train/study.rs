//! The learning-efficiency study's figure (`docs/training.md`): held-out error against training
//! wall time, one line per variant, from the `evals.jsonl` logs that `scripts/study` writes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::chart::{Chart, Reference, Series};

/// One measurement of a variant: its newest weights after `minutes` of training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyPoint {
    /// The variant.
    pub name: String,
    /// Training wall time so far, minutes.
    pub minutes: f64,
    /// Optimiser steps so far.
    pub step: u64,
    /// Task-adaptation RMS error on the held-out tasks, pixels of 160×120.
    pub adapt_rms_px: f64,
    /// Its median.
    pub median_px: f64,
    /// The same views decoded with another task's embedding: the floor to beat.
    pub floor_rms_px: f64,
}

/// Reads an `evals.jsonl` log; `file` names it in errors.
pub fn read_study(file: &str, text: &str) -> Result<Vec<StudyPoint>, String> {
    text.lines()
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| {
            serde_json::from_str(line).map_err(|e| format!("{file}: line {}: {e}", i + 1))
        })
        .collect()
}

/// Draws each variant's error against minutes, the mean floor and `bar_px` (the target) as
/// dashed lines; `note` (the budget and hardware) goes under the title.
pub fn plot_study(
    variants: &[Vec<StudyPoint>],
    bar_px: f64,
    note: &str,
    path: &Path,
) -> Result<(), String> {
    let points: Vec<&StudyPoint> = variants.iter().flatten().collect();
    if points.is_empty() {
        return Err("no measurements to plot".into());
    }
    let floor = points.iter().map(|p| p.floor_rms_px).sum::<f64>() / points.len() as f64;
    Chart {
        title: "Held-out task-adaptation error against training time".into(),
        note: note.into(),
        x_label: "training wall time, minutes".into(),
        y_label: "adapt RMS, px of 160×120".into(),
        series: variants
            .iter()
            .filter_map(|v| {
                Some(Series {
                    name: v.first()?.name.clone(),
                    points: v.iter().map(|p| (p.minutes, p.adapt_rms_px)).collect(),
                })
            })
            .collect(),
        references: vec![
            Reference {
                name: format!("floor: another task's embedding ({floor:.1} px)"),
                y: floor,
            },
            Reference {
                name: format!("the issue's bar ({bar_px} px)"),
                y: bar_px,
            },
        ],
        paper: Vec::new(),
    }
    .draw(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOG: &str = r#"{"name":"a","minutes":5,"step":200,"adapt_rms_px":20.5,"median_px":15.0,"floor_rms_px":29.0}

{"name":"a","minutes":10,"step":410,"adapt_rms_px":14.0,"median_px":9.0,"floor_rms_px":29.5}
"#;

    #[test]
    fn a_log_reads_and_plots() {
        let a = read_study("a.jsonl", LOG).unwrap();
        assert_eq!(a.len(), 2);
        assert_eq!((a[1].minutes, a[1].step), (10.0, 410));
        let mut b = a.clone();
        for p in &mut b {
            p.name = "b".into();
            p.adapt_rms_px -= 3.0;
        }
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("study.png");
        plot_study(&[a, b], 6.0, "2 cores", &png).unwrap();
        assert_eq!(image::image_dimensions(&png).unwrap(), (900, 560));
        assert!(plot_study(&[], 6.0, "", &png).is_err());
    }

    #[test]
    fn a_bad_line_is_named() {
        let e = read_study("x.jsonl", "{\"name\":\"a\"}\n").unwrap_err();
        assert!(e.starts_with("x.jsonl: line 1: missing field"), "{e}");
    }
}
