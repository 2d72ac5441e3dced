//! Training curves as a PNG (plotters), redrawn from the metrics log at every checkpoint.

use std::path::Path;

use plotters::prelude::*;

use super::metrics::StepMetrics;
use crate::chart::ensure_font;

/// Mean over a trailing window, so noisy per-batch losses show a trend.
fn smoothed(values: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(values.len());
    let mut sum = 0.0;
    for (i, v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// Draws the loss terms (smoothed, log scale) and the learning rate against the step.
pub fn plot_curves(metrics: &[StepMetrics], title: &str, path: &Path) -> Result<(), String> {
    ensure_font();
    if metrics.is_empty() {
        return Err("no metrics to plot yet".into());
    }
    let err = |e: &dyn std::fmt::Display| format!("{}: cannot draw the plot: {e}", path.display());
    let root = BitMapBackend::new(path, (1100, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (left, right) = root.split_horizontally(720);
    let steps: Vec<f64> = metrics.iter().map(|m| m.step as f64).collect();
    let x_max = steps.last().copied().unwrap_or(1.0).max(1.0);
    let window = (metrics.len() / 50).max(1);
    let series: [(&str, Vec<f64>, RGBColor); 4] = [
        (
            "L_adapt",
            metrics.iter().map(|m| m.adapt as f64).collect(),
            RED,
        ),
        (
            "L_auto-enc",
            metrics.iter().map(|m| m.autoenc as f64).collect(),
            BLUE,
        ),
        (
            "L_seg",
            metrics.iter().map(|m| m.segmentation as f64).collect(),
            RGBColor(0, 140, 0),
        ),
        (
            "L_loc (σ)",
            metrics.iter().map(|m| m.location as f64).collect(),
            RGBColor(140, 0, 160),
        ),
    ];
    let positive = series
        .iter()
        .flat_map(|(_, v, _)| v.iter().copied())
        .filter(|v| *v > 0.0 && v.is_finite());
    let (lo, hi) = positive.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo <= hi {
        (lo * 0.8, hi * 1.25)
    } else {
        (1e-3, 1.0)
    };
    let mut chart = ChartBuilder::on(&left)
        .caption(
            format!("{title}: loss (mean of {window} steps)"),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(0f64..x_max, (lo..hi).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    for (name, values, colour) in &series {
        if values.iter().all(|v| *v <= 0.0) {
            continue;
        }
        let line: Vec<(f64, f64)> = steps
            .iter()
            .copied()
            .zip(smoothed(values, window))
            .filter(|(_, v)| *v > 0.0)
            .collect();
        chart
            .draw_series(LineSeries::new(line, colour.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;

    let lrs: Vec<f64> = metrics.iter().map(|m| m.lr).collect();
    let (lr_lo, lr_hi) = lrs
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    let mut lr_chart = ChartBuilder::on(&right)
        .caption("learning rate", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..x_max, (lr_lo * 0.8..lr_hi * 1.25).log_scale())
        .map_err(|e| err(&e))?;
    lr_chart
        .configure_mesh()
        .x_desc("step")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    lr_chart
        .draw_series(LineSeries::new(
            steps.iter().copied().zip(lrs),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_is_a_trailing_mean() {
        assert_eq!(smoothed(&[1.0, 3.0, 5.0, 7.0], 2), vec![1.0, 2.0, 4.0, 6.0]);
    }

    #[test]
    fn writes_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curves.png");
        let metrics: Vec<StepMetrics> = (0..40)
            .map(|s| StepMetrics {
                step: s,
                lr: 1e-4 * 0.95f64.powi(s as i32),
                adapt: 5.0 / (1.0 + s as f32),
                autoenc: 8.0 / (1.0 + s as f32),
                segmentation: 0.6,
                visibility: 0.0,
                location: 3.0,
                total: 0.0,
                tasks_per_s: 3.0,
                elapsed_s: s as f64,
            })
            .collect();
        plot_curves(&metrics, "test", &path).unwrap();
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), (1100, 420));
        assert!(plot_curves(&[], "test", &path).is_err());
    }
}
