//! Derivative checks of `panel.steady` and `panel.unsteady` against central finite
//! differences (`check_operator`, full Jacobians on small meshes), bad-input errors and
//! thread-count independence.

use eel_runtime::check::Rng;
use eel_runtime::{Attr, Attrs, CheckOptions, OpError, Operator, Registry, Tensor, check_operator};
use eel_stdlib::panel::mesh;
use std::sync::Arc;

fn registry() -> Registry {
    eel_stdlib::registry()
}

fn build(name: &str, attrs: Attrs) -> Arc<dyn Operator> {
    registry().build(name, &attrs).unwrap()
}

/// A small deforming wing: `steps` meshes with a heave and a twist-like perturbation,
/// plus random velocities.
fn deforming_wing(steps: usize, rng: &mut Rng) -> (Tensor, Tensor) {
    let m = mesh::wing(1.0, 3.0, 0.12, 8, 4);
    let nn = m.nodes.len();
    let mut x = Vec::with_capacity(steps * nn);
    let mut v = Vec::with_capacity(steps * nn);
    for n in 0..steps {
        let t = n as f64 * 0.3;
        for c in m.nodes.chunks_exact(3) {
            let dz = 0.05 * t.sin() + 0.03 * c[0] * c[1] * t.cos();
            x.extend_from_slice(&[
                c[0] + rng.uniform(-0.004, 0.004),
                c[1] + rng.uniform(-0.004, 0.004),
                c[2] + dz + rng.uniform(-0.004, 0.004),
            ]);
            v.extend_from_slice(&[
                rng.uniform(-0.05, 0.05),
                rng.uniform(-0.05, 0.05),
                0.05 * t.cos() + rng.uniform(-0.05, 0.05),
            ]);
        }
    }
    let shape = [steps, m.n_around + 1, m.n_along, 3];
    (
        Tensor::new(shape, x).unwrap(),
        Tensor::new(shape, v).unwrap(),
    )
}

/// Relative FD tolerance of these checks (the issue asks for <= 1e-5).
const FD_TOL: f64 = 1e-5;

/// Central differences with a relative step of 1e-6: on these coarse, strongly
/// nonlinear meshes the truncation error of the default 6e-6 is already ~1e-5 (the
/// error falls as h², 2.3e-3 at 1e-4, 9.3e-5 at 2e-5, 8.3e-6 at 6e-6, 2.4e-6 at 1e-6).
fn opts() -> CheckOptions {
    CheckOptions {
        step: 1e-6,
        ..CheckOptions::default()
    }
}

#[test]
fn unsteady_lifting_derivatives_match_finite_differences() {
    let mut rng = Rng::new(3);
    let (x, v) = deforming_wing(3, &mut rng);
    for (friction, fv) in [(false, "edge"), (true, "edge"), (true, "kinematic")] {
        let op = build(
            "panel.unsteady",
            Attrs::new()
                .with("friction", Attr::Bool(friction))
                .with("friction_velocity", Attr::Str(fv.into()))
                .with("average_steps", Attr::Int(2))
                .with("nu", Attr::Float(1e-3)),
        );
        let inputs = [
            x.clone(),
            v.clone(),
            Tensor::scalar(1.1),
            Tensor::scalar(0.3),
            Tensor::scalar(1.3),
            Tensor::scalar(2.0),
        ];
        // With friction the force is strongly curved near the stagnation point (the
        // panels within `stagnation_blend` of the slowest share its role through a
        // smoothstep): the truncation error at the entry [1, 42] falls as h² from 2.5e-4
        // (step 4e-6) through 6.2e-5 and 1.6e-5 to 3.9e-6 (5e-7), so these cases use a
        // step of 5e-7 (with |V_kin|² / U_e likewise: 5.7e-5 at 2e-6, 1.4e-5 at 1e-6).
        let step = if friction { 5e-7 } else { 1e-6 };
        let r = check_operator(op, &inputs, &CheckOptions { step, ..opts() }).unwrap();
        println!("unsteady wing, friction {friction} ({fv}): {r}");
        r.verify(FD_TOL, 1e-12).unwrap();
    }
}

