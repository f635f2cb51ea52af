//! The fusion pass against the unfused program on random elementwise programs: scalar
//! kernels (one element per value), vector kernels of one chunk and of several chunks
//! (with a partial last chunk), broadcast one-element operands, full sums, values read
//! outside their kernel, and non-fusable instructions between the members.
//!
//! Vector kernels are compiled at every size here (`fuse_vectors_from: 2`; the default
//! fuses only large vectors). Tolerances: forward values identical bit for bit; reverse and forward-mode Jacobians
//! of the fused program within 1e-12 (relative to max(1, |entry|)) of the unfused ones
//! (the kernels sum some cotangent contributions in another association); finite
//! differences within 1e-6 and forward/reverse and dot-product agreement within 1e-12
//! (`check_program`).

use eel_runtime::check::Rng;
use eel_runtime::ops::binary::{Binary, BinaryKind};
use eel_runtime::ops::unary::{Unary, UnaryKind};
use eel_runtime::{
    CheckOptions, CompileOptions, EvalError, EvalOptions, Graph, Mode, Tensor, Value, check_program,
};
use std::sync::Arc;

fn unary(g: &mut Graph, k: UnaryKind, x: Value) -> Value {
    g.apply1(Arc::new(Unary::new(k, 0.3)), &[x]).unwrap()
}

fn binary(g: &mut Graph, k: BinaryKind, a: Value, b: Value) -> Value {
    g.apply1(Arc::new(Binary::new(k, 4.0)), &[a, b]).unwrap()
}

/// A random program over inputs x[n], p[n] and s[] whose values stay bounded, and its
/// inputs. Outputs: the sum of the last value, one intermediate value, and a sum of a
/// value that is also used later.
fn random_program(rng: &mut Rng, n: usize) -> (Graph, Vec<Tensor>) {
    let mut g = Graph::new();
    let shape: Vec<usize> = if n == 1 { vec![] } else { vec![n] };
    let x = g.input("x", shape.clone()).unwrap();
    let p = g.input("p", shape.clone()).unwrap();
    let s = g.input("s", []).unwrap();
    let c = g.scalar(0.7);
    let c2 = g.scalar(0.25);
    let mut pool = vec![x, p];
    let mut mid = None;
    for step in 0..24 {
        g.set_location(Some(format!("random.eel:{}:1", step + 1)));
        let pick =
            |rng: &mut Rng, pool: &[Value]| pool[(rng.next_u64() % pool.len() as u64) as usize];
        let a = pick(rng, &pool);
        let b = pick(rng, &pool);
        let v = match rng.next_u64() % 17 {
            0 => unary(&mut g, UnaryKind::Sin, a),
            1 => unary(&mut g, UnaryKind::Cos, a),
            2 => unary(&mut g, UnaryKind::Tanh, a),
            3 => unary(&mut g, UnaryKind::Atan, a),
            4 => unary(&mut g, UnaryKind::SmoothAbs, a),
            5 => {
                let t = unary(&mut g, UnaryKind::Tanh, a);
                unary(&mut g, UnaryKind::Exp, t)
            }
            6 => {
                let q = unary(&mut g, UnaryKind::Square, a);
                let q1 = binary(&mut g, BinaryKind::Add, q, c);
                let l = unary(&mut g, UnaryKind::Log, q1);
                let r = unary(&mut g, UnaryKind::Sqrt, q1);
                binary(&mut g, BinaryKind::Max, r, l)
            }
            7 => binary(&mut g, BinaryKind::Add, a, b),
            8 => binary(&mut g, BinaryKind::Sub, a, b),
            9 => {
                let m = binary(&mut g, BinaryKind::Mul, a, b);
                unary(&mut g, UnaryKind::Tanh, m)
            }
            10 => {
                let q = unary(&mut g, UnaryKind::Square, b);
                let d = binary(&mut g, BinaryKind::Add, q, c);
                binary(&mut g, BinaryKind::Div, a, d)
            }
            11 => {
                // A broadcast one-element operand (an input, and a constant).
                let t = binary(&mut g, BinaryKind::Mul, a, s);
                binary(&mut g, BinaryKind::Sub, t, c)
            }
            12 => {
                let q = unary(&mut g, UnaryKind::Square, a);
                let base = binary(&mut g, BinaryKind::Add, q, c);
                let e = unary(&mut g, UnaryKind::Tanh, b);
                binary(&mut g, BinaryKind::Pow, base, e)
            }
            13 => binary(&mut g, BinaryKind::SmoothMax, a, b),
            14 => binary(&mut g, BinaryKind::Atan2, a, b),
            15 => {
                // Constants in the steps of a scalar kernel: a product with a constant
                // read only by a difference with one (one `Affine` step), a constant
                // minus a value, and a sum with a constant on the left.
                let m = binary(&mut g, BinaryKind::Mul, c, a);
                let t = binary(&mut g, BinaryKind::Sub, m, c2);
                let u = binary(&mut g, BinaryKind::Sub, c, t);
                let w = binary(&mut g, BinaryKind::Add, c2, b);
                binary(&mut g, BinaryKind::Mul, u, w)
            }
            _ => {
                // A non-fusable instruction between fusable ones: its result is a
                // one-element operand of later steps.
                let m = g.mean(a, &[], false).unwrap();
                binary(&mut g, BinaryKind::Mul, b, m)
            }
        };
        if step == 11 {
            mid = Some(v);
        }
        pool.push(v);
        if pool.len() > 6 {
            pool.remove(0);
        }
    }
    let last = *pool.last().unwrap();
    let f = g.sum(last, &[], false).unwrap();
    g.output("f", f).unwrap();
    g.output("mid", mid.unwrap()).unwrap();
    let ms = g.sum(pool[2], &[], false).unwrap();
    g.output("partial", ms).unwrap();
    let inputs = vec![
        rng.tensor(shape.clone(), -1.5, 1.5),
        rng.tensor(shape, -1.5, 1.5),
        Tensor::scalar(rng.uniform(-1.0, 1.0)),
    ];
    (g, inputs)
}

