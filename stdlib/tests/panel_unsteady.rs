//! Unsteady validation of the panel method: the added mass of an accelerating sphere
//! (tests the dμ/dt term) and a heaving high-aspect-ratio wing against Theodorsen
//! (PHYSICS.md §3); Thwaites' flat-plate friction against 0.656/sqrt(Re_x) (§4).

use eel_stdlib::panel::mesh;
use eel_stdlib::panel::solver::{self, Config, Problem};
use std::f64::consts::PI;

fn config(lifting: bool) -> Config {
    Config {
        lifting,
        rho: 1000.0,
        nu: 1.002e-6,
        far: 6.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: false,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: 0,
        moment_ref: [0.0; 3],
        lu_budget: 0,
        dmu_order: 2,
    }
}

#[test]
fn accelerating_sphere_added_mass() {
    // Fixed mesh, uniform node velocity a t along x: the sphere moves at U + a t.
    let m = mesh::spheroid(1.0, 1.0, 32, 17);
    let (steps, dt, a, u) = (6, 0.1, 0.8, 1.0);
    let mut x = Vec::new();
    let mut v = Vec::new();
    for n in 0..steps {
        x.extend_from_slice(&m.nodes);
        for _ in 0..m.nodes.len() / 3 {
            v.extend_from_slice(&[a * n as f64 * dt, 0.0, 0.0]);
        }
    }
    let p = Problem {
        ni: m.n_around,
        nj: m.n_along,
        steps,
        nodes: &x,
        vel: &v,
        speed: u,
        dt,
        f_inv: 1.0,
        f_fric: 1.0,
    };
    let sol = solver::solve(&config(false), &p, false, false).unwrap();
    let exact = -0.5 * 1000.0 * 4.0 / 3.0 * PI * a;
    for n in 1..steps {
        let fx = sol.force[n][0];
        let err = (fx - exact).abs() / exact.abs();
        println!(
            "step {n}: F_x = {fx:.2} vs -(1/2) rho V a = {exact:.2} ({:.2} %)",
            100.0 * err
        );
        assert!(err <= 0.03, "step {n}: {fx} vs {exact}");
    }
}

#[test]
fn flat_plate_thwaites_friction() {
    // Constant edge velocity from x = 0: theta = 0.671 sqrt(nu x / U), C_f = 0.656/sqrt(Re_x).
    let (u, nu) = (0.13, 1.002e-6);
    let xs: Vec<f64> = (0..=40).map(|k| 0.45 * k as f64 / 40.0).collect();
    let ue = vec![u; xs.len()];
    let res = solver::thwaites(&xs, &ue, nu);
    let mut worst: f64 = 0.0;
    for (k, (theta, cf)) in res.iter().enumerate() {
        let x = xs[k + 1];
        let re = u * x / nu;
        let th_ref = 0.671 * (nu * x / u).sqrt();
        let cf_ref = 0.656 / re.sqrt();
        worst = worst.max((cf - cf_ref).abs() / cf_ref);
        assert!(
            (theta - th_ref).abs() <= 0.01 * th_ref,
            "x = {x}: theta {theta} vs {th_ref}"
        );
    }
    println!("flat plate: max relative C_f error {:.3} %", 100.0 * worst);
    assert!(worst <= 0.02, "{worst}");
}

/// Fourier coefficient of `f` at angular frequency `w` over the samples `(t, f)`.
fn harmonic(ts: &[f64], fs: &[f64], w: f64) -> (f64, f64) {
    let k = ts.len() as f64;
    let (mut re, mut im) = (0.0, 0.0);
    for (t, f) in ts.iter().zip(fs) {
        re += 2.0 / k * f * (w * t).cos();
        im -= 2.0 / k * f * (w * t).sin();
    }
    (re, im)
}

