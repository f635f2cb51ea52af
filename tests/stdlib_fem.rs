//! The FEM calibration model `models/fem/calibration.eel` through the compiler and the
//! optimizer: its data are angles the model itself computed at known moduli, and SQP
//! recovers those moduli from a distant start with exact gradients (fem.solve's adjoint).

use eel::lang::problem::ModelNlp;
use eel::runtime::Tensor;
use eel::runtime::optim::{Options, Status, sqp};
use std::path::Path;

const TRUE_E_S: f64 = 0.25e6;
const TRUE_E_C: f64 = 2.0e6;

fn model() -> eel::Model {
    // The model's CSV path is relative to the model's file (tests/hardening.rs runs it
    // from another working directory).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    eel::compile_file(root.join("models/fem/calibration.eel")).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn the_data_are_the_models_own_angles_at_the_true_moduli() {
    let m = model();
    let mut ev = m.program.evaluator();
    let e = m
        .evaluate(
            &mut ev,
            &[Tensor::scalar(TRUE_E_S), Tensor::scalar(TRUE_E_C)],
        )
        .unwrap();
    let angles = e.reports[1].data().to_vec();
    println!(
        "angles at the true moduli: {angles:?}, rmse {:e}",
        e.reports[0].item().unwrap()
    );
    assert!(
        e.reports[0].item().unwrap() <= 1e-9,
        "rmse {:?}",
        e.reports[0]
    );
    // A second evaluation at the start has a clearly positive misfit.
    let s = m.evaluate(&mut ev, &m.initial_design()).unwrap();
    assert!(s.reports[0].item().unwrap() > 0.05, "{:?}", s.reports[0]);
}

#[test]
fn sqp_recovers_the_moduli_with_exact_gradients() {
    let m = model();
    // The gradient through fem.solve against central differences (model level).
    let mut ev = m.program.evaluator();
    let g = m
        .gradients(&mut ev, &m.initial_design(), eel::Mode::Auto)
        .unwrap();
    let g = g.objective.unwrap();
    for (i, h) in [(0usize, 1.0), (1, 10.0)] {
        let mut f = |d: f64| {
            let mut x = m.initial_design();
            x[i] = Tensor::scalar(x[i].item().unwrap() + d);
            m.evaluate(&mut ev, &x).unwrap().objective.unwrap()
        };
        let fd = (f(h) - f(-h)) / (2.0 * h);
        let ex = g[i].item().unwrap();
        println!("d mse / d design {i}: exact {ex:.8e}, central difference {fd:.8e}");
        assert!((ex - fd).abs() <= 1e-6 * fd.abs(), "{ex} vs {fd}");
    }
    let mut nlp = ModelNlp::new(&m);
    let x0 = nlp.start();
    let t = std::time::Instant::now();
    let r = sqp::minimize(&mut nlp, &x0, &Options::default(), &mut |_| {});
    let x = nlp.unflatten(&r.x);
    let (es, ec) = (x[0].item().unwrap(), x[1].item().unwrap());
    println!(
        "SQP: {} after {} iterations, {} evaluations, {:.1} s: E_s = {es:.6e}, E_c = {ec:.6e}, mse {:.3e}",
        r.status,
        r.iterations,
        r.evaluations,
        t.elapsed().as_secs_f64(),
        r.f
    );
    assert_eq!(r.status, Status::Converged);
    let (rs, rc) = ((es / TRUE_E_S - 1.0).abs(), (ec / TRUE_E_C - 1.0).abs());
    println!("relative errors: E_s {rs:.2e}, E_c {rc:.2e}");
    assert!(rs <= 1e-5 && rc <= 1e-5, "{rs} {rc}");
}