#[test]
fn unsteady_capped_wake_and_far_field_derivatives() {
    let mut rng = Rng::new(5);
    let (x, v) = deforming_wing(4, &mut rng);
    let op = build(
        "panel.unsteady",
        Attrs::new()
            .with("wake_rows", Attr::Int(2))
            .with("lu_memory_mb", Attr::Int(0))
            .with("dmu_order", Attr::Int(1))
            .with("far_field", Attr::Float(1.5))
            .with("moment_ref", Attr::Floats(vec![-0.3, 0.1, 0.2])),
    );
    let inputs = [
        x,
        v,
        Tensor::scalar(0.9),
        Tensor::scalar(0.25),
        Tensor::scalar(1.0),
        Tensor::scalar(1.0),
    ];
    let r = check_operator(op, &inputs, &opts()).unwrap();
    println!("unsteady wing, 2 wake rows, far field 1.5, LUs recomputed, first-order dmu/dt: {r}");
    r.verify(FD_TOL, 1e-12).unwrap();
}

#[test]
fn unsteady_closed_body_derivatives() {
    let mut rng = Rng::new(9);
    let m = mesh::spheroid(1.5, 0.6, 6, 5);
    let steps = 3;
    let mut x = Vec::new();
    let mut v = Vec::new();
    for _ in 0..steps {
        for (k, c) in m.nodes.chunks_exact(3).enumerate() {
            // The poles (j = 0 and j = n_along - 1) stay collapsed: the finite differences
            // then split them, which checks the derivative of the collapsed edges.
            let pole = k % m.n_along == 0 || k % m.n_along == m.n_along - 1;
            for d in 0..3 {
                x.push(c[d] + if pole { 0.0 } else { rng.uniform(-0.01, 0.01) });
                v.push(rng.uniform(-0.1, 0.1));
            }
        }
    }
    let shape = [steps, m.n_around + 1, m.n_along, 3];
    let op = build(
        "panel.unsteady",
        Attrs::new().with("lifting", Attr::Bool(false)),
    );
    let inputs = [
        Tensor::new(shape, x).unwrap(),
        Tensor::new(shape, v).unwrap(),
        Tensor::scalar(1.0),
        Tensor::scalar(0.2),
        Tensor::scalar(1.0),
        Tensor::scalar(1.0),
    ];
    let r = // Step 3e-6: at 1e-6 the round-off of the large moments (rho = 1000) reaches 1e-5
    // on the small pole-velocity entries.
    check_operator(op, &inputs, &CheckOptions { step: 3e-6, ..opts() }).unwrap();
    println!("unsteady spheroid with collapsed poles: {r}");
    r.verify(FD_TOL, 1e-12).unwrap();
}

#[test]
fn steady_derivatives_match_finite_differences() {
    let m = mesh::wing(1.0, 4.0, 0.1, 8, 5).map(|p| {
        // 4 degrees angle of attack about y (leading edge up), 2 degrees of yaw (so that no
        // output is zero by symmetry).
        let (s, c) = 4f64.to_radians().sin_cos();
        let p = [c * p[0] - s * p[2], p[1], s * p[0] + c * p[2]];
        let (s, c) = 2f64.to_radians().sin_cos();
        [c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]]
    });
    let nodes = Tensor::new([m.n_around + 1, m.n_along, 3], m.nodes.clone()).unwrap();
    for friction in [false, true] {
        let op = build(
            "panel.steady",
            Attrs::new()
                .with("friction", Attr::Bool(friction))
                .with("wake_length", Attr::Float(20.0)),
        );
        let r = check_operator(op, &[nodes.clone(), Tensor::scalar(1.2)], &opts()).unwrap();
        println!("steady wing, friction {friction}: {r}");
        r.verify(FD_TOL, 1e-12).unwrap();
    }
}

