//! Every plot eel draws, as SVG text, with the `plotters` crate (its SVG backend: text is
//! written as SVG `<text>`, so no font files are needed to build or to draw): line plots
//! with ticked, labelled axes (linear or log10), alone or as side-by-side [`panels`], the
//! two-panel convergence plot of an optimization history, heat maps with a colour bar,
//! the cross-section overlay of [`sections`] (millimetre axes at equal aspect) and a
//! beam's [`centerline`] over a period. Values that are not finite (or not positive on a
//! log axis) are left out of a line, never drawn.
//!
//! The building blocks are public for pictures drawn elsewhere (the robot example's top
//! and side views): [`aspect_chart`] (a chart whose ranges are widened so one unit spans
//! the same pixels on both axes, or a stated multiple), [`axes`] (ticked, labelled axes
//! in the common style), [`legend`] (rows of coloured lines and labels), [`colour_bar`],
//! and the colour maps [`viridis`] and [`blue_white_red`].
//!
//! ```
//! use eel::plot::{Series, line_plot};
//! let s = Series::new("x²", (0..5).map(|i| (i as f64, (i * i) as f64)).collect());
//! let svg = line_plot("squares", "x", "y", &[s], false).unwrap();
//! assert!(svg.contains("squares") && svg.contains("<text"));
//! ```

use eel_stdlib::geometry::export::Outline;
use plotters::coord::Shift;
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::types::RangedCoordf64;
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
        colour_bar(&bar, z0, z1, z_label, viridis)?;
        root.present().map_err(err)?;
    }
    Ok(out)
}

/// Draws a vertical colour bar filling `area`: `map(t)` for `t` from 0 (at `lo`) to 1 (at
/// `hi`) in 64 bands, with a ticked axis labelled `label` on its left.
pub fn colour_bar(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    lo: f64,
    hi: f64,
    label: &str,
    map: impl Fn(f64) -> RGBColor,
) -> Result<(), PlotError> {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let mut cb = ChartBuilder::on(area)
        .margin_top(40)
        .margin_bottom(56)
        .margin_right(8)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(err)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(label)
        .y_label_formatter(&|v| tick_label(snap(*v, hi - lo)))
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    let n = 64;
    cb.draw_series((0..n).map(|k| {
        let a = lo + (hi - lo) * k as f64 / n as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / n as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            map((k as f64 + 0.5) / n as f64).filled(),
        )
    }))
    .map_err(err)?;
    Ok(())
}

/// A diverging colour map at `t` in [0, 1]: blue at 0, white at 1/2, red at 1.
pub fn blue_white_red(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        2.0 * t.clamp(0.0, 1.0) - 1.0
    } else {
        0.0
    };
    let c = |v: f64| (255.0 * v).round() as u8;
    if t < 0.0 {
        RGBColor(c(1.0 + t), c(1.0 + t), 255)
    } else {
        RGBColor(255, c(1.0 - t), c(1.0 - t))
    }
}

/// A chart of [`aspect_chart`]: `f64` coordinates on both axes.
pub type Chart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The margins, caption and label areas of every chart of [`aspect_chart`].
fn aspect_builder<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    title: &str,
) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut b = ChartBuilder::on(area);
    b.margin(12).x_label_area_size(44).y_label_area_size(64);
    if !title.is_empty() {
        b.caption(title, ("sans-serif", 16));
    }
    b
}

