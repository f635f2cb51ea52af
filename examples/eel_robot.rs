//! Pictures of the eel robot model for `docs/eel-robot.md`: the cross-sections of the
//! baseline, the paper's dynamic-method optimum and the design given on the command line
//! (by default ours, from `docs/eel-robot.md`), and the dynamic geometry with its
//! unsteady panel solution (the body's mid-height outline over a period with the wake's
//! trace, and the pressure coefficient on the body's side), plus VTK files of body and
//! wake per step for ParaView.
//!
//! ```text
//! cargo run --release --example eel_robot [OUT_DIR] [f p_kPa w1 w2 w3 w4 h_cm U]
//! ```
//!
//! It evaluates `models/eel/snapshot.eel` (the shared `Robot` component) at each design
//! and re-runs the panel method on the reported meshes through the Rust API to keep the
//! per-panel pressure coefficients and the wake.

use eel::runtime::Tensor;
use eel::stdlib::geometry::export::{Outline, section_outline};
use eel::stdlib::geometry::mesh::section_params;
use eel::stdlib::geometry::{BSpline, load_volume};
use eel::stdlib::panel::solver::{self, Config, Problem, Solution};
use eel::stdlib::panel::vtk;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// A design and control: frequency (Hz), pressure (kPa), widths, height (cm), speed (m/s).
#[derive(Clone, Copy, Debug)]
struct Design {
    f: f64,
    p: f64,
    w: [f64; 4],
    h: f64,
    u: f64,
}

const BASELINE: Design = Design {
    f: 0.766,
    p: 22.6,
    w: [0.0; 4],
    h: 6.672,
    u: 0.13,
};

/// The paper's Table 2, dynamic method.
const PAPER: Design = Design {
    f: 0.767,
    p: 29.8,
    w: [0.86, -0.40, -0.40, -0.34],
    h: 4.0,
    u: 0.3,
};

/// Our optimum of `models/eel/dynamic.eel` (docs/eel-robot.md, Table 2; rounded as there).
const OURS: Design = Design {
    f: 2.0,
    p: 14.2,
    w: [1.0, -0.40, -0.32, -0.40],
    h: 13.35,
    u: 0.3,
};

/// The paper's Table 2, static method.
const PAPER_STATIC: Design = Design {
    f: 0.360,
    p: 22.4,
    w: [0.65, 0.62, -0.30, 0.98],
    h: 7.7,
    u: 0.3,
};

/// Our optimum of `models/eel/static.eel` (docs/eel-static.md, Table 2).
const OURS_STATIC: Design = Design {
    f: 2.0,
    p: 6.4933,
    w: [1.0, -0.2432, 0.1321, 0.3500],
    h: 13.35,
    u: 0.3,
};

/// The meshes of one evaluation.
struct Snapshot {
    steps: usize,
    nodes: Vec<f64>,
    vel: Vec<f64>,
    control: Vec<f64>,
    thrust: f64,
    power: f64,
    /// Every report of the evaluation (the static snapshot's FEM solution follows).
    reports: Vec<Tensor>,
}

const NI: usize = 42;
const NJ: usize = 9;

fn snapshot(model: &mut eel::Model, d: &Design) -> Result<Snapshot, Box<dyn std::error::Error>> {
    model.set_param("frequency", Tensor::scalar(d.f))?;
    model.set_param("pressure", Tensor::scalar(d.p * 1e3))?;
    model.set_param(
        "width",
        Tensor::new(eel::runtime::Shape::new(&[4]), d.w.to_vec())?,
    )?;
    model.set_param("height", Tensor::scalar(d.h / 100.0))?;
    model.set_param("speed", Tensor::scalar(d.u))?;
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &[])?;
    let r = &out.reports;
    let steps = r[0].shape().dims()[0];
    Ok(Snapshot {
        steps,
        nodes: r[0].data().to_vec(),
        vel: r[1].data().to_vec(),
        control: r[2].data().to_vec(),
        thrust: r[4].data()[0],
        power: r[5].data()[0],
        reports: r.clone(),
    })
}

/// The panel solution over two periods of `s` (the model's own settings).
fn panels(s: &Snapshot, d: &Design, friction_scale: f64) -> Result<Solution, String> {
    let cfg = Config {
        lifting: true,
        rho: 1000.0,
        nu: 1.002e-6,
        far: 0.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: true,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: s.steps,
        moment_ref: [0.0; 3],
        lu_budget: 0,
        dmu_order: 2,
    };
    let nodes: Vec<f64> = s.nodes.iter().chain(&s.nodes).copied().collect();
    let vel: Vec<f64> = s.vel.iter().chain(&s.vel).copied().collect();
    let p = Problem {
        ni: NI,
        nj: NJ,
        steps: 2 * s.steps,
        nodes: &nodes,
        vel: &vel,
        speed: d.u,
        dt: 1.0 / (d.f * s.steps as f64),
        f_inv: 1.0,
        f_fric: friction_scale,
    };
    solver::solve(&cfg, &p, true, false).map_err(|e| e.to_string())
}

