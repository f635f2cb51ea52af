//! The quadratic tetrahedron (`fem.solve(..., element = "p2")`): the patch test (a
//! homogeneous deformation, small and finite, reproduced to round-off on a distorted
//! mesh), the assembled tangent and the shape partials against central differences, the
//! operator's adjoint (vjp and jvp) against central differences with respect to X, mu,
//! lambda and p separately plus the dot-product test, a nu = 0.49 cantilever against
//! Timoshenko (where the linear element locks), and bad input.

use eel_runtime::testing::run_forward;
use eel_runtime::{Attr, Attrs, CheckOptions, Graph, Tensor, check_operator, check_program};
use eel_stdlib::fem::ops::{Element, MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::p2::Topology;
use eel_stdlib::fem::solid::Stats;
use eel_stdlib::fem::{FemSolve, Mesh, NewtonSettings, Problem, Support};
use std::sync::Arc;

fn lame(e: f64, nu: f64) -> (f64, f64) {
    (
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    )
}

fn flat(m: &Mesh) -> Vec<f64> {
    m.nodes.iter().flatten().copied().collect()
}

/// Patch test: a unit cube of 2 x 2 x 2 cells with its interior corner node moved off
/// centre (so the elements are distorted), every boundary node (corners and mid-edge
/// nodes) prescribed to `u = H0 X`; the interior nodes must follow `H0 X` and the
/// stress must be that of `F = I + H0` everywhere.
fn patch(h0: [[f64; 3]; 3], steps: usize) -> (f64, f64, f64) {
    let mut m = Mesh::boxed([1.0, 1.0, 1.0], [2, 2, 2]).unwrap();
    for p in m.nodes.iter_mut() {
        if p.iter().all(|&c| c == 0.5) {
            *p = [0.43, 0.57, 0.52];
        }
    }
    let topo = Topology::new(m.nodes.len(), &m.tets);
    let x = topo.lift(&flat(&m));
    let n = x.len() / 3;
    let exact: Vec<f64> = (0..n)
        .flat_map(|a| {
            let xa = [x[3 * a], x[3 * a + 1], x[3 * a + 2]];
            (0..3).map(move |i| (0..3).map(|j| h0[i][j] * xa[j]).sum::<f64>())
        })
        .collect();
    let on_boundary = |a: usize| (0..3).any(|d| x[3 * a + d] == 0.0 || x[3 * a + d] == 1.0);
    let mut sup = Vec::new();
    for a in (0..n).filter(|&a| on_boundary(a)) {
        for d in 0..3 {
            sup.push(Support {
                node: a,
                dir: d,
                value: exact[3 * a + d],
            });
        }
    }
    let interior = (0..n).filter(|&a| !on_boundary(a)).count();
    assert!(interior >= 7, "the patch has interior nodes ({interior})");
    let settings = NewtonSettings {
        steps,
        rtol: 1e-13,
        ..NewtonSettings::default()
    };
    let pr = Problem::with_element(
        &m,
        Some(topo),
        vec![0; m.tets.len()],
        1,
        vec![],
        sup,
        (vec![], vec![]),
        settings,
    )
    .unwrap();
    let (mu, lam) = lame(1e6, 0.45);
    let sol = pr
        .solve(&x, &[mu], &[lam], 0.0, None, &mut Stats::default())
        .unwrap();
    let err = sol
        .u
        .iter()
        .zip(&exact)
        .fold(0.0f64, |e, (a, b)| e.max((a - b).abs()));
    let scale = exact.iter().fold(0.0f64, |e, v| e.max(v.abs()));
    // Stress: the homogeneous P of F = I + H0 in every element.
    let mut f = h0;
    for i in 0..3 {
        f[i][i] += 1.0;
    }
    let p_ref = pr.piola(&x, &exact, &[mu], &[lam], 0).unwrap();
    let mut serr = 0.0f64;
    let mut pscale = 0.0f64;
    for e in 0..m.tets.len() {
        let p = pr.piola(&x, &sol.u, &[mu], &[lam], e).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                serr = serr.max((p[i][j] - p_ref[i][j]).abs());
                pscale = pscale.max(p_ref[i][j].abs());
            }
        }
    }
    (err, scale, serr / pscale)
}