#[test]
fn the_actuator_module_model_compiles() {
    // Building fem.solve reads the 47,020-tetrahedron mesh and sets up the problem; the
    // solve itself (about 30 s) runs in `the_actuator_module_model_runs` (ignored).
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let m = eel::compile_file(root.join("models/fem/actuator_module.eel"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(m.params.len(), 5);
    assert_eq!(m.reports.len(), 2);
}

#[test]
#[ignore = "solves the 47,020-tetrahedron module (about 30 s on two cores)"]
fn the_actuator_module_model_runs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let m = eel::compile_file(root.join("models/fem/actuator_module.eel"))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut ev = m.program.evaluator();
    let e = m.evaluate(&mut ev, &[]).unwrap();
    let (angle, work) = (e.reports[0].item().unwrap(), e.reports[1].item().unwrap());
    println!("module at 20 kPa: angle {angle} rad, work {work} J");
    // The benchmark's figures (stdlib/benches/fem.rs).
    assert!(
        (angle - 0.0658).abs() < 1e-3 && (work - 0.1577).abs() < 1e-3,
        "{angle} {work}"
    );
}

/// A failed FEM solve is a diagnostic at the `fem.solve` call: the module mirrored in z
/// (every tetrahedron inverted) fails at its first assembly, and `Model::diagnose` puts
/// the error on the call's line.
#[test]
fn a_failed_fem_solve_points_at_its_call() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("models/fem/actuator_module.eel"))
        .unwrap()
        .replace(
            "let sol = fem.solve(X, mu, lam, p,",
            "let sol = fem.solve(X * [1, 1, -1], mu, lam, p,",
        )
        .replace(
            "let mesh = \"../eel/data/actuator_module.msh\"",
            &format!(
                "let mesh = \"{}\"",
                root.join("models/eel/data/actuator_module.msh").display()
            ),
        );
    let line = text
        .lines()
        .position(|l| l.contains("fem.solve(X * [1, 1, -1]"))
        .unwrap()
        + 1;
    let m = eel::compile_str("mirrored.eel", &text).unwrap_or_else(|e| panic!("{e}"));
    let mut ev = m.program.evaluator();
    let err = match m.evaluate(&mut ev, &m.initial_design()) {
        Err(eel::lang::ModelError::Eval(e)) => e,
        other => panic!("the inverted mesh must fail: {other:?}"),
    };
    let d = m
        .diagnose(&err)
        .expect("the error names the fem.solve node");
    assert!(
        d.message
            .contains("tetrahedron 0 (nodes 1308 4516 5043 4561) is inverted"),
        "{}",
        d.message
    );
    assert_eq!(m.sources.line_col(d.span.file, d.span.start), (line, 11));
}

/// A mesh Gmsh wrote (second order, format 2.2, binary; `stdlib/tests/data/gmsh/make.py`):
/// the 100 x 20 x 20 mm bar clamped at x = 0 under a uniform pressure on its top face,
/// `fem.solve` with quadratic tetrahedra against Timoshenko's tip deflection
/// `q L^4 / (8 E I) + q L^2 / (2 k G A)` (q = p b, Cowper's k = 10 (1 + nu) / (12 + 11 nu)).
/// The fully clamped end (no Poisson contraction there) makes the solid slightly stiffer:
/// measured -2.0 %; tolerance 5 %. Linear tetrahedra lock on the same mesh (stiffer still).
#[test]
fn a_gmsh_cantilever_bends_as_timoshenko_says() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("stdlib/tests/data/gmsh/bar_o2_v22_bin.msh");
    let (e, nu, p, l, b, h): (f64, f64, f64, f64, f64, f64) = (1e6, 0.3, 1.0, 0.1, 0.02, 0.02);
    let tip = |element: &str| -> f64 {
        let text = format!(
            "use fem\n\
             let mesh = \"{}\"\n\
             let X = fem.nodes(mesh = mesh)\n\
             let sol = fem.solve(X, [{}], [{}], {p}, mesh = mesh, plus = [12], fix_tags = [11],\n\
                                 element = \"{element}\")\n\
             report min_reduce(sol.displacement[:, 2])\n",
            mesh.display(),
            e / (2.0 * (1.0 + nu)),
            e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
        );
        let m = eel::compile_str("cantilever.eel", &text).unwrap_or_else(|e| panic!("{e}"));
        let mut ev = m.program.evaluator();
        let out = m.evaluate(&mut ev, &[]).unwrap_or_else(|e| panic!("{e:?}"));
        -out.reports[0].data()[0]
    };
    let (q, i, a) = (p * b, b * h * h * h / 12.0, b * h);
    let k = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let g = e / (2.0 * (1.0 + nu));
    let want = q * l.powi(4) / (8.0 * e * i) + q * l * l / (2.0 * k * g * a);
    let (p2, p1) = (tip("p2"), tip("p1"));
    eprintln!(
        "tip deflection: p2 {p2:.5e} m, p1 {p1:.5e} m, Timoshenko {want:.5e} m ({:+.2} %)",
        100.0 * (p2 / want - 1.0)
    );
    assert!(
        (p2 / want - 1.0).abs() <= 0.05,
        "p2 {p2:e} against {want:e}"
    );
    assert!(p1 < p2, "linear tetrahedra lock: {p1:e} < {p2:e}");
}

