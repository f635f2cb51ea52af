//! Steady validation of the panel method: sphere and prolate-spheroid pressures
//! (PHYSICS.md §3) and rectangular-wing lift slopes against Helmbold.

use eel_stdlib::panel::mesh;
use eel_stdlib::panel::solver::{self, Config, Problem, Solution};

fn config(lifting: bool) -> Config {
    Config {
        lifting,
        rho: 1000.0,
        nu: 1.002e-6,
        far: 6.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: Some(50.0),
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

fn steady(cfg: &Config, m: &mesh::Mesh, speed: f64) -> Solution {
    let zeros = vec![0.0; m.nodes.len()];
    let p = Problem {
        ni: m.n_around,
        nj: m.n_along,
        steps: 1,
        nodes: &m.nodes,
        vel: &zeros,
        speed,
        dt: 1.0,
        f_inv: 1.0,
        f_fric: 1.0,
    };
    solver::solve(cfg, &p, true, false).unwrap()
}

fn centroids(m: &mesh::Mesh) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    for i in 0..m.n_around {
        for j in 0..m.n_along - 1 {
            let mut c = [0.0; 3];
            for (a, b) in [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)] {
                let p = m.node(a, b);
                for d in 0..3 {
                    c[d] += 0.25 * p[d];
                }
            }
            out.push(c);
        }
    }
    out
}

/// Max |Cp - (1 - 9/4 sin² θ)| over the panels of a sphere.
fn sphere_error(ni: usize, nj: usize) -> f64 {
    let m = mesh::spheroid(1.0, 1.0, ni, nj);
    let sol = steady(&config(false), &m, 1.3);
    let mut worst: f64 = 0.0;
    for (c, cp) in centroids(&m).iter().zip(&sol.cp[0]) {
        let s2 = (c[1] * c[1] + c[2] * c[2]) / (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        worst = worst.max((cp - (1.0 - 2.25 * s2)).abs());
    }
    worst
}

#[test]
fn sphere_pressure_converges_to_the_exact_solution() {
    let coarse = sphere_error(16, 9);
    let medium = sphere_error(24, 13);
    let fine = sphere_error(32, 17);
    println!("sphere max |Cp error|: {coarse:.4} (16x8), {medium:.4} (24x12), {fine:.4} (32x16)");
    assert!(medium < coarse && fine < medium, "{coarse} {medium} {fine}");
    // PHYSICS.md §3: max error <= 0.02 at a moderate mesh.
    assert!(fine <= 0.02, "{fine}");
}

#[test]
fn prolate_spheroid_minimum_pressure() {
    // Cp_min = 1 - (U_max/U)^2, U_max/U = 2/(2 - alpha0) (PHYSICS.md §3).
    for (ratio, exact) in [(4.0, -0.1698), (6.0, -0.0924), (10.0, -0.0418)] {
        let m = mesh::spheroid(ratio, 1.0, 24, 41);
        let sol = steady(&config(false), &m, 1.0);
        let cpmin = sol.cp[0].iter().cloned().fold(f64::INFINITY, f64::min);
        let err = (cpmin - exact).abs() / exact.abs();
        println!(
            "spheroid a/b = {ratio}: Cp_min {cpmin:.5} vs {exact} ({:.2} %)",
            100.0 * err
        );
        assert!(err <= 0.02, "a/b = {ratio}: {cpmin} vs {exact}");
    }
}

#[test]
fn rectangular_wing_lift_slope_matches_helmbold() {
    let alpha = 4f64.to_radians();
    for (ar, helmbold) in [(4.0, 3.88), (6.0, 4.53), (10.0, 5.15)] {
        let m = mesh::wing(1.0, ar, 0.12, 48, 17).map(|p| {
            let (s, c) = alpha.sin_cos();
            [c * p[0] - s * p[2], p[1], s * p[0] + c * p[2]]
        });
        let u = 2.0;
        let sol = steady(&config(true), &m, u);
        let cl = sol.force[0][2] / (0.5 * 1000.0 * u * u * ar);
        let slope = cl / alpha;
        let err = (slope - helmbold) / helmbold;
        println!(
            "AR {ar}: dCL/dalpha = {slope:.3} vs Helmbold {helmbold} ({:+.1} %)",
            100.0 * err
        );
        assert!(err.abs() <= 0.08, "AR {ar}: {slope} vs {helmbold}");
    }
}

/// The robot's topology: a closed lifting body whose top and bottom node lines collapse
/// to points (an elliptic-planform wing, chord and thickness `∝ sqrt(1 - η²)`), so the
/// panels next to them are triangles and the last wake strips end at a point. Helmbold's
/// formula was derived for elliptic wings.
#[test]
fn elliptic_wing_with_point_tips_matches_helmbold() {
    let alpha = 4f64.to_radians();
    for ar in [4.0f64, 8.0] {
        let c0 = 1.0;
        let b = ar * std::f64::consts::PI * c0 / 4.0;
        let m = mesh::wing(c0, b, 0.12, 48, 17).map(|p| {
            let eta = 2.0 * p[1] / b;
            let s = (1.0 - eta * eta).max(0.0).sqrt();
            let f = (1.0 - eta.powi(4)).max(0.0).sqrt();
            let z = if f > 0.0 { p[2] / f * s } else { 0.0 };
            let x = -0.25 * c0 + (p[0] + 0.25 * c0) * s;
            let (sa, ca) = alpha.sin_cos();
            [ca * x - sa * z, p[1], sa * x + ca * z]
        });
        // Both tips are single points.
        assert_eq!(m.node(0, 0), m.node(24, 0));
        let u = 1.5;
        let sol = steady(&config(true), &m, u);
        let area = std::f64::consts::PI * b * c0 / 4.0;
        let slope = sol.force[0][2] / (0.5 * 1000.0 * u * u * area) / alpha;
        let helmbold = 2.0 * std::f64::consts::PI * ar / (2.0 + (ar * ar + 4.0).sqrt());
        let err = slope / helmbold - 1.0;
        println!(
            "elliptic AR {ar}: dCL/dalpha = {slope:.3} vs Helmbold {helmbold:.3} ({:+.1} %)",
            100.0 * err
        );
        assert!(err.abs() <= 0.08, "AR {ar}: {slope} vs {helmbold}");
    }
}
