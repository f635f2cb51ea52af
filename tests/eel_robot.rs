//! The eel robot models end to end (`models/eel/`, docs/eel-robot.md): the calibrated
//! friction factor trims the baseline at 0.13 m/s and is the one the models use; the
//! dynamic model evaluates on the baseline (dimensions, finite power and force) and its
//! adjoint gradient matches central differences; the phase study shows the thrust
//! collapsing when the back actuator leaves the travelling wave.
//!
//! The setting is the models' own (20 steps per period, a 42 x 8 panel mesh): one
//! evaluation takes about 1.3 s in release mode.

use eel::runtime::Tensor;
use std::path::{Path, PathBuf};

fn model_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/eel")
        .join(name)
}

fn compile(name: &str) -> eel::Model {
    let p = model_path(name);
    eel::compile_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn report(model: &eel::Model, out: &eel::lang::model::Evaluation, label: &str) -> Tensor {
    let i = model
        .reports
        .iter()
        .position(|r| r.label == label)
        .unwrap_or_else(|| panic!("no report `{label}`"));
    out.reports[i].clone()
}

fn param(model: &eel::Model, name: &str) -> f64 {
    model
        .params
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no parameter `{name}`"))
        .value
        .data()[0]
}

#[test]
fn the_calibration_trims_the_baseline_and_the_models_use_it() {
    let cal = compile("calibration.eel");
    let mut ev = cal.program.evaluator();
    let out = cal.evaluate(&mut ev, &[]).unwrap();
    let k = report(&cal, &out, "friction_scale").data()[0];
    let fp = report(&cal, &out, "robot.pressure_force").data()[0];
    let ff = report(&cal, &out, "robot.friction_force").data()[0];
    eprintln!("calibrated friction_scale = {k:.6}, F_p = {fp:.4e} N, F_f = {ff:.4e} N");
    assert!(
        fp > 0.0,
        "the baseline's undulation must give thrust, got {fp}"
    );
    assert!(k > 0.0 && k.is_finite());
    for m in [
        "dynamic.eel",
        "control.eel",
        "phase_study.eel",
        "snapshot.eel",
    ] {
        let used = param(&compile(m), "friction_scale");
        assert!(
            (used - k).abs() <= 1e-3 * k,
            "{m} uses friction_scale = {used}, the calibration gives {k:.5}: rerun `eelc run models/eel/calibration.eel`"
        );
    }
    // The baseline control model at its initial point (the paper's control) is trimmed
    // to the rounding of the copied factor.
    let ctl = compile("control.eel");
    let mut ev = ctl.program.evaluator();
    let out = ctl.evaluate(&mut ev, &ctl.initial_design()).unwrap();
    let thrust = out.constraints[0].data()[0];
    assert!(
        thrust.abs() <= 2e-3 * ff.abs(),
        "net force {thrust} N at the calibration point"
    );
}

#[test]
fn the_dynamic_model_evaluates_and_its_gradient_matches_finite_differences() {
    let model = compile("dynamic.eel");
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &design).unwrap();
    let dims = report(&model, &out, "robot.dimensions");
    let d = dims.data();
    assert!(
        (d[0] - 0.45058).abs() < 1e-9 && (d[1] - 0.06672).abs() < 1e-9,
        "{d:?}"
    );
    let power = report(&model, &out, "robot.power").data()[0];
    assert!(power > 0.0 && power.is_finite(), "mean input power {power}");
    let cot = out.objective.unwrap();
    assert!((cot - power / 0.3).abs() <= 1e-12 * cot);
    let thrust = out.constraints[0].data()[0];
    assert!(thrust.is_finite());

    // Adjoint gradient vs central differences, entry by entry. Step: 1e-4 (relative to
    // max(|x|, 1)); the panel method's rounding noise is about 1e-12 N in the net force
    // (measured by perturbations of 1e-8), so the differences of the net force are good
    // to about 1e-8 N per unit here, and its entries are judged against 1e-3 of their
    // row's largest one. Tolerances: cost of transport 1e-6, net force 5e-4.
    let g = model
        .gradients(&mut ev, &design, eel::runtime::Mode::Auto)
        .unwrap();
    let exact: Vec<Vec<f64>> = {
        let obj: Vec<f64> = g
            .objective
            .as_ref()
            .unwrap()
            .iter()
            .flat_map(|t| t.data().to_vec())
            .collect();
        let con: Vec<f64> = g.constraints[0]
            .iter()
            .flat_map(|t| t.data().to_vec())
            .collect();
        vec![obj, con]
    };
    let mut fd = vec![Vec::new(), Vec::new()];
    for (i, x) in design.iter().enumerate() {
        for e in 0..x.numel() {
            let h = 1e-4 * x.data()[e].abs().max(1.0);
            let mut at = |dx: f64| {
                let mut d2 = design.clone();
                d2[i].data_mut()[e] += dx;
                let o = model.evaluate(&mut ev, &d2).unwrap();
                (o.objective.unwrap(), o.constraints[0].data()[0])
            };
            let (fp, cp) = at(h);
            let (fm, cm) = at(-h);
            fd[0].push((fp - fm) / (2.0 * h));
            fd[1].push((cp - cm) / (2.0 * h));
        }
    }
    for (row, tol) in [(0usize, 1e-6), (1, 5e-4)] {
        let scale = exact[row].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut worst = 0.0f64;
        for (a, b) in exact[row].iter().zip(&fd[row]) {
            let e = (a - b).abs() / a.abs().max(b.abs()).max(1e-3 * scale);
            worst = worst.max(e);
        }
        eprintln!(
            "row {row}: adjoint {:?}\n       differences {:?}\n       worst relative error {worst:.2e} (tolerance {tol:e})",
            exact[row], fd[row]
        );
        assert!(worst <= tol, "row {row}: {worst:e} > {tol:e}");
    }
}

#[test]
fn the_thrust_collapses_when_the_back_actuator_leaves_the_wave() {
    let model = compile("phase_study.eel");
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &[]).unwrap();
    let p = |name: &str| report(&model, &out, &format!("{name}.pressure_force")).data()[0];
    let wave = p("wave");
    eprintln!(
        "pressure thrust: wave {wave:.3e}, late {:.3e}, front {:.3e}, opposite {:.3e}, middle {:.3e} N",
        p("late"),
        p("front"),
        p("opposite"),
        p("middle")
    );
    assert!(wave > 0.0);
    for other in ["front", "opposite", "middle"] {
        assert!(p(other) < 0.5 * wave, "{other}: {} vs {wave}", p(other));
    }
}
