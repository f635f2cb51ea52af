//! The eel robot models end to end (`models/eel/`, docs/eel-robot.md): in physical mode
//! the calibrated thrust factor trims the baseline at 0.13 m/s with the friction unscaled
//! and is the one the models use; the
//! dynamic model evaluates on the baseline (dimensions, finite power and force) and its
//! adjoint gradient matches central differences; the phase study shows the thrust
//! collapsing when the back actuator leaves the travelling wave.
//!
//! The setting is the models' own (20 steps per period, a 42 x 8 panel mesh): one
//! evaluation takes about 1.3 s in release mode.

mod robot_common;

use eel::runtime::Tensor;
use robot_common::{compile, param, report};
use std::f64::consts::PI;

#[test]
fn the_calibration_trims_the_baseline_and_the_models_use_it() {
    let cal = compile("calibration.eel");
    let mut ev = cal.program.evaluator();
    let out = cal.evaluate(&mut ev, &[]).unwrap();
    let k = report(&cal, &out, "inviscid_scale").data()[0];
    let fp = report(&cal, &out, "robot.pressure_force").data()[0];
    let ff = report(&cal, &out, "robot.friction_force").data()[0];
    eprintln!("calibrated inviscid_scale = {k:.6}, F_p = {fp:.4e} N, F_f = {ff:.4e} N");
    assert!(
        fp > 0.0,
        "the baseline's undulation must give thrust, got {fp}"
    );
    assert!(k >= 1.0 && k.is_finite());
    for m in [
        "dynamic.eel",
        "control.eel",
        "phase_study.eel",
        "snapshot.eel",
    ] {
        let used = param(&compile(m), "inviscid_scale");
        assert!(
            (used - k).abs() <= 1e-3 * k,
            "{m} uses inviscid_scale = {used}, the calibration gives {k:.5}: rerun `eelc run models/eel/calibration.eel`"
        );
    }
    // The baseline control model at its initial point (the paper's control) is trimmed
    // to the rounding of the copied factor.
    let ctl = compile("control.eel");
    let mut ev = ctl.program.evaluator();
    let out = ctl.evaluate(&mut ev, &ctl.initial_design()).unwrap();
    let thrust = report(&ctl, &out, "robot.thrust").data()[0];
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

    // Adjoint gradient vs central differences (eel_runtime::check_program: entrywise
    // relative error, floored at 1e-3 of the row's largest entry), the check of
    // `eelc grad models/eel/dynamic.eel --check --step 2e-5`, tolerance 1e-5. The panel
    // method's rounding noise in the net force, multiplied by the calibrated thrust
    // factor (47), dominates the differences at small steps (measured worst errors:
    // 1.1e-4 with steps 1e-6 and 6e-6, 8.3e-6 with 2e-5).
    let rep = model
        .check_derivatives(
            &design,
            &eel::runtime::CheckOptions {
                step: 2e-5,
                ..Default::default()
            },
        )
        .unwrap()
        .expect("an objective and a constraint");
    eprintln!("dynamic.eel: {rep}");
    assert!(rep.fd_error <= 1e-5, "{rep}");
}

#[test]
fn the_thrust_collapses_when_the_back_actuator_leaves_the_wave() {
    let model = compile("phase_study.eel");
    let mut ev = model.program.evaluator();
    let out = model.evaluate(&mut ev, &[]).unwrap();
    let p = |name: &str| report(&model, &out, &format!("{name}.pressure_force")).data()[0];
    let names = ["d0", "d1", "d2", "d3", "d4", "d5", "reversed"];
    let thrust: Vec<f64> = names.iter().map(|n| p(n)).collect();
    eprintln!("undulation thrust (N), back lag 4pi/3 + k pi/3, k = 0..5, and reversed: {thrust:?}");
    let wave = thrust[0];
    assert!(wave > 0.0, "the travelling wave makes thrust: {wave}");
    // The back actuator lagging pi/3 behind the wave: the thrust collapses (measured:
    // to 12 % of the wave's in physical mode).
    assert!(
        thrust[1] < 0.3 * wave,
        "back actuator pi/3 late: {}",
        thrust[1]
    );
    // The wave reversed (toward the head) makes less thrust than the wave to the tail.
    assert!(thrust[6] < wave, "reversed wave {} vs {wave}", thrust[6]);
}

