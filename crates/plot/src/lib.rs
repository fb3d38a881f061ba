//! Plots of bgfdi: stacked time-series panels (sensor signals, residuals) with threshold
//! lines and event markers, rendered to SVG or PNG with `plotters`.
//!
//! The principal function is [`render`], drawing a [`Figure`]. Text in PNG files uses the
//! DejaVu Sans font embedded in the binary (no system font needed); SVG files name the
//! font and let the viewer draw it.
//!
//! ```
//! use bgfdi_plot::{render, Figure, Format, Panel, Series};
//! let t: Vec<f64> = (0..100).map(|k| k as f64 / 100.0).collect();
//! let y: Vec<f64> = t.iter().map(|t| (6.0 * t).sin()).collect();
//! let fig = Figure {
//!     title: "demo".into(),
//!     t: &t,
//!     panels: vec![Panel { title: "y".into(), series: vec![Series::new("y", &y)], hlines: vec![(0.5, "threshold".into())] }],
//!     vlines: vec![(0.5, "fault".into())],
//! };
//! let svg = render(&fig, Format::Svg).unwrap();
//! assert!(String::from_utf8(svg).unwrap().contains("<svg"));
//! ```

use plotters::prelude::*;
use plotters::style::FontStyle;
use std::sync::Once;

/// One line of a panel.
pub struct Series<'a> {
    pub label: String,
    pub values: &'a [f64],
}

impl<'a> Series<'a> {
    /// A series with a legend label.
    pub fn new(label: impl Into<String>, values: &'a [f64]) -> Series<'a> {
        Series {
            label: label.into(),
            values,
        }
    }
}

/// A panel: series against time, with horizontal lines (thresholds, drawn red dashed, at
/// `+v` and `-v`).
pub struct Panel<'a> {
    pub title: String,
    pub series: Vec<Series<'a>>,
    pub hlines: Vec<(f64, String)>,
}

/// A figure: panels stacked over a shared time axis, with vertical markers (fault time).
pub struct Figure<'a> {
    pub title: String,
    pub t: &'a [f64],
    pub panels: Vec<Panel<'a>>,
    pub vlines: Vec<(f64, String)>,
}

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Svg,
    Png,
}

impl Format {
    /// From a file extension (`svg`, `png`).
    pub fn from_extension(ext: &str) -> Option<Format> {
        match ext.to_ascii_lowercase().as_str() {
            "svg" => Some(Format::Svg),
            "png" => Some(Format::Png),
            _ => None,
        }
    }
}

/// Why a plot could not be drawn.
#[derive(Debug)]
pub struct PlotError(pub String);

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot draw the plot: {}", self.0)
    }
}

impl std::error::Error for PlotError {}

impl miette::Diagnostic for PlotError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::plot"))
    }
}

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_fonts() {
    REGISTER.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            let _ = plotters::style::register_font("sans-serif", style, FONT);
        }
    });
}

const WIDTH: u32 = 1100;
const PANEL_H: u32 = 210;
const TITLE_H: u32 = 40;

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

