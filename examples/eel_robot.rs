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
use eel::stdlib::geometry::export::{Outline, section_outline, svg_sections};
use eel::stdlib::geometry::mesh::section_params;
use eel::stdlib::geometry::{BSpline, load_volume};
use eel::stdlib::panel::solver::{self, Config, Problem, Solution};
use eel::stdlib::panel::vtk;
use std::fmt::Write as _;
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
    model.set_param("pressure", Tensor::scalar(d.p))?;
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

/// Blue (-1) - white (0) - red (+1).
fn color(cp: f64) -> String {
    let t = cp.clamp(-1.0, 1.0);
    let (r, g, b) = if t < 0.0 {
        (255.0 * (1.0 + t), 255.0 * (1.0 + t), 255.0)
    } else {
        (255.0, 255.0 * (1.0 - t), 255.0 * (1.0 - t))
    };
    format!("rgb({:.0},{:.0},{:.0})", r, g, b)
}

/// Top view of the mid-height outline at four instants of the second period with the
/// wake's mid-height trace, and a side view of the z > 0 flank colored by Cp.
fn svg_motion(title: &str, s: &Snapshot, sol: &Solution, speed: f64) -> String {
    let (w, h) = (900.0f64, 860.0f64);
    let sx = 1500.0; // px per m
    let x0 = 60.0 + 0.30 * sx; // x = 0.30 m at the left margin (head at +x on the left)
    let px = |x: f64| x0 - x * sx;
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(o, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(o, r#"<text x="20" y="24" font-size="15">{title}</text>"#);
    let _ = writeln!(
        o,
        r#"<text x="20" y="46">Top view (x-z, lateral scale x2), mid-height outline at t = 0, T/4, T/2, 3T/4 of the second period; wake trace in grey</text>"#
    );
    let stride = (NI + 1) * NJ * 3;
    let jm = NJ / 2;
    let n0 = s.steps; // first step of the second period
    for (k, q) in [0usize, s.steps / 4, s.steps / 2, 3 * s.steps / 4]
        .iter()
        .enumerate()
    {
        let n = n0 + q;
        let base = 130.0 + 125.0 * k as f64;
        let pz = |z: f64| base - 2.0 * z * sx;
        let x = &s.nodes[(n % s.steps) * stride..(n % s.steps + 1) * stride];
        let mut path = String::new();
        for a in 0..=NI {
            let p = &x[(a * NJ + jm) * 3..(a * NJ + jm) * 3 + 3];
            let _ = write!(path, "{:.1},{:.1} ", px(p[0]), pz(p[2]));
        }
        let _ = writeln!(
            o,
            r##"<polygon points="{path}" fill="#dde6f0" stroke="black" stroke-width="1"/>"##
        );
        if let Some((lines, _)) = sol.wake.get(n) {
            let mut wpath = String::new();
            for l in lines.iter().take(2 * s.steps) {
                let p = l[jm];
                if px(p[0]) > w - 10.0 {
                    break;
                }
                let _ = write!(wpath, "{:.1},{:.1} ", px(p[0]), pz(p[2]));
            }
            let _ = writeln!(
                o,
                r##"<polyline points="{wpath}" fill="none" stroke="#888" stroke-width="1.5"/>"##
            );
        }
        let label = ["t = 0", "t = T/4", "t = T/2", "t = 3T/4"][k];
        let _ = writeln!(o, r#"<text x="20" y="{:.0}">{label}</text>"#, base + 4.0);
    }
    // Side view of the z > 0 flank (panels a = NI/2 .. NI) at t = 0 of the second period.
    let n = n0;
    let x = &s.nodes[0..stride];
    let cp = &sol.cp[n];
    let yb = 720.0;
    let py = |y: f64| yb - y * sx * 1.5;
    let _ = writeln!(
        o,
        r#"<text x="20" y="{:.0}">Side view (x-y, z &gt; 0 flank) at t = 0, pressure coefficient: blue -1 .. white 0 .. red +1</text>"#,
        yb - 90.0
    );
    for a in NI / 2..NI {
        for j in 0..NJ - 1 {
            let id = |i: usize, jj: usize| (i * NJ + jj) * 3;
            let pts = [id(a, j), id(a + 1, j), id(a + 1, j + 1), id(a, j + 1)];
            let mut path = String::new();
            for &p in &pts {
                let _ = write!(path, "{:.1},{:.1} ", px(x[p]), py(x[p + 1]));
            }
            let c = cp[a * (NJ - 1) + j];
            let _ = writeln!(
                o,
                r##"<polygon points="{path}" fill="{}" stroke="#444" stroke-width="0.5"/>"##,
                color(c)
            );
        }
    }
    let _ = writeln!(
        o,
        r#"<text x="20" y="{:.0}">head (+x) on the left; swim speed {:.2} m/s; {} steps per period</text>"#,
        yb + 110.0,
        speed,
        s.steps
    );
    let _ = writeln!(o, "</svg>");
    o
}

/// The cross-section at x = 0 of a snapshot's body, labelled with its design.
fn outline(
    body: &BSpline,
    cut: &[f64],
    label: &str,
    color: &str,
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
        color: color.to_string(),
        points: section_outline(&v.evaluate_many(cut)?, 16, 8),
    })
}

/// Top view (x-z) of the FEM module's nodes, undeformed (grey) and at peak pressure
/// (blue), the displacement drawn to scale.
fn svg_module(x: &[f64], u: &[f64], angle: f64, d: &Design) -> String {
    let (w, h) = (900.0f64, 520.0f64);
    let n = x.len() / 3;
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for i in 0..n {
        for (k, c) in [0, 2].into_iter().enumerate() {
            lo[k] = lo[k].min(x[3 * i + c] + u[3 * i + c].min(0.0));
            hi[k] = hi[k].max(x[3 * i + c] + u[3 * i + c].max(0.0));
        }
    }
    let sc = ((w - 80.0) / (hi[0] - lo[0])).min((h - 120.0) / (hi[1] - lo[1]));
    let px = |xv: f64| 40.0 + (hi[0] - xv) * sc;
    let pz = |zv: f64| 90.0 + (hi[1] - zv) * sc;
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(o, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        o,
        r#"<text x="20" y="24" font-size="15">FEM module at {} kPa (widths {:?}, height {} cm): bending angle {:.2} deg</text>"#,
        d.p,
        d.w,
        d.h,
        angle.to_degrees()
    );
    let _ = writeln!(
        o,
        r#"<text x="20" y="46">Top view (x to the left, z up), every fourth node: grey undeformed, blue deformed (displacement to scale)</text>"#
    );
    for (off, color) in [(0.0, "#bbbbbb"), (1.0, "#1f5fbf")] {
        // Every fourth node (the picture stays small; the mesh has 10,907).
        for i in (0..n).step_by(4) {
            let _ = writeln!(
                o,
                r#"<circle cx="{:.1}" cy="{:.1}" r="0.8" fill="{color}"/>"#,
                px(x[3 * i] + off * u[3 * i]),
                pz(x[3 * i + 2] + off * u[3 * i + 2])
            );
        }
    }
    o.push_str("</svg>\n");
    o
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
        ("baseline", "#888888", BASELINE),
        ("paper, dynamic method", "crimson", PAPER),
        ("eel, dynamic method", "#1f5fbf", ours),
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
            ),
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
        ("paper, static method", "#2ca02c", PAPER_STATIC, false),
        ("eel, static method", "#ff7f0e", OURS_STATIC, true),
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
            ),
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
            svg_module(r[6].data(), r[7].data(), r[8].data()[0], &d),
        )?;
    }
    std::fs::write(
        out.join("cross_sections.svg"),
        svg_sections("Cross-sections at x = 0 (module 3)", &outlines),
    )?;
    println!(
        "wrote cross_sections.svg, *_motion.svg and VTK files to {}",
        out.display()
    );
    Ok(())
}
