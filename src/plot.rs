//! Every plot eel draws, as SVG text, with the `plotters` crate (its SVG backend: text is
//! written as SVG `<text>`, so no font files are needed to build or to draw): line plots
//! with ticked, labelled axes (linear or log10), the two-panel convergence plot of an
//! optimization history, and heat maps with a colour bar. Values that are not finite (or
//! not positive on a log axis) are left out of a line, never drawn.
//!
//! ```
//! use eel::plot::{Series, line_plot};
//! let s = Series::new("x²", (0..5).map(|i| (i as f64, (i * i) as f64)).collect());
//! let svg = line_plot("squares", "x", "y", &[s], false).unwrap();
//! assert!(svg.contains("squares") && svg.contains("<text"));
//! ```

use plotters::coord::Shift;
use plotters::prelude::*;

/// The size of every plot (pixels).
pub const SIZE: (u32, u32) = (800, 520);

/// The colours of successive series (matplotlib's "tab10").
pub const PALETTE: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x94, 0x67, 0xbd),
    RGBColor(0x8c, 0x56, 0x4b),
];

/// One line of a line plot: a label for the legend and its points.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// The points `(x, y)`, in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Draw a marker at each point as well as the line.
    pub markers: bool,
}

impl Series {
    /// A series with markers.
    pub fn new(label: &str, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.to_string(),
            points,
            markers: true,
        }
    }
}

/// A drawing error of the backend, as text.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw the plot: {0}")]
pub struct PlotError(String);

fn err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError(format!("{e:?}"))
}

/// The range of the finite values (positive ones when `log`), widened when empty or flat.
fn range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return if log { (1e-12, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (l, h) = (lo.log10().floor(), hi.log10().ceil());
        let h = if h <= l { l + 1.0 } else { h };
        (10f64.powf(l), 10f64.powf(h))
    } else if hi > lo {
        let pad = 0.05 * (hi - lo);
        (lo - pad, hi + pad)
    } else {
        let pad = if lo == 0.0 { 1.0 } else { 0.05 * lo.abs() };
        (lo - pad, hi + pad)
    }
}

/// A tick label: short, in scientific notation when the value is large or small.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.1e}");
        s.replace(".0e", "e")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

/// A tick value that is zero but for rounding (relative to the axis span) is zero.
fn snap(v: f64, span: f64) -> f64 {
    if v.abs() < 1e-9 * span.abs() { 0.0 } else { v }
}

/// Draws `series` into `area` with ticked axes and labels.
fn draw_lines(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<(), PlotError> {
    let (x0, x1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.0)),
        false,
    );
    let (y0, y1) = range(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
        log_y,
    );
    let (sx, sy) = (x1 - x0, y1 - y0);
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && (!log_y || p.1 > 0.0);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(72);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .x_label_formatter(&|v| tick_label(snap(*v, sx)))
                .y_label_formatter(&|v| tick_label(if log_y { *v } else { snap(*v, sy) }))
                .label_style(("sans-serif", 13))
                .axis_desc_style(("sans-serif", 15))
                .light_line_style(RGBColor(235, 235, 235))
                .bold_line_style(RGBColor(215, 215, 215))
                .draw()
                .map_err(err)?;
            for (k, s) in series.iter().enumerate() {
                let color = PALETTE[k % PALETTE.len()];
                let pts: Vec<(f64, f64)> = s.points.iter().filter(keep).copied().collect();
                chart
                    .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                    .map_err(err)?
                    .label(s.label.clone())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                if s.markers {
                    chart
                        .draw_series(pts.iter().map(|p| Circle::new(*p, 3, color.filled())))
                        .map_err(err)?;
                }
            }
            if series.len() > 1 || series.iter().any(|s| !s.label.is_empty()) {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(200, 200, 200))
                    .label_font(("sans-serif", 13))
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(err)?;
            }
        }};
    }
    if log_y {
        body!(
            builder
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(err)?
        );
    } else {
        body!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?);
    }
    Ok(())
}

/// A line plot of `series` against a linear x axis; the y axis is log10 when `log_y`.
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> Result<String, PlotError> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        draw_lines(&root, title, x_label, y_label, series, log_y)?;
        root.present().map_err(err)?;
    }
    Ok(out)
}

