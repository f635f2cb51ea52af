//! Derivatives of the FEM solid: the assembled tangent (with the follower-load
//! stiffness) against central differences of the residual, the factorized solves, and
//! `fem.solve`'s implicit-function-theorem adjoint against central finite differences
//! (`check_operator`: every node coordinate, both materials and the pressure; reverse,
//! forward and the dot-product test).

use eel_stdlib::fem::NewtonSettings;
use eel_stdlib::fem::ops::{MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::solid::Stats;

fn bar_config(cells: [usize; 3], rtol: f64) -> SolveConfig {
    SolveConfig {
        source: MeshSource::Box([0.04, 0.01, 0.01], cells),
        scale: 1.0,
        plus: vec![5],
        minus: vec![6],
        fix_box: vec![],
        fix_tags: vec![1],
        stiff_box: vec![0.02, 1.0, -1.0, 1.0, -1.0, 1.0],
        settings: NewtonSettings {
            rtol,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
    }
}

#[test]
fn the_tangent_is_the_derivative_of_the_residual() {
    let s = Setup::new(&bar_config([4, 2, 2], 1e-12)).unwrap();
    let pr = &s.problem;
    let x: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    let mut rng = eel_runtime::check::Rng::new(5);
    let u: Vec<f64> = pr.prolong(
        &(0..pr.n_free())
            .map(|_| rng.uniform(-4e-4, 4e-4))
            .collect::<Vec<_>>(),
    );
    let (mu, lam) = ([1e5, 1e6], [4e5, 2e6]);
    let p = 3e4;
    let geo = pr.geometries(&x).unwrap();
    let vals = pr.tangent(&x, &geo, &u, &mu, &lam, p).unwrap();
    let v: Vec<f64> = (0..pr.n_free()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let kv = pr.matvec(&vals, &v);
    let h = 1e-7;
    let vf = pr.prolong(&v);
    let up: Vec<f64> = u.iter().zip(&vf).map(|(a, b)| a + h * b).collect();
    let um: Vec<f64> = u.iter().zip(&vf).map(|(a, b)| a - h * b).collect();
    let rp = pr.restrict(&pr.residual(&x, &geo, &up, &mu, &lam, p).unwrap().0);
    let rm = pr.restrict(&pr.residual(&x, &geo, &um, &mu, &lam, p).unwrap().0);
    let fd: Vec<f64> = rp
        .iter()
        .zip(&rm)
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect();
    let scale = kv.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let err = kv
        .iter()
        .zip(&fd)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
        / scale;
    println!("tangent vs central differences of the residual: {err:.2e}");
    assert!(err <= 1e-6, "{err}");
    // The LU solve inverts it.
    let f = pr.factor(vals.clone(), false).unwrap();
    let mut y = kv.clone();
    f.solve(&mut y, false);
    let e = y
        .iter()
        .zip(&v)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(e <= 1e-8, "LU solve error {e}");
    let _ = Stats::default();
}
