//! Beam benchmark (issue 7): the robot-sized periodic problem (14 nodes, 84 DOFs,
//! free-free, three actuated modules, 40 steps per period, generalized-alpha with
//! rho_inf = 0.9 and Rayleigh damping), from moment amplitudes through
//! `beam.actuator_loads`, `beam.periodic` and `beam.power` to the mean input power.
//!
//! Reports the forward time (`eval`), the gradient time (`gradient`: `linearize`, a
//! forward pass that keeps the factorizations, plus one reverse sweep to the node
//! coordinates, section properties, amplitudes, frequency and damping) and their ratio,
//! each the median over repetitions of this one run. Run with
//! `cargo bench -p eel-stdlib --bench beam` (`-- --quick` for fewer repetitions).

use eel_runtime::{Attr, Attrs, Graph, Shape, Tensor};
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 5 } else { 25 };
    let r = eel_stdlib::registry();
    let x = [
        0.278, 0.248, 0.218, 0.184, 0.150, 0.126, 0.092, 0.058, 0.034, 0.0, -0.034, -0.053, -0.117,
        -0.181,
    ];
    let nodes = Tensor::new([14, 3], x.iter().flat_map(|&v| [v, 0.0, 0.0]).collect()).unwrap();
    let props = Tensor::new(
        [13, 6],
        (0..13)
            .flat_map(|_| [1260.0, 0.13, 230.0, 0.124, 2.3, 8.8e-4])
            .collect(),
    )
    .unwrap();
    let steps = 40;
    let mut g = Graph::new();
    let xn = g.input("nodes", [14, 3]).unwrap();
    let xp = g.input("props", [13, 6]).unwrap();
    let amp = g.input("amplitudes", [3]).unwrap();
    let freq = g.input("freq", Shape::scalar()).unwrap();
    let damp = g.input("damping", [2]).unwrap();
    let la = Attrs::new()
        .with("nodes", Attr::Int(14))
        .with("modules", Attr::Ints(vec![2, 4, 5, 7, 8, 10]))
        .with("steps", Attr::Int(steps));
    let loads = g.call(&r, "beam.actuator_loads", &la, &[amp]).unwrap()[0];
    let h = g
        .call(
            &r,
            "beam.periodic",
            &Attrs::new(),
            &[xn, xp, loads, freq, damp],
        )
        .unwrap();
    let p = g
        .call(&r, "beam.power", &Attrs::new(), &[loads, h[1]])
        .unwrap();
    g.output("mean_power", p[0]).unwrap();
    let prog = g.compile().unwrap();
    let inputs = vec![
        nodes,
        props,
        Tensor::vector(&[0.4; 3]),
        Tensor::scalar(0.77),
        Tensor::vector(&[0.4, 1.0]),
    ];
    let wrt = [0, 1, 2, 3, 4];
    let mut ev = prog.evaluator();
    ev.eval(&inputs).unwrap();
    ev.gradient(&inputs, &wrt, 0).unwrap();
    let (mut tf, mut tg, mut tv, mut ratio) = (vec![], vec![], vec![], vec![]);
    let seed = [Tensor::scalar(1.0)];
    for _ in 0..reps {
        let s = Instant::now();
        ev.eval(&inputs).unwrap();
        let f = s.elapsed().as_secs_f64();
        let s = Instant::now();
        ev.gradient(&inputs, &wrt, 0).unwrap();
        let gr = s.elapsed().as_secs_f64();
        // The reverse sweep alone, after the linearization `gradient` left in place.
        let s = Instant::now();
        ev.vjp(&seed).unwrap();
        let v = s.elapsed().as_secs_f64();
        tf.push(f);
        tg.push(gr);
        tv.push(v);
        ratio.push(gr / f);
    }
    println!(
        "beam.periodic robot (14 nodes, 84 DOFs, {steps} steps/period, free-free): forward {:.2} ms, gradient {:.2} ms (of which the reverse sweep {:.2} ms), gradient/forward {:.2} (median of {reps})",
        1e3 * median(tf),
        1e3 * median(tg),
        1e3 * median(tv),
        median(ratio)
    );
}