/// The convergence plot of an optimization history: the objective against the iteration
/// (top, linear) and the optimality and feasibility measures (bottom, log10).
/// `iterations`, `f`, `optimality` and `feasibility` have one entry per iterate.
pub fn convergence(
    title: &str,
    iterations: &[f64],
    f: &[f64],
    optimality: &[f64],
    feasibility: &[f64],
) -> Result<String, PlotError> {
    let zip = |v: &[f64]| -> Vec<(f64, f64)> {
        iterations.iter().copied().zip(v.iter().copied()).collect()
    };
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (SIZE.0, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(360);
        let fs = Series {
            label: "objective".into(),
            points: zip(f),
            markers: iterations.len() <= 60,
        };
        draw_lines(&top, title, "iteration", "objective (scaled)", &[fs], false)?;
        let opt = Series {
            label: "optimality".into(),
            points: zip(optimality),
            markers: iterations.len() <= 60,
        };
        let feas = Series {
            label: "feasibility".into(),
            points: zip(feasibility),
            markers: iterations.len() <= 60,
        };
        draw_lines(
            &bottom,
            "optimality and feasibility",
            "iteration",
            "scaled measure (log)",
            &[opt, feas],
            true,
        )?;
        root.present().map_err(err)?;
    }
    Ok(out)
}

/// The viridis colour map at `t` in [0, 1] (piecewise linear through 6 of its colours).
pub fn viridis(t: f64) -> RGBColor {
    const C: [(f64, f64, f64); 6] = [
        (68.0, 1.0, 84.0),
        (65.0, 68.0, 135.0),
        (42.0, 120.0, 142.0),
        (34.0, 168.0, 132.0),
        (122.0, 209.0, 81.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = t * (C.len() - 1) as f64;
    let k = (s.floor() as usize).min(C.len() - 2);
    let u = s - k as f64;
    let mix = |a: f64, b: f64| (a + (b - a) * u).round() as u8;
    RGBColor(
        mix(C[k].0, C[k + 1].0),
        mix(C[k].1, C[k + 1].1),
        mix(C[k].2, C[k + 1].2),
    )
}

/// Cell edges around grid values: midpoints between neighbours, half a step outside.
fn edges(v: &[f64]) -> Vec<f64> {
    match v.len() {
        0 => vec![0.0, 1.0],
        1 => vec![v[0] - 0.5, v[0] + 0.5],
        n => {
            let mut e = Vec::with_capacity(n + 1);
            e.push(v[0] - 0.5 * (v[1] - v[0]));
            for k in 0..n - 1 {
                e.push(0.5 * (v[k] + v[k + 1]));
            }
            e.push(v[n - 1] + 0.5 * (v[n - 1] - v[n - 2]));
            e
        }
    }
}

/// A heat map of `z[j][i]` at `(xs[i], ys[j])` (a cell per value; a missing or
/// non-finite value is a grey cell), with a colour bar labelled `z_label`.
pub fn heat_map(
    title: &str,
    x_label: &str,
    y_label: &str,
    z_label: &str,
    xs: &[f64],
    ys: &[f64],
    z: &[Vec<f64>],
) -> Result<String, PlotError> {
    let (ex, ey) = (edges(xs), edges(ys));
    let (xa, xb) = (ex[0].min(ex[ex.len() - 1]), ex[0].max(ex[ex.len() - 1]));
    let (ya, yb) = (ey[0].min(ey[ey.len() - 1]), ey[0].max(ey[ey.len() - 1]));
    let (z0, z1) = range(z.iter().flatten().copied(), false);
    let norm = |v: f64| (v - z0) / (z1 - z0);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (main, bar) = root.split_horizontally(SIZE.0 - 130);
        let mut chart = ChartBuilder::on(&main)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(72)
            .build_cartesian_2d(xa..xb, ya..yb)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&|v| tick_label(snap(*v, xb - xa)))
            .y_label_formatter(&|v| tick_label(snap(*v, yb - ya)))
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        let mut cells = Vec::new();
        for j in 0..ys.len() {
            for i in 0..xs.len() {
                let v = z.get(j).and_then(|r| r.get(i)).copied().unwrap_or(f64::NAN);
                let color = if v.is_finite() {
                    viridis(norm(v))
                } else {
                    RGBColor(190, 190, 190)
                };
                cells.push(Rectangle::new(
                    [(ex[i], ey[j]), (ex[i + 1], ey[j + 1])],
                    color.filled(),
                ));
            }
        }
        chart.draw_series(cells).map_err(err)?;
        // The colour bar: 64 bands from z0 to z1 with its own ticked axis.
        let mut cb = ChartBuilder::on(&bar)
            .margin_top(40)
            .margin_bottom(56)
            .margin_right(8)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..1.0, z0..z1)
            .map_err(err)?;
        cb.configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_desc(z_label)
            .y_label_formatter(&|v| tick_label(snap(*v, z1 - z0)))
            .label_style(("sans-serif", 12))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        let n = 64;
        cb.draw_series((0..n).map(|k| {
            let a = z0 + (z1 - z0) * k as f64 / n as f64;
            let b = z0 + (z1 - z0) * (k + 1) as f64 / n as f64;
            Rectangle::new(
                [(0.0, a), (1.0, b)],
                viridis((k as f64 + 0.5) / n as f64).filled(),
            )
        }))
        .map_err(err)?;
        root.present().map_err(err)?;
    }
    Ok(out)
}
