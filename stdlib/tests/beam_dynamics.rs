//! Generalized-alpha dynamics and `beam.periodic`: energy conservation for
//! `rho_inf = 1`, dissipation below it, closure of the periodic solution under the
//! time-stepping recurrence, convergence of the paper's fixed-point iteration to it,
//! derivative checks with respect to every input (through actuator loads and the mean
//! power as well), and bad input.

use eel_runtime::testing::run_forward;
use eel_runtime::{
    Attr, Attrs, CheckOptions, Graph, Operator, Program, Shape, Tensor, check_program,
};
use eel_stdlib::beam::dynamics::{GenAlpha, Integrator, StepState};
use eel_stdlib::beam::{FrameSpec, restrict};
use std::sync::Arc;

/// Derivative-check tolerances: central differences, reverse vs forward mode. The
/// central-difference reference is itself only good to ~2e-6 for these factorization-
/// based operators (round-off below the step of [`fd_options`], truncation above), so it
/// is held to 1e-5; a wrong derivative is off by O(1).
const FD_TOL: f64 = 1e-5;
const AD_TOL: f64 = 1e-11;

/// Central differences with a relative step of 1e-4 (round-off of the factorizations
/// would dominate at the default 6e-6; the truncation error at 1e-4 is ~1e-9).
fn fd_options() -> CheckOptions {
    CheckOptions {
        step: 1e-4,
        ..CheckOptions::default()
    }
}

fn run(op: &Arc<dyn Operator>, inputs: &[Tensor]) -> Result<Vec<Tensor>, String> {
    run_forward(op.as_ref(), inputs).map_err(|e| e.to_string())
}

/// The robot-sized beam of PHYSICS.md §2: 14 nodes along x (head at +x), three modules.
fn robot() -> (Tensor, Tensor, Vec<i64>) {
    let x = [
        0.278, 0.248, 0.218, 0.184, 0.150, 0.126, 0.092, 0.058, 0.034, 0.0, -0.034, -0.053, -0.117,
        -0.181,
    ];
    let nodes = Tensor::new([14, 3], x.iter().flat_map(|&v| [v, 0.0, 0.0]).collect()).unwrap();
    // Per element [EA, EI_y, EI_z, GJ, rho_A, rho_J], a little tapered toward the tail.
    let props = Tensor::new(
        [13, 6],
        (0..13)
            .flat_map(|e| {
                let s = 1.0 - 0.03 * e as f64;
                [
                    1260.0 * s,
                    0.13 * s,
                    230.0 * s,
                    0.124 * s,
                    2.3 * s,
                    8.8e-4 * s,
                ]
            })
            .collect(),
    )
    .unwrap();
    (nodes, props, vec![2, 4, 5, 7, 8, 10])
}

fn matrices(
    nodes: &Tensor,
    props: &Tensor,
    fixed: Vec<i64>,
) -> (faer::Mat<f64>, faer::Mat<f64>, Vec<usize>) {
    let spec = FrameSpec {
        elements: vec![],
        fixed,
        up: [0.0, 1.0, 0.0],
    };
    let frame = spec.frame("test", nodes, props).unwrap();
    let free = spec.free_dofs("test", frame.nodes.len()).unwrap();
    let (k, m) = frame.assemble();
    (restrict(&k, &free), restrict(&m, &free), free)
}

#[test]
fn generalized_alpha_parameters() {
    let g = GenAlpha::new(1.0).unwrap();
    assert_eq!((g.am, g.af, g.gamma, g.beta), (0.5, 0.5, 0.5, 0.25));
    let g = GenAlpha::new(0.0).unwrap();
    assert_eq!((g.am, g.af, g.gamma, g.beta), (-1.0, 0.0, 1.5, 1.0));
    assert!(
        matches!(GenAlpha::new(1.5), Err(eel_stdlib::beam::BeamError::Invalid(m)) if m.contains("[0, 1]"))
    );
}

