//! The beam stdlib through the language: `models/beam/actuated_beam.eel` compiles with
//! `use beam`, evaluates (positive power, the chamber of the semi-ellipse estimate,
//! power quadratic in the pressure of a linear beam) and its objective and constraint
//! derivatives match central differences.

use eel::Tensor;
use eel::runtime::CheckOptions;
use std::path::Path;

#[test]
fn actuated_beam_model_runs_and_its_derivatives_check() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/beam/actuated_beam.eel");
    let model = eel::compile_file(&path).unwrap_or_else(|e| panic!("{e}"));
    let mut ev = model.program.evaluator();
    let design = model.initial_design();
    let e = model.evaluate(&mut ev, &design).unwrap();
    let cot = e.objective.unwrap();
    let power = e.reports[0].item().unwrap();
    println!(
        "cost of transport {cot:e} J/m, mean power {power:e} W, constraint {:?}",
        e.constraints[0].data()
    );
    assert!(power > 0.0 && (cot - power / 0.3).abs() < 1e-12 * cot);
    // The 24-point ellipse: A_half within 2 % of pi a b / 2, zbar of 4 b/(3 pi).
    let ch = e.reports[3].data();
    let (a, b) = (0.0335, 0.020);
    assert!(
        (ch[0] / (std::f64::consts::PI * a * b / 2.0) - 1.0).abs() < 0.02,
        "{ch:?}"
    );
    assert!(
        (ch[1] / (4.0 * b / (3.0 * std::f64::consts::PI)) - 1.0).abs() < 0.02,
        "{ch:?}"
    );
    // A linear beam: the power is quadratic in the pressure.
    let ip = model.design_index("p").unwrap();
    let mut d2 = design.clone();
    d2[ip] = Tensor::scalar(2.0 * design[ip].item().unwrap());
    let e2 = model.evaluate(&mut ev, &d2).unwrap();
    let ratio = e2.objective.unwrap() / cot;
    assert!((ratio - 4.0).abs() < 1e-10, "power ratio {ratio}");
    // Derivatives of objective and constraint w.r.t. pressure, frequency and width:
    // central differences (1e-5: the reference's own round-off/truncation floor for these
    // factorization-based operators is ~2e-6), reverse vs forward mode and the
    // dot-product test (1e-11).
    let r = model
        .check_derivatives(&design, &CheckOptions::default())
        .unwrap()
        .unwrap();
    println!("{r}");
    r.verify_both_modes(1e-5, 1e-11).unwrap();
}
