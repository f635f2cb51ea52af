//! The heat-rod example model: nodal temperatures against the exact solution (linear
//! elements are nodally exact in 1D), the adjoint sensitivity against its closed form,
//! and the full derivative check.

#[path = "../examples/heat_rod.rs"]
mod heat_rod;

use eel::runtime::{CheckOptions, Tensor, check_program};
use heat_rod::{Rod, build};

#[test]
fn temperatures_match_the_exact_solution() {
    let rod = Rod {
        elements: 16,
        length: 2.0,
        source: 50.0,
    };
    let prog = build(&rod).unwrap().compile().unwrap();
    let kval = 3.0;
    let out = prog.evaluator().eval(&[Tensor::full([16], kval)]).unwrap();
    let t = &out[3];
    let h = rod.length / 16.0;
    for i in 0..16 {
        let x = (i + 1) as f64 * h;
        let exact = rod.source / kval * (rod.length * x - x * x / 2.0);
        assert!(
            (t.data()[i] - exact).abs() < 1e-12 * exact.abs(),
            "node {}: {} vs {exact}",
            i + 1,
            t.data()[i]
        );
    }
}

#[test]
fn compliance_sensitivity_matches_its_closed_form_and_finite_differences() {
    let rod = Rod {
        elements: 12,
        length: 1.0,
        source: 10.0,
    };
    let prog = build(&rod).unwrap().compile().unwrap();
    let k = Tensor::from_fn([12], |e| 1.0 + 0.1 * e as f64);
    let mut ev = prog.evaluator();
    let out = ev.eval(std::slice::from_ref(&k)).unwrap();
    let (_, grad) = ev.gradient(std::slice::from_ref(&k), &[0], 0).unwrap();
    let h = 1.0 / 12.0;
    let mut temps = vec![0.0];
    temps.extend_from_slice(out[3].data());
    for e in 0..12 {
        let dt = temps[e + 1] - temps[e];
        let exact = -dt * dt / h;
        assert!(
            (grad[0].data()[e] - exact).abs() < 1e-10 * exact.abs(),
            "element {e}"
        );
    }
    // All outputs, both modes. Finite-difference tolerance 1e-5 (model level): the dense
    // solve's round-off (~1e-9 absolute in T) shows up in exactly-zero entries such as
    // dT_i/dk_e for e >= i, which are compared on 1e-3 of their row's scale.
    // Reverse/forward and the dot-product test: 1e-12.
    let r = check_program(&prog, &[k], &[0], &[0, 1, 2, 3], &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-5, 1e-12).unwrap();
}