#[test]
fn p2_passes_the_patch_test() {
    // Small strain (1e-4) and finite strain (stretch 1.2, shear 0.15): a homogeneous
    // deformation is an exact solution of the discrete equations (constant P, and the
    // 4-point rule integrates the gradients of the quadratic shape functions exactly).
    for (h0, steps, label) in [
        (
            [[1e-4, 2e-5, 0.0], [0.0, -3e-5, 1e-5], [4e-5, 0.0, 2e-5]],
            1,
            "small",
        ),
        (
            [[0.2, 0.15, 0.0], [0.0, -0.05, 0.1], [0.05, 0.0, -0.08]],
            4,
            "finite",
        ),
    ] {
        let (err, scale, serr) = patch(h0, steps);
        println!(
            "P2 patch test ({label} strain): displacement error {err:.2e} on {scale:.1e}, stress error {serr:.2e} (relative)"
        );
        // Round-off of a solve to rtol 1e-13 on fields of size `scale`.
        assert!(err <= 1e-11 * scale, "{label}: {err} vs {scale}");
        assert!(serr <= 1e-9, "{label}: stress {serr}");
    }
}

fn bar_config(cells: [usize; 3], rtol: f64) -> SolveConfig {
    SolveConfig {
        // As fem_derivatives.rs: metre-sized, +p below and -p above, one end clamped, a
        // stiff slab in the middle (two materials).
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
        element: Element::P2,
    }
}

fn bar_inputs(s: &Setup, p: Tensor) -> Vec<Tensor> {
    vec![
        Tensor::new([s.mesh.nodes.len(), 3], flat(&s.mesh)).unwrap(),
        Tensor::vector(&[1.0e5, 1.0e6]),
        Tensor::vector(&[4.0e5, 2.0e6]),
        p,
    ]
}

fn run(op: &FemSolve, inputs: &[Tensor]) -> Result<Vec<Tensor>, String> {
    run_forward(op, inputs).map_err(|e| e.to_string())
}

