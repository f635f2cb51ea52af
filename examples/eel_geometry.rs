//! The eel robot's geometry: the baseline B-spline volume, its sectional FFD, the paper's
//! two optimized cross-sections (Table 2), and every mesh, written for ParaView (legacy
//! VTK) with an SVG overlay of the cross-sections like the paper's Fig. 7.
//!
//! ```sh
//! cargo run --release --example eel_geometry [OUTPUT_DIR]   # default target/eel-geometry
//! ```

use eel::stdlib::geometry::export::{
    Outline, section_outline, vtk_control_grid, vtk_polyline, vtk_quad_grids, vtk_quads,
    vtk_volume_surface,
};
use eel::stdlib::geometry::mesh::{
    BEAM_STATIONS, PanelMeshOptions, beam_params, panel_params, section_params,
};
use eel::stdlib::geometry::sectional::{SectionalFfd, SectionalOptions};
use eel::stdlib::geometry::{BSpline, load_volume};
use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out: PathBuf = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target/eel-geometry"));
    std::fs::create_dir_all(&out)?;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/eel/data/baseline_volume.json");
    let body = load_volume(&path)?;
    let model = SectionalFfd::new(&body, &SectionalOptions::default())?;
    let [l0, h0, w0] = model.baseline_dimensions();
    println!(
        "baseline: length {:.4} m, height {:.2} mm and width {:.2} mm at x = {} m",
        l0,
        h0 * 1e3,
        w0 * 1e3,
        model.options().measure_at
    );

    // (label, color, widths, height)
    let designs = [
        ("baseline", [0x88, 0x88, 0x88], [0.0; 4], h0),
        (
            "static method (Table 2)",
            [0x1f, 0x5f, 0xbf],
            [0.65, 0.62, -0.30, 0.98],
            0.077,
        ),
        (
            "dynamic method (Table 2)",
            [0xc8, 0x10, 0x2e],
            [0.86, -0.40, -0.40, -0.34],
            0.040,
        ),
    ];
    let n_cp = body.control_points().len();
    let section_x = [0.0];
    let (nv, nw) = (24, 12);
    let ts = section_params(&body, &section_x, nv, nw);
    let mut outlines = Vec::new();
    for (i, (label, color, w, h)) in designs.iter().enumerate() {
        let sol = model.solve(w, *h, l0)?;
        let mut cp = vec![0.0; n_cp];
        model.body_control_points(&sol.q, &mut cp);
        if i == 0 {
            let err = cp
                .iter()
                .zip(body.control_points())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            println!("zero design change reproduces the baseline to {err:.1e} m");
        }
        let v = BSpline::new(body.bases().to_vec(), 3, cp)?;
        let d = model.dimensions(&sol.q);
        println!(
            "{label}: widths {:?}, height {:.1} mm (target {:.1}), length {:.4} m, width {:.1} mm; stretches s_L = {:.2e}, s_H = {:+.4} ({} Newton steps)",
            w,
            d[1] * 1e3,
            h * 1e3,
            d[0],
            d[2] * 1e3,
            sol.q[0],
            sol.q[1],
            sol.iterations
        );
        let tag = ["baseline", "static", "dynamic"][i];
        std::fs::write(
            out.join(format!("{tag}_surface.vtk")),
            vtk_volume_surface(&format!("eel body surface, {label}"), &v, [100, 24, 24]),
        )?;
        let mut blk = vec![0.0; model.ffd().control_points().len()];
        model.block_control_points(&sol.q, &mut blk);
        let block = BSpline::new(model.ffd().block().bases().to_vec(), 3, blk)?;
        std::fs::write(
            out.join(format!("{tag}_ffd_block.vtk")),
            vtk_control_grid(&format!("FFD block control points, {label}"), &block),
        )?;
        let o = PanelMeshOptions::default();
        let panels = v.evaluate_many(&panel_params(&o)?)?;
        std::fs::write(
            out.join(format!("{tag}_panel_mesh.vtk")),
            vtk_quads(&format!("panel mesh, {label}"), o.around, o.span, &panels),
        )?;
        let beam = v.evaluate_many(&beam_params(&body, &BEAM_STATIONS))?;
        std::fs::write(
            out.join(format!("{tag}_beam.vtk")),
            vtk_polyline(&format!("beam center line, {label}"), &beam),
        )?;
        let grids = v.evaluate_many(&section_params(&body, &BEAM_STATIONS, 16, 8))?;
        let per = 17 * 9 * 3;
        let list: Vec<(usize, usize, &[f64])> = grids.chunks(per).map(|g| (16, 8, g)).collect();
        std::fs::write(
            out.join(format!("{tag}_sections.vtk")),
            vtk_quad_grids(&format!("cross-section wire-frames, {label}"), &list),
        )?;
        outlines.push(Outline {
            label: format!(
                "{label}: height {:.1} cm, widths {:+.0}/{:+.0}/{:+.0}/{:+.0} %",
                h * 100.0,
                w[0] * 100.0,
                w[1] * 100.0,
                w[2] * 100.0,
                w[3] * 100.0
            ),
            color: *color,
            points: section_outline(&v.evaluate_many(&ts)?, nv, nw),
        });
    }
    std::fs::write(
        out.join("cross_sections.svg"),
        eel::plot::sections("Cross-sections at x = 0 (module 3)", &outlines)?,
    )?;
    println!(
        "wrote VTK files and cross_sections.svg to {}",
        out.display()
    );
    Ok(())
}
