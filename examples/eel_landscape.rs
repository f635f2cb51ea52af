//! The frequency landscape of `docs/eel-robot.md`: the baseline body trimmed by its pump
//! pressure at each actuation frequency (0.5-2 Hz, 0.13 m/s), in physical and in paper
//! mode (`models/eel/landscape.eel`), written as a table and as an SVG plot of the cost
//! of transport at trim against frequency (one panel per mode, each on its own scale).
//!
//! ```text
//! cargo run --release --example eel_landscape [OUT_DIR]     # about 3 minutes
//! ```

use eel::runtime::Tensor;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One frequency's trimmed state in both modes.
struct Point {
    f: f64,
    physical_p: f64,
    physical_cot: f64,
    paper_p: f64,
    paper_cot: f64,
}

/// A line plot of `(x, y)` in the box at `(left, top)` of size `w x h`.
fn panel(o: &mut String, left: f64, top: f64, w: f64, h: f64, title: &str, pts: &[(f64, f64)]) {
    let (x0, x1) = (0.5, 2.0);
    let ymax = pts.iter().map(|p| p.1).fold(0.0, f64::max) * 1.1;
    let px = |x: f64| left + (x - x0) / (x1 - x0) * w;
    let py = |y: f64| top + h - y / ymax * h;
    let _ = writeln!(
        o,
        r#"<rect x="{left}" y="{top}" width="{w}" height="{h}" fill="none" stroke="black"/>"#
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle" font-size="14">{title}</text>"#,
        left + w / 2.0,
        top - 10.0
    );
    for k in 0..=6 {
        let x = x0 + 0.25 * k as f64;
        let _ = writeln!(
            o,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{x:.2}</text>"#,
            px(x),
            top + h + 18.0
        );
    }
    for k in 0..=4 {
        let y = ymax * k as f64 / 4.0;
        let _ = writeln!(
            o,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="end">{:.3}</text><line x1="{left}" x2="{}" y1="{:.1}" y2="{:.1}" stroke="#dddddd"/>"##,
            left - 6.0,
            py(y) + 4.0,
            y,
            left + w,
            py(y),
            py(y)
        );
    }
    let path: String = pts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            format!(
                "{}{:.1},{:.1}",
                if i == 0 { "M" } else { " L" },
                px(p.0),
                py(p.1)
            )
        })
        .collect();
    let _ = writeln!(
        o,
        r##"<path d="{path}" fill="none" stroke="#1f5fbf" stroke-width="2"/>"##
    );
    for p in pts {
        let _ = writeln!(
            o,
            r##"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="#1f5fbf"/>"##,
            px(p.0),
            py(p.1)
        );
    }
    // The paper's control frequency.
    let _ = writeln!(
        o,
        r##"<line x1="{0:.1}" x2="{0:.1}" y1="{top}" y2="{1}" stroke="crimson" stroke-dasharray="4,3"/><text x="{2:.1}" y="{3}" fill="crimson">paper 0.766 Hz</text>"##,
        px(0.766),
        top + h,
        px(0.766) + 4.0,
        top + 16.0
    );
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle">actuation frequency (Hz)</text>"#,
        left + w / 2.0,
        top + h + 38.0
    );
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/eel_landscape".into()),
    );
    std::fs::create_dir_all(&out)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut model = eel::compile_file(root.join("models/eel/landscape.eel"))?;
    let mut points = Vec::new();
    println!(
        "| f (Hz) | physical: trim pressure (kPa) | cost of transport (J/m) | paper mode: trim pressure (kPa) | paper cost of transport (J/m) |"
    );
    println!("|---|---|---|---|---|");
    for k in 0..7 {
        let f = 0.5 + 0.25 * k as f64;
        model.set_param("frequency", Tensor::scalar(f))?;
        let mut ev = model.program.evaluator();
        let r = model.evaluate(&mut ev, &[])?.reports;
        let p = Point {
            f,
            physical_p: r[0].data()[0],
            physical_cot: r[1].data()[0],
            paper_p: r[2].data()[0],
            paper_cot: r[3].data()[0],
        };
        println!(
            "| {:.2} | {:.2} | {:.4} | {:.1} | {:.0} |",
            p.f, p.physical_p, p.physical_cot, p.paper_p, p.paper_cot
        );
        points.push(p);
    }
    let (w, h) = (980.0, 440.0);
    let mut o = String::new();
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(o, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        o,
        r#"<text x="20" y="24" font-size="15">Cost of transport at trim vs frequency: baseline body, 0.13 m/s, pressure solved for zero net force</text>"#
    );
    let phys: Vec<(f64, f64)> = points.iter().map(|p| (p.f, p.physical_cot)).collect();
    let pap: Vec<(f64, f64)> = points.iter().map(|p| (p.f, p.paper_cot)).collect();
    panel(
        &mut o,
        80.0,
        70.0,
        380.0,
        290.0,
        "physical mode: mean power / U (J/m)",
        &phys,
    );
    panel(
        &mut o,
        560.0,
        70.0,
        380.0,
        290.0,
        "paper mode: paper_power / U (J/m)",
        &pap,
    );
    o.push_str("</svg>\n");
    std::fs::write(out.join("eel_landscape.svg"), o)?;
    println!("wrote {}", out.join("eel_landscape.svg").display());
    Ok(())
}