/// Lamé's thick-walled tube under internal pressure, in plane strain: a quarter of the
/// tube (Gmsh mesh `stdlib/tests/data/gmsh/quarter_tube.msh`, a = 50 mm, b = 100 mm),
/// symmetry planes x = 0 and y = 0 and both end faces on rollers (`roller_tags`: each
/// plane holds its normal component only), pressure p on the inner face. Radial
/// displacement `u(r) = (1 + nu) p a^2 / (E (b^2 - a^2)) ((1 - 2 nu) r + b^2 / r)` at
/// every node of the inner and outer faces: P2 within 1 % (measured 0.29 %; the faceted
/// circle of the linear mesh's vertices limits it), and the ends held only axially (the
/// nodes there move radially as in the middle).
#[test]
fn a_thick_tube_on_rollers_expands_as_lame_says() {
    let straight = lame_tube("quarter_tube.msh");
    assert!(straight <= 0.01, "radial displacement off by {straight:e}");
    // The same mesh in second order: the edge nodes on the cylinders curve the P2
    // elements (measured below), where straight edges leave the faceted circle.
    let curved = lame_tube("quarter_tube_o2.msh");
    assert!(
        curved <= 0.2 * straight,
        "curved {curved:e}, straight {straight:e}"
    );
}

/// The worst relative error of the radial displacement on the faces of the tube in
/// `name` (asserting plane strain on the way).
fn lame_tube(name: &str) -> f64 {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("stdlib/tests/data/gmsh").join(name);
    let (e, nu, p, a, b): (f64, f64, f64, f64, f64) = (1e6, 0.3, 10.0, 0.05, 0.1);
    let text = format!(
        "use fem\n\
         let mesh = \"{}\"\n\
         let X = fem.nodes(mesh = mesh)\n\
         let sol = fem.solve(X, [{}], [{}], {p}, mesh = mesh, plus = [21],\n\
                             roller_tags = [23, 24, 25, 26], element = \"p2\")\n\
         report X, sol.displacement\n",
        mesh.display(),
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    );
    let m = eel::compile_str("tube.eel", &text).unwrap_or_else(|e| panic!("{e}"));
    let mut ev = m.program.evaluator();
    let out = m.evaluate(&mut ev, &[]).unwrap_or_else(|e| panic!("{e:?}"));
    let (x, u) = (out.reports[0].data(), out.reports[1].data());
    let exact = |r: f64| {
        (1.0 + nu) * p * a * a / (e * (b * b - a * a)) * ((1.0 - 2.0 * nu) * r + b * b / r)
    };
    let (mut worst, mut checked, mut worst_z) = (0.0f64, 0, 0.0f64);
    for (xi, ui) in x.chunks(3).zip(u.chunks(3)) {
        let r = xi[0].hypot(xi[1]);
        worst_z = worst_z.max(ui[2].abs());
        if (r - a).abs() < 1e-9 || (r - b).abs() < 1e-9 {
            let ur = (ui[0] * xi[0] + ui[1] * xi[1]) / r;
            worst = worst.max((ur / exact(r) - 1.0).abs());
            checked += 1;
        }
    }
    eprintln!(
        "Lamé tube, {name}: {checked} nodes on the faces, worst radial error {:.4} %, largest axial displacement {worst_z:.2e} m (u(a) = {:.4e} m)",
        100.0 * worst,
        exact(a)
    );
    assert!(checked > 50, "{checked}");
    // Plane strain: the rollers on both ends keep the axial displacement near zero
    // everywhere; it is not exactly zero because the facets of the curved inner face
    // are not all parallel to the axis (measured 2.8e-4 of u(a)).
    assert!(worst_z <= 1e-3 * exact(a), "axial displacement {worst_z:e}");
    worst
}