#[test]
fn undamped_energy_is_conserved_for_rho_inf_one_and_dissipated_below() {
    // Cantilever of 6 elements released from a static tip deflection, 20 periods of the
    // first mode with 40 steps each.
    let nodes = Tensor::new(
        [7, 3],
        (0..7).flat_map(|i| [i as f64 / 6.0, 0.0, 0.0]).collect(),
    )
    .unwrap();
    let props = Tensor::vector(&[100.0, 1.0, 2.0, 0.8, 1.0, 0.05]);
    let (k, m, _) = matrices(&nodes, &props, vec![0]);
    let nf = k.nrows();
    let w1 = 3.516;
    let dt = 2.0 * std::f64::consts::PI / w1 / 40.0;
    let mut d0 = vec![0.0; nf];
    for (i, v) in d0.iter_mut().enumerate() {
        // A smooth initial shape in every DOF.
        *v = 0.01 * ((i + 1) as f64 * 0.37).sin();
    }
    let f = vec![0.0; nf];
    let mut last = [0.0; 2];
    for (j, rho) in [1.0, 0.6].into_iter().enumerate() {
        let it = Integrator::new(&k, &m, 0.0, 0.0, dt, GenAlpha::new(rho).unwrap()).unwrap();
        let v0 = vec![0.0; nf];
        let a0 = it.initial_acceleration(&d0, &v0, &f).unwrap();
        let mut s = StepState {
            d: d0.clone(),
            v: v0,
            a: a0,
        };
        let e0 = it.energy(&s);
        let mut worst = 0.0f64;
        for _ in 0..800 {
            s = it.step(&s, &f, &f);
            worst = worst.max((it.energy(&s) - e0).abs() / e0);
        }
        last[j] = it.energy(&s) / e0;
        if rho == 1.0 {
            assert!(worst < 1e-10, "rho_inf = 1: energy drift {worst:e}");
        }
    }
    // Numerical dissipation removes the high modes of the rough initial shape.
    assert!(
        last[1] < 0.99,
        "rho_inf = 0.6 kept {} of the energy",
        last[1]
    );
}

fn actuated(
    nodes: &Tensor,
    props: &Tensor,
    modules: &[i64],
    steps: usize,
    rho: f64,
    fixed: &[i64],
) -> (Arc<Program>, Vec<Tensor>) {
    let r = eel_stdlib::registry();
    let n = nodes.dims()[0];
    let mut g = Graph::new();
    let xn = g.input("nodes", nodes.shape().clone()).unwrap();
    let xp = g.input("props", props.shape().clone()).unwrap();
    let amp = g.input("amplitudes", [modules.len() / 2]).unwrap();
    let freq = g.input("freq", Shape::scalar()).unwrap();
    let damp = g.input("damping", [2]).unwrap();
    let la = Attrs::new()
        .with("nodes", Attr::Int(n as i64))
        .with("modules", Attr::Ints(modules.to_vec()))
        .with("steps", Attr::Int(steps as i64));
    let loads = g.call(&r, "beam.actuator_loads", &la, &[amp]).unwrap()[0];
    let pa = Attrs::new()
        .with("rho_inf", Attr::Float(rho))
        .with("fixed", Attr::Ints(fixed.to_vec()));
    let h = g
        .call(&r, "beam.periodic", &pa, &[xn, xp, loads, freq, damp])
        .unwrap();
    let p = g
        .call(&r, "beam.power", &Attrs::new(), &[loads, h[1]])
        .unwrap();
    g.output("mean_power", p[0]).unwrap();
    for (name, v) in ["displacement", "velocity", "acceleration"].iter().zip(&h) {
        g.output(name, *v).unwrap();
    }
    g.output("loads", loads).unwrap();
    let prog = g.compile().unwrap();
    let amps = Tensor::vector(&vec![0.4; modules.len() / 2]);
    (
        prog,
        vec![
            nodes.clone(),
            props.clone(),
            amps,
            Tensor::scalar(0.77),
            Tensor::vector(&[0.01, 1.0]),
        ],
    )
}