/// Min-max decimation to at most `2 * buckets` points, keeping peaks visible.
fn decimate(t: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    if n <= 2 * buckets {
        return (0..n)
            .filter(|&i| y[i].is_finite())
            .map(|i| (t[i], y[i]))
            .collect();
    }
    let mut out = Vec::with_capacity(2 * buckets + 2);
    let per = n as f64 / buckets as f64;
    for b in 0..buckets {
        let lo = (b as f64 * per) as usize;
        let hi = (((b + 1) as f64 * per) as usize).min(n);
        let (mut imin, mut imax) = (lo, lo);
        for i in lo..hi {
            if y[i] < y[imin] {
                imin = i;
            }
            if y[i] > y[imax] {
                imax = i;
            }
        }
        let (a, c) = if imin < imax {
            (imin, imax)
        } else {
            (imax, imin)
        };
        for i in [a, c] {
            if y[i].is_finite() {
                out.push((t[i], y[i]));
            }
        }
    }
    out
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    fig: &Figure,
) -> Result<(), PlotError>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| PlotError(x.to_string());
    root.fill(&WHITE).map_err(e)?;
    let (title, body) = root.split_vertically(TITLE_H);
    title
        .draw_text(
            &fig.title,
            &("sans-serif", 20).into_font().color(&BLACK),
            (12, 10),
        )
        .map_err(e)?;
    let n = fig.panels.len().max(1);
    let areas = body.split_evenly((n, 1));
    let (t0, t1) = match (fig.t.first(), fig.t.last()) {
        (Some(&a), Some(&b)) if b > a => (a, b),
        _ => (0.0, 1.0),
    };
    for (k, (panel, area)) in fig.panels.iter().zip(areas.iter()).enumerate() {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for s in &panel.series {
            for v in s.values.iter().filter(|v| v.is_finite()) {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
        }
        for (v, _) in &panel.hlines {
            lo = lo.min(-v.abs());
            hi = hi.max(v.abs());
        }
        if !lo.is_finite() || !hi.is_finite() {
            lo = -1.0;
            hi = 1.0;
        }
        if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
            let pad = 0.5 * hi.abs().max(1e-12);
            lo -= pad;
            hi += pad;
        }
        let pad = 0.06 * (hi - lo);
        let last = k + 1 == n;
        let mut chart = ChartBuilder::on(area)
            .margin_left(10)
            .margin_right(20)
            .margin_top(6)
            .caption(&panel.title, ("sans-serif", 15))
            .x_label_area_size(if last { 34 } else { 18 })
            .y_label_area_size(80)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))
            .map_err(e)?;
        let mut mesh = chart.configure_mesh();
        mesh.light_line_style(RGBColor(235, 235, 235))
            .label_style(("sans-serif", 12))
            .y_labels(5);
        if last {
            mesh.x_desc("t [s]");
        }
        mesh.draw().map_err(e)?;
        let buckets = (WIDTH as usize).max(200);
        for (j, s) in panel.series.iter().enumerate() {
            let color = COLORS[j % COLORS.len()];
            let pts = decimate(fig.t, s.values, buckets);
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(1)))
                .map_err(e)?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        for (v, label) in &panel.hlines {
            for (sign, lab) in [(1.0, Some(label.clone())), (-1.0, None)] {
                let y = sign * v.abs();
                let series = chart
                    .draw_series(DashedLineSeries::new(
                        vec![(t0, y), (t1, y)],
                        6,
                        4,
                        RED.stroke_width(1),
                    ))
                    .map_err(e)?;
                if let Some(l) = lab {
                    series.label(l).legend(|(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], RED.stroke_width(2))
                    });
                }
            }
        }
        for (tv, label) in &fig.vlines {
            if *tv >= t0 && *tv <= t1 {
                let gray = RGBColor(90, 90, 90);
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(*tv, lo - pad), (*tv, hi + pad)],
                        4,
                        4,
                        gray.stroke_width(1),
                    ))
                    .map_err(e)?
                    .label(label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], gray.stroke_width(1))
                    });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(200, 200, 200))
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Render a figure; returns the file's bytes.
pub fn render(fig: &Figure, format: Format) -> Result<Vec<u8>, PlotError> {
    register_fonts();
    let height = TITLE_H + PANEL_H * fig.panels.len().max(1) as u32;
    match format {
        Format::Svg => {
            let mut s = String::new();
            {
                let root = SVGBackend::with_string(&mut s, (WIDTH, height)).into_drawing_area();
                draw(root, fig)?;
            }
            Ok(s.into_bytes())
        }
        Format::Png => {
            let mut buf = vec![0u8; (WIDTH * height * 3) as usize];
            {
                let root =
                    BitMapBackend::with_buffer(&mut buf, (WIDTH, height)).into_drawing_area();
                draw(root, fig)?;
            }
            let mut out = Vec::new();
            {
                let mut enc = png::Encoder::new(&mut out, WIDTH, height);
                enc.set_color(png::ColorType::Rgb);
                enc.set_depth(png::BitDepth::Eight);
                let mut w = enc.write_header().map_err(|e| PlotError(e.to_string()))?;
                w.write_image_data(&buf)
                    .map_err(|e| PlotError(e.to_string()))?;
            }
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes() {
        let t: Vec<f64> = (0..100_000).map(|k| k as f64).collect();
        let mut y = vec![0.0; 100_000];
        y[51_234] = 7.0;
        y[77_777] = -3.0;
        let d = decimate(&t, &y, 500);
        assert!(d.len() <= 1000);
        assert!(d.iter().any(|p| p.1 == 7.0) && d.iter().any(|p| p.1 == -3.0));
    }

    #[test]
    fn png_has_the_png_signature() {
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 1e-3).collect();
        let y: Vec<f64> = t.iter().map(|t| t * t).collect();
        let fig = Figure {
            title: "t²".into(),
            t: &t,
            panels: vec![Panel {
                title: "y".into(),
                series: vec![Series::new("y", &y)],
                hlines: vec![],
            }],
            vlines: vec![(0.5, "fault".into())],
        };
        let png = render(&fig, Format::Png).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }
}