/// Both end faces of the tube in one physical group (two parallel planes) are one roller
/// group: the same solution as with a group per face.
#[test]
fn a_roller_group_may_hold_parallel_planes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("stdlib/tests/data/gmsh/quarter_tube.msh"))
        .unwrap()
        .replace(" 0.0200001 1 26 4 14 ", " 0.0200001 1 25 4 14 ");
    let dir = std::env::temp_dir().join(format!("eel-rollers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let merged = dir.join("tube_merged.msh");
    std::fs::write(&merged, text).unwrap();
    let solve = |mesh: &Path, rollers: &str| -> Vec<f64> {
        let text = format!(
            "use fem
let mesh = \"{}\"
let sol = fem.solve(fem.nodes(mesh = mesh), [4e5], [6e5], 10, mesh = mesh, plus = [21], roller_tags = {rollers})
report sol.displacement
",
            mesh.display()
        );
        let m = eel::compile_str("merged.eel", &text).unwrap_or_else(|e| panic!("{e}"));
        let mut ev = m.program.evaluator();
        m.evaluate(&mut ev, &[]).unwrap().reports[0].data().to_vec()
    };
    let one = solve(&merged, "[23, 24, 25]");
    let two = solve(
        &root.join("stdlib/tests/data/gmsh/quarter_tube.msh"),
        "[23, 24, 25, 26]",
    );
    assert_eq!(one, two);
    std::fs::remove_dir_all(&dir).ok();
}

/// Roller supports that cannot be: a curved group, a box without its direction.
#[test]
fn bad_rollers_are_errors_naming_the_attribute() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("stdlib/tests/data/gmsh/quarter_tube.msh");
    for (attrs, want) in [
        (
            "roller_tags = [21, 23]",
            "`roller_tags`: surface group 21 does not lie in planes perpendicular to one of x, y, z",
        ),
        (
            "roller_box = [-1, 1, -1, 1, -0.001, 0.001]",
            "`roller_dirs` takes one component (0 = x, 1 = y, 2 = z) per `roller_box` box: 1 box(es), got []",
        ),
        (
            "roller_box = [-1, 1, -1, 1, -0.001, 0.001], roller_dirs = [3]",
            "got [3]",
        ),
        ("roller_tags = [99]", "the mesh has no surface group 99"),
    ] {
        let text = format!(
            "use fem\nlet mesh = \"{}\"\nlet sol = fem.solve(fem.nodes(mesh = mesh), [1e5], [1e5], 1, mesh = mesh, plus = [21], {attrs})\nreport sol.angle\n",
            mesh.display()
        );
        let msg = match eel::compile_str("rollers.eel", &text) {
            Err(e) => e.to_string(),
            Ok(m) => {
                let mut ev = m.program.evaluator();
                format!("{:?}", m.evaluate(&mut ev, &[]).err())
            }
        };
        assert!(msg.contains(want), "{attrs}: {msg}");
    }
}

/// The adjoint of `fem.solve` with roller supports only (a box on three symmetry
/// planes, pushed on the fourth face) against central differences: with respect to
/// Young's modulus, the pressure and a stretch of the nodes (shape derivatives).
/// Tolerances 1e-6 (the solve's tolerance 1e-10 over the step), 1e-10 (modes).
#[test]
fn fem_derivatives_on_rollers_match_central_differences() {
    let text = "use fem\n\
        design E = 2e5 in [1e5, 1e6] scale 1e-5\n\
        design p = 3e3 in [1e3, 1e4] scale 1e-3\n\
        design s = 1.0 in [0.5, 2]\n\
        param nu = 0.3\n\
        let X = fem.nodes(box = [0.04, 0.01, 0.01], cells = [4, 2, 2]) * stack(s, 1, 1)\n\
        let sol = fem.solve(X, stack(E / (2 * (1 + nu))), stack(E * nu / ((1 + nu) * (1 - 2 * nu))), p,\n\
                            box = [0.04, 0.01, 0.01], cells = [4, 2, 2], plus = [2],\n\
                            roller_tags = [1, 3, 5], rtol = 1e-12)\n\
        minimize sol.work * 1e6\n\
        subject to sum(sol.displacement[:, 0]) * 1e4 <= 1 [m]\n";
    let m = eel::compile_str("rollers_grad.eel", text).unwrap_or_else(|e| panic!("{e}"));
    let rep = m
        .check_derivatives(&m.initial_design(), &eel::runtime::CheckOptions::default())
        .unwrap()
        .expect("an objective and a constraint");
    eprintln!("fem.solve on rollers: {rep}");
    assert!(rep.fd_error <= 1e-6, "{rep}");
    // Forward and reverse mode agree and pass the dot-product test (1e-10).
    assert!(rep.fwd_rev_error.is_some_and(|e| e <= 1e-10), "{rep}");
    assert!(rep.dot_error.is_some_and(|e| e <= 1e-10), "{rep}");
}