#[test]
fn heaving_wing_matches_theodorsen() {
    // h(t) = h0 sin(w t) along z, chord 1, U = 1, reduced frequency k = w c / (2 U).
    let (chord, span, u, h0) = (1.0, 16.0, 1.0, 0.05);
    let m = mesh::wing(chord, span, 0.12, 32, 13);
    for (k, f_ref, g_ref) in [(0.5, 0.5979, -0.1507), (1.0, 0.5394, -0.1003)] {
        let w = 2.0 * k * u / chord;
        let per = 32;
        let dt = 2.0 * PI / w / per as f64;
        let steps = 3 * per;
        let mut x = Vec::new();
        let mut v = Vec::new();
        for n in 0..steps {
            let t = n as f64 * dt;
            for c in m.nodes.chunks_exact(3) {
                x.extend_from_slice(&[c[0], c[1], c[2] + h0 * (w * t).sin()]);
                v.extend_from_slice(&[0.0, 0.0, h0 * w * (w * t).cos()]);
            }
        }
        let p = Problem {
            ni: m.n_around,
            nj: m.n_along,
            steps,
            nodes: &x,
            vel: &v,
            speed: u,
            dt,
            f_inv: 1.0,
            f_fric: 1.0,
        };
        let mut cfg = config(true);
        cfg.wake_rows = 2 * per;
        let sol = solver::solve(&cfg, &p, true, false).unwrap();
        // Sectional lift of the two mid-span strips, per unit span.
        let nj = m.n_along;
        let mid = [(nj - 1) / 2 - 1, (nj - 1) / 2];
        let width: f64 = mid
            .iter()
            .map(|&j| m.node(0, j + 1)[1] - m.node(0, j)[1])
            .sum();
        let mut ts = Vec::new();
        let mut ls = Vec::new();
        for n in 2 * per..steps {
            let t = n as f64 * dt;
            let xn = &x[n * m.nodes.len()..(n + 1) * m.nodes.len()];
            let node = |i: usize, j: usize| {
                let q = (i * nj + j) * 3;
                [xn[q], xn[q + 1], xn[q + 2]]
            };
            let vz = h0 * w * (w * t).cos();
            let q = 0.5 * 1000.0 * (u * u + vz * vz);
            let mut lift = 0.0;
            for i in 0..m.n_around {
                for &j in &mid {
                    let (a, b, c, d) = (
                        node(i, j),
                        node(i + 1, j),
                        node(i + 1, j + 1),
                        node(i, j + 1),
                    );
                    let d1 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
                    let d2 = [d[0] - b[0], d[1] - b[1], d[2] - b[2]];
                    let az = 0.5 * (d1[0] * d2[1] - d1[1] * d2[0]);
                    lift += -q * sol.cp[n][i * (nj - 1) + j] * az;
                }
            }
            ts.push(t);
            ls.push(lift / width);
        }
        let (lre, lim) = harmonic(&ts, &ls, w);
        // Theodorsen, h = h0 e^{iwt} (here h0 sin wt = Im): L = h0 [pi rho b^2 w^2 +
        // 2 pi rho U b w G - i 2 pi rho U b w F], b = c/2; for sin the same complex ratio.
        let b = chord / 2.0;
        let rho = 1000.0;
        let tre = h0 * (PI * rho * b * b * w * w + 2.0 * PI * rho * u * b * w * g_ref);
        let tim = -h0 * 2.0 * PI * rho * u * b * w * f_ref;
        // The samples are of sin(wt) motion: L(t) = Im{L̂ e^{iwt}}, so its harmonic
        // (cos, -sin projection) is L̂ / i.
        let (ere, eim) = (tim, -tre);
        let amp = (lre * lre + lim * lim).sqrt();
        let amp_ref = (ere * ere + eim * eim).sqrt();
        let dphase = (lim.atan2(lre) - eim.atan2(ere)).to_degrees();
        let dphase = (dphase + 540.0) % 360.0 - 180.0;
        println!(
            "heave k = {k}: |L| = {amp:.3} vs Theodorsen {amp_ref:.3} ({:.1} %), phase error {dphase:.2} deg",
            100.0 * (amp / amp_ref - 1.0)
        );
        assert!(
            (amp / amp_ref - 1.0).abs() <= 0.10,
            "k = {k}: {amp} vs {amp_ref}"
        );
        assert!(dphase.abs() <= 5.0, "k = {k}: phase error {dphase}");
    }
}