/// The fused program's Jacobians (reverse and forward mode) within 1e-12 (relative to
/// max(1, |entry|)) of the unfused program's.
fn assert_jacobians_agree(
    prog: &Arc<eel_runtime::Program>,
    plain: &Arc<eel_runtime::Program>,
    inputs: &[Tensor],
    wrt: &[usize],
    of: &[usize],
    label: &str,
) {
    for mode in [Mode::Reverse, Mode::Forward] {
        let j = prog.evaluator().jacobian(inputs, wrt, of, mode).unwrap();
        let j0 = plain.evaluator().jacobian(inputs, wrt, of, mode).unwrap();
        for (a, b) in j.data.iter().zip(&j0.data) {
            assert!(
                (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                "{label} {mode:?}: {a} vs {b}"
            );
        }
    }
}

fn unfused() -> CompileOptions {
    CompileOptions {
        fuse: false,
        ..Default::default()
    }
}

/// Fusion on, vector kernels of any size (the default fuses only large vectors).
fn fused() -> CompileOptions {
    CompileOptions {
        fuse: true,
        fuse_vectors_from: 2,
        ..Default::default()
    }
}

#[test]
fn fused_programs_agree_with_unfused_ones() {
    let mut rng = Rng::new(20261217);
    let mut kernels = 0;
    for trial in 0..36 {
        let n = [1, 5, 600][trial % 3];
        let (g, inputs) = random_program(&mut rng, n);
        let plain = g.compile_with(&unfused()).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert!(plain.kernel_sizes().is_empty());
        kernels += prog.kernel_sizes().len();
        assert!(
            prog.stats().instructions < plain.stats().instructions,
            "trial {trial}: nothing fused ({:?})",
            prog.stats()
        );
        // The same operators run, in a topological order.
        let mut a = prog.instruction_names();
        let mut b = plain.instruction_names();
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b, "trial {trial}");
        let out = prog.evaluator().eval(&inputs).unwrap();
        let out0 = plain.evaluator().eval(&inputs).unwrap();
        for (x, y) in out.iter().zip(&out0) {
            let same = x
                .data()
                .iter()
                .zip(y.data())
                .all(|(a, b)| a.to_bits() == b.to_bits() || (a == b));
            assert!(same, "trial {trial}: forward values differ");
        }
        let label = format!("trial {trial}");
        assert_jacobians_agree(&prog, &plain, &inputs, &[0, 1, 2], &[0, 1, 2], &label);
        if n <= 5 {
            let r = check_program(
                &prog,
                &inputs,
                &[0, 1, 2],
                &[0, 1, 2],
                &CheckOptions::default(),
            )
            .unwrap();
            r.verify_both_modes(1e-6, 1e-12)
                .unwrap_or_else(|e| panic!("trial {trial}: {e}"));
        }
    }
    assert!(kernels >= 36, "{kernels} kernels in 36 programs");
}

