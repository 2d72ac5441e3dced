//! Line charts of numbers against a budget or a count (the experiments' figures and the
//! training study's): units on both axes, a legend, the budget note under the title, dashed
//! reference lines (a floor, a bar), and the paper's values marked where it gives them; and the
//! font every plot of the tool draws with.

use std::path::Path;

use plotters::prelude::*;

/// DejaVu Sans (see `assets/DejaVuSans-LICENSE`), embedded so plots need no system fonts.
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font as plotters' "sans-serif" once per process.
pub fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font is valid by construction (it is compiled in).
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One line of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Its legend entry.
    pub name: String,
    /// Points `(x, y)`, in order of x.
    pub points: Vec<(f64, f64)>,
}

/// A horizontal reference line (a floor, the paper's value).
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// Its legend entry.
    pub name: String,
    /// Where it is.
    pub y: f64,
}

/// What a chart shows.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// The line under it: budget, hardware, the paper's scale.
    pub note: String,
    /// x-axis label with its unit.
    pub x_label: String,
    /// y-axis label with its unit.
    pub y_label: String,
    /// The measured lines.
    pub series: Vec<Series>,
    /// Dashed reference lines.
    pub references: Vec<Reference>,
    /// The paper's values as separate points (hollow squares).
    pub paper: Vec<(f64, f64)>,
}

/// Line colours in order: twelve, so that the study's variants each get their own.
const PALETTE: [RGBColor; 12] = [
    RGBColor(220, 50, 40),
    RGBColor(40, 90, 220),
    RGBColor(0, 140, 60),
    RGBColor(200, 120, 0),
    RGBColor(140, 60, 180),
    RGBColor(0, 150, 160),
    RGBColor(120, 80, 40),
    RGBColor(230, 90, 170),
    RGBColor(30, 30, 30),
    RGBColor(150, 170, 0),
    RGBColor(110, 160, 255),
    RGBColor(160, 0, 60),
];

impl Chart {
    /// Draws the chart as a 900×560 PNG at `path`.
    pub fn draw(&self, path: &Path) -> Result<(), String> {
        ensure_font();
        let err = |e: &dyn std::fmt::Display| format!("{}: cannot draw: {e}", path.display());
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .chain(self.paper.iter().map(|p| p.0));
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .chain(self.paper.iter().map(|p| p.1))
            .chain(self.references.iter().map(|r| r.y));
        let (x_min, x_max) = bounds(xs).ok_or_else(|| err(&"nothing to plot"))?;
        let (_, y_max) = bounds(ys.filter(|y| y.is_finite())).unwrap_or((0.0, 1.0));
        let pad = ((x_max - x_min) * 0.04).max(0.5);
        let root = BitMapBackend::new(path, (900, 560)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        // The note (budget, data) in as many lines as it needs at 13 px, about 105 characters
        // of 900 px each.
        let note = wrap(&self.note, 105);
        let (top, body) = root.split_vertically(10 + 17 * note.len() as u32);
        for (line, text) in note.iter().enumerate() {
            top.draw(&Text::new(
                text.clone(),
                (14, 6 + 17 * line as i32),
                ("sans-serif", 13).into_font(),
            ))
            .map_err(|e| err(&e))?;
        }
        let mut chart = ChartBuilder::on(&body)
            .caption(&self.title, ("sans-serif", 18))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x_min - pad..x_max + pad, 0f64..(y_max * 1.15).max(1e-9))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(&e))?;
        for (k, s) in self.series.iter().enumerate() {
            let colour = PALETTE[k % PALETTE.len()];
            let points: Vec<(f64, f64)> = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
                .map_err(|e| err(&e))?
                .label(s.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(|e| err(&e))?;
        }
        let grey = RGBColor(110, 110, 110);
        let (left, width) = (x_min - pad, x_max - x_min + 2.0 * pad);
        for (k, r) in self.references.iter().enumerate() {
            let every = 2 + 2 * (k % 3);
            let y = r.y;
            chart
                .draw_series(
                    (0..80)
                        .filter(move |i| i % every < every / 2)
                        .map(move |i| {
                            let x0 = left + width * i as f64 / 80.0;
                            PathElement::new(
                                vec![(x0, y), (x0 + width / 80.0, y)],
                                grey.stroke_width(1),
                            )
                        }),
                )
                .map_err(|e| err(&e))?
                .label(r.name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], grey.stroke_width(1))
                });
        }
        if !self.paper.is_empty() {
            chart
                .draw_series(
                    self.paper
                        .iter()
                        .map(|&p| Cross::new(p, 7, BLACK.stroke_width(3))),
                )
                .map_err(|e| err(&e))?
                .label("the paper")
                .legend(|(x, y)| Cross::new((x + 9, y), 5, BLACK.stroke_width(2)));
        }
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
}

/// `text` in lines of at most `width` characters, broken at spaces (a word longer than a line
/// gets a line of its own).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut rest = text;
    while rest.chars().count() > width {
        let cut = rest
            .char_indices()
            .take_while(|(i, _)| rest[..*i].chars().count() <= width)
            .filter(|(_, c)| *c == ' ')
            .map(|(i, _)| i)
            .last()
            .unwrap_or(rest.len());
        lines.push(rest[..cut].to_string());
        rest = rest[cut..].trim_start();
    }
    if !rest.is_empty() || lines.is_empty() {
        lines.push(rest.to_string());
    }
    lines
}

/// Smallest and largest finite value, if any.
fn bounds(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((f64::min(lo, v), f64::max(hi, v))),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_draws_and_an_empty_one_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("c.png");
        let chart = Chart {
            title: "t".into(),
            note: "n".into(),
            x_label: "annotations".into(),
            y_label: "RMS, px".into(),
            series: vec![Series {
                name: "a".into(),
                points: vec![(1.0, 9.0), (2.0, 7.5), (3.0, f64::NAN)],
            }],
            references: vec![Reference {
                name: "floor".into(),
                y: 20.0,
            }],
            paper: vec![(3.0, 3.9)],
        };
        chart.draw(&png).unwrap();
        assert_eq!(image::image_dimensions(&png).unwrap(), (900, 560));
        let empty = Chart {
            series: vec![],
            paper: vec![],
            ..chart
        };
        assert!(empty.draw(&png).unwrap_err().contains("nothing to plot"));
    }

    #[test]
    fn long_notes_wrap_at_a_space() {
        assert_eq!(wrap("short", 10), vec!["short"]);
        assert_eq!(wrap("aaaa bbbb cccc", 10), vec!["aaaa bbbb", "cccc"]);
        assert_eq!(wrap("abcdefghijklmno", 10), vec!["abcdefghijklmno"]);
        assert_eq!(
            wrap("aaaa bbbb cccc dddd eeee", 10),
            vec!["aaaa bbbb", "cccc dddd", "eeee"]
        );
    }
}
