//! The geometry stdlib end to end: `models/geometry/eel_body.eel` compiles, runs, meets
//! its targets and passes the model derivative check; the zero design reproduces the
//! baseline volume; every mesh coordinate's derivative with respect to the width and
//! height variables matches central differences; the VTK exports parse back and the
//! cross-section overlay (`eel::plot::sections`) draws each outline.

use eel::runtime::{CheckOptions, Tensor, check_program};
use eel::stdlib::geometry::export::{
    Outline, parse_vtk, section_outline, vtk_control_grid, vtk_polyline, vtk_quad_grids, vtk_quads,
    vtk_volume_surface,
};
use eel::stdlib::geometry::mesh::{
    BEAM_STATIONS, PanelMeshOptions, beam_params, panel_params, section_params,
};
use eel::stdlib::geometry::sectional::{SectionalFfd, SectionalOptions};
use eel::stdlib::geometry::{BSpline, load_volume};
use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn baseline() -> PathBuf {
    root().join("models/eel/data/baseline_volume.json")
}

fn compile(path: &Path) -> eel::Model {
    eel::compile_file(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn the_body_model_compiles_runs_and_passes_its_derivative_check() {
    let model = compile(&root().join("models/geometry/eel_body.eel"));
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &design).unwrap();
    // shape.dimensions: the length parameter and the height design are met.
    let dims = out.reports[0].data();
    assert!((dims[0] - 0.45058).abs() <= 1e-10 * 0.45058, "{dims:?}");
    assert!((dims[1] - 0.07).abs() <= 1e-10 * 0.07, "{dims:?}");
    // Beam nodes at their stations (the last one clamped to the tail tip).
    let x = out.reports[2].data();
    assert_eq!(x.len(), 14);
    assert!(x.windows(2).all(|w| w[1] < w[0]), "{x:?}");
    let report = model
        .check_derivatives(&design, &CheckOptions::default())
        .unwrap()
        .expect("the model has an objective and constraints");
    eprintln!("eel_body.eel: {report}");
    report.verify_both_modes(1e-6, 1e-12).unwrap();
}

#[test]
fn the_zero_design_reproduces_the_baseline() {
    let body = load_volume(&baseline()).unwrap();
    let [l0, h0, _] = SectionalFfd::new(&body, &SectionalOptions::default())
        .unwrap()
        .baseline_dimensions();
    let mut model = compile(&root().join("models/geometry/eel_body.eel"));
    model.set_param("length", Tensor::scalar(l0)).unwrap();
    let mut ev = model.program.evaluator();
    let out = model
        .evaluate(&mut ev, &[Tensor::zeros([4]), Tensor::scalar(h0)])
        .unwrap();
    let deviation = out.reports[5].item().unwrap();
    assert!(
        deviation < 1e-12,
        "the zero design moves the body by {deviation:e} m"
    );
    let stretch = out.reports[1].data();
    assert!(stretch.iter().all(|s| s.abs() < 1e-14), "{stretch:?}");
}

#[test]
fn mesh_coordinates_have_exact_derivatives_in_width_and_height() {
    // Each mesh is probed by four fixed pseudo-random weightings of all its coordinates,
    // each a constraint, so the model check compares derivatives that involve every
    // coordinate with central differences. (Coordinate by coordinate, the rows that are
    // zero by symmetry, such as z on the center line, hold only round-off-sized
    // derivatives that differences cannot resolve.) The length is a design variable too.
    // The bounds are 0, so that the constrained values are the probes themselves (an
    // offset would add its round-off to the differences).
    let meshes = [
        (
            "geometry.panel_mesh(shape.control_points, volume = vol)",
            43 * 9 * 3,
        ),
        (
            "geometry.beam_nodes(shape.control_points, volume = vol)",
            14 * 3,
        ),
        (
            "geometry.sections(shape.control_points, volume = vol, x = [0.1, -0.02], nv = 8, nw = 2)",
            2 * 9 * 3 * 3,
        ),
    ];
    let mut text = format!(
        r#"use geometry
let vol = "{}"
design width[4] = [0.5, -0.3, 0.2, -0.1] in [-0.4, 1.0]
design height = 5.5 [cm] in [4, 13.35]
design length = 0.46 [m] in [0.35, 0.55]
let shape = geometry.sectional_ffd(width, height, length, volume = vol)
subject to shape.dimensions >= 0
"#,
        baseline().display()
    );
    for (mesh, n) in meshes {
        for k in 1..=4 {
            text.push_str(&format!(
                "subject to sum(reshape({mesh}, [{n}]) * sin(linspace(1, {n}, {n}) * {})) >= 0\n",
                12.9898 * k as f64
            ));
        }
    }
    let model = eel::compile_str("meshes.eel", &text).unwrap_or_else(|e| panic!("{e}"));
    let inputs = model.inputs(&model.initial_design());
    let outputs: Vec<usize> = model.constraints.iter().map(|c| c.output).collect();
    // The dimensions, the panel mesh and the sections against all six design numbers.
    let of: Vec<usize> = outputs[..5].iter().chain(&outputs[9..]).copied().collect();
    let report = check_program(
        &model.program,
        &inputs,
        &[0, 1, 2],
        &of,
        &CheckOptions::default(),
    )
    .unwrap();
    assert_eq!(report.size, (3 + 8, 6));
    eprintln!("mesh probes: {report}");
    report.verify_both_modes(1e-6, 1e-12).unwrap();
    // The probes of the panel mesh and the sections depend on every width variable and
    // the height.
    let j = &report.jacobian;
    for r in 3..11 {
        for c in 0..5 {
            assert!(j.data[r * j.cols + c].abs() > 1e-6, "probe {r}, design {c}");
        }
    }
    // The beam nodes sit on the center line, which the widths move only by the baseline's
    // asymmetry (derivatives near 1e-8, below what differences resolve next to the
    // length's): against the height and the length.
    let report = check_program(
        &model.program,
        &inputs,
        &[1, 2],
        &outputs[5..9],
        &CheckOptions::default(),
    )
    .unwrap();
    eprintln!("beam probes: {report}");
    report.verify_both_modes(1e-6, 1e-12).unwrap();
    let j = &report.jacobian;
    assert!(
        (0..4).all(|r| j.data[r * j.cols + 1].abs() > 1e-3),
        "the length moves the nodes"
    );
}

#[test]
fn exports_parse_back() {
    let body = load_volume(&baseline()).unwrap();
    let model = SectionalFfd::new(&body, &SectionalOptions::default()).unwrap();
    let sol = model
        .solve(&[0.86, -0.4, -0.4, -0.34], 0.04, 0.4506)
        .unwrap();
    let mut cp = vec![0.0; body.control_points().len()];
    model.body_control_points(&sol.q, &mut cp);
    let design = BSpline::new(body.bases().to_vec(), 3, cp).unwrap();
    let eval = |v: &BSpline, t: &[f64]| v.evaluate_many(t).unwrap();
    let dir = std::env::temp_dir().join(format!("eel-geometry-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let o = PanelMeshOptions::default();
    let panels = eval(&design, &panel_params(&o).unwrap());
    let grids = eval(&design, &section_params(&body, &BEAM_STATIONS, 16, 8));
    let list: Vec<(usize, usize, &[f64])> = grids.chunks(17 * 9 * 3).map(|g| (16, 8, g)).collect();
    let files = [
        (
            "surface.vtk",
            vtk_volume_surface("surface", &design, [40, 8, 8]),
            (2 * (9 * 9 + 41 * 9 + 41 * 9), 2 * (64 + 320 + 320)),
        ),
        (
            "block.vtk",
            vtk_control_grid("block", model.ffd().block()),
            (2 * 7 * 4, 0),
        ),
        (
            "panels.vtk",
            vtk_quads("panels", o.around, o.span, &panels),
            (43 * 9, 42 * 8),
        ),
        (
            "beam.vtk",
            vtk_polyline("beam", &eval(&design, &beam_params(&body, &BEAM_STATIONS))),
            (14, 1),
        ),
        (
            "sections.vtk",
            vtk_quad_grids("sections", &list),
            (14 * 17 * 9, 14 * 16 * 8),
        ),
    ];
    for (name, text, (n_points, n_cells)) in &files {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let back = parse_vtk(&std::fs::read_to_string(&path).unwrap())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(
            (back.points.len(), back.cells.len()),
            (*n_points, *n_cells),
            "{name}"
        );
    }
    let t = section_params(&body, &[0.0], 12, 6);
    let outlines: Vec<Outline> = [
        (&body as &BSpline, "baseline", [0x88, 0x88, 0x88]),
        (&design, "design", [0xdc, 0x14, 0x3c]),
    ]
    .iter()
    .map(|(v, label, color)| Outline {
        label: label.to_string(),
        color: *color,
        points: section_outline(&eval(v, &t), 12, 6),
    })
    .collect();
    assert_eq!(outlines[0].points.len(), 2 * (12 + 6));
    let svg = eel::plot::sections("x = 0", &outlines).unwrap();
    std::fs::write(dir.join("sections.svg"), &svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("baseline") && svg.contains("design") && svg.contains("z (width) [mm]"));
    // Each outline is one closed line, plus its legend line.
    assert_eq!(svg.matches(r##"stroke="#DC143C""##).count(), 2);
    assert_eq!(svg.matches(r##"stroke="#888888""##).count(), 2);
    std::fs::remove_dir_all(&dir).ok();
}
