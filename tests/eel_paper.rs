//! The robot's paper mode and the beam calibration (`models/eel/paper/`,
//! `models/eel/beam_calibration.eel`, docs/eel-robot.md): the rod section against the
//! closed-form cantilever and central differences; the per-element structure (head and
//! coupler rods, module and tail sections) through the paper-mode optimization model's
//! gradient check; Table 2 in paper mode (the baseline's cost of transport within 5 % of
//! the paper's 37.2 J/m); and the beam module calibrated against the FEM module, with its
//! factor being the one the physical robot uses.

mod robot_common;

use eel::runtime::CheckOptions;
use robot_common::{compile, model_path, report};

/// A cantilever of the `Rod` section (robot.eel) under a tip load: the tip deflection is
/// `P L^3 / (3 E I)`, `I = pi r^4 / 4`, exact for any number of Euler-Bernoulli
/// elements; the axial stretch `N L / (E A)`; and the derivatives of both with respect to
/// the rod's radius and modulus match central differences (tolerance 1e-6).
#[test]
fn the_rod_section_gives_the_closed_form_cantilever_and_exact_derivatives() {
    let robot = model_path("robot.eel");
    let src = format!(
        r#"
use "{}"
design r = 2 in [1, 10]                    # mm
design E = 24 in [1, 100] scale 0.1        # GPa
let rod = Rod(r * 1e-3, E * 1e9, 0.12, 1850).props
let nodes = [[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.15, 0, 0]]
let loads = [[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [3, 0, 0.5, 0, 0, 0]]
let u = beam.static(nodes, rod, loads, fixed = [0])
minimize u[3, 2] * 1e3
subject to u[3, 0] * 1e6 <= 10
report u[3, 2], u[3, 0], rod
"#,
        robot.display()
    );
    let model = eel::compile_str("rod.eel", &src).unwrap_or_else(|e| panic!("{e}"));
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &design).unwrap();
    let (r, e, l) = (0.002f64, 24e9f64, 0.15f64);
    let i = std::f64::consts::PI * r.powi(4) / 4.0;
    let a = std::f64::consts::PI * r * r;
    let w = report(&model, &out, "u[3, 2]").data()[0];
    let ux = report(&model, &out, "u[3, 0]").data()[0];
    let w_exact = 0.5 * l.powi(3) / (3.0 * e * i);
    let ux_exact = 3.0 * l / (e * a);
    eprintln!(
        "rod cantilever: w = {w:.6e} (exact {w_exact:.6e}), u = {ux:.6e} (exact {ux_exact:.6e})"
    );
    assert!((w - w_exact).abs() <= 1e-10 * w_exact, "{w} vs {w_exact}");
    assert!(
        (ux - ux_exact).abs() <= 1e-10 * ux_exact,
        "{ux} vs {ux_exact}"
    );
    let rep = model
        .check_derivatives(&design, &CheckOptions::default())
        .unwrap()
        .expect("an objective and a constraint");
    eprintln!("rod: {rep}");
    assert!(rep.fd_error <= 1e-6, "{rep}");
}

/// Table 2 in paper mode: the baseline's cost of transport as the paper's code reports
/// it is within 5 % of 37.2 J/m; the reported labels exist; the paper's optimum costs
/// less than the baseline; `paper_power` is (1/dt - 1) P to within the response's
/// discretization (the identity holds exactly for the continuous periodic response).
#[test]
fn table_2_in_paper_mode() {
    let model = compile("paper/table2.eel");
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &[]).unwrap();
    let get = |l: &str| report(&model, &out, l).data()[0];
    let base = get("baseline_paper_cost_of_transport");
    let opt = get("optimum_paper_cost_of_transport");
    let red = get("reduction");
    let (fb, fo) = (get("baseline_net_force"), get("optimum_net_force"));
    let (pb, po) = (get("baseline_power"), get("optimum_power"));
    eprintln!(
        "paper mode: baseline {base:.3} J/m, optimum {opt:.3} J/m, reduction {red:.4}, \
         net forces {fb:.3e} / {fo:.3e} N, P {pb:.4e} / {po:.4e} W"
    );
    assert!((base - 37.2).abs() <= 0.05 * 37.2, "baseline {base} J/m");
    assert!(opt > 0.0 && opt < base, "optimum {opt} J/m");
    assert!((red - (1.0 - opt / base)).abs() < 1e-12);
    assert!(fb.is_finite() && fo.is_finite());
    // paper_power = P/dt + <m' theta>, with <m' theta> = -<m theta'> for a periodic
    // response: (1/dt - 1) P, dt = 1 / (26 f).
    let factor = 26.0 * 0.766 - 1.0;
    let paper = get("baseline.paper_power");
    assert!(
        (paper / pb - factor).abs() <= 0.05 * factor,
        "paper_power / P = {} vs 1/dt - 1 = {factor}",
        paper / pb
    );
}

