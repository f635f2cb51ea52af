//! Implicit operators (Newton, Gauss–Seidel, bracketed search; dense and sparse Jacobians;
//! nesting; failures) and rolled loops (scan: stacked, summed and averaged outputs,
//! checkpointing, agreement with the unrolled graph, a periodic state found by a solve
//! around a scan). Every derivative is checked against central finite differences
//! (tolerance `FD_TOL`) and, where forward mode exists, reverse against forward and the
//! dot-product test (tolerance `AD_TOL`).

use eel_runtime::ops::implicit::{
    BracketOptions, FixedPointOptions, Implicit, Method, NewtonOptions,
};
use eel_runtime::ops::scan::{Accumulate, BodyInput, Scan};
use eel_runtime::{CheckOptions, Graph, Program, Tensor, check_operator, check_program};
use std::sync::Arc;

/// Finite differences against the adjoint (row-scaled relative error).
const FD_TOL: f64 = 1e-6;
/// Reverse against forward mode, and the dot-product test.
const AD_TOL: f64 = 1e-10;

fn newton() -> Method {
    Method::Newton(NewtonOptions {
        atol: 1e-13,
        ..Default::default()
    })
}

/// R(x, p) = [x0^2 + x1 - p0, x0 + x1^3 - p1].
fn nonlinear_residual() -> Arc<Program> {
    let mut g = Graph::new();
    let x = g.input("x", [2]).unwrap();
    let p = g.input("p", [2]).unwrap();
    let x0 = g.index(x, 0, 0).unwrap();
    let x1 = g.index(x, 0, 1).unwrap();
    let a = g.square(x0).unwrap();
    let a = g.add(a, x1).unwrap();
    let c = g.powf(x1, 3.0).unwrap();
    let b = g.add(x0, c).unwrap();
    let r = g.stack(&[a, b], 0).unwrap();
    let r = g.sub(r, p).unwrap();
    g.output("r", r).unwrap();
    g.compile().unwrap()
}

