//! Geometry benchmarks (issue #6): evaluation of the robot's 51 x 15 x 15 degree-2 volume
//! at 10^4 fixed parametric points and its reverse-mode derivative (the transposed map),
//! through a compiled program (`geometry.evaluate` then a weighted sum, so the reverse
//! sweep carries a full 10^4 x 3 cotangent); the default panel mesh; and the whole
//! sectional-FFD-to-meshes chain of `models/geometry/eel_body.eel`'s operators.
//!
//! Run with `cargo bench --bench geometry` (`-- --quick` for fewer repetitions). Each
//! figure is the median over repetitions, in this one run; "gradient" is `linearize`
//! (forward pass keeping what the reverse sweep needs) plus one reverse sweep.

use eel::runtime::check::Rng;
use eel::runtime::{Attr, Attrs, Graph, Program, Tensor};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

fn volume_path() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/eel/data/baseline_volume.json")
        .display()
        .to_string()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of `eval` and of `linearize` + `vjp` (one scalar output).
fn measure(prog: &Arc<Program>, inputs: &[Tensor], wrt: &[usize], reps: usize) -> (f64, f64) {
    let mut ev = prog.evaluator();
    let one = [Tensor::scalar(1.0)];
    // Warm up (buffers, caches, the derivative plan).
    ev.eval(inputs).unwrap();
    ev.linearize(inputs, wrt, &[0]).unwrap();
    ev.vjp(&one).unwrap();
    let (mut f, mut g) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let s = Instant::now();
        std::hint::black_box(ev.eval(inputs).unwrap());
        f.push(s.elapsed().as_secs_f64());
        let s = Instant::now();
        ev.linearize(inputs, wrt, &[0]).unwrap();
        std::hint::black_box(ev.vjp(&one).unwrap());
        g.push(s.elapsed().as_secs_f64());
    }
    (median(f), median(g))
}

/// A program `y = sum(W * mesh(cp))` for one mesh operator.
fn mesh_program(name: &str, attrs: &Attrs, rng: &mut Rng) -> (Arc<Program>, usize) {
    let r = eel::stdlib::registry();
    let op = r.build(name, attrs).unwrap();
    let mut g = Graph::new();
    let cp = g.input("cp", [51, 15, 15, 3]).unwrap();
    let y = g.apply(op, &[cp]).unwrap()[0];
    let shape = g.shape(y).unwrap().clone();
    let n = shape.numel() / 3;
    let w = g.constant(rng.tensor(shape, -1.0, 1.0));
    let p = g.mul(y, w).unwrap();
    let s = g.sum(p, &[], false).unwrap();
    g.output("y", s).unwrap();
    (g.compile().unwrap(), n)
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 11 } else { 101 };
    let vol = volume_path();
    let base = Attrs::new().with("volume", Attr::Str(vol.clone()));
    let cp = eel::stdlib::geometry::control_points(
        &eel::stdlib::geometry::load_volume(Path::new(&vol)).unwrap(),
    );
    let mut rng = Rng::new(2024);
    println!(
        "eel geometry benchmarks ({reps} repetitions, median; {} threads)\n",
        rayon_threads()
    );
    println!("| benchmark | points | function | gradient |");
    println!("|---|---|---|---|");
    let t: Vec<f64> = (0..3 * 10_000).map(|_| rng.uniform(0.0, 1.0)).collect();
    let cases = [
        (
            "geometry.evaluate",
            base.clone().with("points", Attr::Floats(t)),
            "volume at 10^4 random (u, v, w)",
        ),
        (
            "geometry.panel_mesh",
            base.clone(),
            "default panel mesh (42 x 8)",
        ),
        (
            "geometry.panel_mesh",
            base.clone()
                .with("around", Attr::Int(200))
                .with("span", Attr::Int(48)),
            "panel mesh 200 x 48",
        ),
        ("geometry.sections", base.clone(), "14 section grids 16 x 8"),
    ];
    for (name, attrs, label) in cases {
        let (prog, n) = mesh_program(name, &attrs, &mut rng);
        let (f, g) = measure(&prog, std::slice::from_ref(&cp), &[0], reps);
        println!("| {label} | {n} | {:.1} µs | {:.1} µs |", f * 1e6, g * 1e6);
    }
    // The chain design -> sectional FFD -> panel mesh, beam nodes and sections.
    let r = eel::stdlib::registry();
    let mut g = Graph::new();
    let w = g.input("width", [4]).unwrap();
    let h = g.input("height", []).unwrap();
    let l = g.input("length", []).unwrap();
    let shape = g
        .apply(
            r.build("geometry.sectional_ffd", &base).unwrap(),
            &[w, h, l],
        )
        .unwrap();
    let mut total = None;
    let mut points = 0;
    for name in [
        "geometry.panel_mesh",
        "geometry.beam_nodes",
        "geometry.sections",
    ] {
        let m = g.apply(r.build(name, &base).unwrap(), &[shape[0]]).unwrap()[0];
        let s = g.shape(m).unwrap().clone();
        points += s.numel() / 3;
        let wt = g.constant(rng.tensor(s, -1.0, 1.0));
        let p = g.mul(m, wt).unwrap();
        let y = g.sum(p, &[], false).unwrap();
        total = Some(match total {
            None => y,
            Some(t) => g.add(t, y).unwrap(),
        });
    }
    g.output("y", total.unwrap()).unwrap();
    let prog = g.compile().unwrap();
    let x = [
        Tensor::vector(&[0.86, -0.4, -0.4, -0.34]),
        Tensor::scalar(0.04),
        Tensor::scalar(0.4504),
    ];
    let (f, gr) = measure(&prog, &x, &[0, 1, 2], reps);
    println!(
        "| design -> sectional FFD -> panel mesh + beam nodes + sections | {points} | {:.1} µs | {:.1} µs |",
        f * 1e6,
        gr * 1e6
    );
}

fn rayon_threads() -> usize {
    rayon::current_num_threads()
}
