//! Rolled-loop benchmark (issue #5): a 10-state nonlinear system stepped 10^4 times,
//! `c' = c + dt (tanh(A c) - 0.1 c + b sin(w t))`, with the time average of |c|^2 as a
//! running reduction. Compares the rolled `scan` (checkpointed reverse sweep, segment length
//! sqrt(steps) = 100) with the same computation unrolled into one graph:
//!
//! - gradient time / forward time of the rolled loop (gradient = `linearize` + one
//!   reverse sweep with respect to c0, A and the forcing amplitudes b, recomputation
//!   included);
//! - peak heap memory of the gradient computation, rolled vs unrolled, measured by a
//!   counting global allocator in this binary (`peak_alloc`).
//!
//! Run with `cargo bench --bench scan` (`-- --quick` for fewer repetitions, `-- rolled`
//! or `-- unrolled` for one case).

use eel::runtime::check::Rng;
use eel::runtime::ops::scan::{Accumulate, BodyInput, Scan};
use eel::runtime::{Graph, Program, Tensor, Value};
use peak_alloc::PeakAlloc;
use std::sync::Arc;
use std::time::Instant;

/// Counts live heap bytes and their peak (the `peak_alloc` crate wraps the system
/// allocator).
#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

const N: usize = 10;
const STEPS: usize = 10_000;
const DT: f64 = 0.01;

/// One step of the system in `g` at step number `k`: returns (next state, |next|^2).
fn step(g: &mut Graph, c: Value, a: Value, b: Value, k: Value) -> (Value, Value) {
    let wt = g.scale(k, 0.7 * DT).unwrap();
    let s = g.sin(wt).unwrap();
    let f = g.mul(b, s).unwrap();
    let ac = g.matmul(a, c).unwrap();
    let t = g.tanh(ac).unwrap();
    let d = g.scale(c, 0.1).unwrap();
    let r = g.sub(t, d).unwrap();
    let r = g.add(r, f).unwrap();
    let r = g.scale(r, DT).unwrap();
    let c1 = g.add(c, r).unwrap();
    let sq = g.mul(c1, c1).unwrap();
    let e = g.sum(sq, &[], false).unwrap();
    (c1, e)
}

fn rolled() -> Arc<Program> {
    let mut b = Graph::new();
    let c = b.input("c", [N]).unwrap();
    let k = b.input("k", []).unwrap();
    let a = b.input("A", [N, N]).unwrap();
    let amp = b.input("b", [N]).unwrap();
    let (c1, e) = step(&mut b, c, a, amp, k);
    b.output("c1", c1).unwrap();
    b.output("e", e).unwrap();
    let body = b.compile().unwrap();
    let scan = Scan::new(
        "scan",
        body,
        vec![
            BodyInput::Carry(0),
            BodyInput::Step(0),
            BodyInput::Param(0),
            BodyInput::Param(1),
        ],
        vec![Accumulate::Mean],
        STEPS,
        None,
    )
    .unwrap();
    let mut g = Graph::new();
    let c0 = g.input("c0", [N]).unwrap();
    let a = g.input("A", [N, N]).unwrap();
    let amp = g.input("b", [N]).unwrap();
    let ks = g.constant(Tensor::from_fn([STEPS], |t| t as f64));
    let o = g.apply(Arc::new(scan), &[c0, ks, a, amp]).unwrap();
    let s = g.sum(o[0], &[], false).unwrap();
    let j = g.add(o[1], s).unwrap();
    g.output("j", j).unwrap();
    g.compile().unwrap()
}

fn unrolled() -> Arc<Program> {
    let mut g = Graph::new();
    let c0 = g.input("c0", [N]).unwrap();
    let a = g.input("A", [N, N]).unwrap();
    let amp = g.input("b", [N]).unwrap();
    let mut c = c0;
    let mut acc = g.scalar(0.0);
    for t in 0..STEPS {
        let k = g.scalar(t as f64);
        let (c1, e) = step(&mut g, c, a, amp, k);
        acc = g.add(acc, e).unwrap();
        c = c1;
    }
    let m = g.scale(acc, 1.0 / STEPS as f64).unwrap();
    let s = g.sum(c, &[], false).unwrap();
    let j = g.add(m, s).unwrap();
    g.output("j", j).unwrap();
    g.compile().unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let only: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let reps = if quick { 3 } else { 9 };
    let mut rng = Rng::new(3);
    let inputs = vec![
        rng.tensor([N], -1.0, 1.0),
        rng.tensor([N, N], -0.5, 0.5),
        rng.tensor([N], -0.5, 0.5),
    ];
    let wrt = [0, 1, 2];
    println!(
        "scan of {STEPS} steps of a {N}-state system (tanh(A c) dynamics), {reps} repetitions"
    );
    let mut results = Vec::new();
    type Build = fn() -> Arc<Program>;
    let cases: Vec<(&str, Build)> = vec![("rolled scan", rolled), ("unrolled graph", unrolled)];
    for (label, build) in cases {
        if only.as_ref().is_some_and(|o| !label.contains(o.as_str())) {
            continue;
        }
        let prog = build();
        let mut ev = prog.evaluator();
        let (mut tf, mut tg, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
        let mut peak = 0;
        let mut value = 0.0;
        for _ in 0..reps {
            let s = Instant::now();
            let y = ev.eval(&inputs).unwrap();
            let f = s.elapsed().as_secs_f64();
            value = y[0].data()[0];
            let base = ALLOC.current_usage();
            ALLOC.reset_peak_usage();
            let s = Instant::now();
            let (_, g) = ev.gradient(&inputs, &wrt, 0).unwrap();
            let gt = s.elapsed().as_secs_f64();
            peak = peak.max(ALLOC.peak_usage().saturating_sub(base));
            drop(g);
            tf.push(f);
            tg.push(gt);
            ratio.push(gt / f);
        }
        println!(
            "  {label:<15} j = {value:.12e}  forward {:8.3} ms  gradient {:8.3} ms  gradient/forward {:5.2}  peak gradient memory {:9.1} KiB",
            median(tf) * 1e3,
            median(tg) * 1e3,
            median(ratio),
            peak as f64 / 1024.0
        );
        results.push((value, peak));
    }
    let [r, u] = results[..] else {
        return;
    };
    println!(
        "  memory: unrolled / rolled = {:.1}x; values agree to {:.1e}",
        u.1 as f64 / r.1 as f64,
        (r.0 - u.0).abs() / u.0.abs()
    );
}
