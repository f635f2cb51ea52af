//! Language benchmarks (issue #3): compile time of a generated 10,000-line model, and
//! evaluation speed of a compiled `.eel` model against the same graph built with the
//! Rust API.
//!
//! Run with `cargo bench --bench language`.

use eel::runtime::{Graph, Tensor};
use std::time::Instant;

const LINES: usize = 10_000;

/// 10,000 lines: a design vector, then a chain of lets mixing elementwise math, indexing
/// and constants with units, then the objective.
fn generated_model() -> String {
    let mut s =
        String::from("design x[10] = 0.5 in [-1, 1]\nparam c = 0.25 [m]\nlet v0 = x[0] * 1 [m]\n");
    for i in 1..LINES - 3 {
        s.push_str(&format!(
            "let v{i} = sin(v{} / c) * c + x[{}] * 0.1 [m]\n",
            i - 1,
            i % 10
        ));
    }
    s.push_str(&format!("minimize v{} / c\n", LINES - 4));
    s
}

/// The same computation with the Rust graph API.
fn rust_graph() -> Graph {
    let mut g = Graph::new();
    let x = g.input("x", [10]).unwrap();
    let c = g.input("c", []).unwrap();
    let one = g.scalar(1.0);
    let tenth = g.scalar(0.1);
    let x0 = g.index(x, 0, 0).unwrap();
    let mut v = g.mul(x0, one).unwrap();
    for i in 1..LINES - 3 {
        let a = g.div(v, c).unwrap();
        let s = g.sin(a).unwrap();
        let s = g.mul(s, c).unwrap();
        let xi = g.index(x, 0, (i % 10) as i64).unwrap();
        let t = g.mul(xi, tenth).unwrap();
        v = g.add(s, t).unwrap();
    }
    let f = g.div(v, c).unwrap();
    g.output("objective", f).unwrap();
    g
}

fn median(mut f: impl FnMut() -> f64, n: usize) -> f64 {
    let mut v: Vec<f64> = (0..n).map(|_| f()).collect();
    v.sort_by(f64::total_cmp);
    v[n / 2]
}

fn main() {
    let src = generated_model();
    assert_eq!(src.lines().count(), LINES);
    let reps = if std::env::args().any(|a| a == "--quick") {
        3
    } else {
        11
    };
    let compile = median(
        || {
            let t = Instant::now();
            let m = eel::compile_str("generated.eel", &src).expect("the generated model compiles");
            std::hint::black_box(&m);
            t.elapsed().as_secs_f64()
        },
        reps,
    );
    let model = eel::compile_str("generated.eel", &src).unwrap();
    let prog_rust = rust_graph().compile().unwrap();
    let inputs = model.inputs(&model.initial_design());
    let mut ev_eel = model.program.evaluator();
    let mut ev_rust = prog_rust.evaluator();
    // Interleave the two so both see the same machine conditions.
    let mut ratios = Vec::new();
    let (mut te, mut tr) = (Vec::new(), Vec::new());
    for r in 0..=reps * 5 {
        let t = Instant::now();
        let a = ev_eel.eval(&inputs).unwrap();
        let e = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let b = ev_rust.eval(&inputs).unwrap();
        let rr = t.elapsed().as_secs_f64();
        if r == 0 {
            assert_eq!(
                a[0], b[0],
                "the .eel model and the Rust graph compute the same value"
            );
            continue;
        }
        te.push(e);
        tr.push(rr);
        ratios.push(e / rr);
    }
    let med = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!("eel language benchmarks\n");
    println!("| measurement | value |");
    println!("|---|---|");
    println!(
        "| compile a generated {LINES}-line model (parse, check, lower, optimize) | {:.1} ms |",
        compile * 1e3
    );
    println!(
        "| instructions after compilation (.eel / Rust API) | {} / {} |",
        model.program.stats().instructions,
        prog_rust.stats().instructions
    );
    println!(
        "| evaluation, compiled .eel model | {:.1} µs |",
        med(te) * 1e6
    );
    println!(
        "| evaluation, the same graph from the Rust API | {:.1} µs |",
        med(tr) * 1e6
    );
    println!(
        "| ratio .eel / Rust API (median of interleaved runs) | {:.3} |",
        med(ratios)
    );
    let _ = Tensor::scalar(0.0);
}
