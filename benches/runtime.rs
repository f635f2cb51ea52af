//! Runtime benchmarks (issue #2): per-node overhead on a chain of 10^5 scalar nodes, and
//! gradient-time / function-time ratios for vectorized Rosenbrock (n = 10^5), a two-layer
//! tanh network with 500x500 matrices, and an unrolled explicit integration of a 10-state
//! linear system over 1000 steps. Every case runs on the calling thread alone except
//! "rosenbrock on the pool", the same Rosenbrock on a thread of rayon's global pool
//! (where its kernel splits its loops over the pool).
//!
//! Run with `cargo bench --bench runtime` (add `-- --quick` for fewer repetitions, or a
//! key such as `-- euler` to run only the cases whose key contains it). Each
//! figure is the median over repetitions (ratios: the median of per-repetition ratios), all measured in this one run; "gradient" is
//! `linearize` (a forward pass keeping what the reverse sweep needs) plus one reverse
//! sweep, compared with a plain `eval`.

use eel::runtime::check::Rng;
use eel::runtime::{Evaluator, Graph, Program, Tensor};
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Case {
    name: &'static str,
    prog: Arc<Program>,
    inputs: Vec<Tensor>,
    wrt: Vec<usize>,
    compile: Duration,
}

fn build(
    name: &'static str,
    f: impl FnOnce(&mut Graph, &mut Rng) -> (Vec<Tensor>, Vec<usize>),
) -> Case {
    let mut g = Graph::new();
    let mut rng = Rng::new(42);
    let (inputs, wrt) = f(&mut g, &mut rng);
    let s = Instant::now();
    let prog = g.compile().expect("benchmark graphs compile");
    Case {
        name,
        prog,
        inputs,
        wrt,
        compile: s.elapsed(),
    }
}

fn chain(n: usize) -> Case {
    build("scalar chain (10^5 nodes)", |g, _| {
        let x = g.input("x", []).unwrap();
        let c = g.scalar(1e-5);
        let mut v = x;
        for i in 0..n {
            v = if i % 2 == 0 {
                g.sin(v).unwrap()
            } else {
                g.add(v, c).unwrap()
            };
        }
        g.output("y", v).unwrap();
        (vec![Tensor::scalar(0.5)], vec![0])
    })
}

fn rosenbrock(n: usize) -> Case {
    build("Rosenbrock, n = 10^5", |g, rng| {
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
        (vec![rng.tensor([n], -2.0, 2.0)], vec![0])
    })
}

fn mlp(n: usize, weights_are_inputs: bool) -> Case {
    let name = if weights_are_inputs {
        "sum(tanh(W2 tanh(W1 x))), 500x500, d/d(x, W1, W2)"
    } else {
        "sum(tanh(W2 tanh(W1 x))), 500x500, d/dx"
    };
    build(name, |g, rng| {
        let x = g.input("x", [n]).unwrap();
        let w1t = rng.tensor([n, n], -0.05, 0.05);
        let w2t = rng.tensor([n, n], -0.05, 0.05);
        let (w1, w2, inputs, wrt) = if weights_are_inputs {
            let w1 = g.input("W1", [n, n]).unwrap();
            let w2 = g.input("W2", [n, n]).unwrap();
            (
                w1,
                w2,
                vec![rng.tensor([n], -1.0, 1.0), w1t, w2t],
                vec![0, 1, 2],
            )
        } else {
            (
                g.constant(w1t),
                g.constant(w2t),
                vec![rng.tensor([n], -1.0, 1.0)],
                vec![0],
            )
        };
        let h = g.matmul(w1, x).unwrap();
        let h = g.tanh(h).unwrap();
        let o = g.matmul(w2, h).unwrap();
        let o = g.tanh(o).unwrap();
        let f = g.sum(o, &[], false).unwrap();
        g.output("f", f).unwrap();
        (inputs, wrt)
    })
}

fn integration(states: usize, steps: usize, matrix_is_input: bool) -> Case {
    let name = if matrix_is_input {
        "explicit Euler, 10 states x 1000 steps, d/d(x0, A)"
    } else {
        "explicit Euler, 10 states x 1000 steps, d/dx0"
    };
    build(name, |g, rng| {
        let mut at = rng.tensor([states, states], -1.0, 1.0);
        for i in 0..states {
            at.data_mut()[i * states + i] -= 2.0;
        }
        let x0t = rng.tensor([states], -1.0, 1.0);
        let x0 = g.input("x0", [states]).unwrap();
        let (a, inputs, wrt) = if matrix_is_input {
            (
                g.input("A", [states, states]).unwrap(),
                vec![x0t, at],
                vec![0, 1],
            )
        } else {
            (g.constant(at), vec![x0t], vec![0])
        };
        let dt = g.scalar(1e-3);
        let mut x = x0;
        for _ in 0..steps {
            let ax = g.matmul(a, x).unwrap();
            let dx = g.mul(dt, ax).unwrap();
            x = g.add(x, dx).unwrap();
        }
        let f = g.dot(x, x).unwrap();
        g.output("f", f).unwrap();
        (inputs, wrt)
    })
}