/// Steps the recurrence through the periodic solution; returns the worst relative jump.
fn closure_error(
    out: &[Tensor],
    k: &faer::Mat<f64>,
    m: &faer::Mat<f64>,
    free: &[usize],
    damping: [f64; 2],
    freq: f64,
    rho: f64,
) -> f64 {
    let loads = &out[4];
    let steps = loads.dims()[0];
    let nd = loads.numel() / steps;
    let pick = |t: &Tensor, n: usize| -> Vec<f64> {
        free.iter()
            .map(|&d| t.data()[(n % steps) * nd + d])
            .collect()
    };
    let state = |n| StepState {
        d: pick(&out[1], n),
        v: pick(&out[2], n),
        a: pick(&out[3], n),
    };
    let dt = 1.0 / (freq * steps as f64);
    let it = Integrator::new(
        k,
        m,
        damping[0],
        damping[1],
        dt,
        GenAlpha::new(rho).unwrap(),
    )
    .unwrap();
    let scale = |s: &StepState, i: usize| {
        [&s.d, &s.v, &s.a][i]
            .iter()
            .fold(0.0f64, |a, v| a.max(v.abs()))
    };
    let mut worst = 0.0f64;
    for n in 0..steps {
        let next = it.step(&state(n), &pick(loads, n), &pick(loads, n + 1));
        let want = state(n + 1);
        for (i, (a, b)) in [(&next.d, &want.d), (&next.v, &want.v), (&next.a, &want.a)]
            .into_iter()
            .enumerate()
        {
            let sc = scale(&want, i).max(1e-300);
            for (x, y) in a.iter().zip(b) {
                worst = worst.max((x - y).abs() / sc);
            }
        }
    }
    worst
}

#[test]
fn the_periodic_solution_closes_under_the_time_stepping_recurrence() {
    let (nodes, props, modules) = robot();
    let (k, m, free) = matrices(&nodes, &props, vec![]);
    for (steps, rho) in [(40, 0.9), (40, 1.0), (41, 1.0), (24, 0.0)] {
        let (prog, inputs) = actuated(&nodes, &props, &modules, steps, rho, &[]);
        let out = prog.evaluator().eval(&inputs).unwrap();
        let e = closure_error(&out, &k, &m, &free, [0.01, 1.0], 0.77, rho);
        println!("free-free, {steps} steps, rho_inf {rho}: closure {e:.2e}");
        assert!(
            e < 1e-10,
            "{steps} steps, rho_inf {rho}: closure error {e:e}"
        );
        // The head's mean displacement and rotation are pinned (free-free anchor).
        let d = &out[1];
        for c in 0..6 {
            let mean: f64 = (0..steps).map(|n| d.data()[n * 84 + c]).sum::<f64>() / steps as f64;
            let sc = d.max_abs();
            assert!(
                mean.abs() < 1e-12 * sc.max(1e-300),
                "anchor DOF {c} mean {mean:e}"
            );
        }
        // The wave bends the body: a visible, finite response.
        assert!(
            d.is_finite() && d.max_abs() > 1e-4,
            "max displacement {}",
            d.max_abs()
        );
    }
    // The reference model's heavy damping (a_K = 0.4, b_M = 1): the harmonic systems
    // are then badly scaled but not singular.
    let (prog, mut inputs) = actuated(&nodes, &props, &modules, 40, 0.9, &[]);
    inputs[4] = Tensor::vector(&[0.4, 1.0]);
    let out = prog.evaluator().eval(&inputs).unwrap();
    let e = closure_error(&out, &k, &m, &free, [0.4, 1.0], 0.77, 0.9);
    assert!(e < 1e-10, "a_K = 0.4: closure error {e:e}");
    // A clamped frame under the same loads.
    let (k, m, free) = matrices(&nodes, &props, vec![0]);
    let (prog, inputs) = actuated(&nodes, &props, &modules, 40, 0.8, &[0]);
    let out = prog.evaluator().eval(&inputs).unwrap();
    let e = closure_error(&out, &k, &m, &free, [0.01, 1.0], 0.77, 0.8);
    assert!(e < 1e-10, "clamped: closure error {e:e}");
}