/// A chart on `area` (caption `title`, none when empty) whose ranges contain `x` and `y`,
/// each widened about its centre so that a unit of y spans `y_scale` times the pixels of
/// a unit of x: `y_scale = 1` is equal aspect (a circle is drawn round). An axis runs
/// right to left (or top to bottom) when its range is given reversed, `x.0 > x.1`.
/// Draw its axes with [`axes`].
pub fn aspect_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    title: &str,
    x: (f64, f64),
    y: (f64, f64),
    y_scale: f64,
) -> Result<Chart<'a, 'b>, PlotError> {
    // The plotting area's pixels, from the same layout on a scratch drawing.
    let (pw, ph) = {
        let mut scratch = String::new();
        let a = SVGBackend::with_string(&mut scratch, area.dim_in_pixel()).into_drawing_area();
        let c = aspect_builder(&a, title)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .map_err(err)?;
        let (w, h) = c.plotting_area().dim_in_pixel();
        (f64::from(w.max(1)), f64::from(h.max(1)))
    };
    let y_scale = if y_scale.is_finite() && y_scale > 0.0 {
        y_scale
    } else {
        1.0
    };
    let fix = |(a, b): (f64, f64)| -> (f64, f64) {
        if !(a.is_finite() && b.is_finite()) {
            (0.0, 1.0)
        } else if a == b {
            let pad = if a == 0.0 { 1.0 } else { 0.05 * a.abs() };
            (a - pad, b + pad)
        } else {
            (a, b)
        }
    };
    let (x, y) = (fix(x), fix(y));
    let (dx, dy) = ((x.1 - x.0).abs(), (y.1 - y.0).abs());
    // Pixels per unit of x, the largest at which both ranges fit.
    let k = (pw / dx).min(ph / (dy * y_scale));
    let widen = |(a, b): (f64, f64), span: f64| {
        let (c, h) = (0.5 * (a + b), 0.5 * span);
        if a <= b {
            (c - h, c + h)
        } else {
            (c + h, c - h)
        }
    };
    let (x0, x1) = widen(x, pw / k);
    let (y0, y1) = widen(y, ph / (k * y_scale));
    aspect_builder(area, title)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)
}

/// Draws the ticked, labelled axes and a light grid of `chart` in the style of every plot
/// (a grid line at each tick and one between).
pub fn axes(chart: &mut Chart<'_, '_>, x_label: &str, y_label: &str) -> Result<(), PlotError> {
    let (xr, yr) = (chart.x_range(), chart.y_range());
    let (sx, sy) = (xr.end - xr.start, yr.end - yr.start);
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|v| tick_label(snap(*v, sx)))
        .y_label_formatter(&|v| tick_label(snap(*v, sy)))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 15))
        .light_line_style(RGBColor(240, 240, 240))
        .bold_line_style(RGBColor(220, 220, 220))
        .max_light_lines(2)
        .draw()
        .map_err(err)
}

