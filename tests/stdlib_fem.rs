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