#[test]
fn the_fixed_point_iteration_converges_to_the_periodic_solution() {
    // The paper's method: step period after period from rest until the state repeats.
    // A clamped, damped frame forgets its initial state, so the iteration converges to
    // the direct periodic solution.
    let (nodes, props, modules) = robot();
    let (k, m, free) = matrices(&nodes, &props, vec![0]);
    let steps = 40;
    let (prog, mut inputs) = actuated(&nodes, &props, &modules, steps, 0.8, &[0]);
    inputs[4] = Tensor::vector(&[0.02, 3.0]);
    let out = prog.evaluator().eval(&inputs).unwrap();
    let nd = 84;
    let pick = |t: &Tensor, n: usize| -> Vec<f64> {
        free.iter()
            .map(|&d| t.data()[(n % steps) * nd + d])
            .collect()
    };
    let dt = 1.0 / (0.77 * steps as f64);
    let it = Integrator::new(&k, &m, 0.02, 3.0, dt, GenAlpha::new(0.8).unwrap()).unwrap();
    let nf = free.len();
    let f0 = pick(&out[4], 0);
    let mut s = StepState {
        d: vec![0.0; nf],
        v: vec![0.0; nf],
        a: vec![0.0; nf],
    };
    s.a = it.initial_acceleration(&s.d, &s.v, &f0).unwrap();
    let target = pick(&out[1], 0);
    let sc = target.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let mut history = vec![];
    for _period in 0..60 {
        for n in 0..steps {
            s = it.step(&s, &pick(&out[4], n), &pick(&out[4], n + 1));
        }
        let e =
            s.d.iter()
                .zip(&target)
                .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()))
                / sc;
        history.push(e);
    }
    println!("fixed-point error per period: {:?}", &history[..5]);
    assert!(
        history[0] > 1e-3,
        "the iteration should start away from the solution"
    );
    assert!(
        *history.last().unwrap() < 1e-8,
        "after 60 periods: {:e}",
        history.last().unwrap()
    );
}

/// Checks the derivatives of outputs `of` with respect to each input alone (with its own
/// difference step) and to all inputs whose step is the common 1e-4 together.
fn check_inputs(prog: &Arc<Program>, inputs: &[Tensor], of: &[usize], steps: &[f64], label: &str) {
    for (i, &step) in steps.iter().enumerate() {
        let opts = CheckOptions {
            step,
            ..CheckOptions::default()
        };
        let r = check_program(prog, inputs, &[i], of, &opts).unwrap();
        println!("{label}, input {i} (step {step:e}): {r}");
        r.verify_both_modes(FD_TOL, AD_TOL)
            .unwrap_or_else(|e| panic!("{label}, input {i}: {e}"));
    }
    let group: Vec<usize> = (0..steps.len()).filter(|&i| steps[i] == 1e-4).collect();
    let r = check_program(prog, inputs, &group, of, &fd_options()).unwrap();
    println!("{label}, inputs {group:?}: {r}");
    r.verify_both_modes(FD_TOL, AD_TOL)
        .unwrap_or_else(|e| panic!("{label}, inputs {group:?}: {e}"));
}

/// Difference steps per input of `beam.periodic` (nodes, props, loads, freq, damping):
/// the stiffness-proportional damping makes the response strongly curved in `a_K`, so
/// the damping needs the default step (measured: at 1e-4 truncation leaves 1e-4 of
/// error, at 1e-5 ~1e-6), node coordinates and properties 2e-5 (1e-4 leaves 3e-5 to
/// 1e-4, through the small rotational inertia), while loads and frequency
/// are round-off limited at the default step and take 1e-4.
const STEPS: [f64; 5] = [2e-5, 2e-5, 1e-4, 1e-4, 6e-6];

fn skew_frame() -> (Tensor, Tensor) {
    // All inputs are O(1) (the difference step is relative for |x| > 1, absolute below).
    let nodes = Tensor::new(
        [4, 3],
        vec![
            0.0, 0.0, 0.0, 0.9, 0.15, -0.1, 1.7, 0.05, 0.3, 2.4, -0.2, 0.5,
        ],
    )
    .unwrap();
    let props = Tensor::new(
        [3, 6],
        vec![
            30.0, 1.5, 2.2, 0.9, 1.2, 0.3, 25.0, 1.1, 1.9, 0.7, 1.0, 0.25, 20.0, 0.8, 1.4, 0.6,
            0.8, 0.2,
        ],
    )
    .unwrap();
    (nodes, props)
}

#[test]
fn periodic_derivatives_match_finite_differences() {
    // A clamped skew frame under general periodic loads: every input. Strong damping
    // keeps the response smooth where the drive's harmonics pass the modes.
    let (nodes, props) = skew_frame();
    let loads = Tensor::from_fn([6, 4, 6], |i| ((i * 37) % 17) as f64 / 17.0 - 0.45);
    let r = eel_stdlib::registry();
    for rho in [0.8, 1.0] {
        let mut g = Graph::new();
        let ins: Vec<_> = [
            ("nodes", Shape::new(&[4, 3])),
            ("props", Shape::new(&[3, 6])),
            ("loads", Shape::new(&[6, 4, 6])),
            ("freq", Shape::scalar()),
            ("damping", Shape::new(&[2])),
        ]
        .into_iter()
        .map(|(n, s)| g.input(n, s).unwrap())
        .collect();
        let attrs = Attrs::new()
            .with("fixed", Attr::Ints(vec![0]))
            .with("rho_inf", Attr::Float(rho));
        let h = g.call(&r, "beam.periodic", &attrs, &ins).unwrap();
        for (name, v) in ["d", "v", "a"].iter().zip(&h) {
            g.output(name, *v).unwrap();
        }
        let prog = g.compile().unwrap();
        let inputs = [
            nodes.clone(),
            props.clone(),
            loads.clone(),
            Tensor::scalar(1.2),
            Tensor::vector(&[0.2, 1.0]),
        ];
        check_inputs(
            &prog,
            &inputs,
            &[0, 1, 2],
            &STEPS,
            &format!("clamped, rho_inf {rho}"),
        );
    }
}