#[test]
fn p2_tangent_and_shape_partials_match_finite_differences() {
    let s = Setup::new(&bar_config([3, 1, 1], 1e-13)).unwrap();
    let pr = &s.problem;
    let q = pr.quad.as_ref().unwrap();
    let x = q.topo.lift(&flat(&s.mesh));
    let mut rng = eel_runtime::check::Rng::new(11);
    let u: Vec<f64> = pr.prolong(
        &(0..pr.n_free())
            .map(|_| rng.uniform(-3e-2, 3e-2))
            .collect::<Vec<_>>(),
    );
    let (mu, lam) = ([1e5, 1e6], [4e5, 2e6]);
    let p = 3e4;
    let geo = pr.geometries(&x).unwrap();
    // Tangent (with the quadratic load stiffness) vs central differences of R.
    let vals = pr.tangent(&x, &geo, &u, &mu, &lam, p).unwrap();
    let v: Vec<f64> = (0..pr.n_free()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let kv = pr.matvec(&vals, &v);
    let h = 1e-6;
    let vf = pr.prolong(&v);
    let shift = |a: &[f64], d: &[f64], t: f64| -> Vec<f64> {
        a.iter().zip(d).map(|(a, b)| a + t * b).collect()
    };
    let res = |x: &[f64], u: &[f64]| {
        pr.residual(x, &pr.geometries(x).unwrap(), u, &mu, &lam, p)
            .unwrap()
            .0
    };
    let rp = pr.restrict(&res(&x, &shift(&u, &vf, h)));
    let rm = pr.restrict(&res(&x, &shift(&u, &vf, -h)));
    let maxerr = |a: &[f64], b: &[f64]| {
        let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
            / scale
    };
    let fd: Vec<f64> = rp
        .iter()
        .zip(&rm)
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect();
    let e_tan = maxerr(&kv, &fd);
    // Shape partials dR/dX (on all nodes, corners and mid nodes independently).
    let dx: Vec<f64> = (0..x.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let h = 1e-7;
    let (xp, xm) = (shift(&x, &dx, h), shift(&x, &dx, -h));
    let fd: Vec<f64> = res(&xp, &u)
        .iter()
        .zip(res(&xm, &u))
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect();
    let jv = pr
        .residual_jvp(&x, &u, &mu, &lam, p, Some(&dx), None, None, 0.0)
        .unwrap();
    let e_rx = maxerr(&jv, &fd);
    // Reverse mode: <lm, dR/dX dx> = <gx, dx>.
    let lm = pr.prolong(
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
    let e_dot = (lhs - rhs).abs() / lhs.abs();
    // Work and angle shape partials.
    let wk = |x: &[f64]| pr.work(x, &u, p, None).0;
    let fw = (wk(&xp) - wk(&xm)) / (2.0 * h);
    let jw = pr.work_jvp(&x, &u, p, &vec![0.0; x.len()], Some(&dx), 0.0);
    let e_w = (jw - fw).abs() / fw.abs();
    // d W / d u against differences in u.
    let du: Vec<f64> = (0..x.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let hu = 1e-7;
    let fwu = (pr.work(&x, &shift(&u, &du, hu), p, None).0
        - pr.work(&x, &shift(&u, &du, -hu), p, None).0)
        / (2.0 * hu);
    let jwu = pr.work_jvp(&x, &u, p, &du, None, 0.0);
    let e_wu = (jwu - fwu).abs() / fwu.abs();
    println!(
        "P2: tangent vs FD {e_tan:.2e}, dR/dX vs FD {e_rx:.2e}, vjp/jvp dot {e_dot:.2e}, dW/dX {e_w:.2e}, dW/du {e_wu:.2e}"
    );
    assert!(e_tan <= 1e-6, "tangent {e_tan}");
    assert!(e_rx <= 1e-6, "dR/dX {e_rx}");
    assert!(e_dot <= 1e-10, "dot {e_dot}");
    assert!(e_w <= 1e-6 && e_wu <= 1e-6, "work {e_w} {e_wu}");
}

/// FD tolerance as fem_derivatives.rs (solves to a relative residual of 1e-13, central
/// differences with h = 6e-6 max(|x|, 1); measured: X 1.0e-6, mu 1.1e-7, lambda 2.3e-6,
/// p 2.3e-8, the largest in the near-zero transverse rows); forward vs reverse and the
/// dot test are exact up to round-off (measured 1.2e-12 and 1.7e-13 at most).
const FD_TOL: f64 = 5e-6;
const AD_TOL: f64 = 1e-10;

#[test]
fn p2_adjoint_matches_finite_differences_for_each_input() {
    let s = Arc::new(Setup::new(&bar_config([3, 1, 1], 1e-13)).unwrap());
    let op = Arc::new(FemSolve::new(s.clone()));
    let inputs = bar_inputs(&s, Tensor::scalar(1.5e3));
    let out = run(&op, &inputs).unwrap();
    println!(
        "P2 bar: {} corner + {} mid-edge nodes; bending angle {:.5} rad, work {:.5e} J",
        s.mesh.nodes.len(),
        s.problem.n_nodes - s.mesh.nodes.len(),
        out[1].item().unwrap(),
        out[2].item().unwrap()
    );
    assert_eq!(out[0].shape().dims(), [s.mesh.nodes.len(), 3]);
    assert!(out[1].item().unwrap() < -0.05, "the bar bends noticeably");
    // Each input alone (X, mu, lambda, p), then all together (with the dot test).
    let mut g = Graph::new();
    let vals: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, t)| g.input(&format!("x{i}"), t.shape().clone()).unwrap())
        .collect();
    let outs = g.apply(op.clone(), &vals).unwrap();
    for (j, v) in outs.iter().enumerate() {
        g.output(&format!("y{j}"), *v).unwrap();
    }
    let prog = g.compile().unwrap();
    for (i, name) in ["X", "mu", "lambda", "p"].iter().enumerate() {
        let r = check_program(&prog, &inputs, &[i], &[0, 1, 2], &CheckOptions::default()).unwrap();
        println!("P2 w.r.t. {name}: {r}");
        r.verify_both_modes(FD_TOL, AD_TOL)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn p2_adjoint_with_several_pressures() {
    let mut c = bar_config([2, 1, 1], 1e-13);
    c.settings.steps = 2;
    let s = Arc::new(Setup::new(&c).unwrap());
    let op = FemSolve::new(s.clone());
    let inputs = bar_inputs(&s, Tensor::vector(&[5e3, -2e3]));
    let out = run(&op, &inputs).unwrap();
    let a = out[1].data();
    assert!(a[0] < 0.0 && a[1] > 0.0, "{a:?}");
    let r = check_operator(Arc::new(op), &inputs, &CheckOptions::default()).unwrap();
    println!("P2, two pressures: {r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

/// Tip deflection of a cantilever (L = 1 m, square section b = h = 0.1 m, clamped at
/// x = 0, E = 1 MPa, nu = 0.49) under a small follower pressure p on its top face, and the
/// Timoshenko value for the line load q = p b:
/// `w = q L^4 / (8 E I) + q L^2 / (2 kappa G A)`, `kappa = 10 (1 + nu) / (12 + 11 nu)`.
fn cantilever(cells: [usize; 3], element: Element) -> (f64, f64, f64) {
    let (l, h) = (1.0, 0.1);
    let (e, nu) = (1e6, 0.49);
    let p = 1.0; // tip deflection 1.5e-3 L: the linear regime
    let c = SolveConfig {
        source: MeshSource::Box([l, h, h], cells),
        scale: 1.0,
        plus: vec![6],
        minus: vec![],
        fix_box: vec![],
        fix_tags: vec![1],
        rollers: Default::default(),
        body_force: vec![],
        traction_tags: vec![],
        traction: vec![],
        stiff_box: vec![],
        settings: NewtonSettings {
            rtol: 1e-11,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
        element,
    };
    let t0 = std::time::Instant::now();
    let s = Setup::new(&c).unwrap();
    let pr = &s.problem;
    let x0 = flat(&s.mesh);
    let x = match &pr.quad {
        Some(q) => q.topo.lift(&x0),
        None => x0,
    };
    let (mu, lam) = lame(e, nu);
    let mut stats = Stats::default();
    let sol = pr.solve(&x, &[mu], &[lam], p, None, &mut stats).unwrap();
    println!(
        "{element:?} {cells:?}: {} free dofs, {} nonzeros, {} Newton iterations, assembly {:.2} s, factorizations {:.2} s",
        pr.n_free(),
        pr.nnz(),
        sol.history.len(),
        stats.assembly_time,
        stats.factor_time
    );
    let tip: Vec<usize> = (0..s.mesh.nodes.len())
        .filter(|&i| s.mesh.nodes[i][0] == l)
        .collect();
    let w = -tip.iter().map(|&i| sol.u[3 * i + 2]).sum::<f64>() / tip.len() as f64;
    let q = p * h;
    let i = h.powi(4) / 12.0;
    let kappa = 10.0 * (1.0 + nu) / (12.0 + 11.0 * nu);
    let g = e / (2.0 * (1.0 + nu));
    let timo = q * l.powi(4) / (8.0 * e * i) + q * l * l / (2.0 * kappa * g * h * h);
    (w, timo, t0.elapsed().as_secs_f64())
}

/// The validation target: at nu = 0.49 on 40 x 2 x 2 cells (960 tetrahedra; P2: 6,000
/// free dofs), linear tetrahedra lock and P2 does not. Measured (release): P1 1.64897e-4 m
/// (89.1 % below Timoshenko), P2 1.45882e-3 m (3.9 % below), Timoshenko 1.51739e-3 m;
/// 0.04 s and 0.5 s. (P2 on other meshes: 10x2x2 11.9 %, 20x2x2 5.9 %, 20x4x4 5.5 %,
/// 40x4x4 3.4 % below: the error follows the axial resolution. P1: 10x2x2 90 %, 20x4x4
/// 74 %, 40x4x4 71 % below.)
#[test]
fn p2_cantilever_at_nu_049_matches_timoshenko_where_p1_locks() {
    let cells = [40, 2, 2];
    let (w1, timo, t1) = cantilever(cells, Element::P1);
    let (w2, _, t2) = cantilever(cells, Element::P2);
    let (e1, e2) = ((w1 - timo).abs() / timo, (w2 - timo).abs() / timo);
    println!(
        "cantilever nu = 0.49, {cells:?}: P1 {w1:.5e} m ({e1:.3} off, {t1:.2} s), P2 {w2:.5e} m ({e2:.4} off, {t2:.2} s), Timoshenko {timo:.5e} m"
    );
    assert!(e1 > 0.2, "P1 locks: {e1}");
    assert!(e2 <= 0.05, "P2 within 5 % of Timoshenko: {e2}");
}

#[test]
fn p2_bad_input_and_failures_are_errors() {
    let r = eel_stdlib::registry();
    let attrs = Attrs::new()
        .with("box", Attr::Floats(vec![1.0, 1.0, 1.0]))
        .with("cells", Attr::Ints(vec![2, 1, 1]))
        .with("fix_tags", Attr::Ints(vec![1]));
    let e = r
        .build(
            "fem.solve",
            &attrs.clone().with("element", Attr::Str("p3".into())),
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "fem.solve: `element` must be \"p1\" or \"p2\", got \"p3\""
    );
    assert!(
        r.build("fem.solve", &attrs.with("element", Attr::Str("p2".into())))
            .is_ok()
    );
    // An inverted element in X: a clear error, not a NaN.
    let s = Arc::new(Setup::new(&bar_config([2, 1, 1], 1e-12)).unwrap());
    let op = FemSolve::new(s.clone());
    let mut bad = bar_inputs(&s, Tensor::scalar(1e3));
    let mut xd = bad[0].data().to_vec();
    xd[0] = 3.0; // node 0 (at the origin) pushed through its elements
    bad[0] = Tensor::new([s.mesh.nodes.len(), 3], xd).unwrap();
    let e = run(&op, &bad).unwrap_err();
    assert!(
        e.contains("non-positive Jacobian determinant at an integration point"),
        "{e}"
    );
    // A pressure far beyond what the bar carries: elements invert in trial steps, the
    // line search rejects them, and the solve gives up with its history.
    let mut c = bar_config([2, 1, 1], 1e-12);
    c.settings.max_cuts = 3;
    let s2 = Arc::new(Setup::new(&c).unwrap());
    let op2 = FemSolve::new(s2.clone());
    let mut huge = bar_inputs(&s2, Tensor::scalar(1e9));
    huge[1] = Tensor::vector(&[1e3, 1e4]);
    let e = run(&op2, &huge).unwrap_err();
    println!("{e}");
    assert!(
        e.starts_with("fem.solve: Newton did not converge at pressure"),
        "{e}"
    );
    assert!(!e.contains("NaN"), "{e}");
}

#[test]
fn p2_through_the_registry_with_a_vtk_file() {
    // fem.nodes -> fem.solve(element = "p2") in a graph: X and the displacement keep the
    // corner nodes' shape, the VTK file holds the corner mesh, and P2 bends the bar more
    // than P1 (P1 is stiffer).
    let r = eel_stdlib::registry();
    let path = std::env::temp_dir().join(format!("eel_fem_p2_{}.vtk", std::process::id()));
    let mesh = || {
        Attrs::new()
            .with("box", Attr::Floats(vec![4.0, 1.0, 1.0]))
            .with("cells", Attr::Ints(vec![2, 1, 1]))
    };
    let solve = |element: &str, vtk: &str| {
        let attrs = mesh()
            .with("plus", Attr::Ints(vec![5]))
            .with("fix_tags", Attr::Ints(vec![1]))
            .with("element", Attr::Str(element.into()))
            .with("vtk", Attr::Str(vtk.into()));
        let mut g = Graph::new();
        let x = g.call(&r, "fem.nodes", &mesh(), &[]).unwrap()[0];
        let mu = g.input("mu", [1]).unwrap();
        let lam = g.input("lam", [1]).unwrap();
        let p = g.input("p", []).unwrap();
        let out = g.call(&r, "fem.solve", &attrs, &[x, mu, lam, p]).unwrap();
        g.output("u", out[0]).unwrap();
        g.output("angle", out[1]).unwrap();
        let prog = g.compile().unwrap();
        prog.evaluator()
            .eval(&[
                Tensor::vector(&[1e5]),
                Tensor::vector(&[3e5]),
                Tensor::scalar(2e3),
            ])
            .unwrap()
    };
    let p2 = solve("p2", &path.display().to_string());
    let p1 = solve("p1", "");
    assert_eq!(p2[0].shape().dims(), [12, 3]);
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_file(&path).ok();
    assert!(text.contains("POINTS 12 double\n") && text.contains("CELLS 12 60\n"));
    let (a1, a2) = (p1[1].item().unwrap(), p2[1].item().unwrap());
    println!("bar angle: P1 {a1:.5}, P2 {a2:.5} rad");
    assert!(a2.abs() > 1.2 * a1.abs(), "{a1} {a2}");
}