#[test]
fn bad_inputs_are_errors() {
    let r = registry();
    let op = r.build("panel.unsteady", &Attrs::new()).unwrap();
    let s = |d: &[usize]| eel_runtime::Shape::new(d);
    let (a, b, sc) = (s(&[2, 9, 4, 3]), s(&[2, 9, 4, 2]), s(&[]));
    let e = op
        .output_shapes(&[&a, &b, &sc, &sc, &sc, &sc])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("panel.unsteady: incompatible shapes"), "{e}");
    let e = op.output_shapes(&[&a]).unwrap_err().to_string();
    assert_eq!(e, "panel.unsteady: expects 6 input(s), got 1");
    let e = r
        .build(
            "panel.unsteady",
            &Attrs::new().with("rho", Attr::Float(-1.0)),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(e, "panel.unsteady: rho must be positive and finite, got -1");
    let e = r
        .build(
            "panel.steady",
            &Attrs::new().with("moment_ref", Attr::Floats(vec![1.0])),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(e, "panel.steady: moment_ref must have 3 values, got 1");
    let e = r
        .build(
            "panel.unsteady",
            &Attrs::new().with("dmu_order", Attr::Int(3)),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(e, "panel.unsteady: dmu_order must be 1 or 2, got 3");
    let e = r
        .build(
            "panel.steady",
            &Attrs::new().with("friction_velocity", Attr::Str("wall".into())),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "panel.steady: friction_velocity must be \"edge\" or \"kinematic\", got \"wall\""
    );
    // Data errors: NaN, a degenerate mesh, inward normals.
    let m = mesh::wing(1.0, 3.0, 0.12, 8, 4);
    let shape = [1, m.n_around + 1, m.n_along, 3];
    let mut bad = m.nodes.clone();
    bad[5] = f64::NAN;
    let run = |nodes: Vec<f64>| {
        let inputs = [
            Tensor::new(shape, nodes).unwrap(),
            Tensor::zeros(shape),
            Tensor::scalar(1.0),
            Tensor::scalar(0.1),
            Tensor::scalar(1.0),
            Tensor::scalar(1.0),
        ];
        let refs: Vec<&Tensor> = inputs.iter().collect();
        let mut outs: Vec<Tensor> = op
            .output_shapes(&refs.iter().map(|t| t.shape()).collect::<Vec<_>>())
            .unwrap()
            .into_iter()
            .map(Tensor::zeros)
            .collect();
        op.forward(&refs, &mut outs, false).map(|_| ()).unwrap_err()
    };
    let e = run(bad).to_string();
    assert!(e.contains("non-finite node coordinate"), "{e}");
    let flat = vec![0.0; m.nodes.len()];
    let err = run(flat);
    // A collapsed mesh is invalid input, not a numerical failure.
    assert!(matches!(err, OpError::Invalid { .. }), "{err:?}");
    let e = err.to_string();
    assert!(e.contains("encloses no volume"), "{e}");
    // A flat plate (z = 0, non-degenerate panels) is collapsed too.
    let plate: Vec<f64> = m
        .nodes
        .chunks_exact(3)
        .flat_map(|c| [c[0], c[1], 0.0])
        .collect();
    let e = run(plate).to_string();
    assert!(e.contains("encloses no volume"), "{e}");
    // Inward normals: mirror z.
    let mirrored: Vec<f64> = m
        .nodes
        .chunks_exact(3)
        .flat_map(|c| [c[0], c[1], -c[2]])
        .collect();
    let err = run(mirrored);
    assert!(matches!(err, OpError::Invalid { .. }), "{err:?}");
    let e = err.to_string();
    assert!(e.contains("normals point inward"), "{e}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let mut rng = Rng::new(11);
    let (x, v) = deforming_wing(3, &mut rng);
    check_thread_independence(x, v);
    // A 640-panel mesh, so that the LU is large enough for faer to run in parallel too.
    let m = mesh::wing(1.0, 3.0, 0.12, 40, 17);
    let shape = [2, m.n_around + 1, m.n_along, 3];
    let x: Vec<f64> = [m.nodes.clone(), m.nodes.clone()].concat();
    let v = Tensor::full(shape, 0.02);
    check_thread_independence(Tensor::new(shape, x).unwrap(), v);
}

fn check_thread_independence(x: Tensor, v: Tensor) {
    let op = build(
        "panel.unsteady",
        Attrs::new().with("friction", Attr::Bool(true)),
    );
    let inputs = [
        x,
        v,
        Tensor::scalar(1.0),
        Tensor::scalar(0.2),
        Tensor::scalar(1.0),
        Tensor::scalar(1.0),
    ];
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let refs: Vec<&Tensor> = inputs.iter().collect();
            let mut outs: Vec<Tensor> = op
                .output_shapes(&refs.iter().map(|t| t.shape()).collect::<Vec<_>>())
                .unwrap()
                .into_iter()
                .map(Tensor::zeros)
                .collect();
            op.forward(&refs, &mut outs, false).unwrap();
            outs.iter()
                .flat_map(|t| t.data().to_vec())
                .collect::<Vec<f64>>()
        })
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(1), run(3));
}