#[test]
fn newton_solves_a_nonlinear_system_and_its_derivatives_match_finite_differences() {
    let op = Arc::new(Implicit::new("solve", nonlinear_residual(), 1, None, newton()).unwrap());
    let guess = Tensor::vector(&[1.0, 1.0]);
    let p = Tensor::vector(&[3.0, 2.5]);
    let mut out = vec![Tensor::zeros([2])];
    eel_runtime::Operator::forward(&*op, &[&guess, &p], &mut out, false).unwrap();
    let x = out[0].data();
    assert!((x[0] * x[0] + x[1] - 3.0).abs() < 1e-12);
    assert!((x[0] + x[1].powi(3) - 2.5).abs() < 1e-12);
    let r = check_operator(op, &[guess, p], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

/// The Sellar disciplines: y1 = z0^2 + z1 + x - 0.2 y2, y2 = sqrt(y1) + z0 + z1.
fn sellar(gs: bool) -> (Arc<Program>, Option<Arc<Program>>) {
    let build = |residual: bool| {
        let mut g = Graph::new();
        let y1 = g.input("y1", []).unwrap();
        let y2 = g.input("y2", []).unwrap();
        let z = g.input("z", [2]).unwrap();
        let x = g.input("x", []).unwrap();
        let z0 = g.index(z, 0, 0).unwrap();
        let z1 = g.index(z, 0, 1).unwrap();
        let zz = g.square(z0).unwrap();
        let t = g.add(zz, z1).unwrap();
        let t = g.add(t, x).unwrap();
        let c = g.scale(y2, 0.2).unwrap();
        let g1 = g.sub(t, c).unwrap();
        let s = g.sqrt(y1).unwrap();
        let s = g.add(s, z0).unwrap();
        let g2 = g.add(s, z1).unwrap();
        if residual {
            let r1 = g.sub(y1, g1).unwrap();
            let r2 = g.sub(y2, g2).unwrap();
            g.output("r1", r1).unwrap();
            g.output("r2", r2).unwrap();
        } else {
            g.output("g1", g1).unwrap();
            g.output("g2", g2).unwrap();
        }
        g.compile().unwrap()
    };
    (build(true), gs.then(|| build(false)))
}

#[test]
fn sellar_by_gauss_seidel_and_by_newton_agree_with_the_reference_and_with_fd() {
    let inputs = [
        Tensor::scalar(1.0),
        Tensor::scalar(1.0),
        Tensor::vector(&[5.0, 2.0]),
        Tensor::scalar(1.0),
    ];
    for gs in [true, false] {
        let (res, upd) = sellar(gs);
        let method = if gs {
            Method::GaussSeidel(FixedPointOptions {
                atol: 1e-13,
                ..Default::default()
            })
        } else {
            newton()
        };
        let op = Arc::new(Implicit::new("sellar", res, 2, upd, method).unwrap());
        let refs: Vec<&Tensor> = inputs.iter().collect();
        let mut out = vec![Tensor::scalar(0.0), Tensor::scalar(0.0)];
        eel_runtime::Operator::forward(&*op, &refs, &mut out, false).unwrap();
        // The classic reference state at z = (5, 2), x = 1.
        assert!(
            (out[0].data()[0] - 25.58830237).abs() < 1e-7,
            "{gs}: {:?}",
            out[0]
        );
        assert!(
            (out[1].data()[0] - 12.05848815).abs() < 1e-7,
            "{gs}: {:?}",
            out[1]
        );
        let r = check_operator(op, &inputs, &CheckOptions::default()).unwrap();
        r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
    }
}

#[test]
fn a_bracketed_search_finds_the_root_and_differentiates_by_the_implicit_function_theorem() {
    // cos(x) = p x on [0, 2].
    let mut g = Graph::new();
    let x = g.input("x", []).unwrap();
    let p = g.input("p", []).unwrap();
    let c = g.cos(x).unwrap();
    let px = g.mul(p, x).unwrap();
    let r = g.sub(c, px).unwrap();
    g.output("r", r).unwrap();
    let res = g.compile().unwrap();
    let m = Method::Bracket(BracketOptions {
        lo: 0.0,
        hi: 2.0,
        ..Default::default()
    });
    let op = Arc::new(Implicit::new("root", res.clone(), 1, None, m).unwrap());
    let ins = [Tensor::scalar(0.0), Tensor::scalar(1.0)];
    let mut out = vec![Tensor::scalar(0.0)];
    eel_runtime::Operator::forward(&*op, &[&ins[0], &ins[1]], &mut out, false).unwrap();
    assert!((out[0].data()[0] - 0.7390851332151607).abs() < 1e-13);
    let r = check_operator(op, &ins, &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();

    // No sign change: a clear error.
    let m = Method::Bracket(BracketOptions {
        lo: 2.0,
        hi: 3.0,
        ..Default::default()
    });
    let op = Implicit::new("root", res, 1, None, m).unwrap();
    let e = eel_runtime::Operator::forward(&op, &[&ins[0], &ins[1]], &mut out, false).unwrap_err();
    assert!(
        e.to_string()
            .contains("does not change sign over the bracket [2, 3]"),
        "{e}"
    );
}

/// x_i^3 + 3 x_i - x_{i-1} - x_{i+1} = p_i (x_0 = x_{n+1} = 0): a sparse Jacobian.
fn tridiagonal_residual(n: usize) -> Arc<Program> {
    let mut g = Graph::new();
    let x = g.input("x", [n]).unwrap();
    let p = g.input("p", [n]).unwrap();
    let c = g.powf(x, 3.0).unwrap();
    let t = g.scale(x, 3.0).unwrap();
    let d = g.add(c, t).unwrap();
    let lo = g.slice(x, 0, 0, n as i64 - 1, 1).unwrap();
    let hi = g.slice(x, 0, 1, n as i64, 1).unwrap();
    let z = g.constant(Tensor::zeros([1]));
    let left = g.concat(&[z, lo], 0).unwrap();
    let right = g.concat(&[hi, z], 0).unwrap();
    let d = g.sub(d, left).unwrap();
    let d = g.sub(d, right).unwrap();
    let r = g.sub(d, p).unwrap();
    g.output("r", r).unwrap();
    g.compile().unwrap()
}

#[test]
fn large_sparse_jacobians_use_the_sparse_factorization_and_stay_exact() {
    let n = 80;
    let op = Arc::new(Implicit::new("chain", tridiagonal_residual(n), 1, None, newton()).unwrap());
    let p = Tensor::from_fn([n], |i| (i as f64 * 0.1).sin() * 4.0);
    let guess = Tensor::zeros([n]);
    let mut out = vec![Tensor::zeros([n])];
    eel_runtime::Operator::forward(&*op, &[&guess, &p], &mut out, false).unwrap();
    let x = out[0].data();
    for i in 0..n {
        let l = if i > 0 { x[i - 1] } else { 0.0 };
        let r = if i + 1 < n { x[i + 1] } else { 0.0 };
        assert!((x[i].powi(3) + 3.0 * x[i] - l - r - p.data()[i]).abs() < 1e-12);
    }
    let r = check_operator(op, &[guess, p], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn implicit_operators_nest() {
    // Inner: y(x) solves y^3 + y = x. Outer: x solves x + y(x) = q.
    let mut gi = Graph::new();
    let y = gi.input("y", []).unwrap();
    let x = gi.input("x", []).unwrap();
    let c = gi.powf(y, 3.0).unwrap();
    let s = gi.add(c, y).unwrap();
    let r = gi.sub(s, x).unwrap();
    gi.output("r", r).unwrap();
    let inner = Arc::new(Implicit::new("inner", gi.compile().unwrap(), 1, None, newton()).unwrap());

    let mut go = Graph::new();
    let x = go.input("x", []).unwrap();
    let q = go.input("q", []).unwrap();
    let y0 = go.scalar(0.0);
    let y = go.apply(inner, &[y0, x]).unwrap()[0];
    let s = go.add(x, y).unwrap();
    let r = go.sub(s, q).unwrap();
    go.output("r", r).unwrap();
    let outer = Arc::new(Implicit::new("outer", go.compile().unwrap(), 1, None, newton()).unwrap());
    let ins = [Tensor::scalar(0.0), Tensor::scalar(3.0)];
    let mut out = vec![Tensor::scalar(0.0)];
    eel_runtime::Operator::forward(&*outer, &[&ins[0], &ins[1]], &mut out, false).unwrap();
    // x + y = 3 and y^3 + y = x  =>  y^3 + 2y = 3  =>  y = 1, x = 2.
    assert!((out[0].data()[0] - 2.0).abs() < 1e-12);
    let r = check_operator(outer, &ins, &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn a_solve_that_fails_reports_its_method_iterations_and_residual() {
    // x^2 + 1 = p has no real root for p < 1.
    let mut g = Graph::new();
    let x = g.input("x", []).unwrap();
    let p = g.input("p", []).unwrap();
    let s = g.square(x).unwrap();
    let one = g.scalar(1.0);
    let s = g.add(s, one).unwrap();
    let r = g.sub(s, p).unwrap();
    g.output("r", r).unwrap();
    let m = Method::Newton(NewtonOptions {
        max_iter: 20,
        ..Default::default()
    });
    let op = Implicit::new("solve", g.compile().unwrap(), 1, None, m).unwrap();
    let mut out = vec![Tensor::scalar(0.0)];
    let e = eel_runtime::Operator::forward(
        &op,
        &[&Tensor::scalar(0.5), &Tensor::scalar(0.0)],
        &mut out,
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("solve: newton did not converge"), "{e}");
    assert!(e.contains("residual norm"), "{e}");
    // Bad shapes at construction.
    let e = Implicit::new("solve", nonlinear_residual(), 2, None, newton()).unwrap_err();
    assert!(
        e.to_string().contains("1 residual(s) for 2 state(s)"),
        "{e}"
    );
}

/// Body of a damped linear oscillator by explicit steps, with a per-step force and an
/// energy-like per-step output: c' = A(k, d) c + dt [0, f_t], y = c . c.
fn oscillator_body(dt: f64) -> Arc<Program> {
    let mut g = Graph::new();
    let c = g.input("c", [2]).unwrap();
    let f = g.input("f", []).unwrap();
    let k = g.input("k", []).unwrap();
    let x = g.index(c, 0, 0).unwrap();
    let v = g.index(c, 0, 1).unwrap();
    let dv = g.scale(v, dt).unwrap();
    let x1 = g.add(x, dv).unwrap();
    let kx = g.mul(k, x1).unwrap();
    let damp = g.scale(v, 0.1).unwrap();
    let a = g.add(kx, damp).unwrap();
    let a = g.sub(f, a).unwrap();
    let da = g.scale(a, dt).unwrap();
    let v1 = g.add(v, da).unwrap();
    let c1 = g.stack(&[x1, v1], 0).unwrap();
    let e = g.mul(c1, c1).unwrap();
    let e = g.sum(e, &[], false).unwrap();
    g.output("c1", c1).unwrap();
    g.output("e", e).unwrap();
    g.output("x", x1).unwrap();
    g.compile().unwrap()
}

fn scan_op(steps: usize, every: Option<usize>) -> Arc<Scan> {
    Arc::new(
        Scan::new(
            "scan",
            oscillator_body(0.05),
            vec![BodyInput::Carry(0), BodyInput::Step(0), BodyInput::Param(0)],
            vec![Accumulate::Mean, Accumulate::Stack],
            steps,
            every,
        )
        .unwrap(),
    )
}

fn scan_inputs(steps: usize) -> Vec<Tensor> {
    vec![
        Tensor::vector(&[1.0, -0.5]),
        Tensor::from_fn([steps], |t| (0.3 * t as f64).sin()),
        Tensor::scalar(4.0),
    ]
}

#[test]
fn scan_derivatives_match_finite_differences_for_any_checkpoint_interval() {
    let steps = 23;
    for every in [None, Some(1), Some(4), Some(23)] {
        let r = check_operator(
            scan_op(steps, every),
            &scan_inputs(steps),
            &CheckOptions::default(),
        )
        .unwrap();
        r.verify_both_modes(FD_TOL, AD_TOL)
            .unwrap_or_else(|e| panic!("every {every:?}: {e}"));
    }
}

#[test]
fn scan_agrees_with_the_unrolled_graph_in_value_and_gradient() {
    let steps = 40;
    let body = oscillator_body(0.05);
    // Rolled.
    let mut g = Graph::new();
    let c0 = g.input("c0", [2]).unwrap();
    let f = g.input("f", [steps]).unwrap();
    let k = g.input("k", []).unwrap();
    let o = g.apply(scan_op(steps, None), &[c0, f, k]).unwrap();
    let xs = g.sum(o[2], &[], false).unwrap();
    let j = g.add(o[1], xs).unwrap();
    let cs = g.sum(o[0], &[], false).unwrap();
    let j = g.add(j, cs).unwrap();
    g.output("j", j).unwrap();
    let rolled = g.compile().unwrap();
    // Unrolled: the body called once per step.
    let mut g = Graph::new();
    let c0 = g.input("c0", [2]).unwrap();
    let f = g.input("f", [steps]).unwrap();
    let k = g.input("k", []).unwrap();
    let mut c = c0;
    let mut e_sum = g.scalar(0.0);
    let mut x_sum = g.scalar(0.0);
    for t in 0..steps {
        let ft = g.index(f, 0, t as i64).unwrap();
        let o = g.call_program("body", body.clone(), &[c, ft, k]).unwrap();
        c = o[0];
        e_sum = g.add(e_sum, o[1]).unwrap();
        x_sum = g.add(x_sum, o[2]).unwrap();
    }
    let e_mean = g.scale(e_sum, 1.0 / steps as f64).unwrap();
    let j = g.add(e_mean, x_sum).unwrap();
    let cs = g.sum(c, &[], false).unwrap();
    let j = g.add(j, cs).unwrap();
    g.output("j", j).unwrap();
    let unrolled = g.compile().unwrap();
    let ins = scan_inputs(steps);
    let (a, ga) = rolled.evaluator().gradient(&ins, &[0, 1, 2], 0).unwrap();
    let (b, gb) = unrolled.evaluator().gradient(&ins, &[0, 1, 2], 0).unwrap();
    assert!((a - b).abs() <= 1e-13 * b.abs().max(1.0), "{a} vs {b}");
    for (x, y) in ga.iter().zip(&gb) {
        for (p, q) in x.data().iter().zip(y.data()) {
            assert!((p - q).abs() <= 1e-12 * q.abs().max(1.0), "{p} vs {q}");
        }
    }
    let r = check_program(&rolled, &ins, &[0, 1, 2], &[0], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn a_periodic_state_is_found_by_a_solve_around_a_scan() {
    // Residual: scan(c0).final - c0 = 0 for a forced damped oscillator over one period.
    let steps = 30;
    let scan = scan_op(steps, Some(5));
    let mut g = Graph::new();
    let c0 = g.input("c0", [2]).unwrap();
    let f = g.input("f", [steps]).unwrap();
    let k = g.input("k", []).unwrap();
    let o = g.apply(scan.clone(), &[c0, f, k]).unwrap();
    let r = g.sub(o[0], c0).unwrap();
    g.output("r", r).unwrap();
    let periodic =
        Arc::new(Implicit::new("periodic", g.compile().unwrap(), 1, None, newton()).unwrap());
    let ins = scan_inputs(steps);
    let mut out = vec![Tensor::zeros([2])];
    eel_runtime::Operator::forward(&*periodic, &[&ins[0], &ins[1], &ins[2]], &mut out, false)
        .unwrap();
    // The state closes: one more period from it returns to it.
    let mut fin = vec![
        Tensor::zeros([2]),
        Tensor::scalar(0.0),
        Tensor::zeros([steps]),
    ];
    eel_runtime::Operator::forward(&*scan, &[&out[0], &ins[1], &ins[2]], &mut fin, false).unwrap();
    for (a, b) in fin[0].data().iter().zip(out[0].data()) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // Derivatives with respect to the force history and the stiffness (the guess is a
    // constant: a converged state does not depend on it, and its FD column is noise).
    let mut g = Graph::new();
    let f = g.input("f", [steps]).unwrap();
    let k = g.input("k", []).unwrap();
    let guess = g.constant(ins[0].clone());
    let c = g.apply(periodic, &[guess, f, k]).unwrap()[0];
    g.output("c", c).unwrap();
    let prog = g.compile().unwrap();
    let r = check_program(&prog, &ins[1..], &[0, 1], &[0], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn scan_rejects_inconsistent_bodies_and_inputs() {
    let e = Scan::new(
        "scan",
        oscillator_body(0.1),
        vec![BodyInput::Carry(0), BodyInput::Step(1), BodyInput::Param(0)],
        vec![Accumulate::Mean, Accumulate::Stack],
        5,
        None,
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("per-step inputs must be numbered"),
        "{e}"
    );
    let mut g = Graph::new();
    let c0 = g.input("c0", [2]).unwrap();
    let f = g.input("f", [6]).unwrap();
    let k = g.input("k", []).unwrap();
    let e = g.apply(scan_op(5, None), &[c0, f, k]).unwrap_err();
    assert!(
        e.to_string()
            .contains("a per-step input (input 1) must have shape [5]"),
        "{e}"
    );
}
