//! PNG line plots with shaded intervals (plotters, bitmap backend). Text needs a TTF
//! font: the first DejaVu/Liberation sans found in the usual system folders.

use anyhow::{anyhow, bail, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers the sans-serif font plot labels need (once), or says which to install.
pub fn ensure_font() -> Result<()> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    if !ok {
        bail!("no TTF font for plot labels in {FONT_PATHS:?}; install fonts-dejavu-core");
    }
    Ok(())
}

/// One line: x values, y values, and an optional band (lower, upper).
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub band: Option<(Vec<f64>, Vec<f64>)>,
    /// Draw points instead of a line.
    pub points: bool,
    /// Colour index (default: the series' position), to give related series one colour.
    pub color: Option<usize>,
}

pub struct Plot<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub log_y: bool,
}

fn color(i: usize) -> RGBColor {
    // matplotlib's tab10: three runs of three readings (go1 curves) get nine colours.
    const C: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    C[i % C.len()]
}

pub fn line_plot(path: &Path, plot: &Plot, series: &[Series]) -> Result<()> {
    ensure_font()?;
    let all = |f: &dyn Fn(&Series) -> Vec<f64>| series.iter().flat_map(f).filter(|v| v.is_finite()).collect::<Vec<_>>();
    let xs = all(&|s| s.x.clone());
    let ys = all(&|s| {
        let mut v = s.y.clone();
        if let Some((lo, hi)) = &s.band {
            v.extend(lo.iter().chain(hi));
        }
        v
    });
    if xs.is_empty() || ys.is_empty() {
        bail!("nothing to plot in {}", path.display());
    }
    let (x0, x1) = (xs.iter().cloned().fold(f64::MAX, f64::min), xs.iter().cloned().fold(f64::MIN, f64::max));
    let (mut y0, mut y1) = (ys.iter().cloned().fold(f64::MAX, f64::min), ys.iter().cloned().fold(f64::MIN, f64::max));
    if plot.log_y {
        y0 = y0.max(1e-4);
        y1 = y1.max(y0 * 10.0);
    } else {
        let pad = (y1 - y0).abs().max(1e-6) * 0.05;
        (y0, y1) = (y0 - pad, y1 + pad);
    }
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let err = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut builder = ChartBuilder::on(&root);
    builder.caption(plot.title, ("sans-serif", 22)).margin(15).x_label_area_size(45).y_label_area_size(70);
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(plot.x_label)
                .y_desc(plot.y_label)
                .x_label_formatter(&|v| short(*v))
                .y_label_formatter(&|v| short(*v))
                .draw()
                .map_err(|e| err(&e))?;
            for (i, s) in series.iter().enumerate() {
                let c = color(s.color.unwrap_or(i));
                if let Some((lo, hi)) = &s.band {
                    let mut poly: Vec<(f64, f64)> = s.x.iter().cloned().zip(hi.iter().cloned()).collect();
                    poly.extend(s.x.iter().cloned().zip(lo.iter().cloned()).rev());
                    let poly: Vec<(f64, f64)> =
                        poly.into_iter().map(|(x, y)| (x, if plot.log_y { y.max(y0) } else { y })).collect();
                    chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18)))).map_err(|e| err(&e))?;
                }
                let pts: Vec<(f64, f64)> =
                    s.x.iter().cloned().zip(s.y.iter().cloned()).filter(|(_, y)| y.is_finite()).collect();
                let drawn = if s.points {
                    chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled()))).map_err(|e| err(&e))?
                } else {
                    chart.draw_series(LineSeries::new(pts, c.stroke_width(2))).map_err(|e| err(&e))?
                };
                drawn
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| err(&e))?;
        }};
    }
    if plot.log_y {
        draw!(builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(|e| err(&e))?);
    } else {
        draw!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(&e))?);
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// An axis label without float noise: 0.6 rather than 0.6000000000000001.
fn short(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{}", (v * 100.0).round() / 100.0)
    } else {
        let digits = (-a.log10()).ceil() as usize + 1;
        format!("{v:.digits$}").trim_end_matches('0').trim_end_matches('.').to_string()
    }
}