#[test]
fn gradients_do_not_depend_on_the_thread_count() {
    use eel_stdlib::panel::solver::{self, Config, OutputBars, Problem};
    let mut rng = Rng::new(13);
    let (x, v) = deforming_wing(3, &mut rng);
    let d = x.dims().to_vec();
    let cfg = Config {
        lifting: true,
        rho: 1000.0,
        nu: 1e-3,
        far: 2.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: true,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: 2,
        moment_ref: [0.0; 3],
        lu_budget: 0,
        dmu_order: 2,
    };
    let p = Problem {
        ni: d[1] - 1,
        nj: d[2],
        steps: d[0],
        nodes: x.data(),
        vel: v.data(),
        speed: 1.0,
        dt: 0.2,
        f_inv: 1.0,
        f_fric: 1.0,
    };
    let bars = OutputBars {
        force: vec![[1.0, -0.5, 0.25]; 3],
        moment: vec![[0.1, 0.2, 0.3]; 3],
        pressure: vec![[0.0; 3]; 3],
        friction: vec![[0.3, 0.0, 0.0]; 3],
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let sol = solver::solve(&cfg, &p, false, false).unwrap();
            let g = solver::adjoint(&cfg, &p, &sol, &bars).unwrap();
            let mut all = g.nodes;
            all.extend(g.vel);
            all.extend([g.speed, g.dt, g.f_inv, g.f_fric]);
            all
        })
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(1), run(3));
}

