//! The frequency landscape of `docs/eel-robot.md`: the baseline body trimmed by its pump
//! pressure at each actuation frequency (0.5-2 Hz, 0.13 m/s), in physical and in paper
//! mode (`models/eel/landscape.eel`), written as a table and as an SVG plot of the cost
//! of transport at trim against frequency (one panel per mode, each on its own scale).
//!
//! ```text
//! cargo run --release --example eel_landscape [OUT_DIR]     # about 3 minutes
//! ```

use eel::plot::{Panel, Series, panels};
use eel::runtime::Tensor;
use std::path::{Path, PathBuf};

/// One frequency's trimmed state in both modes.
struct Point {
    f: f64,
    physical_p: f64,
    physical_cot: f64,
    paper_p: f64,
    paper_cot: f64,
}

/// A panel of the cost of transport against frequency, with the paper's control
/// frequency marked by a vertical line.
fn panel(title: &str, y_label: &str, pts: Vec<(f64, f64)>) -> Panel {
    let lo = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let hi = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    Panel {
        title: title.into(),
        x_label: "actuation frequency [Hz]".into(),
        y_label: y_label.into(),
        series: vec![
            Series::new("cost of transport at trim", pts),
            Series {
                label: "paper's 0.766 Hz".into(),
                points: vec![(0.766, lo), (0.766, hi)],
                markers: false,
            },
        ],
        log_y: false,
    }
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
    let phys: Vec<(f64, f64)> = points.iter().map(|p| (p.f, p.physical_cot)).collect();
    let pap: Vec<(f64, f64)> = points.iter().map(|p| (p.f, p.paper_cot)).collect();
    let o = panels(
        "Cost of transport at trim vs frequency: baseline body, 0.13 m/s, pressure solved for zero net force",
        &[
            panel("physical mode", "mean power / U [J/m]", phys),
            panel("paper mode", "paper_power / U [J/m]", pap),
        ],
    )?;
    std::fs::write(out.join("eel_landscape.svg"), o)?;
    println!("wrote {}", out.join("eel_landscape.svg").display());
    Ok(())
}
