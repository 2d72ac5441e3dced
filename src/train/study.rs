//! The learning-efficiency study's figure (`docs/training.md`): held-out error against training
//! wall time, one line per variant, from the `evals.jsonl` logs that `scripts/study` writes.

use std::path::Path;

use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use super::plot::ensure_font;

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

/// Colours of the variants' lines, in order.
const PALETTE: [RGBColor; 6] = [
    RGBColor(220, 50, 40),
    RGBColor(40, 90, 220),
    RGBColor(0, 140, 60),
    RGBColor(200, 120, 0),
    RGBColor(140, 60, 180),
    RGBColor(0, 150, 160),
];

/// Draws each variant's error against minutes, the mean floor (dashed) and `bar_px` (the
/// target, dotted); `note` (the budget and hardware) goes under the title.
pub fn plot_study(
    variants: &[Vec<StudyPoint>],
    bar_px: f64,
    note: &str,
    path: &Path,
) -> Result<(), String> {
    ensure_font();
    let points: Vec<&StudyPoint> = variants.iter().flatten().collect();
    if points.is_empty() {
        return Err("no measurements to plot".into());
    }
    let err = |e: &dyn std::fmt::Display| format!("{}: cannot draw the plot: {e}", path.display());
    let x_max = points.iter().map(|p| p.minutes).fold(1.0, f64::max);
    let floor = points.iter().map(|p| p.floor_rms_px).sum::<f64>() / points.len() as f64;
    let y_max = points
        .iter()
        .map(|p| p.adapt_rms_px.max(p.floor_rms_px))
        .fold(bar_px, f64::max)
        * 1.1;
    let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (top, body) = root.split_vertically(34);
    top.draw(&Text::new(
        note.to_string(),
        (14, 10),
        ("sans-serif", 14).into_font(),
    ))
    .map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&body)
        .caption(
            "Held-out task-adaptation error against training time",
            ("sans-serif", 18),
        )
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..x_max * 1.02, 0f64..y_max)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("training wall time, minutes")
        .y_desc("adapt RMS, px of 160×120")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    for (k, variant) in variants.iter().enumerate() {
        let Some(first) = variant.first() else {
            continue;
        };
        let colour = PALETTE[k % PALETTE.len()];
        let line: Vec<(f64, f64)> = variant
            .iter()
            .map(|p| (p.minutes, p.adapt_rms_px))
            .collect();
        chart
            .draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(first.name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
        chart
            .draw_series(line.iter().map(|&p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| err(&e))?;
    }
    let grey = RGBColor(110, 110, 110);
    let dashed = |y: f64, every: usize| {
        (0..80)
            .filter(move |i| i % every < every / 2)
            .map(move |i| {
                let x0 = x_max * i as f64 / 80.0;
                PathElement::new(vec![(x0, y), (x0 + x_max / 80.0, y)], grey.stroke_width(1))
            })
    };
    chart
        .draw_series(dashed(floor, 4))
        .map_err(|e| err(&e))?
        .label(format!("floor: another task's embedding ({floor:.1} px)"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(1)));
    chart
        .draw_series(dashed(bar_px, 2))
        .map_err(|e| err(&e))?
        .label(format!("the issue's bar ({bar_px} px)"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 6, y)], grey.stroke_width(1)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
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