/// The adjoint of `fem.solve` with curved quadratic elements (the second-order quarter
/// tube, its edge nodes off the straight edges) against central differences in E, p
/// and a stretch of the nodes: the edge nodes keep their offsets when the corners move,
/// so the shape derivatives are those of the lifted coordinates (and the forward mode's
/// tangents carry no offset). Tolerances 1e-6 (differences), 1e-10 (modes).
#[test]
fn curved_p2_derivatives_match_central_differences() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("stdlib/tests/data/gmsh/quarter_tube_o2.msh");
    let text = format!(
        "use fem\n\
         design E = 1e6 in [1e5, 1e7] scale 1e-6\n\
         design p = 1e3 in [1e2, 1e4] scale 1e-3\n\
         design s = 1.0 in [0.5, 2]\n\
         param nu = 0.3\n\
         let mesh = \"{}\"\n\
         let X = fem.nodes(mesh = mesh) * stack(s, s, 1)\n\
         let sol = fem.solve(X, stack(E / (2 * (1 + nu))), stack(E * nu / ((1 + nu) * (1 - 2 * nu))), p,\n\
                             mesh = mesh, plus = [21], roller_tags = [23, 24, 25, 26],\n\
                             element = \"p2\", rtol = 1e-12)\n\
         minimize sol.work * 1e4\n\
         subject to sum(sol.displacement[:, 0]) * 1e3 <= 1 [m]\n",
        mesh.display()
    );
    let m = eel::compile_str("curved_grad.eel", &text).unwrap_or_else(|e| panic!("{e}"));
    let rep = m
        .check_derivatives(&m.initial_design(), &eel::runtime::CheckOptions::default())
        .unwrap()
        .expect("an objective and a constraint");
    eprintln!("curved P2: {rep}");
    assert!(rep.fd_error <= 1e-6, "{rep}");
    // Forward and reverse mode agree and pass the dot-product test (1e-10).
    assert!(rep.fwd_rev_error.is_some_and(|e| e <= 1e-10), "{rep}");
    assert!(rep.dot_error.is_some_and(|e| e <= 1e-10), "{rep}");
}

/// The bar of `a_gmsh_cantilever_bends_as_timoshenko_says` under its own weight
/// (`body_force`, a dead load per unit volume) instead of a pressure: the tip deflection
/// against Timoshenko's `q L^4 / (8 E I) + q L^2 / (2 k G A)` with `q = |b| A`; P2 within
/// 5 % (measured -2.3 %: the fully clamped end), and the result does not depend on the
/// load stepping (one step or two).
#[test]
fn a_gmsh_cantilever_sags_under_its_weight_as_timoshenko_says() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("stdlib/tests/data/gmsh/bar_o2_v22_bin.msh");
    let (e, nu, bz, l, b, h): (f64, f64, f64, f64, f64, f64) = (1e6, 0.3, 1000.0, 0.1, 0.02, 0.02);
    let tip = |steps: usize| -> f64 {
        let text = format!(
            "use fem\n\
             let mesh = \"{}\"\n\
             let X = fem.nodes(mesh = mesh)\n\
             let sol = fem.solve(X, [{}], [{}], 0, mesh = mesh, fix_tags = [11],\n\
                                 body_force = [0, 0, -{bz}] [N/m^3], element = \"p2\", steps = {steps})\n\
             report min_reduce(sol.displacement[:, 2])\n",
            mesh.display(),
            e / (2.0 * (1.0 + nu)),
            e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
        );
        let m = eel::compile_str("sag.eel", &text).unwrap_or_else(|e| panic!("{e}"));
        let mut ev = m.program.evaluator();
        let out = m.evaluate(&mut ev, &[]).unwrap_or_else(|e| panic!("{e:?}"));
        -out.reports[0].data()[0]
    };
    let (q, i, a) = (bz * b * h, b * h * h * h / 12.0, b * h);
    let k = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let g = e / (2.0 * (1.0 + nu));
    let want = q * l.powi(4) / (8.0 * e * i) + q * l * l / (2.0 * k * g * a);
    let (w1, w2) = (tip(1), tip(2));
    eprintln!(
        "self-weight tip deflection: p2 {w1:.5e} m, Timoshenko {want:.5e} m ({:+.2} %); 2 load steps {w2:.5e} m",
        100.0 * (w1 / want - 1.0)
    );
    assert!((w1 / want - 1.0).abs() <= 0.05, "{w1:e} against {want:e}");
    assert!((w1 - w2).abs() <= 1e-8 * w1, "{w1:e} vs {w2:e}");
}