/// Draws a legend into `area`, from its top left: one row (20 pixels) per
/// `(label, colour, dashed)`, a short line of the colour (dashed when asked) and the label.
pub fn legend(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    rows: &[(String, RGBColor, bool)],
) -> Result<(), PlotError> {
    for (i, (label, color, dashed)) in rows.iter().enumerate() {
        let y = 12 + 20 * i as i32;
        if *dashed {
            for k in 0..3 {
                area.draw(&PathElement::new(
                    vec![(76 + 10 * k, y), (82 + 10 * k, y)],
                    color.stroke_width(3),
                ))
                .map_err(err)?;
            }
        } else {
            area.draw(&PathElement::new(
                vec![(76, y), (102, y)],
                color.stroke_width(3),
            ))
            .map_err(err)?;
        }
        area.draw(&Text::new(
            label.clone(),
            (110, y - 7),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(err)?;
    }
    Ok(())
}

/// The cross-sections `outlines` (closed loops of `(z, y)` points in metres) overlaid on
/// one chart in millimetres: z (width) to the right, y (height) up, at equal aspect (a
/// millimetre is as long across as up), symmetric about the origin, with each outline's
/// label and colour in a legend below.
pub fn sections(title: &str, outlines: &[Outline]) -> Result<String, PlotError> {
    let ext = outlines
        .iter()
        .flat_map(|o| o.points.iter())
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .fold(0.0f64, |m, p| m.max(p[0].abs()).max(p[1].abs()))
        * 1e3;
    // A symmetric square extent, rounded up to 10 mm.
    let ext = ((ext / 10.0).ceil() * 10.0).max(10.0);
    let size = (620, 600 + 20 * outlines.len() as u32 + 16);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (top, bottom) = root.split_vertically(600);
        let mut chart = aspect_chart(&top, title, (-ext, ext), (-ext, ext), 1.0)?;
        axes(&mut chart, "z (width) [mm]", "y (height) [mm]")?;
        let mut rows = Vec::new();
        for o in outlines {
            let color = RGBColor(o.color[0], o.color[1], o.color[2]);
            let mut pts: Vec<(f64, f64)> = o
                .points
                .iter()
                .filter(|p| p[0].is_finite() && p[1].is_finite())
                .map(|p| (p[0] * 1e3, p[1] * 1e3))
                .collect();
            if let Some(&first) = pts.first() {
                pts.push(first);
            }
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(err)?;
            rows.push((o.label.clone(), color, false));
        }
        legend(&bottom, &rows)?;
        root.present().map_err(err)?;
    }
    Ok(out)
}

/// A beam's center-line in the x-z plane (its plane of bending) at equal aspect, the head
/// (+x) on the left: the `undeformed` line dashed grey, and the `deformed` line
/// `X + scale u` at each sample of a period coloured by time (viridis, with a colour bar
/// of `t / T`). `scale` is the factor the displacements were multiplied by, stated in
/// the z axis' label. Points are `(x, z)` in metres.
pub fn centerline(
    title: &str,
    undeformed: &[(f64, f64)],
    deformed: &[Vec<(f64, f64)>],
    scale: f64,
) -> Result<String, PlotError> {
    let all = || undeformed.iter().chain(deformed.iter().flatten());
    let (x0, x1) = range(all().map(|p| p.0), false);
    let (z0, z1) = range(all().map(|p| p.1), false);
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (main, bar) = root.split_horizontally(SIZE.0 - 130);
        let (plot, key) = main.split_vertically(SIZE.1 - 36);
        let mut chart = aspect_chart(&plot, title, (x1, x0), (z0, z1), 1.0)?;
        let z_label = if scale == 1.0 {
            "z [m]".to_string()
        } else {
            format!("z [m] (displacement x{})", tick_label(scale))
        };
        axes(&mut chart, "x [m] (head on the left)", &z_label)?;
        let n = deformed.len().max(1) as f64;
        for (k, line) in deformed.iter().enumerate() {
            chart
                .draw_series(LineSeries::new(
                    line.iter().filter(keep).copied(),
                    viridis(k as f64 / n).stroke_width(2),
                ))
                .map_err(err)?;
        }
        let grey = RGBColor(130, 130, 130);
        chart
            .draw_series(DashedLineSeries::new(
                undeformed.iter().filter(keep).copied(),
                6,
                4,
                grey.stroke_width(2),
            ))
            .map_err(err)?;
        legend(&key, &[("undeformed".to_string(), grey, true)])?;
        colour_bar(&bar, 0.0, 1.0, "time t / T", viridis)?;
        root.present().map_err(err)?;
    }
    Ok(out)
}

/// One panel of [`panels`]: a line plot with its own title, labels and scales.
#[derive(Clone, Debug)]
pub struct Panel {
    /// The panel's title.
    pub title: String,
    /// The x axis' label.
    pub x_label: String,
    /// The y axis' label.
    pub y_label: String,
    /// Its lines.
    pub series: Vec<Series>,
    /// A log10 y axis.
    pub log_y: bool,
}

