//! Compiled-program behaviour: optimizations, buffer reuse, repeated evaluation,
//! derivative modes and their agreement, active subsets, NaN tracing and errors.

use eel_runtime::check::Rng;
use eel_runtime::{Attr, Attrs, EvalOptions};
use eel_runtime::{CheckOptions, EvalError, Graph, Mode, Registry, Tensor, check_program};

fn rosenbrock(n: usize) -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", [n]).unwrap();
    let head = g.slice(x, 0, 0, n as i64 - 1, 1).unwrap();
    let tail = g.slice(x, 0, 1, n as i64, 1).unwrap();
    let h2 = g.square(head).unwrap();
    let d = g.sub(tail, h2).unwrap();
    let d2 = g.square(d).unwrap();
    let t1 = g.scale(d2, 100.0).unwrap();
    let one = g.scalar(1.0);
    let e = g.sub(one, head).unwrap();
    let t2 = g.square(e).unwrap();
    let s = g.add(t1, t2).unwrap();
    let f = g.sum(s, &[], false).unwrap();
    g.output("f", f).unwrap();
    g
}

#[test]
fn rosenbrock_value_and_gradient_are_exact() {
    let prog = rosenbrock(4).compile().unwrap();
    let mut ev = prog.evaluator();
    let x = Tensor::vector(&[1.0, 1.0, 1.0, 1.0]);
    let (f, g) = ev.gradient(&[x], &[0], 0).unwrap();
    assert_eq!(f, 0.0);
    assert!(g[0].data().iter().all(|&v| v == 0.0));
    let x = Tensor::vector(&[-1.2, 1.0, 0.5, 2.0]);
    let (f, g) = ev.gradient(std::slice::from_ref(&x), &[0], 0).unwrap();
    let xs = x.data();
    let mut fr = 0.0;
    let mut gr = [0.0; 4];
    for i in 0..3 {
        let d = xs[i + 1] - xs[i] * xs[i];
        fr += 100.0 * d * d + (1.0 - xs[i]).powi(2);
        gr[i] += -400.0 * d * xs[i] - 2.0 * (1.0 - xs[i]);
        gr[i + 1] += 200.0 * d;
    }
    assert!((f - fr).abs() < 1e-12 * fr.abs());
    for i in 0..4 {
        assert!((g[0].data()[i] - gr[i]).abs() < 1e-12 * gr[i].abs().max(1.0));
    }
    let r = check_program(&prog, &[x], &[0], &[0], &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
}

#[test]
fn dead_code_is_removed_constants_folded_and_common_subexpressions_merged() {
    let mut g = Graph::new();
    let x = g.input("x", [3]).unwrap();
    let c = g.constant(Tensor::vector(&[0.0, 1.0, 2.0]));
    let sc = g.sin(c).unwrap(); // folded
    let a = g.cos(x).unwrap();
    let b = g.cos(x).unwrap(); // merged with a
    let unused = g.exp(x).unwrap(); // dead
    let _ = g.log(unused).unwrap(); // dead
    let s = g.add(a, b).unwrap();
    let y = g.mul(s, sc).unwrap();
    g.output("y", y).unwrap();
    let prog = g.compile().unwrap();
    assert_eq!(prog.instruction_names(), vec!["cos", "add", "mul"]);
    let st = prog.stats();
    assert_eq!(
        (st.folded, st.merged, st.graph_nodes, st.live_nodes),
        (1, 1, 9, 7)
    );
    let out = prog
        .evaluator()
        .eval(&[Tensor::vector(&[0.5, 1.0, 1.5])])
        .unwrap();
    for (i, &xi) in [0.5f64, 1.0, 1.5].iter().enumerate() {
        assert!((out[0].data()[i] - 2.0 * xi.cos() * (i as f64).sin()).abs() < 1e-15);
    }
    // The same graph without optimizations computes the same values.
    let plain = g
        .compile_with(&eel_runtime::CompileOptions {
            eliminate_dead_code: false,
            fold_constants: false,
            merge_common: false,
            fuse: false,
            fuse_vectors_from: 2,
        })
        .unwrap();
    assert_eq!(plain.instruction_names().len(), 7);
    let out2 = plain
        .evaluator()
        .eval(&[Tensor::vector(&[0.5, 1.0, 1.5])])
        .unwrap();
    assert_eq!(out, out2);
}

#[test]
fn buffers_are_reused_along_a_chain() {
    let mut g = Graph::new();
    let x = g.input("x", [1000]).unwrap();
    let mut v = x;
    for i in 0..200 {
        v = if i % 2 == 0 {
            g.sin(v).unwrap()
        } else {
            g.add(v, x).unwrap()
        };
    }
    let s = g.sum(v, &[], false).unwrap();
    g.output("s", s).unwrap();
    // Fused, the chain is one kernel that keeps nothing but its input.
    let fused = g
        .compile_with(&eel_runtime::CompileOptions {
            fuse_vectors_from: 2,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(fused.kernel_sizes(), vec![201]);
    let mut ev = fused.evaluator();
    ev.linearize(&[Tensor::full([1000], 0.3)], &[0], &[0])
        .unwrap();
    assert!(ev.buffer_count() <= 3, "{}", ev.buffer_count());
    // Unfused: the planner's buffer reuse.
    let prog = unfused(&g);
    // input + two alternating intermediates + the scalar output
    assert!(prog.stats().buffers <= 4, "{:?}", prog.stats());
    let mut ev = prog.evaluator();
    let a = ev.eval(&[Tensor::full([1000], 0.3)]).unwrap();
    let b = ev.eval(&[Tensor::full([1000], 0.7)]).unwrap();
    let again = ev.eval(&[Tensor::full([1000], 0.3)]).unwrap();
    assert_ne!(a, b);
    assert_eq!(a, again, "re-evaluation reuses buffers without stale state");
    // Linearizing keeps every value the sin derivatives read (adds read nothing).
    ev.linearize(&[Tensor::full([1000], 0.3)], &[0], &[0])
        .unwrap();
    assert!(
        ev.buffer_count() > 100 && ev.buffer_count() < 110,
        "{}",
        ev.buffer_count()
    );
}

#[test]
fn linear_chains_retain_nothing_for_their_derivatives() {
    let mut g = Graph::new();
    let x = g.input("x", [100]).unwrap();
    let mut v = x;
    for _ in 0..50 {
        let c = g.scalar(1.0);
        v = g.add(v, c).unwrap();
    }
    let s = g.sum(v, &[], false).unwrap();
    g.output("s", s).unwrap();
    let prog = g.compile().unwrap();
    let mut ev = prog.evaluator();
    let (_, grad) = ev.gradient(&[Tensor::zeros([100])], &[0], 0).unwrap();
    assert!(ev.buffer_count() <= 4, "{}", ev.buffer_count());
    assert!(grad[0].data().iter().all(|&v| v == 1.0));
}

#[test]
fn modes_agree_and_auto_picks_the_cheaper_one() {
    let mut rng = Rng::new(11);
    // Few inputs, many outputs: forward is cheaper.
    let mut g = Graph::new();
    let t = g.input("t", []).unwrap();
    let w = g.constant(rng.tensor([20], -1.0, 1.0));
    let p = g.mul(t, w).unwrap();
    let y = g.sin(p).unwrap();
    g.output("y", y).unwrap();
    let prog = g.compile().unwrap();
    let mut ev = prog.evaluator();
    let ja = ev
        .jacobian(&[Tensor::scalar(0.4)], &[0], &[0], Mode::Auto)
        .unwrap();
    let jr = ev
        .jacobian(&[Tensor::scalar(0.4)], &[0], &[0], Mode::Reverse)
        .unwrap();
    assert_eq!(ja.mode, Mode::Forward);
    assert_eq!((ja.rows, ja.cols), (20, 1));
    for (a, b) in ja.data.iter().zip(&jr.data) {
        assert!((a - b).abs() <= 1e-14 * a.abs().max(1e-300));
    }
    assert_eq!(ja.block(0, 0).dims(), &[20]);
    // Many inputs, one output: reverse.
    let prog = rosenbrock(30).compile().unwrap();
    let mut ev = prog.evaluator();
    let j = ev
        .jacobian(&[rng.tensor([30], -1.0, 1.0)], &[0], &[0], Mode::Auto)
        .unwrap();
    assert_eq!(j.mode, Mode::Reverse);
}

#[test]
fn only_nodes_between_requested_inputs_and_outputs_take_part() {
    let mut g = Graph::new();
    let x = g.input("x", [4]).unwrap();
    let p = g.input("p", [4]).unwrap();
    let px = g.exp(p).unwrap(); // depends on p only
    let a = g.mul(x, px).unwrap();
    let b = g.sin(a).unwrap();
    let f = g.sum(b, &[], false).unwrap();
    let other = g.tanh(p).unwrap(); // second output, p only
    let h = g.sum(other, &[], false).unwrap();
    g.output("f", f).unwrap();
    g.output("h", h).unwrap();
    let prog = unfused(&g);
    let mut ev = prog.evaluator();
    let xs = [
        Tensor::vector(&[0.1, 0.2, 0.3, 0.4]),
        Tensor::vector(&[0.0, 0.5, -0.5, 1.0]),
    ];
    ev.linearize(&xs, &[0], &[0]).unwrap();
    // mul, sin, sum: exp(p) and the tanh branch are not active.
    assert_eq!(ev.active_instructions(), 3);
    ev.linearize(&xs, &[1], &[1]).unwrap();
    assert_eq!(ev.active_instructions(), 2);
    let r = check_program(&prog, &xs, &[0, 1], &[0, 1], &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
}

#[test]
fn nan_tracing_names_the_first_bad_node_and_its_location() {
    let mut g = Graph::new();
    let x = g.input("x", [3]).unwrap();
    g.set_location(Some("model.eel:3:9".into()));
    let s = g.sin(x).unwrap();
    g.set_location(Some("model.eel:4:9".into()));
    let l = g.log(s).unwrap();
    g.set_location(Some("model.eel:5:9".into()));
    let e = g.exp(l).unwrap();
    g.output("e", e).unwrap();
    let prog = g.compile().unwrap();
    let mut ev = prog.evaluator();
    let x0 = Tensor::vector(&[1.0, -1.0, 2.0]);
    // Without tracing, NaN propagates silently.
    assert!(ev.eval(std::slice::from_ref(&x0)).unwrap()[0].data()[1].is_nan());
    ev.options = EvalOptions {
        trace_nonfinite: true,
    };
    let err = ev.eval(&[x0]).unwrap_err();
    match &err {
        EvalError::NonFinite { op, index, .. } => {
            assert_eq!(op, "log");
            assert_eq!(*index, 1);
        }
        other => panic!("unexpected {other:?}"),
    }
    assert_eq!(
        err.to_string(),
        "log produced NaN in output 0 at element 1 at model.eel:4:9"
    );
    let err = ev
        .eval(&[Tensor::vector(&[1.0, f64::INFINITY, 2.0])])
        .unwrap_err();
    assert!(matches!(err, EvalError::NonFiniteInput { .. }), "{err}");
}

#[test]
fn bad_requests_are_errors_not_panics() {
    let prog = rosenbrock(3).compile().unwrap();
    let mut ev = prog.evaluator();
    let e = ev.eval(&[]).unwrap_err();
    assert_eq!(e.to_string(), "program expects 1 input(s), got 0");
    let e = ev.eval(&[Tensor::zeros([4])]).unwrap_err();
    assert_eq!(e.to_string(), "input `x` must have shape [3], got [4]");
    let e = ev.vjp(&[Tensor::scalar(1.0)]).unwrap_err();
    assert!(e.to_string().contains("linearize"), "{e}");
    ev.linearize(&[Tensor::zeros([3])], &[0], &[0]).unwrap();
    let e = ev.vjp(&[Tensor::zeros([2])]).unwrap_err();
    assert!(
        e.to_string()
            .contains("cotangent of output `f` must have shape []"),
        "{e}"
    );
    assert!(ev.linearize(&[Tensor::zeros([3])], &[5], &[0]).is_err());
    let mut g = Graph::new();
    let a = g.input("a", [2, 2]).unwrap();
    let b = g.input("b", [2]).unwrap();
    let x = g.solve(a, b).unwrap();
    g.output("x", x).unwrap();
    let prog = g.compile().unwrap();
    let e = prog
        .evaluator()
        .eval(&[Tensor::zeros([2, 2]), Tensor::zeros([2])])
        .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("solve: the 2x2 matrix is singular"),
        "{e}"
    );
    assert!(
        g.input("a", [1]).is_err(),
        "duplicate input names are rejected"
    );
}

#[test]
fn graphs_are_built_through_the_registry_too() {
    let r = Registry::with_primitives();
    let mut g = Graph::new();
    let x = g.input("x", [2, 3]).unwrap();
    let s = g
        .call(
            &r,
            "sum",
            &Attrs::new().with("axes", Attr::Ints(vec![-1])),
            &[x],
        )
        .unwrap()[0];
    let m = g
        .call(
            &r,
            "smooth_max_reduce",
            &Attrs::new().with("k", Attr::Int(20)),
            &[s],
        )
        .unwrap()[0];
    g.output("m", m).unwrap();
    let prog = g.compile().unwrap();
    let out = prog
        .evaluator()
        .eval(&[Tensor::matrix(&[&[1.0, 2.0, 3.0], &[-1.0, 0.0, 1.0]]).unwrap()])
        .unwrap();
    assert!((out[0].item().unwrap() - 6.0).abs() < 1e-10);
    let e = g.call(&r, "summ", &Attrs::new(), &[x]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "unknown operator `summ` (did you mean `sum`?)"
    );
}

#[test]
fn compilation_and_evaluation_are_deterministic() {
    let build = || {
        let mut rng = Rng::new(3);
        let mut g = Graph::new();
        let x = g.input("x", [8]).unwrap();
        let w = g.constant(rng.tensor([8, 8], -1.0, 1.0));
        let mut v = x;
        for _ in 0..5 {
            let m = g.matmul(w, v).unwrap();
            v = g.tanh(m).unwrap();
        }
        let f = g.sum(v, &[], false).unwrap();
        g.output("f", f).unwrap();
        g.compile().unwrap()
    };
    let (p1, p2) = (build(), build());
    assert_eq!(p1.instruction_names(), p2.instruction_names());
    let x = Tensor::full([8], 0.25);
    let g1 = p1
        .evaluator()
        .gradient(std::slice::from_ref(&x), &[0], 0)
        .unwrap();
    let g2 = p2.evaluator().gradient(&[x], &[0], 0).unwrap();
    assert_eq!(g1.0.to_bits(), g2.0.to_bits());
    assert_eq!(g1.1, g2.1);
}

/// The identity whose reverse derivative is `1 + 1e-3`: a wrong derivative for the check.
#[derive(Debug)]
struct Slipped;

impl eel_runtime::Operator for Slipped {
    fn name(&self) -> &str {
        "slipped"
    }
    fn output_shapes(
        &self,
        inputs: &[&eel_runtime::Shape],
    ) -> Result<Vec<eel_runtime::Shape>, eel_runtime::OpError> {
        Ok(vec![inputs[0].clone()])
    }
    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<eel_runtime::Saved, eel_runtime::OpError> {
        outputs[0].data_mut().copy_from_slice(inputs[0].data());
        Ok(None)
    }
    fn uses(&self, _wanted: &[bool]) -> eel_runtime::Uses {
        eel_runtime::Uses::NONE
    }
    fn vjp(
        &self,
        _args: &eel_runtime::DerivArgs<'_>,
        cotangents: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<eel_runtime::operator::InputCotangents, eel_runtime::OpError> {
        let mut t = std::mem::take(&mut cotangents[0]);
        t.data_mut().iter_mut().for_each(|v| *v *= 1.0 + 1e-3);
        Ok(eel_runtime::operator::InputCotangents::from_vec(vec![
            Some(t),
        ]))
    }
}

/// `f(x) = (sin x + c cos x - sin x) / c` with `c = 1e-7`: `cos x` computed through a
/// cancellation, so its values carry round-off noise of about `eps / c ~ 1e-9` (as a
/// program with an ill-conditioned solve inside does), while its derivative is exact.
/// With `wrong`, the result passes through [`Slipped`]: a derivative off by 1e-3.
fn noisy(wrong: bool) -> Graph {
    let c = 1e-7;
    let mut g = Graph::new();
    let x = g.input("x", [2]).unwrap();
    let s = g.sin(x).unwrap();
    let co = g.cos(x).unwrap();
    let cc = g.scale(co, c).unwrap();
    let a = g.add(s, cc).unwrap();
    let d = g.sub(a, s).unwrap();
    let mut f = g.scale(d, 1.0 / c).unwrap();
    if wrong {
        f = g.apply(std::sync::Arc::new(Slipped), &[f]).unwrap()[0];
    }
    g.output("f", f).unwrap();
    g
}

#[test]
fn a_step_study_separates_noise_from_a_wrong_derivative() {
    let x = Tensor::vector(&[0.3, 1.1]);
    let prog = noisy(false).compile().unwrap();
    // One step (6e-6): the noise (about 1e-9 / 6e-6) dominates the differences.
    let one = check_program(
        &prog,
        std::slice::from_ref(&x),
        &[0],
        &[0],
        &CheckOptions::default(),
    )
    .unwrap();
    assert!(one.fd_error > 1e-5, "{one}");
    assert!(one.fd_error_base.is_none());
    // The study (10x, 100x the step for failing inputs) finds a step where the noise has
    // fallen below the truncation error: the exact derivative passes at 1e-5.
    let study = CheckOptions {
        retry: vec![10.0, 100.0],
        retry_above: 1e-5,
        ..CheckOptions::default()
    };
    let r = check_program(&prog, std::slice::from_ref(&x), &[0], &[0], &study).unwrap();
    assert!(r.fd_error <= 1e-5, "{r}");
    assert_eq!(r.fd_error_base, Some(one.fd_error));
    assert!(r.fd_error < one.fd_error / 10.0, "{r}");
    // A derivative wrong by 1e-3 fails at every step.
    let bad = noisy(true).compile().unwrap();
    let r = check_program(&bad, &[x], &[0], &[0], &study).unwrap();
    assert!(r.fd_error > 5e-4, "{r}");
}

/// Compiled with every optimization but fusion (the tests of the unfused planner).
fn unfused(g: &Graph) -> std::sync::Arc<eel_runtime::Program> {
    g.compile_with(&eel_runtime::CompileOptions {
        fuse: false,
        ..Default::default()
    })
    .unwrap()
}
