//! Derivatives of the FEM solid: the assembled tangent (with the follower-load
//! stiffness) against central differences of the residual, the factorized solves, and
//! `fem.solve`'s implicit-function-theorem adjoint against central finite differences
//! (`check_operator`: every node coordinate, both materials and the pressure; reverse,
//! forward and the dot-product test).

use eel_runtime::testing::run_forward;
use eel_stdlib::fem::NewtonSettings;
use eel_stdlib::fem::ops::{Element, MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::solid::Stats;

fn bar_config(cells: [usize; 3], rtol: f64) -> SolveConfig {
    SolveConfig {
        // Metre-sized, so that the checker's absolute step 6e-6 on coordinates below 1 is
        // a small fraction of an element (the solution depends on p / mu only).
        source: MeshSource::Box([4.0, 1.0, 1.0], cells),
        scale: 1.0,
        plus: vec![5],
        minus: vec![6],
        fix_box: vec![],
        fix_tags: vec![1],
        rollers: Default::default(),
        body_force: vec![],
        traction_tags: vec![],
        traction: vec![],
        stiff_box: vec![2.0, 5.0, -1.0, 2.0, -1.0, 2.0],
        settings: NewtonSettings {
            rtol,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
        element: Element::P1,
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
            .map(|_| rng.uniform(-4e-2, 4e-2))
            .collect::<Vec<_>>(),
    );
    let (mu, lam) = ([1e5, 1e6], [4e5, 2e6]);
    let p = 3e4;
    let geo = pr.geometries(&x).unwrap();
    let vals = pr.tangent(&x, &geo, &u, &mu, &lam, p).unwrap();
    let v: Vec<f64> = (0..pr.n_free()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let kv = pr.matvec(&vals, &v);
    let h = 1e-6;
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

use eel_runtime::{Attr, Attrs, CheckOptions, Operator, Tensor, check_operator};
use eel_stdlib::fem::FemSolve;
use std::sync::Arc;

fn bar_inputs(s: &Setup, p: Tensor) -> Vec<Tensor> {
    let x: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    vec![
        Tensor::new([s.mesh.nodes.len(), 3], x).unwrap(),
        Tensor::vector(&[1.0e5, 1.0e6]),
        Tensor::vector(&[4.0e5, 2.0e6]),
        p,
    ]
}

fn run(op: &FemSolve, inputs: &[Tensor]) -> Vec<Tensor> {
    run_forward(op, inputs).unwrap()
}

/// FD tolerance. The solve converges to a relative residual of 1e-13 (or its round-off
/// floor), and central differences with h = 6e-6 max(|x|, 1) then agree to about 4e-7,
/// except in the rows of the transverse (y) displacements, which the symmetric load
/// leaves at 1e-13 of the others: there round-off in the solves shows (2e-6 measured).
const FD_TOL: f64 = 5e-6;
/// Reverse against forward mode and the dot-product test (both exact).
const AD_TOL: f64 = 1e-10;

#[test]
fn fem_solve_adjoint_matches_finite_differences() {
    let s = Arc::new(Setup::new(&bar_config([4, 1, 1], 1e-13)).unwrap());
    let op = FemSolve::new(s.clone());
    let inputs = bar_inputs(&s, Tensor::scalar(1.5e3));
    let out = run(&op, &inputs);
    println!(
        "bar: bending angle {:.4} rad, work {:.4e} J",
        out[1].item().unwrap(),
        out[2].item().unwrap()
    );
    // +p on z = 0 and -p on z = h bend the bar toward +z: a negative rotation about +y.
    assert!(out[1].item().unwrap() < -0.05, "the bar bends noticeably");
    let r = check_operator(
        Arc::new(FemSolve::new(s.clone())),
        &inputs,
        &CheckOptions::default(),
    )
    .unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn fem_solve_adjoint_with_several_pressures_and_load_steps() {
    // Three pressures, the largest needing several load steps; derivatives per level.
    let mut c = bar_config([3, 1, 1], 1e-13);
    c.settings.steps = 2;
    let s = Arc::new(Setup::new(&c).unwrap());
    let op = FemSolve::new(s.clone());
    let inputs = bar_inputs(&s, Tensor::vector(&[6e3, -2e3, 1e3]));
    let out = run(&op, &inputs);
    let a = out[1].data();
    println!("angles {a:?}");
    assert!(a[0] < -0.3 && a[1] > 0.0 && a[2] < 0.0, "{a:?}");
    let r = check_operator(Arc::new(op), &inputs, &CheckOptions::default()).unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn the_outputs_are_consistent() {
    // Zero pressure: no displacement, no angle, no work. Otherwise the work is positive
    // and, at small p, quadratic in p (u grows like p, and W = p u).
    let s = Arc::new(Setup::new(&bar_config([4, 1, 1], 1e-13)).unwrap());
    let op = FemSolve::new(s.clone());
    let z = run(&op, &bar_inputs(&s, Tensor::scalar(0.0)));
    assert!(z[0].data().iter().all(|&v| v == 0.0));
    assert_eq!(z[1].item().unwrap(), 0.0);
    assert_eq!(z[2].item().unwrap(), 0.0);
    let w1 = run(&op, &bar_inputs(&s, Tensor::scalar(1.0)))[2]
        .item()
        .unwrap();
    let w2 = run(&op, &bar_inputs(&s, Tensor::scalar(2.0)))[2]
        .item()
        .unwrap();
    assert!(w1 > 0.0 && (w2 / w1 - 4.0).abs() < 1e-3, "{w1} {w2}");
    // The mirror load bends the other way by the same angle (to first order).
    let a = run(&op, &bar_inputs(&s, Tensor::scalar(1.0)))[1]
        .item()
        .unwrap();
    let b = run(&op, &bar_inputs(&s, Tensor::scalar(-1.0)))[1]
        .item()
        .unwrap();
    assert!((a + b).abs() < 1e-3 * a.abs(), "{a} {b}");
}

#[test]
fn bad_inputs_and_failed_solves_are_errors() {
    let r = eel_stdlib::registry();
    let build = |attrs: Attrs| {
        r.build("fem.solve", &attrs)
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    assert_eq!(
        build(Attrs::new()),
        "fem.solve: give a mesh: `mesh = \"file.msh\"` or `box = [Lx, Ly, Lz], cells = [nx, ny, nz]`"
    );
    let boxed = || {
        Attrs::new()
            .with("box", Attr::Floats(vec![1.0, 1.0, 1.0]))
            .with("cells", Attr::Ints(vec![2, 1, 1]))
    };
    assert!(build(boxed()).contains("no node is supported"));
    let e = build(
        boxed()
            .with("fix_tags", Attr::Ints(vec![1]))
            .with("plus", Attr::Ints(vec![507])),
    );
    assert!(
        e.contains("the mesh has no surface group 507 (it has: 1 (x0), 2 (x1)"),
        "{e}"
    );
    let e = build(boxed().with("fix_box", Attr::Floats(vec![0.0, 1.0])));
    assert!(e.contains("6 numbers per box"), "{e}");
    let e = build(Attrs::new().with("mesh", Attr::Str("/nonexistent.msh".into())));
    assert!(e.contains("cannot read `/nonexistent.msh`"), "{e}");
    let e = build(
        boxed()
            .with("fix_tags", Attr::Ints(vec![1]))
            .with("rtol", Attr::Float(2.0)),
    );
    assert!(e.contains("`rtol` must be in (0, 1)"), "{e}");

    let s = Arc::new(Setup::new(&bar_config([2, 1, 1], 1e-12)).unwrap());
    let op = FemSolve::new(s.clone());
    let good = bar_inputs(&s, Tensor::scalar(1e3));
    let shapes: Vec<_> = good.iter().map(|t| t.shape()).collect();
    let bad_x = eel_runtime::Shape::new(&[3, 3]);
    let e = op
        .output_shapes(&[&bad_x, shapes[1], shapes[2], shapes[3]])
        .unwrap_err()
        .to_string();
    assert!(e.contains("X must have shape [12, 3]"), "{e}");
    let bad_m = eel_runtime::Shape::new(&[3]);
    let e = op
        .output_shapes(&[shapes[0], &bad_m, shapes[2], shapes[3]])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`mu` must have shape [2] (one value per material)"),
        "{e}"
    );
    assert!(op.output_shapes(&shapes[..3]).is_err());

    let fwd = |inputs: &[Tensor]| {
        let refs: Vec<&Tensor> = inputs.iter().collect();
        let mut out: Vec<Tensor> = op
            .output_shapes(&shapes)
            .unwrap()
            .into_iter()
            .map(Tensor::zeros)
            .collect();
        op.forward(&refs, &mut out, false).unwrap_err().to_string()
    };
    let mut nan = good.clone();
    nan[3] = Tensor::scalar(f64::NAN);
    assert_eq!(
        fwd(&nan),
        "fem.solve: input `p` holds a non-finite value (NaN)"
    );
    let mut neg = good.clone();
    neg[1] = Tensor::vector(&[-1.0, 1.0]);
    assert!(fwd(&neg).contains("mu must be positive"));
    // A pressure far beyond what the bar carries: the solve gives up with its history.
    let mut c = bar_config([2, 1, 1], 1e-12);
    c.settings.max_cuts = 3;
    let s2 = Arc::new(Setup::new(&c).unwrap());
    let op2 = FemSolve::new(s2.clone());
    let mut huge = bar_inputs(&s2, Tensor::scalar(1e9));
    huge[1] = Tensor::vector(&[1e3, 1e4]);
    let refs: Vec<&Tensor> = huge.iter().collect();
    let mut out: Vec<Tensor> = op2
        .output_shapes(&shapes)
        .unwrap()
        .into_iter()
        .map(Tensor::zeros)
        .collect();
    let e = op2.forward(&refs, &mut out, false).unwrap_err().to_string();
    println!("{e}");
    assert!(
        e.starts_with("fem.solve: Newton did not converge at pressure"),
        "{e}"
    );
    assert!(e.contains("residual history"), "{e}");
}

#[test]
fn shape_partials_match_finite_differences() {
    // dR/dX, dalpha/dX, dW/dX at a fixed displacement field, against central differences.
    let s = Setup::new(&bar_config([4, 1, 1], 1e-13)).unwrap();
    let pr = &s.problem;
    let x: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    let mut rng = eel_runtime::check::Rng::new(9);
    let u: Vec<f64> = pr.prolong(
        &(0..pr.n_free())
            .map(|_| rng.uniform(-4e-2, 4e-2))
            .collect::<Vec<_>>(),
    );
    let (mu, lam) = ([1e5, 1e6], [4e5, 2e6]);
    let p = 3e3;
    let dx: Vec<f64> = (0..x.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let h = 1e-7;
    let xp: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + h * b).collect();
    let xm: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a - h * b).collect();
    let res = |x: &[f64]| {
        pr.residual(x, &pr.geometries(x).unwrap(), &u, &mu, &lam, p)
            .unwrap()
            .0
    };
    let fd: Vec<f64> = res(&xp)
        .iter()
        .zip(res(&xm))
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect();
    let jv = pr
        .residual_jvp(&x, &u, &mu, &lam, p, Some(&dx), None, None, 0.0)
        .unwrap();
    let scale = jv.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let err = jv
        .iter()
        .zip(&fd)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
        / scale;
    println!("dR/dX dX vs FD: {err:.2e}");
    assert!(err <= 1e-6, "dR/dX: {err}");
    // Reverse: <lm, dR/dX dx> = <dx, gx>.
    let lm: Vec<f64> = pr.prolong(
        &(0..pr.n_free())
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect::<Vec<_>>(),
    );
    let mut gx = vec![0.0; x.len()];
    let (mut gm, mut gl) = (vec![0.0; 2], vec![0.0; 2]);
    pr.residual_vjp(&x, &u, &mu, &lam, p, &lm, &mut gx, &mut gm, &mut gl)
        .unwrap();
    let lhs: f64 = lm.iter().zip(&jv).map(|(a, b)| a * b).sum();
    let rhs: f64 = gx.iter().zip(&dx).map(|(a, b)| a * b).sum();
    assert!((lhs - rhs).abs() <= 1e-10 * lhs.abs(), "{lhs} {rhs}");
    // Bending angle and work.
    let ang = |x: &[f64]| pr.bending_angle(x, &u, None);
    let fa = (ang(&xp) - ang(&xm)) / (2.0 * h);
    let ja = pr.bending_angle_jvp(&x, &u, &vec![0.0; x.len()], Some(&dx));
    println!("dalpha/dX dX: {ja:e} vs FD {fa:e}");
    assert!((ja - fa).abs() <= 1e-6 * fa.abs(), "{ja} {fa}");
    let wk = |x: &[f64]| pr.work(x, &u, p, None).0;
    let fw = (wk(&xp) - wk(&xm)) / (2.0 * h);
    let jw = pr.work_jvp(&x, &u, p, &vec![0.0; x.len()], Some(&dx), 0.0);
    println!("dW/dX dX: {jw:e} vs FD {fw:e}");
    assert!((jw - fw).abs() <= 1e-6 * fw.abs(), "{jw} {fw}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let s = Arc::new(Setup::new(&bar_config([4, 2, 2], 1e-12)).unwrap());
    let op = FemSolve::new(s.clone());
    let inputs = bar_inputs(&s, Tensor::vector(&[1e3, 3e3]));
    let with = |n: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        pool.install(|| run(&op, &inputs))
    };
    let (a, b) = (with(1), with(2));
    for k in 0..3 {
        assert_eq!(a[k].data(), b[k].data(), "output {k}");
    }
}
