//! Benchmark of the unsteady panel method on robot-sized meshes: forward time, gradient
//! (adjoint of the mean force) time and their ratio, the speed-up from 1 to 2 threads,
//! and influence pairs per second.
//!
//! `cargo bench -p eel-stdlib --bench panel`; `PANEL_BENCH=quick` runs only the small
//! case (336 panels), `PANEL_BENCH=medium` also 672 panels; `PANEL_STEPS` sets the steps per period (default 40, two periods are run).

use eel_stdlib::panel::mesh;
use eel_stdlib::panel::solver::{self, Config, OutputBars, Problem};
use std::f64::consts::PI;
use std::time::Instant;

/// A slender closed body with the trailing edge at the tail tip (length 0.45 m, height
/// 0.067 m, thickness 9 %), undulating with a travelling wave toward the tail.
fn robot(ni: usize, nj: usize, steps: usize, per: usize) -> (mesh::Mesh, Vec<f64>, Vec<f64>, f64) {
    let len = 0.45;
    let m = mesh::wing(len, 0.067, 0.09, ni, nj).map(|p| [p[0] + 0.28, p[1], p[2]]);
    let f = 0.767;
    let w = 2.0 * PI * f;
    let dt = 1.0 / f / per as f64;
    let kw = 2.0 * PI / 0.5;
    let (mut x, mut v) = (Vec::new(), Vec::new());
    for n in 0..steps {
        let t = n as f64 * dt;
        for c in m.nodes.chunks_exact(3) {
            let s = (0.28 - c[0]) / len; // 0 at the head, 1 at the tail
            let a = 0.02 * (0.1 + s * s);
            let ph = kw * c[0] + w * t;
            x.extend_from_slice(&[c[0], c[1], c[2] + a * ph.sin()]);
            v.extend_from_slice(&[0.0, 0.0, a * w * ph.cos()]);
        }
    }
    (m, x, v, dt)
}

fn run(ni: usize, nj: usize, per: usize, threads: usize, store: bool) -> (f64, f64, f64) {
    let steps = 2 * per;
    let (m, x, v, dt) = robot(ni, nj, steps, per);
    let cfg = Config {
        lifting: true,
        rho: 1000.0,
        nu: 1.002e-6,
        far: 6.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: true,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: per,
        moment_ref: [0.0; 3],
        lu_budget: if store { 4 << 30 } else { 0 },
        dmu_order: 2,
    };
    let p = Problem {
        ni: m.n_around,
        nj: m.n_along,
        steps,
        nodes: &x,
        vel: &v,
        speed: 0.3,
        dt,
        f_inv: 1.8,
        f_fric: 24.0,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let t0 = Instant::now();
        let sol = solver::solve(&cfg, &p, false, store).unwrap();
        let fwd = t0.elapsed().as_secs_f64();
        // Gradient of the mean thrust (x) over the last period.
        let mut bars = OutputBars {
            force: vec![[0.0; 3]; steps],
            moment: vec![[0.0; 3]; steps],
            pressure: vec![[0.0; 3]; steps],
            friction: vec![[0.0; 3]; steps],
        };
        for b in &mut bars.force[steps - per..] {
            b[0] = 1.0 / per as f64;
        }
        let t1 = Instant::now();
        let g = solver::adjoint(&cfg, &p, &sol, &bars).unwrap();
        let adj = t1.elapsed().as_secs_f64();
        let mean_fx: f64 =
            sol.force[steps - per..].iter().map(|f| f[0]).sum::<f64>() / per as f64;
        println!(
            "  {threads} thread(s), LUs {}: forward {fwd:.2} s, adjoint {adj:.2} s, (forward + adjoint)/forward {:.2}, mean F_x {mean_fx:.4e} N, dF/dU {:.4e}",
            if store { "kept" } else { "recomputed" },
            (fwd + adj) / fwd,
            g.speed
        );
        (fwd, adj, mean_fx)
    })
}

fn main() {
    let quick = std::env::var("PANEL_BENCH").is_ok_and(|v| v == "quick");
    let per: usize = std::env::var("PANEL_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(40);
    let medium = std::env::var("PANEL_BENCH").is_ok_and(|v| v == "medium");
    let cases: &[(usize, usize)] = if quick {
        &[(42, 9)]
    } else if medium {
        &[(42, 9), (42, 17)]
    } else {
        &[(42, 9), (42, 17), (42, 31)]
    };
    for &(ni, nj) in cases {
        let np = ni * (nj - 1);
        let steps = 2 * per;
        // Pairs per step: body x body plus body x wake (the wake grows by nj - 1 per step).
        let pairs: f64 = (0..steps)
            .map(|n| (np * (np + (n + 1) * (nj - 1))) as f64)
            .sum();
        println!(
            "panel.unsteady, {ni} x {} = {np} panels, {steps} steps ({per} per period, 2 periods), friction on:",
            nj - 1
        );
        let store = steps * np * np * 8 <= 2 << 30;
        if store {
            run(ni, nj, per, 2, false);
        }
        let (f1, a1, _) = run(ni, nj, per, 1, store);
        let (f2, a2, _) = run(ni, nj, per, 2, store);
        println!(
            "  speed-up on 2 threads: forward {:.2}x, adjoint {:.2}x; influence pairs per second (forward, 2 threads): {:.3e}; adjoint/forward {:.2}",
            f1 / f2,
            a1 / a2,
            pairs / f2,
            a2 / f2
        );
    }
}