#[test]
fn free_free_histories_and_mean_power_have_exact_derivatives() {
    // The robot-sized free-free beam, 40 steps per period: the mean power w.r.t. node
    // coordinates, section properties, moment amplitudes (pressure), frequency and
    // damping.
    let (nodes, props, modules) = robot();
    let (prog, inputs) = actuated(&nodes, &props, &modules, 40, 0.9, &[]);
    let r = check_program(&prog, &inputs, &[0, 1, 2, 3, 4], &[0], &fd_options()).unwrap();
    println!("mean power: {r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
    let p = prog.evaluator().eval(&inputs).unwrap()[0].item().unwrap();
    assert!(p > 0.0, "a damped beam absorbs power: {p}");
    // The whole histories of a free-free frame with O(1) data (SI robot data would make
    // the round-off of the differences dominate: 30 mm elements, accelerations ~10^2).
    let (nodes, props) = skew_frame();
    let (prog, mut inputs) = actuated(&nodes, &props, &[0, 1, 2, 3], 8, 0.7, &[]);
    inputs[3] = Tensor::scalar(1.2);
    inputs[4] = Tensor::vector(&[0.2, 1.0]);
    check_inputs(&prog, &inputs, &[1, 2, 3], &STEPS, "free-free histories");
}

#[test]
fn mean_input_power_balances_the_damping_dissipation() {
    // Over a periodic cycle the mean input power equals the mean dissipated power
    // vᵀ C v; rho_inf = 1 adds no numerical dissipation (measured agreement: 5e-13).
    let (nodes, props, modules) = robot();
    let (k, m, _) = matrices(&nodes, &props, vec![]);
    let damping = [0.01, 1.0];
    let (prog, inputs) = actuated(&nodes, &props, &modules, 400, 1.0, &[]);
    let out = prog.evaluator().eval(&inputs).unwrap();
    let v = &out[2];
    let steps = 400;
    let mut diss = 0.0;
    for n in 0..steps {
        let vn = &v.data()[n * 84..(n + 1) * 84];
        for i in 0..84 {
            for j in 0..84 {
                diss += vn[i] * (damping[0] * k[(i, j)] + damping[1] * m[(i, j)]) * vn[j];
            }
        }
    }
    diss /= steps as f64;
    let p = out[0].item().unwrap();
    println!("mean power {p:e}, dissipation {diss:e}");
    assert!(
        (p - diss).abs() < 1e-8 * diss,
        "power {p:e} vs dissipation {diss:e}"
    );
}

#[test]
fn bad_input_is_a_clear_error() {
    let (nodes, props, _) = robot();
    let r = eel_stdlib::registry();
    let op = r.build("beam.periodic", &Attrs::new()).unwrap();
    let loads = Tensor::zeros([10, 14, 6]);
    let ok = [
        nodes.clone(),
        props.clone(),
        loads.clone(),
        Tensor::scalar(1.0),
        Tensor::vector(&[0.0, 0.1]),
    ];
    assert!(run(&op, &ok).is_ok());
    let shapes = |i: usize, s: Shape| {
        let mut v: Vec<Shape> = ok.iter().map(|t| t.shape().clone()).collect();
        v[i] = s;
        let refs: Vec<&Shape> = v.iter().collect();
        op.output_shapes(&refs).unwrap_err().to_string()
    };
    assert!(shapes(2, Shape::new(&[10, 13, 6])).contains("loads must have shape [steps, 14, 6]"));
    assert!(shapes(3, Shape::new(&[2])).contains("freq must be a scalar"));
    assert!(shapes(4, Shape::new(&[3])).contains("damping must have shape [2]"));
    let with = |i: usize, t: Tensor| {
        let mut v = ok.to_vec();
        v[i] = t;
        run(&op, &v).unwrap_err()
    };
    assert_eq!(
        with(3, Tensor::scalar(0.0)),
        "beam.periodic: the frequency must be positive and finite, got 0"
    );
    assert!(
        with(4, Tensor::vector(&[f64::NAN, 0.0]))
            .contains("damping [a_K, b_M] must be non-negative")
    );
    let mut bad = loads.clone();
    bad.data_mut()[5] = f64::NAN;
    assert!(with(2, bad).contains("loads must be finite"));
    // A net force on a free-free beam has no periodic response.
    let mut push = loads.clone();
    for n in 0..10 {
        push.data_mut()[n * 84 + 2] = 1.0;
    }
    let e = with(2, push);
    assert!(e.contains("not self-equilibrated"), "{e}");
    // Undamped resonance: a clamped beam driven at its own natural frequency.
    let st = r
        .build(
            "beam.modes",
            &Attrs::new()
                .with("fixed", Attr::Ints(vec![0]))
                .with("count", Attr::Int(1)),
        )
        .unwrap();
    let w1 = run(&st, &[nodes.clone(), props.clone()]).unwrap()[0].data()[0];
    let clamped = r
        .build(
            "beam.periodic",
            &Attrs::new()
                .with("fixed", Attr::Ints(vec![0]))
                .with("rho_inf", Attr::Float(1.0)),
        )
        .unwrap();
    // The trapezoidal rule's discrete frequency: tan(w dt/2) = w1 dt/2 maps w1 to the drive.
    let steps = 40usize;
    let drive = |f: f64| {
        let dt = 1.0 / (f * steps as f64);
        2.0 * (w1 * dt / 2.0).atan() / dt - 2.0 * std::f64::consts::PI * f
    };
    let (mut lo, mut hi) = (0.01, w1 / (2.0 * std::f64::consts::PI) * 1.5);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if drive(mid) > 0.0 { lo = mid } else { hi = mid }
    }
    let f = 0.5 * (lo + hi);
    let e = run(
        &clamped,
        &[
            nodes.clone(),
            props.clone(),
            Tensor::zeros([steps, 14, 6]),
            Tensor::scalar(f),
            Tensor::vector(&[0.0, 0.0]),
        ],
    )
    .unwrap_err();
    assert!(
        e.contains("singular") && e.contains("natural frequency"),
        "{e}"
    );
    // Attributes.
    let e = r
        .build(
            "beam.periodic",
            &Attrs::new().with("rho_inf", Attr::Float(2.0)),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(e, "beam.periodic: rho_inf must be in [0, 1], got 2");
    let a = r
        .build("beam.periodic", &Attrs::new().with("anchor", Attr::Int(20)))
        .unwrap();
    let refs: Vec<&Shape> = ok.iter().map(|t| t.shape()).collect();
    assert!(
        a.output_shapes(&refs)
            .unwrap_err()
            .to_string()
            .contains("anchor node 20")
    );
}

fn transient(attrs: Attrs) -> Arc<dyn Operator> {
    eel_stdlib::registry()
        .build("beam.transient", &attrs)
        .unwrap()
}

#[test]
fn a_suddenly_loaded_cantilever_settles_on_the_static_deflection() {
    // Tip load P from t = 0 on a 6-element cantilever: undamped (rho_inf = 1) the tip
    // oscillates about P L^3/(3EI) and overshoots to nearly twice it; damped it settles
    // on it.
    let (l, ei, m) = (1.0, 1.0, 1.0);
    let nodes = Tensor::new(
        [7, 3],
        (0..7)
            .flat_map(|i| [i as f64 * l / 6.0, 0.0, 0.0])
            .collect(),
    )
    .unwrap();
    let props = Tensor::vector(&[1e4, ei, 5.0, 2.0, m, 0.05]);
    let p = 0.3;
    let period = 2.0 * std::f64::consts::PI / 3.516;
    let steps = 50 * 40;
    let mut f = vec![0.0; (steps + 1) * 42];
    for k in 0..=steps {
        f[k * 42 + 36 + 2] = p;
    }
    let loads = Tensor::new([steps + 1, 7, 6], f).unwrap();
    let dt = Tensor::scalar(period / 40.0);
    let stat = p * l.powi(3) / (3.0 * ei);
    let attrs = || Attrs::new().with("fixed", Attr::Ints(vec![0]));
    let out = run(
        &transient(attrs().with("rho_inf", Attr::Float(1.0))),
        &[
            nodes.clone(),
            props.clone(),
            loads.clone(),
            dt.clone(),
            Tensor::vector(&[0.0, 0.0]),
        ],
    )
    .unwrap();
    let tip: Vec<f64> = (0..=steps)
        .map(|k| out[0].data()[k * 42 + 36 + 2])
        .collect();
    let mean = tip.iter().sum::<f64>() / tip.len() as f64;
    let max = tip.iter().fold(0.0f64, |a, &b| a.max(b));
    println!(
        "undamped: mean/static {}, max/static {}",
        mean / stat,
        max / stat
    );
    assert!(
        (mean / stat - 1.0).abs() < 0.01,
        "mean {mean} vs static {stat}"
    );
    assert!(
        max / stat > 1.8 && max / stat < 2.1,
        "overshoot {}",
        max / stat
    );
    let out = run(
        &transient(attrs()),
        &[nodes, props, loads, dt, Tensor::vector(&[0.01, 2.0])],
    )
    .unwrap();
    let end = out[0].data()[steps * 42 + 36 + 2];
    assert!(
        (end / stat - 1.0).abs() < 1e-8,
        "damped end {end} vs static {stat}"
    );
}

#[test]
fn transient_derivatives_match_finite_differences() {
    let (nodes, props) = skew_frame();
    let loads = Tensor::from_fn([7, 4, 6], |i| ((i * 37) % 17) as f64 / 17.0 - 0.45);
    let r = eel_stdlib::registry();
    for (rho, fixed) in [(0.8, vec![0]), (1.0, vec![0]), (0.5, vec![])] {
        let mut g = Graph::new();
        let ins: Vec<_> = [
            ("nodes", Shape::new(&[4, 3])),
            ("props", Shape::new(&[3, 6])),
            ("loads", Shape::new(&[7, 4, 6])),
            ("dt", Shape::scalar()),
            ("damping", Shape::new(&[2])),
        ]
        .into_iter()
        .map(|(n, s)| g.input(n, s).unwrap())
        .collect();
        let attrs = Attrs::new()
            .with("fixed", Attr::Ints(fixed.clone()))
            .with("rho_inf", Attr::Float(rho));
        let h = g.call(&r, "beam.transient", &attrs, &ins).unwrap();
        for (name, v) in ["d", "v", "a"].iter().zip(&h) {
            g.output(name, *v).unwrap();
        }
        let prog = g.compile().unwrap();
        let inputs = [
            nodes.clone(),
            props.clone(),
            loads.clone(),
            Tensor::scalar(0.1),
            Tensor::vector(&[0.2, 1.0]),
        ];
        // The time step, like the node coordinates, needs 2e-5 (1e-4 leaves 2e-5 of
        // truncation error).
        let steps = [2e-5, 2e-5, 1e-4, 2e-5, 6e-6];
        check_inputs(
            &prog,
            &inputs,
            &[0, 1, 2],
            &steps,
            &format!("transient, rho_inf {rho}, fixed {fixed:?}"),
        );
    }
}

#[test]
fn transient_bad_input_is_a_clear_error() {
    let (nodes, props) = skew_frame();
    let op = transient(Attrs::new());
    let ok = [
        nodes,
        props,
        Tensor::zeros([3, 4, 6]),
        Tensor::scalar(0.1),
        Tensor::vector(&[0.0, 0.0]),
    ];
    assert!(run(&op, &ok).is_ok());
    let mut bad = ok.to_vec();
    bad[3] = Tensor::scalar(-0.1);
    assert_eq!(
        run(&op, &bad).unwrap_err(),
        "beam.transient: the time step must be positive and finite, got -0.1"
    );
    let bad_loads = Shape::new(&[3, 5, 6]);
    let refs: Vec<&Shape> = vec![
        ok[0].shape(),
        ok[1].shape(),
        &bad_loads,
        ok[3].shape(),
        ok[4].shape(),
    ];
    assert!(
        op.output_shapes(&refs)
            .unwrap_err()
            .to_string()
            .contains("loads must have shape [steps + 1, 4, 6]")
    );
}
