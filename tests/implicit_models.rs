//! The example models built on implicit states and rolled loops: Sellar (Gauss–Seidel and
//! Newton) optimized to its published optimum, a nonlinear system, an implicit-midpoint
//! oscillator against its exact solution, and a periodic steady state found by a solve
//! around a loop against the analytic steady-state amplitude. Every model's derivatives
//! are checked against central finite differences (`FD_TOL`) and reverse against forward
//! mode with the dot-product test (`AD_TOL`).

use eel::lang::problem::ModelNlp;
use eel::runtime::CheckOptions;
use eel::runtime::optim::{Options, Status, sqp};

const FD_TOL: f64 = 1e-6;
const AD_TOL: f64 = 1e-12;

fn model(name: &str) -> eel::lang::Model {
    let path = format!("{}/models/examples/{name}.eel", env!("CARGO_MANIFEST_DIR"));
    eel::compile_file(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn check(m: &eel::lang::Model, label: &str) {
    let r = m
        .check_derivatives(&m.initial_design(), &CheckOptions::default())
        .unwrap()
        .expect("a problem with derivatives");
    r.verify_both_modes(FD_TOL, AD_TOL)
        .unwrap_or_else(|e| panic!("{label}: {e}"));
}

fn reports(m: &eel::lang::Model) -> Vec<Vec<f64>> {
    let mut ev = m.program.evaluator();
    let e = m.evaluate(&mut ev, &m.initial_design()).unwrap();
    e.reports.iter().map(|t| t.data().to_vec()).collect()
}

#[test]
fn sellar_converges_to_the_published_optimum_with_either_coupled_solver() {
    for name in ["sellar", "sellar_newton"] {
        let m = model(name);
        // The coupled state at the start z = (5, 2), x = 1.
        let r = reports(&m);
        assert!(
            (r[0][0] - 25.58830237).abs() < 1e-7,
            "{name}: y1 = {}",
            r[0][0]
        );
        assert!(
            (r[1][0] - 12.05848815).abs() < 1e-7,
            "{name}: y2 = {}",
            r[1][0]
        );
        check(&m, name);
        let mut nlp = ModelNlp::new(&m);
        let x0 = nlp.start();
        let res = sqp::minimize(&mut nlp, &x0, &Options::default(), &mut |_| {});
        assert_eq!(res.status, Status::Converged, "{name}");
        let x = nlp.unflatten(&res.x);
        let x: Vec<f64> = x.iter().map(|t| t.data()[0]).collect();
        assert!((res.f - 3.18339).abs() < 1e-5, "{name}: f = {}", res.f);
        assert!((x[0] - 1.9776).abs() < 1e-4, "{name}: z1 = {}", x[0]);
        assert!(x[1].abs() < 1e-8 && x[2].abs() < 1e-8, "{name}: {x:?}");
    }
}

#[test]
fn a_nonlinear_system_solved_by_newton_differentiates_exactly() {
    let m = model("nonlinear_system");
    let r = reports(&m);
    let (x, y) = (r[0][0], r[1][0]);
    assert!((x * x + y * y - 4.0).abs() < 1e-12);
    assert!((y - 0.5 * x * x - 0.1 * x.sin()).abs() < 1e-12);
    check(&m, "nonlinear_system");
}

#[test]
fn the_implicit_midpoint_oscillator_follows_the_exact_solution() {
    let m = model("oscillator");
    let r = reports(&m);
    let (k, c, mass, x0, t) = (4.0f64, 0.4f64, 1.0f64, 0.1, 10.0);
    let w = (k / mass).sqrt();
    let zeta = c / (2.0 * (k * mass).sqrt());
    let wd = w * (1.0 - zeta * zeta).sqrt();
    let exact = x0 * (-zeta * w * t).exp() * ((wd * t).cos() + zeta * w / wd * (wd * t).sin());
    // Implicit midpoint is second order and conserves the amplitude of an undamped
    // oscillator; its error is a phase lag of about w^3 dt^2 t / 12 radians, which bounds
    // the displacement error by x0 times that lag (6.7e-5 x0 here).
    let bound = x0 * w.powi(3) * 0.01f64.powi(2) * t / 12.0;
    assert!(
        (r[0][0] - exact).abs() < bound,
        "x(10) = {} vs exact {exact}",
        r[0][0]
    );
    check(&m, "oscillator");
}

#[test]
fn a_solve_around_a_loop_finds_the_periodic_steady_state() {
    let m = model("periodic_oscillator");
    let r = reports(&m);
    // The state closes: one more period from (x0, v0) returns to it.
    assert!((r[2][0] - r[0][0]).abs() < 1e-12, "{r:?}");
    assert!((r[3][0] - r[1][0]).abs() < 1e-12, "{r:?}");
    // Amplitude of the steady state vs the continuous-time formula.
    let (k, c, mass, f, w) = (4.0f64, 0.4f64, 1.0f64, 1.0f64, 1.5f64);
    let amp = f / ((k - mass * w * w).powi(2) + (c * w).powi(2)).sqrt();
    let num = (r[0][0].powi(2) + (r[1][0] / w).powi(2)).sqrt();
    assert!((num - amp).abs() < 1e-3 * amp, "amplitude {num} vs {amp}");
    // Mean dissipated power c <v^2> = c (w X)^2 / 2.
    let p = c * (w * amp).powi(2) / 2.0;
    assert!((r[4][0] - p).abs() < 2e-3 * p, "power {} vs {p}", r[4][0]);
    check(&m, "periodic_oscillator");
}

/// The implicit-midpoint oscillator over `n` steps, written as a `scan` (rolled) or as `n`
/// chained `let`s, each with its own nested `solve` (unrolled).
fn oscillator_text(n: usize, rolled: bool) -> String {
    let mut s = String::from(
        "param m = 1 [kg]\nparam dt = 0.05 [s]\ndesign k = 4 [N/m] in [1, 10]\ndesign c = 0.4 [N*s/m] in [0.1, 2]\n",
    );
    let step = |x: &str, v: &str| {
        format!(
            "solve xn = {x}, vn = {v} such that {{\n xn == {x} + dt * ({v} + vn) / 2\n vn == {v} - dt * (c * ({v} + vn) / 2 + k * ({x} + xn) / 2) / m\n}} using newton(tol = 1e-14)"
        )
    };
    if rolled {
        s += &format!(
            "let sim = scan i in range({n}) with x = 0.1 [m], v = 0 [m/s] {{\n let mid = {}\n next x = mid.xn\n next v = mid.vn\n average x2 = x^2\n}}\nminimize sim.x2 + sim.x * 1 [m]\n",
            step("x", "v")
        );
    } else {
        s += "let x0 = 0.1 [m]\nlet v0 = 0 [m/s]\n";
        let mut sum = String::from("x0^2");
        for t in 0..n {
            s += &format!("let s{t} = {}\n", step(&format!("x{t}"), &format!("v{t}")));
            s += &format!("let x{} = s{t}.xn\nlet v{} = s{t}.vn\n", t + 1, t + 1);
            if t + 1 < n {
                sum += &format!(" + x{}^2", t + 1);
            }
        }
        s += &format!("minimize ({sum}) / {n} + x{n} * 1 [m]\n");
    }
    s
}

#[test]
fn the_rolled_oscillator_matches_the_unrolled_one_in_value_and_gradient() {
    let n = 25;
    let mut g = Vec::new();
    for rolled in [true, false] {
        let m = eel::compile_str("oscillator.eel", &oscillator_text(n, rolled))
            .unwrap_or_else(|e| panic!("rolled {rolled}: {e}"));
        if rolled {
            // The rolled model against finite differences; the unrolled one against it.
            check(&m, "rolled");
        }
        let mut ev = m.program.evaluator();
        let r = m
            .gradients(&mut ev, &m.initial_design(), eel::Mode::Reverse)
            .unwrap();
        let f = r.values.objective.unwrap();
        let d: Vec<f64> = r.objective.unwrap().iter().map(|t| t.data()[0]).collect();
        g.push((f, d));
    }
    let ((fa, ga), (fb, gb)) = (&g[0], &g[1]);
    assert!((fa - fb).abs() <= 1e-13 * fb.abs(), "{fa} vs {fb}");
    for (a, b) in ga.iter().zip(gb) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-12), "{a} vs {b}");
    }
}