/// The adjoint of `fem.solve` with a body force, tractions on two faces and a pressure
/// against central differences in E, p and a stretch of the nodes (the dead loads depend
/// on the element volumes and face areas), linear and quadratic elements; forward and
/// reverse modes agree.
/// Tolerances 1e-6 (differences), 1e-10 (modes).
#[test]
fn fem_derivatives_with_a_body_force_match_central_differences() {
    for element in ["p1", "p2"] {
        let text = format!(
            "use fem\n\
             design E = 2e5 in [1e5, 1e6] scale 1e-5\n\
             design p = 3e3 in [1e3, 1e4] scale 1e-3\n\
             design s = 1.0 in [0.5, 2]\n\
             param nu = 0.3\n\
             let X = fem.nodes(box = [0.04, 0.01, 0.01], cells = [4, 2, 2]) * stack(s, 1, s)\n\
             let sol = fem.solve(X, stack(E / (2 * (1 + nu))), stack(E * nu / ((1 + nu) * (1 - 2 * nu))), p,\n\
                                 box = [0.04, 0.01, 0.01], cells = [4, 2, 2], plus = [2], fix_tags = [1],\n\
                                 body_force = [1e4, -2e4, -5e4], traction_tags = [4, 6],\n\
                                 traction = [0, 1e3, -2e3, 500, 0, 300], element = \"{element}\", rtol = 1e-12)\n\
             minimize sol.work * 1e6\n\
             subject to sum(sol.displacement[:, 2]) * 1e4 <= 1 [m]\n"
        );
        let m = eel::compile_str("body_grad.eel", &text).unwrap_or_else(|e| panic!("{e}"));
        let rep = m
            .check_derivatives(&m.initial_design(), &eel::runtime::CheckOptions::default())
            .unwrap()
            .expect("an objective and a constraint");
        eprintln!("body force, {element}: {rep}");
        assert!(rep.fd_error <= 1e-6, "{element}: {rep}");
        assert!(
            rep.fwd_rev_error.is_some_and(|e| e <= 1e-10),
            "{element}: {rep}"
        );
        assert!(
            rep.dot_error.is_some_and(|e| e <= 1e-10),
            "{element}: {rep}"
        );
    }
}

/// A box cantilever (100 x 20 x 20 mm, 20 x 4 x 4 cells, clamped at x = 0) loaded by a
/// dead shear traction on its end face x = L (`traction_tags`, tag 2 of the box mesh):
/// the end face's mean deflection against Timoshenko's `P L^3 / (3 E I) + P L / (k G A)`
/// with `P = τ b h`; P2 within 3 % (measured below).
#[test]
fn an_end_loaded_cantilever_bends_as_timoshenko_says() {
    let (e, nu, tau, l, b, h): (f64, f64, f64, f64, f64, f64) = (1e6, 0.3, 1.0, 0.1, 0.02, 0.02);
    let text = format!(
        "use fem\n\
         let X = fem.nodes(box = [{l}, {b}, {h}], cells = [20, 4, 4])\n\
         let sol = fem.solve(X, [{}], [{}], 0, box = [{l}, {b}, {h}], cells = [20, 4, 4],\n\
                             fix_tags = [1], traction_tags = [2], traction = [0, 0, -{tau}] [Pa],\n\
                             element = \"p2\")\n\
         report X, sol.displacement\n",
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    );
    let m = eel::compile_str("end_load.eel", &text).unwrap_or_else(|e| panic!("{e}"));
    let mut ev = m.program.evaluator();
    let out = m.evaluate(&mut ev, &[]).unwrap_or_else(|e| panic!("{e:?}"));
    let (x, u) = (out.reports[0].data(), out.reports[1].data());
    let end: Vec<f64> = x
        .chunks(3)
        .zip(u.chunks(3))
        .filter(|(p, _)| (p[0] - l).abs() < 1e-12)
        .map(|(_, d)| -d[2])
        .collect();
    let w = end.iter().sum::<f64>() / end.len() as f64;
    let (p, i, a) = (tau * b * h, b * h * h * h / 12.0, b * h);
    let k = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let g = e / (2.0 * (1.0 + nu));
    let want = p * l.powi(3) / (3.0 * e * i) + p * l / (k * g * a);
    eprintln!(
        "end-loaded cantilever: {} end nodes, mean deflection {w:.5e} m, Timoshenko {want:.5e} m ({:+.2} %)",
        end.len(),
        100.0 * (w / want - 1.0)
    );
    assert!((w / want - 1.0).abs() <= 0.03, "{w:e} against {want:e}");
}