/// Median times of (function, gradient, forward sweep) and the median of the per-
/// repetition ratios gradient/function and forward/function. Each repetition times all
/// three back to back, so a ratio compares runs under the same machine conditions.
fn measure(c: &Case, reps: usize) -> [f64; 5] {
    let mut ev: Evaluator = c.prog.evaluator();
    let tangents: Vec<Tensor> = c
        .wrt
        .iter()
        .map(|&i| Tensor::full(c.inputs[i].shape().clone(), 1.0))
        .collect();
    let time = |f: &mut dyn FnMut()| {
        let s = Instant::now();
        f();
        s.elapsed().as_secs_f64()
    };
    let mut rows: Vec<[f64; 3]> = Vec::with_capacity(reps);
    for r in 0..=reps {
        let f = time(&mut || {
            std::hint::black_box(ev.eval(&c.inputs).unwrap());
        });
        let g = time(&mut || {
            std::hint::black_box(ev.gradient(&c.inputs, &c.wrt, 0).unwrap());
        });
        let j = time(&mut || {
            ev.linearize(&c.inputs, &c.wrt, &[0]).unwrap();
            std::hint::black_box(ev.jvp(&tangents).unwrap());
        });
        if r > 0 {
            // repetition 0 is a warm-up: buffers allocated, plans built, caches filled
            rows.push([f, g, j]);
        }
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    [
        med(rows.iter().map(|r| r[0]).collect()),
        med(rows.iter().map(|r| r[1]).collect()),
        med(rows.iter().map(|r| r[2]).collect()),
        med(rows.iter().map(|r| r[1] / r[0]).collect()),
        med(rows.iter().map(|r| r[2] / r[0]).collect()),
    ]
}

/// [`measure`] on a thread of the global rayon pool, where vector kernels of more than
/// one 16384-element block split their loops over the pool's threads, after half a
/// second of untimed evaluations and gradients (the system's scheduler spreads a fresh
/// pool's threads over the cores only after a while).
fn on_the_pool(c: &Case, reps: usize) -> [f64; 5] {
    rayon::scope(|_| {
        let mut ev: Evaluator = c.prog.evaluator();
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(500) {
            std::hint::black_box(ev.gradient(&c.inputs, &c.wrt, 0).unwrap());
        }
        measure(c, reps)
    })
}

fn us(seconds: f64) -> f64 {
    seconds * 1e6
}

type Builder = Box<dyn Fn() -> Case>;

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let filter: Option<String> = std::env::args().skip(1).find(|a| !a.starts_with("--"));
    let reps = if quick { 5 } else { 21 };
    println!("eel runtime benchmarks ({reps} repetitions, median)\n");
    println!(
        "| benchmark | instructions | compile | function | gradient | gradient/function | forward sweep/function |"
    );
    println!("|---|---|---|---|---|---|---|");
    let cases: Vec<(&str, Builder)> = vec![
        ("chain", Box::new(|| chain(100_000))),
        ("rosenbrock", Box::new(|| rosenbrock(100_000))),
        ("rosenbrock on the pool", Box::new(|| rosenbrock(100_000))),
        ("mlp dx", Box::new(|| mlp(500, false))),
        ("mlp dw", Box::new(|| mlp(500, true))),
        ("euler dx0", Box::new(|| integration(10, 1000, false))),
        ("euler da", Box::new(|| integration(10, 1000, true))),
    ];
    let mut per_node = None;
    for (key, build) in cases {
        if filter.as_ref().is_some_and(|f| !key.contains(f.as_str())) {
            continue;
        }
        let c = build();
        let on_pool = key.ends_with("on the pool");
        let [f, g, _, gr, jr] = if on_pool {
            on_the_pool(&c, reps)
        } else {
            measure(&c, reps)
        };
        let name = if on_pool {
            format!(
                "{}, on the rayon pool ({} threads)",
                c.name,
                rayon::current_num_threads()
            )
        } else {
            c.name.to_string()
        };
        println!(
            "| {} | {} | {:.1} ms | {:.1} µs | {:.1} µs | {:.2} | {:.2} |",
            name,
            c.prog.stats().instructions,
            c.compile.as_secs_f64() * 1e3,
            us(f),
            us(g),
            gr,
            jr,
        );
        if key == "chain" {
            // Operators of the graph (a fused kernel runs many of them as one instruction).
            let n = c.prog.instruction_names().len() as f64;
            per_node = Some((f * 1e9 / n, g * 1e9 / n));
        }
    }
    if let Some((e, g)) = per_node {
        println!(
            "\nper-node overhead (scalar chain): {e:.1} ns per node for evaluation, {g:.1} ns per node for value + gradient"
        );
    }
}