/// The paper-mode optimization model (head and coupler rods, module and tail sections,
/// moment factors, the nose-marched kinematic friction): its adjoint gradient at the
/// start matches central differences (the check of `eelc grad --check --step 3e-5`,
/// tolerance 1e-5). The differences are noise-limited at small steps (the start's 226 kPa
/// swings the tail 4 cm) and truncation-limited at large ones: with the trim written as
/// the thrust/friction ratio, measured worst errors 1.8e-4 with step 6e-6 (7.3e-6 after
/// the CLI's step study), 9.1e-6 with 3e-5, 1.8e-5 with 1e-4 (the height column).
#[test]
fn the_paper_mode_gradient_matches_finite_differences() {
    let model = compile("paper/dynamic.eel");
    let design = model.initial_design();
    let opts = CheckOptions {
        step: 3e-5,
        ..Default::default()
    };
    let rep = model
        .check_derivatives(&design, &opts)
        .unwrap()
        .expect("an objective and a constraint");
    eprintln!("paper/dynamic.eel: {rep}");
    assert!(rep.fd_error <= 1e-5, "{rep}");
}

/// The beam module calibrated against the FEM module (fem.solve on the real mesh at 5,
/// 15 and 30 kPa): the angles agree to 5 % with the least-squares factor, and the
/// physical robot (robot.eel) uses that factor.
#[test]
fn the_beam_is_calibrated_against_the_fem_module() {
    let model = compile("beam_calibration.eel");
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &design).unwrap();
    let k = report(&model, &out, "k_p").data()[0];
    let mismatch = report(&model, &out, "angle_mismatch").data()[0];
    let fem = report(&model, &out, "fem_angle");
    eprintln!(
        "k_p = {k:.5}, angle_mismatch = {mismatch:.4}, FEM angles {:?} rad",
        fem.data()
    );
    assert!(mismatch <= 0.05, "angle mismatch {mismatch}");
    assert!(
        fem.data().windows(2).all(|w| w[1] > w[0]),
        "{:?}",
        fem.data()
    );
    let robot = std::fs::read_to_string(model_path("robot.eel")).unwrap();
    let used: f64 = robot
        .split("pressure_factor = ")
        .nth(1)
        .and_then(|t| t.split(',').next())
        .and_then(|t| t.trim().parse().ok())
        .expect("Robot's pressure_factor default");
    assert!(
        (used - k).abs() <= 1e-4 * k,
        "robot.eel uses pressure_factor = {used}, beam_calibration.eel gives {k:.5}"
    );
}

/// The frequency-landscape model (both modes trimmed by a bracketed pressure) compiles
/// with its two solves and the reports the docs' table reads. (Running it takes about a
/// minute per frequency; docs/eel-robot.md has the figures.)
#[test]
fn the_landscape_model_compiles_with_its_reports() {
    let model = compile("landscape.eel");
    for label in [
        "physical_trim_pressure",
        "physical_cost_of_transport",
        "paper_trim_pressure",
        "paper_cost_of_transport",
    ] {
        assert!(
            model.reports.iter().any(|r| r.label == label),
            "landscape.eel reports no `{label}`"
        );
    }
}