#[test]
fn vtk_export_writes_body_and_wake() {
    let mut rng = Rng::new(17);
    let (x, v) = deforming_wing(2, &mut rng);
    let dir = std::env::temp_dir().join(format!("eel_panel_vtk_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let prefix = dir.join("wing").to_string_lossy().into_owned();
    let op = build(
        "panel.unsteady",
        Attrs::new().with("vtk", Attr::Str(prefix.clone())),
    );
    let inputs = [
        x,
        v,
        Tensor::scalar(1.0),
        Tensor::scalar(0.2),
        Tensor::scalar(1.0),
        Tensor::scalar(1.0),
    ];
    let refs: Vec<&Tensor> = inputs.iter().collect();
    let mut outs: Vec<Tensor> = op
        .output_shapes(&refs.iter().map(|t| t.shape()).collect::<Vec<_>>())
        .unwrap()
        .into_iter()
        .map(Tensor::zeros)
        .collect();
    op.forward(&refs, &mut outs, false).unwrap();
    let body = std::fs::read_to_string(format!("{prefix}_body_0001.vtk")).unwrap();
    assert!(body.starts_with("# vtk DataFile Version 3.0"));
    // 8 x 3 panels on 9 x 4 nodes, with sigma, mu and cp.
    assert!(
        body.contains("POINTS 36 double") && body.contains("POLYGONS 24 120"),
        "{body}"
    );
    for f in ["SCALARS sigma", "SCALARS mu", "SCALARS cp"] {
        assert!(body.contains(f), "{f}");
    }
    let wake = std::fs::read_to_string(format!("{prefix}_wake_0001.vtk")).unwrap();
    // Step 1: two wake rows of 3 panels on 3 lines of 4 nodes.
    assert!(
        wake.contains("POINTS 12 double") && wake.contains("POLYGONS 6 30"),
        "{wake}"
    );
    assert!(wake.contains("SCALARS mu"));
    // A bad path is an error, not a panic.
    let op = build(
        "panel.unsteady",
        Attrs::new().with("vtk", Attr::Str("/nonexistent-dir/x".into())),
    );
    let e = op
        .forward(&refs, &mut outs, false)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot write /nonexistent-dir/x_body_0000.vtk"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A directional derivative on a robot-sized section (42 panels around, a travelling
/// wave, far field active, friction on): the adjoint's `<ḡ, d>` against central
/// differences of `w · mean_force + Σ_n w_n · force_n` along a random direction `d` of
/// all node coordinates (every step), velocities, speed and time step.
#[test]
fn directional_derivative_on_a_robot_sized_mesh() {
    use eel_stdlib::panel::solver::{self, Config, OutputBars, Problem};
    let mut rng = Rng::new(21);
    let (ni, nj, steps, per) = (42, 7, 6, 3);
    let m = mesh::wing(0.45, 0.067, 0.09, ni, nj);
    let w = 2.0 * std::f64::consts::PI * 0.767;
    let dt = 1.0 / 0.767 / 8.0;
    let (mut x, mut v) = (Vec::new(), Vec::new());
    for n in 0..steps {
        let t = n as f64 * dt;
        for c in m.nodes.chunks_exact(3) {
            let a = 0.02 * (0.1 + (c[0] / 0.45).powi(2));
            let ph = 12.0 * c[0] + w * t;
            x.extend_from_slice(&[c[0], c[1], c[2] + a * ph.sin()]);
            v.extend_from_slice(&[0.0, 0.0, a * w * ph.cos()]);
        }
    }
    let cfg = Config {
        lifting: true,
        rho: 1000.0,
        nu: 1.002e-6,
        far: 4.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: true,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: per,
        moment_ref: [0.0; 3],
        lu_budget: 1 << 30,
        dmu_order: 2,
    };
    let wts: Vec<[f64; 3]> = (0..steps)
        .map(|_| {
            [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            ]
        })
        .collect();
    let objective = |x: &[f64], v: &[f64], u: f64, dt: f64| {
        let p = Problem {
            ni,
            nj,
            steps,
            nodes: x,
            vel: v,
            speed: u,
            dt,
            f_inv: 1.8,
            f_fric: 24.0,
        };
        let sol = solver::solve(&cfg, &p, false, true).unwrap();
        let mut f = 0.0;
        for n in 0..steps {
            for d in 0..3 {
                f += wts[n][d] * sol.force[n][d];
                if n >= steps - per {
                    f += sol.force[n][d] / per as f64; // mean force, weight 1
                }
            }
        }
        (f, sol, p.nodes.len())
    };
    let (_, sol, _) = objective(&x, &v, 0.3, dt);
    let mut bars = OutputBars {
        force: wts.clone(),
        moment: vec![[0.0; 3]; steps],
        pressure: vec![[0.0; 3]; steps],
        friction: vec![[0.0; 3]; steps],
    };
    for n in steps - per..steps {
        for d in 0..3 {
            bars.force[n][d] += 1.0 / per as f64;
        }
    }
    let p = Problem {
        ni,
        nj,
        steps,
        nodes: &x,
        vel: &v,
        speed: 0.3,
        dt,
        f_inv: 1.8,
        f_fric: 24.0,
    };
    let g = solver::adjoint(&cfg, &p, &sol, &bars).unwrap();
    let dx: Vec<f64> = x.iter().map(|_| rng.uniform(-1e-3, 1e-3)).collect();
    let dv: Vec<f64> = v.iter().map(|_| rng.uniform(-1e-2, 1e-2)).collect();
    let (du, ddt) = (0.05, 0.01 * dt);
    let exact: f64 = g.nodes.iter().zip(&dx).map(|(a, b)| a * b).sum::<f64>()
        + g.vel.iter().zip(&dv).map(|(a, b)| a * b).sum::<f64>()
        + g.speed * du
        + g.dt * ddt;
    // Central differences with h = 1e-4 are off by 4.9e-5 (truncation: the boundary panels'
    // diagonal neighbours add curvature); 2e-5 gives 2e-6.
    let h = 2e-5;
    let shift = |s: f64| {
        let xs: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + s * b).collect();
        let vs: Vec<f64> = v.iter().zip(&dv).map(|(a, b)| a + s * b).collect();
        objective(&xs, &vs, 0.3 + s * du, dt + s * ddt).0
    };
    let fd = (shift(h) - shift(-h)) / (2.0 * h);
    let err = (exact - fd).abs() / fd.abs();
    println!(
        "robot-sized directional derivative: adjoint {exact:e}, fd {fd:e}, relative error {err:.2e}"
    );
    assert!(err <= FD_TOL, "{exact} vs {fd}");
}

/// Adjoints running concurrently in one rayon pool (as in a parallel multi-start): a
/// thread waiting inside one adjoint's parallel pass may run another adjoint, whose tape
/// must not disturb the first one's.
#[test]
fn concurrent_adjoints_in_one_pool_agree() {
    use eel_stdlib::panel::solver::{self, Config, OutputBars, Problem};
    use rayon::prelude::*;
    // 24 x 10 = 240 panels: eight column blocks, so the adjoint's pair pass is parallel.
    let m = mesh::wing(1.0, 3.0, 0.12, 24, 11);
    let mut x = Vec::new();
    for n in 0..3 {
        for c in m.nodes.chunks_exact(3) {
            x.extend_from_slice(&[c[0], c[1], c[2] + 0.02 * n as f64 * c[0]]);
        }
    }
    let shape = [3, m.n_around + 1, m.n_along, 3];
    let x = Tensor::new(shape, x).unwrap();
    let v = Tensor::full(shape, 0.01);
    let d = x.dims().to_vec();
    let cfg = Config {
        lifting: true,
        rho: 1000.0,
        nu: 1e-3,
        far: 2.0,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: true,
        friction_kinematic: false,
        stagnation_blend: 0.02,
        stagnation_nose: false,
        average_steps: 2,
        moment_ref: [0.0; 3],
        lu_budget: 1 << 30,
        dmu_order: 2,
    };
    let bars = OutputBars {
        force: vec![[1.0, -0.5, 0.25]; 3],
        moment: vec![[0.1, 0.2, 0.3]; 3],
        pressure: vec![[0.0; 3]; 3],
        friction: vec![[0.3, 0.0, 0.0]; 3],
    };
    let grad = |speed: f64| {
        let p = Problem {
            ni: d[1] - 1,
            nj: d[2],
            steps: d[0],
            nodes: x.data(),
            vel: v.data(),
            speed,
            dt: 0.2,
            f_inv: 1.0,
            f_fric: 1.0,
        };
        let sol = solver::solve(&cfg, &p, false, true).unwrap();
        solver::adjoint(&cfg, &p, &sol, &bars).unwrap().nodes
    };
    let speeds: Vec<f64> = (0..8).map(|k| 0.8 + 0.05 * k as f64).collect();
    let serial: Vec<Vec<f64>> = speeds.iter().map(|&s| grad(s)).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let parallel: Vec<Vec<f64>> = pool.install(|| speeds.par_iter().map(|&s| grad(s)).collect());
    assert_eq!(serial, parallel);
}