/// Line plots side by side under one `title`, each panel with its own axes and scales
/// (480 pixels wide each).
pub fn panels(title: &str, panels: &[Panel]) -> Result<String, PlotError> {
    let n = panels.len().max(1);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (480 * n as u32, 480)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let root = root.titled(title, ("sans-serif", 18)).map_err(err)?;
        for (p, area) in panels.iter().zip(root.split_evenly((1, n))) {
            draw_lines(&area, &p.title, &p.x_label, &p.y_label, &p.series, p.log_y)?;
        }
        root.present().map_err(err)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(a: f64) -> Vec<[f64; 2]> {
        vec![[-a, -a], [a, -a], [a, a], [-a, a]]
    }

    #[test]
    fn sections_have_axes_legend_and_one_line_per_outline() {
        let s = sections(
            "sections <x = 0>",
            &[
                Outline {
                    label: "baseline".into(),
                    color: [0x88, 0x88, 0x88],
                    points: square(0.02),
                },
                Outline {
                    label: "design & co".into(),
                    color: [0xc8, 0x10, 0x2e],
                    points: square(0.03),
                },
            ],
        )
        .unwrap();
        assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
        assert!(s.contains("sections &lt;x = 0&gt;") && s.contains("design &amp; co"));
        assert!(s.contains("z (width) [mm]") && s.contains("y (height) [mm]"));
        assert!(
            s.contains(">\n-20\n</text>") || s.contains(">-20</text>"),
            "{s}"
        );
        // One line per outline and one legend line each.
        assert_eq!(s.matches(r##"stroke="#C8102E""##).count(), 2, "{s}");
        assert_eq!(s.matches(r##"stroke="#888888""##).count(), 2, "{s}");
    }

    #[test]
    fn aspect_chart_has_equal_scales() {
        let mut out = String::new();
        {
            let root = SVGBackend::with_string(&mut out, (700, 300)).into_drawing_area();
            for y_scale in [1.0, 2.0] {
                let c = aspect_chart(&root, "t", (0.0, 1.0), (-1.0, 1.0), y_scale).unwrap();
                let (w, h) = c.plotting_area().dim_in_pixel();
                let (xr, yr) = (c.x_range(), c.y_range());
                let kx = f64::from(w) / (xr.end - xr.start);
                let ky = f64::from(h) / (yr.end - yr.start);
                assert!((ky / kx - y_scale).abs() < 1e-9, "{kx} {ky}");
                assert!(yr.start <= -1.0 && yr.end >= 1.0 && xr.start <= 0.0 && xr.end >= 1.0);
            }
            // Reversed x stays reversed.
            let c = aspect_chart(&root, "", (1.0, 0.0), (0.0, 0.1), 1.0).unwrap();
            assert!(c.x_range().start > c.x_range().end);
        }
    }

    #[test]
    fn centerline_draws_every_sample() {
        let base = vec![(0.0, 0.0), (-0.5, 0.0), (-1.0, 0.0)];
        let deformed: Vec<Vec<(f64, f64)>> = (0..3)
            .map(|k| {
                base.iter()
                    .map(|p| (p.0, 0.1 * k as f64 * p.0 * p.0))
                    .collect()
            })
            .collect();
        let s = centerline("beam <1>", &base, &deformed, 10.0).unwrap();
        assert!(s.contains("beam &lt;1&gt;") && s.contains("time t / T"));
        assert!(s.contains("x [m] (head on the left)") && s.contains("z [m] (displacement x10)"));
        assert!(s.contains("undeformed") && s.contains("-0.5"));
        for k in 0..3 {
            let c = viridis(k as f64 / 3.0);
            let stroke = format!(r##"stroke="#{:02X}{:02X}{:02X}""##, c.0, c.1, c.2);
            assert_eq!(s.matches(&stroke).count(), 1, "{stroke}");
        }
    }

    #[test]
    fn panels_draw_each_panel() {
        let p = |t: &str, k: f64| Panel {
            title: t.into(),
            x_label: "f [Hz]".into(),
            y_label: format!("{t} [J/m]"),
            series: vec![Series::new(
                t,
                (0..4).map(|i| (i as f64, k * i as f64)).collect(),
            )],
            log_y: false,
        };
        let s = panels("two panels", &[p("left", 1.0), p("right", 100.0)]).unwrap();
        assert!(s.contains("two panels") && s.contains("left [J/m]") && s.contains("right [J/m]"));
        assert!(s.contains("f [Hz]") && s.contains("300"));
        assert_eq!(s.matches(r##"stroke="#1F77B4""##).count(), 4, "{s}");
    }

    #[test]
    fn colour_maps_end_points() {
        assert_eq!(blue_white_red(0.0), RGBColor(0, 0, 255));
        assert_eq!(blue_white_red(0.5), RGBColor(255, 255, 255));
        assert_eq!(blue_white_red(1.0), RGBColor(255, 0, 0));
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
    }
}