/// `phase_sweep.eel` (the lags as an input of `beam.actuator_loads`, so `eelc sweep`
/// varies them) gives the same undulation thrust as the seven fixed robots of
/// `phase_study.eel` at delta = 0 and pi/3, and with the wave reversed (relative 1e-12:
/// `4 pi / 3 + pi / 3` and `5 pi / 3` round apart by an ulp), and the derivative of the
/// thrust with respect to delta matches central differences (relative 1e-5).
#[test]
fn the_phase_sweep_model_reproduces_the_phase_study() {
    let study = compile("phase_study.eel");
    let mut ev = study.program.evaluator();
    let out = study.evaluate(&mut ev, &[]).unwrap();
    let fixed = |name: &str| report(&study, &out, &format!("{name}.pressure_force")).data()[0];
    let mut sweep = compile("phase_sweep.eel");
    let mut thrust_at = |delta: f64, direction: f64| {
        sweep.set_param("delta", Tensor::scalar(delta)).unwrap();
        sweep
            .set_param("direction", Tensor::scalar(direction))
            .unwrap();
        let mut ev = sweep.program.evaluator();
        let out = sweep.evaluate(&mut ev, &[]).unwrap();
        report(&sweep, &out, "undulation_thrust").data()[0]
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
    let t0 = thrust_at(0.0, 1.0);
    assert!(close(t0, fixed("d0")), "{t0} vs {}", fixed("d0"));
    let t1 = thrust_at(PI / 3.0, 1.0);
    assert!(close(t1, fixed("d1")), "{t1} vs {}", fixed("d1"));
    let tr = thrust_at(0.0, -1.0);
    assert!(
        close(tr, fixed("reversed")),
        "{tr} vs {}",
        fixed("reversed")
    );
    // d thrust / d delta at delta = pi/3 (the thrust rises again past its minimum).
    let h = 1e-4;
    let fd = (thrust_at(PI / 3.0 + h, 1.0) - thrust_at(PI / 3.0 - h, 1.0)) / (2.0 * h);
    sweep.set_param("delta", Tensor::scalar(PI / 3.0)).unwrap();
    sweep.set_param("direction", Tensor::scalar(1.0)).unwrap();
    let i = sweep
        .program
        .input_index("delta")
        .expect("delta is a program input");
    let of = sweep
        .reports
        .iter()
        .find(|r| r.label == "undulation_thrust")
        .expect("the thrust is reported")
        .output;
    let inputs = sweep.inputs(&[]);
    let (_, g) = sweep
        .program
        .evaluator()
        .gradient(&inputs, &[i], of)
        .unwrap();
    let exact = g[0].data()[0];
    assert!(
        (exact - fd).abs() <= 1e-5 * fd.abs(),
        "adjoint {exact} vs central differences {fd}"
    );
}

/// The robot's evaluation and gradient are bit-identical with 1 and 2 threads (the
/// panel method's parallel loops, faer's factorizations and the model's rayon pool all
/// run inside the pool the caller installs).
#[test]
fn the_robot_is_bit_identical_on_one_and_two_threads() {
    let model = compile("dynamic.eel");
    let design = model.initial_design();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut ev = model.program.evaluator();
            let g = model
                .gradients(&mut ev, &design, eel::runtime::Mode::Auto)
                .unwrap();
            let mut bits: Vec<u64> = g.values.objective.iter().map(|v| v.to_bits()).collect();
            for c in &g.values.constraints {
                bits.extend(c.data().iter().map(|v| v.to_bits()));
            }
            for t in g.objective.iter().flatten() {
                bits.extend(t.data().iter().map(|v| v.to_bits()));
            }
            for row in &g.constraints {
                for t in row {
                    bits.extend(t.data().iter().map(|v| v.to_bits()));
                }
            }
            bits
        })
    };
    let (one, two) = (run(1), run(2));
    assert!(one.len() > 10);
    assert_eq!(
        one, two,
        "the robot's values or gradient depend on the thread count"
    );
}