/// Draws `text` lines at the top left of `area` (a title and its notes).
fn heading(area: &Area<'_>, lines: &[&str]) -> Result<(), Box<dyn std::error::Error>> {
    for (k, l) in lines.iter().enumerate() {
        let size = if k == 0 { 16 } else { 13 };
        area.draw(&Text::new(
            l.to_string(),
            (20, 10 + 22 * k as i32),
            ("sans-serif", size).into_font(),
        ))?;
    }
    Ok(())
}

/// A drawing area of the SVG backend.
type Area<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

/// Top view of the mid-height outline at four instants of the second period with the
/// wake's mid-height trace (lateral scale x2), and a side view of the z > 0 flank
/// coloured by Cp at equal aspect, on metre axes, the head (+x) on the left.
fn svg_motion(
    title: &str,
    s: &Snapshot,
    sol: &Solution,
    speed: f64,
) -> Result<String, Box<dyn std::error::Error>> {
    let stride = (NI + 1) * NJ * 3;
    let jm = NJ / 2;
    let n0 = s.steps; // first step of the second period
    let instants = [0usize, s.steps / 4, s.steps / 2, 3 * s.steps / 4];
    let outline = |n: usize| -> Vec<(f64, f64)> {
        let x = &s.nodes[(n % s.steps) * stride..(n % s.steps + 1) * stride];
        (0..=NI)
            .map(|a| {
                let p = &x[(a * NJ + jm) * 3..(a * NJ + jm) * 3 + 3];
                (p[0], p[2])
            })
            .collect()
    };
    // The window: the body over the period, and 6 cm of wake behind it.
    let (mut xlo, mut xhi, mut zmax, mut ylo, mut yhi) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        0.0f64,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for q in instants {
        for (x, z) in outline(n0 + q) {
            (xlo, xhi, zmax) = (xlo.min(x), xhi.max(x), zmax.max(z.abs()));
        }
    }
    for p in s.nodes[..stride].chunks_exact(3) {
        (ylo, yhi) = (ylo.min(p[1]), yhi.max(p[1]));
    }
    let (xlo, xhi) = (xlo - 0.06, xhi + 0.02);
    let wake = |n: usize| -> Vec<(f64, f64)> {
        sol.wake.get(n).map_or(Vec::new(), |(lines, _)| {
            lines
                .iter()
                .take(2 * s.steps)
                .map(|l| (l[jm][0], l[jm][2]))
                .take_while(|p| p.0 >= xlo)
                .collect()
        })
    };
    for q in instants {
        for (_, z) in wake(n0 + q) {
            zmax = zmax.max(z.abs());
        }
    }
    let zmax = 1.1 * zmax;
    // Pixel sizes: the charts are 760 pixels wide (the colour bar beside them), about 670
    // of them plotting, so x has about 670 / (xhi - xlo) pixels per metre; each panel is
    // as tall as its data at that scale.
    let (w, chart_w) = (900u32, 770u32);
    let kx = (chart_w as f64 - 24.0 - 64.0) / (xhi - xlo);
    let top_h = (2.0 * zmax * 2.0 * kx) as u32 + 44 + 24 + 28;
    let side_h = ((yhi - ylo) * 1.1 * kx) as u32 + 44 + 24 + 28;
    let head = 70;
    let h = head + 4 * top_h + side_h;
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(head);
        heading(
            &top,
            &[
                title,
                &format!(
                    "Mid-height outline at t = 0, T/4, T/2, 3T/4 of the second period, wake trace in grey; head (+x) on the left; swim speed {speed:.2} m/s; {} steps per period",
                    s.steps
                ),
            ],
        )?;
        let (charts, bar) = rest.split_horizontally(chart_w);
        let (views, side) = charts.split_vertically(4 * top_h);
        let fill = RGBColor(0xdd, 0xe6, 0xf0);
        let label = ["t = 0", "t = T/4", "t = T/2", "t = 3T/4"];
        for (k, area) in views.split_evenly((4, 1)).iter().enumerate() {
            let n = n0 + instants[k];
            let mut chart = eel::plot::aspect_chart(
                area,
                &format!("top view (x-z), {}", label[k]),
                (xhi, xlo),
                (-zmax, zmax),
                2.0,
            )?;
            eel::plot::axes(&mut chart, "x [m]", "z [m] (lateral scale x2)")?;
            let body = outline(n);
            chart.draw_series([Polygon::new(body.clone(), fill.filled())])?;
            let mut closed = body;
            closed.push(closed[0]);
            chart.draw_series(LineSeries::new(closed, BLACK.stroke_width(1)))?;
            chart.draw_series(LineSeries::new(
                wake(n),
                RGBColor(0x88, 0x88, 0x88).stroke_width(2),
            ))?;
        }
        // Side view of the z > 0 flank (panels a = NI/2 .. NI) at t = 0 of the second
        // period, at equal aspect.
        let x = &s.nodes[0..stride];
        let cp = &sol.cp[n0];
        let mut chart = eel::plot::aspect_chart(
            &side,
            "side view (x-y) of the z > 0 flank at t = 0: pressure coefficient",
            (xhi, xlo),
            (ylo, yhi),
            1.0,
        )?;
        eel::plot::axes(&mut chart, "x [m]", "y [m]")?;
        let id = |i: usize, jj: usize| (i * NJ + jj) * 3;
        let cells = (NI / 2..NI).flat_map(|a| (0..NJ - 1).map(move |j| (a, j)));
        let quad = |a: usize, j: usize| -> Vec<(f64, f64)> {
            [id(a, j), id(a + 1, j), id(a + 1, j + 1), id(a, j + 1)]
                .iter()
                .map(|&p| (x[p], x[p + 1]))
                .collect()
        };
        chart.draw_series(cells.clone().map(|(a, j)| {
            let c = cp[a * (NJ - 1) + j];
            Polygon::new(
                quad(a, j),
                eel::plot::blue_white_red(0.5 * (c + 1.0)).filled(),
            )
        }))?;
        chart.draw_series(cells.map(|(a, j)| {
            let mut q = quad(a, j);
            q.push(q[0]);
            PathElement::new(q, RGBColor(0x44, 0x44, 0x44).mix(0.5).stroke_width(1))
        }))?;
        let (_, bar) = bar.split_vertically(4 * top_h);
        eel::plot::colour_bar(&bar, -1.0, 1.0, "Cp", eel::plot::blue_white_red)?;
        root.present()?;
    }
    Ok(out)
}