#[test]
fn a_vector_chain_with_slices_and_a_sum_is_one_kernel() {
    // Rosenbrock: the kernel reads `x` at offsets 1 and 0 in place of the slices.
    let n = 1000;
    let mut g = Graph::new();
    let x = g.input("x", [n]).unwrap();
    let hi = g.slice(x, 0, 1, n as i64, 1).unwrap();
    let lo = g.slice(x, 0, 0, n as i64 - 1, 1).unwrap();
    let sq = g.square(lo).unwrap();
    let d = g.sub(hi, sq).unwrap();
    let d2 = g.square(d).unwrap();
    let hundred = g.scalar(100.0);
    let t1 = g.mul(hundred, d2).unwrap();
    let one = g.scalar(1.0);
    let e = g.sub(one, lo).unwrap();
    let t2 = g.square(e).unwrap();
    let t = g.add(t1, t2).unwrap();
    let f = g.sum(t, &[], false).unwrap();
    g.output("f", f).unwrap();
    let prog = g.compile_with(&fused()).unwrap();
    // Eight operators in six steps: each square of a difference is one `SqDiff` step.
    assert_eq!(
        prog.kernel_sizes(),
        vec![6],
        "{:?}",
        prog.instruction_names()
    );
    assert_eq!(prog.stats().instructions, 1);
    let mut rng = Rng::new(3);
    let xs = [rng.tensor([n], -1.0, 1.0)];
    let (v, grad) = prog.evaluator().gradient(&xs, &[0], 0).unwrap();
    let plain = g.compile_with(&unfused()).unwrap();
    let (v0, grad0) = plain.evaluator().gradient(&xs, &[0], 0).unwrap();
    assert_eq!(v.to_bits(), v0.to_bits());
    for (a, b) in grad[0].data().iter().zip(grad0[0].data()) {
        assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
    }
    // The gradient is precomputed by the linearizing pass. Sweeps through `vjp` copy it
    // (any number of them, scaled by the cotangent); the last sweep of a `gradient` or
    // `jacobian` moves it out and drops the linearization, so a later `vjp` is a clear
    // request error, and a new linearization computes it again.
    let mut ev = prog.evaluator();
    ev.linearize(&xs, &[0], &[0]).unwrap();
    let twice = ev.vjp(&[Tensor::scalar(2.0)]).unwrap();
    let once = ev.vjp(&[Tensor::scalar(1.0)]).unwrap();
    for ((a, b), c) in twice[0]
        .data()
        .iter()
        .zip(once[0].data())
        .zip(grad[0].data())
    {
        assert_eq!(
            (a.to_bits(), b.to_bits()),
            ((2.0 * c).to_bits(), c.to_bits())
        );
    }
    for _ in 0..2 {
        let j = ev.jacobian(&xs, &[0], &[0], Mode::Reverse).unwrap();
        assert!(
            j.data
                .iter()
                .zip(grad[0].data())
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        match ev.vjp(&[Tensor::scalar(1.0)]) {
            Err(EvalError::Request(m)) => assert!(m.contains("linearize"), "{m}"),
            other => panic!("a vjp after the consuming sweep must be refused: {other:?}"),
        }
    }
}

#[test]
fn tracing_names_the_step_inside_a_kernel() {
    for n in [1usize, 700] {
        let mut g = Graph::new();
        let shape: Vec<usize> = if n == 1 { vec![] } else { vec![n] };
        let x = g.input("x", shape.clone()).unwrap();
        g.set_location(Some("m.eel:2:5".into()));
        let s = g.sin(x).unwrap();
        g.set_location(Some("m.eel:3:5".into()));
        let l = g.log(s).unwrap();
        g.set_location(Some("m.eel:4:5".into()));
        let e = g.exp(l).unwrap();
        let f = g.sum(e, &[], false).unwrap();
        g.output("f", f).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert_eq!(
            prog.stats().instructions,
            1,
            "{:?}",
            prog.instruction_names()
        );
        let mut ev = prog.evaluator();
        ev.options = EvalOptions {
            trace_nonfinite: true,
        };
        let mut x0 = Tensor::full(shape, 1.0);
        let bad = n - 1;
        x0.data_mut()[bad] = -1.0;
        let err = ev.eval(&[x0]).unwrap_err();
        match &err {
            EvalError::NonFinite { op, index, .. } => {
                assert_eq!(op, "log");
                assert_eq!(*index, bad);
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().ends_with("at m.eel:3:5"), "{err}");
    }
}

/// `x * k + c` chains in a scalar kernel become one step per link, with the forward
/// values bit for bit those of the unfused program and the derivatives within 1e-12;
/// tracing names the product when the product overflows and the sum when only the sum
/// does.
#[test]
fn products_and_sums_with_constants_become_one_step() {
    let mut g = Graph::new();
    let x = g.input("x", []).unwrap();
    let k = g.scalar(1.0000001);
    let c = g.scalar(1e-9);
    let mut y = x;
    for i in 0..50 {
        g.set_location(Some(format!("m.eel:{}:1", i + 1)));
        let s = g.sin(y).unwrap();
        let m = binary(&mut g, BinaryKind::Mul, s, k);
        y = binary(&mut g, BinaryKind::Add, m, c);
    }
    g.output("y", y).unwrap();
    let prog = g.compile_with(&fused()).unwrap();
    let plain = g.compile_with(&unfused()).unwrap();
    assert_eq!(
        prog.kernel_sizes(),
        vec![100],
        "sin and one affine step per link"
    );
    let inputs = vec![Tensor::scalar(0.5)];
    let a = prog.evaluator().eval(&inputs).unwrap();
    let b = plain.evaluator().eval(&inputs).unwrap();
    assert_eq!(a[0].data()[0].to_bits(), b[0].data()[0].to_bits());
    assert_jacobians_agree(&prog, &plain, &inputs, &[0], &[0], "affine chain");
    let r = check_program(&prog, &inputs, &[0], &[0], &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();

    // Tracing: (x * k) + c with the product or only the sum overflowing.
    for (k, c, culprit, at) in [
        (1e300, 1.0, "mul", "t.eel:1:1"),
        (1.0, 1.7e308, "add", "t.eel:2:1"),
    ] {
        let mut g = Graph::new();
        let x = g.input("x", []).unwrap();
        let kk = g.scalar(k);
        let cc = g.scalar(c);
        g.set_location(Some("t.eel:1:1".into()));
        let m = binary(&mut g, BinaryKind::Mul, x, kk);
        g.set_location(Some("t.eel:2:1".into()));
        let y = binary(&mut g, BinaryKind::Add, m, cc);
        g.set_location(Some("t.eel:3:1".into()));
        let z = g.sin(y).unwrap();
        g.output("z", z).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert_eq!(prog.kernel_sizes(), vec![2]);
        let mut ev = prog.evaluator();
        ev.options = EvalOptions {
            trace_nonfinite: true,
        };
        let err = ev.eval(&[Tensor::scalar(1.7e308)]).unwrap_err();
        match &err {
            EvalError::NonFinite { op, .. } => assert_eq!(op, culprit),
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().ends_with(&format!("at {at}")), "{err}");
    }
}

#[test]
fn a_kernel_runs_on_several_threads_at_once() {
    let mut rng = Rng::new(5);
    let (g, inputs) = random_program(&mut rng, 1);
    let prog = g.compile_with(&fused()).unwrap();
    let reference = prog.evaluator().gradient(&inputs, &[0, 1, 2], 0).unwrap();
    std::thread::scope(|s| {
        for _ in 0..4 {
            s.spawn(|| {
                let mut ev = prog.evaluator();
                for _ in 0..50 {
                    let r = ev.gradient(&inputs, &[0, 1, 2], 0).unwrap();
                    assert_eq!(r.0.to_bits(), reference.0.to_bits());
                    assert_eq!(r.1, reference.1);
                }
            });
        }
    });
}

/// A loop body of scalars: two carries (with `passthrough`, one passed through unchanged
/// into the other and the per-step input as the mean output: the loop then runs one
/// iteration at a time; otherwise every output is computed and the loop runs in unrolled
/// blocks), a per-step input, a parameter, and three per-step outputs.
fn scalar_body(opts: &CompileOptions, passthrough: bool) -> Arc<eel_runtime::Program> {
    let mut g = Graph::new();
    let y = g.input("y", []).unwrap();
    let z = g.input("z", []).unwrap();
    let x = g.input("x", []).unwrap();
    let p = g.input("p", []).unwrap();
    let s = g.sin(y).unwrap();
    let m = g.mul(s, p).unwrap();
    let c = g.scalar(0.01);
    let a = g.add(m, x).unwrap();
    let y1 = g.add(a, c).unwrap();
    let e = g.tanh(y1).unwrap();
    let q = g.square(z).unwrap();
    let w = g.add(q, e).unwrap();
    g.output("y1", y1).unwrap();
    if passthrough {
        g.output("z1", y).unwrap();
    } else {
        let h = g.scalar(0.5);
        let zy = g.mul(z, y).unwrap();
        let z1 = g.mul(zy, h).unwrap();
        g.output("z1", z1).unwrap();
    }
    g.output("stack", e).unwrap();
    g.output("sum", w).unwrap();
    if passthrough {
        g.output("mean", x).unwrap();
    } else {
        let x2 = g.square(x).unwrap();
        g.output("mean", x2).unwrap();
    }
    g.compile_with(opts).unwrap()
}

fn scan_program(
    opts: &CompileOptions,
    steps: usize,
    passthrough: bool,
) -> Arc<eel_runtime::Program> {
    use eel_runtime::ops::scan::{Accumulate, BodyInput, Scan};
    let body = scalar_body(opts, passthrough);
    let scan = Scan::new(
        "scan",
        body,
        vec![
            BodyInput::Carry(0),
            BodyInput::Carry(1),
            BodyInput::Step(0),
            BodyInput::Param(0),
        ],
        vec![Accumulate::Stack, Accumulate::Sum, Accumulate::Mean],
        steps,
        None,
    )
    .unwrap();
    assert_eq!(scan.scalar_path(), opts.fuse);
    match (opts.fuse, passthrough) {
        (false, _) => assert_eq!(scan.unrolled(), 0),
        (true, true) => assert_eq!(scan.unrolled(), 1),
        (true, false) => assert!(scan.unrolled() > 1, "{}", scan.unrolled()),
    }
    let mut g = Graph::new();
    let y0 = g.input("y0", []).unwrap();
    let z0 = g.input("z0", []).unwrap();
    let xs = g.input("xs", [steps]).unwrap();
    let p = g.input("p", []).unwrap();
    let outs = g.apply(Arc::new(scan), &[y0, z0, xs, p]).unwrap();
    let names = ["y", "z", "stack", "sum", "mean"];
    for (n, v) in names.iter().zip(outs) {
        g.output(n, v).unwrap();
    }
    g.compile_with(opts).unwrap()
}

#[test]
fn a_scan_over_a_scalar_kernel_runs_the_register_machine_and_agrees() {
    // One iteration at a time; unrolled blocks with a remainder; fewer steps than a block.
    for (passthrough, steps) in [(true, 40), (false, 1000), (false, 20)] {
        scan_agrees(passthrough, steps);
    }
}

fn scan_agrees(passthrough: bool, steps: usize) {
    let fast = scan_program(&fused(), steps, passthrough);
    let slow = scan_program(&unfused(), steps, passthrough);
    let mut rng = Rng::new(8);
    let inputs = vec![
        Tensor::scalar(0.3),
        Tensor::scalar(-0.2),
        rng.tensor([steps], -0.5, 0.5),
        Tensor::scalar(0.9),
    ];
    let a = fast.evaluator().eval(&inputs).unwrap();
    let b = slow.evaluator().eval(&inputs).unwrap();
    for (x, y) in a.iter().zip(&b) {
        for (u, v) in x.data().iter().zip(y.data()) {
            assert!((u - v).abs() <= 1e-14 * v.abs().max(1.0), "{u} vs {v}");
        }
    }
    let all = [0, 1, 2, 3];
    let outs = [0, 1, 2, 3, 4];
    for mode in [Mode::Reverse, Mode::Forward] {
        let j = fast
            .evaluator()
            .jacobian(&inputs, &all, &outs, mode)
            .unwrap();
        let j0 = slow
            .evaluator()
            .jacobian(&inputs, &all, &outs, mode)
            .unwrap();
        for (u, v) in j.data.iter().zip(&j0.data) {
            assert!(
                (u - v).abs() <= 1e-12 * v.abs().max(1.0),
                "{mode:?}: {u} vs {v}"
            );
        }
    }
    let r = check_program(&fast, &inputs, &all, &outs, &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
    // Some inputs only.
    let r = check_program(&fast, &inputs, &[2], &[0, 3], &CheckOptions::default()).unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
}

/// A random program of elementwise chains over contiguous views — slices of a vector at
/// three offsets, rows of a matrix (`index` of axis 0, and a slice of rows reshaped) —
/// and of the vectors themselves, with outputs that are full sums (the kernel computes
/// their gradients in its linearizing pass) or, with `chained`, also a full value.
fn view_program(rng: &mut Rng, n: usize, chained: bool) -> (Graph, Vec<Tensor>) {
    let mut g = Graph::new();
    let x = g.input("x", [n + 2]).unwrap();
    let m = g.input("m", [3, n]).unwrap();
    let s = g.input("s", []).unwrap();
    let v = g.input("v", [n]).unwrap();
    let mut pool = vec![
        g.slice(x, 0, 0, n as i64, 1).unwrap(),
        g.slice(x, 0, 1, n as i64 + 1, 1).unwrap(),
        g.slice(x, 0, 2, i64::MAX, 1).unwrap(),
        g.index(m, 0, 1).unwrap(),
        g.index(m, 0, -1).unwrap(),
        {
            let r = g.slice(m, 0, 0, 1, 1).unwrap();
            g.reshape(r, &[n as i64]).unwrap()
        },
        v,
    ];
    let x0 = g.index(x, 0, 3).unwrap();
    let c = g.scalar(0.6);
    for _ in 0..10 {
        let pick =
            |rng: &mut Rng, pool: &[Value]| pool[(rng.next_u64() % pool.len() as u64) as usize];
        let a = pick(rng, &pool);
        let b = pick(rng, &pool);
        let y = match rng.next_u64() % 7 {
            0 => {
                let t = binary(&mut g, BinaryKind::Mul, a, b);
                unary(&mut g, UnaryKind::Tanh, t)
            }
            1 => binary(&mut g, BinaryKind::Sub, a, b),
            2 => {
                let q = unary(&mut g, UnaryKind::Square, a);
                binary(&mut g, BinaryKind::Mul, q, c)
            }
            3 => {
                let t = binary(&mut g, BinaryKind::Mul, a, s);
                binary(&mut g, BinaryKind::Add, t, b)
            }
            4 => {
                // A one-element view (an element of `x`) as a broadcast operand.
                let t = binary(&mut g, BinaryKind::Mul, a, x0);
                unary(&mut g, UnaryKind::Sin, t)
            }
            5 => unary(&mut g, UnaryKind::Neg, a),
            _ => binary(&mut g, BinaryKind::Add, a, b),
        };
        pool.push(y);
    }
    let k = pool.len();
    let f = g.sum(pool[k - 1], &[], false).unwrap();
    g.output("f", f).unwrap();
    let h = g.sum(pool[k - 3], &[], false).unwrap();
    g.output("h", h).unwrap();
    if chained {
        g.output("last", pool[k - 2]).unwrap();
    }
    let inputs = vec![
        rng.tensor([n + 2], -1.2, 1.2),
        rng.tensor([3, n], -1.2, 1.2),
        Tensor::scalar(rng.uniform(-1.0, 1.0)),
        rng.tensor([n], -1.2, 1.2),
    ];
    (g, inputs)
}

#[test]
fn kernels_read_views_in_place_and_agree_with_unfused_programs() {
    let mut rng = Rng::new(771);
    let mut folded = 0;
    for trial in 0..30 {
        let n = [4, 300, 700][trial % 3];
        let chained = trial % 2 == 1;
        let (g, inputs) = view_program(&mut rng, n, chained);
        let plain = g.compile_with(&unfused()).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        let views = |p: &eel_runtime::Program| {
            p.instruction_names()
                .iter()
                .filter(|s| ["slice", "index", "reshape"].contains(&&s[..]))
                .count()
        };
        folded += views(&plain) - views(&prog);
        let out = prog.evaluator().eval(&inputs).unwrap();
        let out0 = plain.evaluator().eval(&inputs).unwrap();
        for (x, y) in out.iter().zip(&out0) {
            for (a, b) in x.data().iter().zip(y.data()) {
                assert_eq!(
                    a.to_bits(),
                    b.to_bits(),
                    "trial {trial}: forward values differ"
                );
            }
        }
        let of: Vec<usize> = (0..out.len()).collect();
        // All inputs, and some of them (the kernel's gradients of the others are not
        // computed).
        for wrt in [vec![0, 1, 2, 3], vec![1], vec![0, 2]] {
            let label = format!("trial {trial} {wrt:?}");
            assert_jacobians_agree(&prog, &plain, &inputs, &wrt, &of, &label);
        }
        if n == 4 {
            let r = check_program(&prog, &inputs, &[0, 1, 2, 3], &of, &CheckOptions::default())
                .unwrap();
            r.verify_both_modes(1e-6, 1e-12)
                .unwrap_or_else(|e| panic!("trial {trial}: {e}"));
        }
    }
    assert!(folded >= 60, "only {folded} views folded into kernels");
}

#[test]
fn small_kernels_fuse_by_default_only_when_their_outputs_are_sums() {
    // tanh(z) * 1 read by a matmul stays unfused below the default vector threshold;
    // sum(square(x - 1)) over 10 elements is one kernel (its gradient comes from the
    // linearizing pass).
    if !CompileOptions::default().fuse {
        return; // EEL_FUSE=0 in the environment
    }
    let mut g = Graph::new();
    let one = g.scalar(1.0);
    let z = g.input("z", [10]).unwrap();
    let a = g.input("a", [10, 10]).unwrap();
    let t = g.tanh(z).unwrap();
    let u = g.mul(t, one).unwrap();
    let y = g.matmul(a, u).unwrap();
    g.output("y", y).unwrap();
    let x = g.input("x", [10]).unwrap();
    let d = g.sub(x, one).unwrap();
    let q = g.square(d).unwrap();
    let f = g.sum(q, &[], false).unwrap();
    g.output("f", f).unwrap();
    let prog = g.compile_with(&CompileOptions::default()).unwrap();
    // sub and square are one `SqDiff` step, then the sum.
    assert_eq!(
        prog.kernel_sizes(),
        vec![2],
        "{:?}",
        prog.instruction_names()
    );
    let mut rng = Rng::new(4);
    let inputs = [
        rng.tensor([10], -1.0, 1.0),
        rng.tensor([10, 10], -1.0, 1.0),
        rng.tensor([10], -1.0, 1.0),
    ];
    let r = check_program(
        &prog,
        &inputs,
        &[0, 1, 2],
        &[0, 1],
        &CheckOptions::default(),
    )
    .unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
}

/// A vector kernel whose sums, differences and negations pass adjoints on as aliases
/// (not copied): a first contribution that is +-a later step's adjoint, later written out
/// by a full sum's constant, by another contribution, or by the emission of a load
/// (negated or not, into a full-size input and into a broadcast one-element one); a
/// unary step and a product swept with a negated alias as their adjoint. Against the
/// unfused program, both modes, tolerances as above, at one chunk and at several with a
/// partial last one.
#[test]
fn aliased_adjoints_agree_with_unfused_programs() {
    use BinaryKind::{Add, Mul, Sub};
    for n in [7, 1000] {
        let mut g = Graph::new();
        let x = g.input("x", [n]).unwrap();
        let p = g.input("p", [n]).unwrap();
        let u = g.input("u", [n]).unwrap();
        let v = g.input("v", [n]).unwrap();
        let z = g.input("z", [n]).unwrap();
        let s = g.input("s", []).unwrap();
        let s2 = g.input("s2", []).unwrap();
        let c = g.scalar(0.7);
        // An early full sum of x: its constant lands on x's alias from the sum below.
        let sx = g.sum(x, &[], false).unwrap();
        // Likewise on z's negated alias.
        let sz = g.sum(z, &[], false).unwrap();
        let w = binary(&mut g, Add, x, p);
        let tw = unary(&mut g, UnaryKind::Tanh, w);
        // An early reader of u: its contribution writes out u's negated alias.
        let tu = unary(&mut g, UnaryKind::Tanh, u);
        // A negated alias on a product (both operands varying) and on a unary step.
        let m = binary(&mut g, Mul, x, p);
        let k = binary(&mut g, Sub, c, m);
        let e = unary(&mut g, UnaryKind::Sin, p);
        let k2 = binary(&mut g, Sub, k, e);
        // A negation whose contribution writes out k2's alias from `b`.
        let nk = unary(&mut g, UnaryKind::Neg, k2);
        let b = binary(&mut g, Add, s, k2);
        let b2 = binary(&mut g, Sub, b, s2);
        let q = binary(&mut g, Sub, b2, u);
        // z's only contribution is a negated alias, emitted as such.
        let q1 = binary(&mut g, Sub, q, z);
        let q2 = binary(&mut g, Add, v, q1);
        let r = binary(&mut g, Add, q2, q2);
        let t = binary(&mut g, Add, tw, r);
        let t2 = binary(&mut g, Mul, nk, v);
        let t3 = binary(&mut g, Add, t, t2);
        let t4 = binary(&mut g, Add, t3, tu);
        // A negation of a step with lanes: its operand's first contribution, an alias.
        let y1 = unary(&mut g, UnaryKind::Sin, x);
        let ny = unary(&mut g, UnaryKind::Neg, y1);
        let t5 = binary(&mut g, Mul, ny, v);
        let t6 = binary(&mut g, Add, t4, t5);
        // A late reader of p, so that `sin(p)`'s negated alias adds to a contribution.
        let t7 = binary(&mut g, Mul, p, v);
        let t8 = binary(&mut g, Add, t6, t7);
        // z's negated alias from a step with lanes, then the early sum's constant.
        let zz = binary(&mut g, Sub, p, z);
        let tz = unary(&mut g, UnaryKind::Tanh, zz);
        let t8 = binary(&mut g, Add, t8, tz);
        let f = g.sum(t8, &[], false).unwrap();
        // One output reading both sums, so that one sweep seeds them together.
        let fz = binary(&mut g, Add, f, sz);
        g.output("f", fz).unwrap();
        g.output("sx", sx).unwrap();
        g.output("q", q).unwrap();
        let mut rng = Rng::new(20261218 + n as u64);
        let mut inputs: Vec<Tensor> = (0..5).map(|_| rng.tensor(vec![n], -1.5, 1.5)).collect();
        inputs.push(Tensor::scalar(rng.uniform(-1.0, 1.0)));
        inputs.push(Tensor::scalar(rng.uniform(-1.0, 1.0)));
        let plain = g.compile_with(&unfused()).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert!(!prog.kernel_sizes().is_empty(), "n = {n}: nothing fused");
        let label = format!("n = {n}");
        let wrt = [0, 1, 2, 3, 4, 5, 6];
        assert_jacobians_agree(&prog, &plain, &inputs, &wrt, &[0, 1, 2], &label);
        // The objective alone (the precomputed-gradient path of a kernel of sums).
        assert_jacobians_agree(&prog, &plain, &inputs, &wrt, &[0], &label);
        if n < 10 {
            let r =
                check_program(&prog, &inputs, &wrt, &[0, 1, 2], &CheckOptions::default()).unwrap();
            r.verify_both_modes(1e-6, 1e-12)
                .unwrap_or_else(|e| panic!("{label}: {e}"));
        }
    }
}

/// Everything a program's derivatives give at `inputs`, as bits: the values, the
/// gradient of output 0, the input cotangents of a random cotangent of all outputs, and
/// the output tangents of a random tangent of all inputs.
fn derivative_bits(prog: &Arc<eel_runtime::Program>, inputs: &[Tensor], seed: u64) -> Vec<u64> {
    let mut rng = Rng::new(seed);
    let mut ev = prog.evaluator();
    let all: Vec<usize> = (0..inputs.len()).collect();
    let mut bits = Vec::new();
    let mut push = |ts: &[Tensor]| {
        for t in ts {
            bits.extend(t.data().iter().map(|v| v.to_bits()));
        }
    };
    let (f, g) = ev.gradient(inputs, &all, 0).unwrap();
    push(&[Tensor::scalar(f)]);
    push(&g);
    let of: Vec<usize> = (0..ev.eval(inputs).unwrap().len()).collect();
    let out = ev.linearize(inputs, &all, &of).unwrap();
    push(&out);
    let cot: Vec<Tensor> = out
        .iter()
        .map(|o| rng.tensor(o.shape().clone(), -1.0, 1.0))
        .collect();
    push(&ev.vjp(&cot).unwrap());
    let tan: Vec<Tensor> = inputs
        .iter()
        .map(|x| rng.tensor(x.shape().clone(), -1.0, 1.0))
        .collect();
    push(&ev.jvp(&tan).unwrap());
    bits
}

#[test]
fn a_large_kernel_gives_the_same_bits_on_any_number_of_threads() {
    // Kernels of more than two blocks (`SUM_BLOCK` = 16384 elements) split their chunk
    // loops over the rayon pool they run on; the blocks' sums and the parts' cotangent
    // contributions are merged in a fixed order, so one thread, two and three give the
    // same bits. Both kinds of kernel: outputs all full sums (gradients computed in the
    // linearizing pass) and, with `chained`, a full value too (kept chunks swept
    // backwards). The views at offsets 0, 1, 2 of `x` make a part add into the range of
    // the part before it; `x[3]` and `s` are broadcast operands.
    let n = 3 * 16384 + 777;
    let mut rng = Rng::new(4242);
    for chained in [false, true] {
        let (g, inputs) = view_program(&mut rng, n, chained);
        let prog = g.compile_with(&fused()).unwrap();
        let plain = g.compile_with(&unfused()).unwrap();
        assert!(!prog.kernel_sizes().is_empty());
        // On the calling thread (not a pool's): one part.
        let before = eel_runtime::ops::fused::split_loops();
        let one = derivative_bits(&prog, &inputs, 9);
        assert_eq!(eel_runtime::ops::fused::split_loops(), before);
        for threads in [2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let before = eel_runtime::ops::fused::split_loops();
            let many = pool.install(|| derivative_bits(&prog, &inputs, 9));
            assert!(
                eel_runtime::ops::fused::split_loops() > before,
                "{threads} threads: no loop was split"
            );
            assert!(
                one == many,
                "chained {chained}, {threads} threads: the bits differ from one thread's"
            );
        }
        // And the values are the unfused program's, bit for bit (a full sum adds in the
        // same blocked order in both); the derivatives within 1e-12.
        let out = prog.evaluator().eval(&inputs).unwrap();
        let out0 = plain.evaluator().eval(&inputs).unwrap();
        for (x, y) in out.iter().zip(&out0) {
            for (a, b) in x.data().iter().zip(y.data()) {
                assert_eq!(a.to_bits(), b.to_bits(), "chained {chained}: values differ");
            }
        }
        let all: Vec<usize> = (0..inputs.len()).collect();
        let (_, g1) = prog.evaluator().gradient(&inputs, &all, 0).unwrap();
        let (_, g0) = plain.evaluator().gradient(&inputs, &all, 0).unwrap();
        for (x, y) in g1.iter().zip(&g0) {
            for (a, b) in x.data().iter().zip(y.data()) {
                assert!(
                    (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                    "chained {chained}: gradient {a} vs {b}"
                );
            }
        }
    }
}

#[test]
fn the_square_of_a_difference_is_one_step_and_agrees_with_unfused_programs() {
    // (a - b)^2 read by nothing else is one `SqDiff` step of a vector kernel. Its adjoint
    // comes as one number (from a sum), as lanes (from sin, from a product) and as an
    // alias of a sum's or a difference's lanes (+ and -); its operands are two vectors, a
    // vector and a constant, a constant and a vector. Where the difference is read
    // elsewhere nothing merges.
    type Build = fn(&mut Graph, Value, Value, Value) -> Value;
    let cases: [(&str, Build, usize); 7] = [
        (
            "sum((x - y)^2)",
            |g, x, y, _| {
                let d = g.sub(x, y).unwrap();
                g.square(d).unwrap()
            },
            1,
        ),
        (
            "sum(sin((x - 0.3)^2))",
            |g, x, _, _| {
                let c = g.scalar(0.3);
                let d = g.sub(x, c).unwrap();
                let q = g.square(d).unwrap();
                g.sin(q).unwrap()
            },
            1,
        ),
        (
            "sum((0.3 - x)^2 * y)",
            |g, x, y, _| {
                let c = g.scalar(0.3);
                let d = g.sub(c, x).unwrap();
                let q = g.square(d).unwrap();
                g.mul(q, y).unwrap()
            },
            1,
        ),
        (
            "sum(tanh((x - y)^2 + z))",
            |g, x, y, z| {
                let d = g.sub(x, y).unwrap();
                let q = g.square(d).unwrap();
                let u = g.add(q, z).unwrap();
                g.tanh(u).unwrap()
            },
            1,
        ),
        (
            "sum(tanh(z - (x - y)^2))",
            |g, x, y, z| {
                let d = g.sub(x, y).unwrap();
                let q = g.square(d).unwrap();
                let u = g.sub(z, q).unwrap();
                g.tanh(u).unwrap()
            },
            1,
        ),
        (
            "sum((x - y)^2 * (x - y))",
            |g, x, y, _| {
                let d = g.sub(x, y).unwrap();
                let q = g.square(d).unwrap();
                g.mul(q, d).unwrap()
            },
            0,
        ),
        // Two equal subtractions are one value (read twice): nothing merges.
        (
            "sum(sin(x - y) + (x - y)^2), the difference written twice",
            |g, x, y, _| {
                let d = g.sub(x, y).unwrap();
                let s = g.sin(d).unwrap();
                let e = g.sub(x, y).unwrap();
                let q = g.square(e).unwrap();
                g.add(s, q).unwrap()
            },
            0,
        ),
    ];
    let mut rng = Rng::new(77);
    for (label, build, merged) in cases {
        for n in [5, 700] {
            let mut g = Graph::new();
            let x = g.input("x", [n]).unwrap();
            let y = g.input("y", [n]).unwrap();
            let z = g.input("z", [n]).unwrap();
            let v = build(&mut g, x, y, z);
            let f = g.sum(v, &[], false).unwrap();
            g.output("f", f).unwrap();
            let prog = g.compile_with(&fused()).unwrap();
            let plain = g.compile_with(&unfused()).unwrap();
            let operators = plain.instruction_names().len();
            let steps: usize = prog.kernel_sizes().iter().sum();
            assert_eq!(prog.kernel_sizes().len(), 1, "{label}");
            assert_eq!(
                operators - steps,
                merged,
                "{label}: {:?}",
                prog.kernel_sizes()
            );
            let inputs: Vec<Tensor> = (0..3).map(|_| rng.tensor([n], -1.5, 1.5)).collect();
            let a = prog.evaluator().eval(&inputs).unwrap();
            let b = plain.evaluator().eval(&inputs).unwrap();
            assert_eq!(
                a[0].data()[0].to_bits(),
                b[0].data()[0].to_bits(),
                "{label}"
            );
            assert_jacobians_agree(&prog, &plain, &inputs, &[0, 1, 2], &[0], label);
            if n == 5 {
                let r = check_program(&prog, &inputs, &[0, 1, 2], &[0], &CheckOptions::default())
                    .unwrap();
                r.verify_both_modes(1e-6, 1e-12)
                    .unwrap_or_else(|e| panic!("{label}: {e}"));
            }
        }
    }
    // Tracing names the difference when it overflows, the square when only it does.
    let big = 1.7e308;
    for (xs, k, culprit, at) in [
        ([-big, big, -big, -big], -big, "sub", "q.eel:1:1"),
        ([0.0, 1e200, 0.0, 0.0], -1.0, "square", "q.eel:2:1"),
    ] {
        let mut g = Graph::new();
        let x = g.input("x", [4]).unwrap();
        let c = g.scalar(k);
        g.set_location(Some("q.eel:1:1".into()));
        let d = g.sub(x, c).unwrap();
        g.set_location(Some("q.eel:2:1".into()));
        let q = g.square(d).unwrap();
        g.set_location(Some("q.eel:3:1".into()));
        let f = g.sum(q, &[], false).unwrap();
        g.output("f", f).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert_eq!(prog.kernel_sizes(), vec![2]);
        let mut ev = prog.evaluator();
        ev.options = EvalOptions {
            trace_nonfinite: true,
        };
        let x = Tensor::new([4], xs.to_vec()).unwrap();
        let err = ev.eval(&[x]).unwrap_err();
        match &err {
            EvalError::NonFinite { op, .. } => assert_eq!(op, culprit, "{err}"),
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().ends_with(&format!("at {at}")), "{err}");
    }
}

#[test]
fn a_product_read_only_by_a_sum_becomes_one_affine_instruction() {
    // x <- A x + 0.01 (and 0.01 + A x, and A x + b with b a vector input) over 12 steps:
    // each product and its sum are one `matmul_add` instruction when fusion is on. A
    // product read elsewhere too, or a sum that broadcasts a row over a matrix product,
    // stays as it was. Values bit for bit the unfused program's; Jacobians within 1e-12;
    // finite differences within 1e-6 (`check_program`).
    let mut rng = Rng::new(808);
    for variant in 0..5 {
        let mut g = Graph::new();
        let a = g.input("A", [6, 6]).unwrap();
        let x0 = g.input("x0", [6]).unwrap();
        let bias = g.input("b", [6]).unwrap();
        let m = g.input("M", [6, 3]).unwrap();
        let row = g.input("row", [3]).unwrap();
        let c = g.scalar(0.01);
        let mut x = x0;
        let mut extra = None;
        for _ in 0..12 {
            let ax = g.matmul(a, x).unwrap();
            x = match variant {
                0 => g.add(ax, c).unwrap(),
                1 => g.add(c, ax).unwrap(),
                2 => g.add(ax, bias).unwrap(),
                3 => {
                    // The product is read again (the last step's is summed into f): no
                    // fold there.
                    let s = g.add(ax, c).unwrap();
                    extra = Some(g.sum(ax, &[], false).unwrap());
                    s
                }
                _ => g.add(ax, c).unwrap(),
            };
        }
        let mut f = g.sum(x, &[], false).unwrap();
        if let Some(e) = extra {
            f = g.add(f, e).unwrap();
        }
        if variant == 4 {
            // A matrix product plus a row: broadcast, not folded.
            let p = g.matmul(a, m).unwrap();
            let q = g.add(p, row).unwrap();
            let s = g.sum(q, &[], false).unwrap();
            f = g.add(f, s).unwrap();
        }
        g.output("f", f).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        let plain = g.compile_with(&unfused()).unwrap();
        let folded = prog
            .instruction_names()
            .iter()
            .filter(|n| **n == "matmul_add")
            .count();
        let want = match variant {
            3 => 11,
            _ => 12,
        };
        assert_eq!(
            folded,
            want,
            "variant {variant}: {:?}",
            prog.instruction_names()
        );
        assert!(!plain.instruction_names().contains(&"matmul_add"));
        let inputs = vec![
            Tensor::new(
                [6, 6],
                (0..36)
                    .map(|i| {
                        if i % 7 == 0 {
                            0.8
                        } else {
                            rng.uniform(-0.1, 0.1)
                        }
                    })
                    .collect(),
            )
            .unwrap(),
            rng.tensor([6], -1.0, 1.0),
            rng.tensor([6], -0.1, 0.1),
            rng.tensor([6, 3], -1.0, 1.0),
            rng.tensor([3], -1.0, 1.0),
        ];
        let y = prog.evaluator().eval(&inputs).unwrap();
        let y0 = plain.evaluator().eval(&inputs).unwrap();
        assert_eq!(
            y[0].data()[0].to_bits(),
            y0[0].data()[0].to_bits(),
            "variant {variant}"
        );
        let label = format!("variant {variant}");
        assert_jacobians_agree(&prog, &plain, &inputs, &[0, 1, 2, 3, 4], &[0], &label);
        let r = check_program(
            &prog,
            &inputs,
            &[0, 1, 2, 3, 4],
            &[0],
            &CheckOptions::default(),
        )
        .unwrap();
        r.verify_both_modes(1e-6, 1e-12)
            .unwrap_or_else(|e| panic!("{label}: {e}"));
    }
}

#[test]
fn tracing_names_the_product_or_the_sum_of_an_affine_instruction() {
    // A x overflows (1e300 * 1e10), or only A x + 1e308 does (1.5e308 + 1e308).
    for (a00, x0, culprit, at) in [
        (1e300, 1e10, "matmul", "m.eel:1:1"),
        (1.5e308, 1.0, "add", "m.eel:2:1"),
    ] {
        let mut g = Graph::new();
        let a = g.input("A", [2, 2]).unwrap();
        let x = g.input("x", [2]).unwrap();
        let c = g.scalar(1e308);
        g.set_location(Some("m.eel:1:1".into()));
        let ax = g.matmul(a, x).unwrap();
        g.set_location(Some("m.eel:2:1".into()));
        let y = g.add(ax, c).unwrap();
        g.set_location(Some("m.eel:3:1".into()));
        let f = g.sum(y, &[], false).unwrap();
        g.output("f", f).unwrap();
        let prog = g.compile_with(&fused()).unwrap();
        assert!(prog.instruction_names().contains(&"matmul_add"));
        let mut ev = prog.evaluator();
        ev.options = EvalOptions {
            trace_nonfinite: true,
        };
        let inputs = [
            Tensor::new([2, 2], vec![a00, 0.0, 0.0, 1.0]).unwrap(),
            Tensor::new([2], vec![x0, 1.0]).unwrap(),
        ];
        let err = ev.eval(&inputs).unwrap_err();
        match &err {
            EvalError::NonFinite { op, .. } => assert_eq!(op, culprit, "{err}"),
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().ends_with(&format!("at {at}")), "{err}");
    }
}