/// The cross-section at x = 0 of a snapshot's body, labelled with its design.
fn outline(
    body: &BSpline,
    cut: &[f64],
    label: &str,
    color: [u8; 3],
    d: &Design,
    s: &Snapshot,
) -> Result<Outline, Box<dyn std::error::Error>> {
    let v = BSpline::new(body.bases().to_vec(), 3, s.control.clone())?;
    Ok(Outline {
        label: format!(
            "{label}: height {:.1} cm, widths {:+.0}/{:+.0}/{:+.0}/{:+.0} %",
            d.h,
            d.w[0] * 100.0,
            d.w[1] * 100.0,
            d.w[2] * 100.0,
            d.w[3] * 100.0
        ),
        color,
        points: section_outline(&v.evaluate_many(cut)?, 16, 8),
    })
}

/// Top view (x-z) of the FEM module's nodes, undeformed (grey) and at peak pressure
/// (blue), the displacement drawn to scale, at equal aspect on metre axes.
fn svg_module(
    x: &[f64],
    u: &[f64],
    angle: f64,
    d: &Design,
) -> Result<String, Box<dyn std::error::Error>> {
    let n = x.len() / 3;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for i in 0..n {
        for (k, c) in [0, 2].into_iter().enumerate() {
            lo[k] = lo[k].min(x[3 * i + c] + u[3 * i + c].min(0.0));
            hi[k] = hi[k].max(x[3 * i + c] + u[3 * i + c].max(0.0));
        }
    }
    let pad = 0.03 * (hi[0] - lo[0]).max(hi[1] - lo[1]);
    let (w, h) = (900u32, 620u32);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(60);
        heading(
            &top,
            &[
                &format!(
                    "FEM module at {} kPa (widths {:?}, height {} cm): bending angle {:.2} deg",
                    d.p,
                    d.w,
                    d.h,
                    angle.to_degrees()
                ),
                "Top view (x-z, head (+x) on the left), every sixth node; displacement to scale",
            ],
        )?;
        let (plot, key) = rest.split_vertically(h - 60 - 56);
        let mut chart = eel::plot::aspect_chart(
            &plot,
            "",
            (hi[0] + pad, lo[0] - pad),
            (lo[1] - pad, hi[1] + pad),
            1.0,
        )?;
        eel::plot::axes(&mut chart, "x [m]", "z [m]")?;
        let (grey, blue) = (RGBColor(0xbb, 0xbb, 0xbb), RGBColor(0x1f, 0x5f, 0xbf));
        for (off, color) in [(0.0, grey), (1.0, blue)] {
            // Every sixth node (the picture stays small; the mesh has 10,907).
            chart.draw_series((0..n).step_by(6).map(|i| {
                Circle::new(
                    (x[3 * i] + off * u[3 * i], x[3 * i + 2] + off * u[3 * i + 2]),
                    1,
                    color.filled(),
                )
            }))?;
        }
        eel::plot::legend(
            &key,
            &[
                ("undeformed".to_string(), grey, false),
                (format!("deformed at {} kPa", d.p), blue, false),
            ],
        )?;
        root.present()?;
    }
    Ok(out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().map_or("target/eel_robot", String::as_str));
    std::fs::create_dir_all(&out)?;
    let ours = if args.len() >= 9 {
        let v: Vec<f64> = args[1..9]
            .iter()
            .map(|a| a.parse())
            .collect::<Result<_, _>>()?;
        Design {
            f: v[0],
            p: v[1],
            w: [v[2], v[3], v[4], v[5]],
            h: v[6],
            u: v[7],
        }
    } else {
        OURS
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut model = eel::compile_file(root.join("models/eel/snapshot.eel"))?;
    let friction_scale = model
        .params
        .iter()
        .find(|p| p.name == "friction_scale")
        .map_or(1.0, |p| p.value.data()[0]);
    let body = load_volume(&root.join("models/eel/data/baseline_volume.json"))?;
    let cut = section_params(&body, &[0.0], 16, 8);
    let mut outlines = Vec::new();
    for (label, color, d) in [
        ("baseline", [0x88, 0x88, 0x88], BASELINE),
        ("paper, dynamic method", [0xdc, 0x14, 0x3c], PAPER),
        ("eel, dynamic method", [0x1f, 0x5f, 0xbf], ours),
    ] {
        let s = snapshot(&mut model, &d)?;
        outlines.push(outline(&body, &cut, label, color, &d, &s)?);
        let sol = panels(&s, &d, friction_scale)?;
        let half = sol.force.len() / 2;
        let thrust = sol.force[half..].iter().map(|f| f[0]).sum::<f64>() / half as f64;
        println!(
            "{label}: f = {} Hz, p = {} kPa, U = {} m/s: model thrust {:+.3e} N (panel re-run, no rest-body correction: {thrust:+.3e} N), mean power {:.4e} W",
            d.f, d.p, d.u, s.thrust, s.power
        );
        let tag = label.split(',').next().unwrap_or(label).replace(' ', "_");
        std::fs::write(
            out.join(format!("{tag}_motion.svg")),
            svg_motion(
                &format!(
                    "{label}: {} Hz, {} kPa, widths {:?}, height {} cm, {} m/s",
                    d.f, d.p, d.w, d.h, d.u
                ),
                &s,
                &sol,
                d.u,
            )?,
        )?;
        let nodes: Vec<f64> = s.nodes.iter().chain(&s.nodes).copied().collect();
        let prefix = out.join(format!("{tag}_panels"));
        vtk::write(&prefix.to_string_lossy(), NI, NJ, &nodes, &sol)?;
    }
    // The static method (models/eel/static_snapshot.eel): the paper's optimum (its
    // geometry only, from the same body parameterization) and ours, its dynamic geometry
    // and the deformed FEM module.
    let mut stat = eel::compile_file(root.join("models/eel/static_snapshot.eel"))?;
    for (label, color, d, own) in [
        (
            "paper, static method",
            [0x2c, 0xa0, 0x2c],
            PAPER_STATIC,
            false,
        ),
        ("eel, static method", [0xff, 0x7f, 0x0e], OURS_STATIC, true),
    ] {
        let s = snapshot(if own { &mut stat } else { &mut model }, &d)?;
        outlines.push(outline(&body, &cut, label, color, &d, &s)?);
        if !own {
            continue;
        }
        let sol = panels(&s, &d, 1.0)?;
        println!(
            "{label}: f = {} Hz, p = {} kPa, U = {} m/s: model thrust {:+.3e} N, work surrogate power {:.4e} W",
            d.f, d.p, d.u, s.thrust, s.power
        );
        std::fs::write(
            out.join("eel_static_motion.svg"),
            svg_motion(
                &format!(
                    "{label}: {} Hz, {} kPa, widths {:?}, height {} cm, {} m/s",
                    d.f, d.p, d.w, d.h, d.u
                ),
                &s,
                &sol,
                d.u,
            )?,
        )?;
        let nodes: Vec<f64> = s.nodes.iter().chain(&s.nodes).copied().collect();
        vtk::write(
            &out.join("eel_static_panels").to_string_lossy(),
            NI,
            NJ,
            &nodes,
            &sol,
        )?;
        let r = &s.reports;
        std::fs::write(
            out.join("eel_static_module.svg"),
            svg_module(r[6].data(), r[7].data(), r[8].data()[0], &d)?,
        )?;
    }
    std::fs::write(
        out.join("cross_sections.svg"),
        eel::plot::sections("Cross-sections at x = 0 (module 3)", &outlines)?,
    )?;
    println!(
        "wrote cross_sections.svg, *_motion.svg and VTK files to {}",
        out.display()
    );
    Ok(())
}
