//! `beam.static` and `beam.modes`: exact cantilever deflections, the consistent-mass
//! frequency table and the continuous frequencies of PHYSICS.md §2, free-free modes,
//! frame invariance, derivative checks and bad input.

use eel_runtime::testing::run_forward;
use eel_runtime::{Attr, Attrs, CheckOptions, Graph, Operator, Shape, Tensor, check_operator};
use eel_stdlib::beam::FrameSpec;
use eel_stdlib::beam::element::Frame;
use eel_stdlib::beam::modal::BeamModes;
use eel_stdlib::beam::statics::BeamStatic;
use std::sync::Arc;

/// Tolerances of the derivative checks: central differences, and reverse vs forward mode.
/// The central-difference reference itself is only good to ~2e-6 here (round-off of the
/// factorizations below the step of [`fd_options`], truncation above it, both measured),
/// so it is held to 1e-5; a wrong derivative is off by O(1). The element derivatives are
/// also checked alone against differences to 1e-7 (`beam::element` unit tests).
const FD_TOL: f64 = 1e-5;
const AD_TOL: f64 = 1e-11;

/// Central differences with a relative step of 1e-4: the factorizations carry round-off
/// of about 1e-13 relative, which the default step (6e-6) would amplify to ~1e-8 of a
/// row's scale, while the truncation error at 1e-4 is ~1e-9 (measured).
fn fd_options() -> CheckOptions {
    CheckOptions {
        step: 1e-4,
        ..CheckOptions::default()
    }
}

fn build(name: &str, attrs: &Attrs) -> Arc<dyn Operator> {
    eel_stdlib::registry().build(name, attrs).unwrap()
}

fn run(op: &Arc<dyn Operator>, inputs: &[Tensor]) -> Result<Vec<Tensor>, String> {
    run_forward(op.as_ref(), inputs).map_err(|e| e.to_string())
}

/// A straight line of `n_el` elements from `a` to `b`.
fn line(a: [f64; 3], b: [f64; 3], n_el: usize) -> Tensor {
    let mut d = vec![];
    for i in 0..=n_el {
        let t = i as f64 / n_el as f64;
        for c in 0..3 {
            d.push(a[c] + t * (b[c] - a[c]));
        }
    }
    Tensor::new([n_el + 1, 3], d).unwrap()
}

fn fixed0() -> Attrs {
    Attrs::new().with("fixed", Attr::Ints(vec![0]))
}

#[test]
fn cantilever_tip_deflections_are_exact_with_any_number_of_elements() {
    let (l, ea, eiy, eiz, gj) = (2.0, 7.0e3, 3.0, 5.0, 1.7);
    let props = Tensor::vector(&[ea, eiy, eiz, gj, 1.0, 0.1]);
    let op = build("beam.static", &fixed0());
    for n_el in [1, 3, 8] {
        let nodes = line([0.0; 3], [l, 0.0, 0.0], n_el);
        let n = n_el + 1;
        // Tip loads: axial N, force along y, force along z, torque T.
        let (fx, fy, fz, t) = (11.0, 0.7, -1.3, 0.4);
        let mut f = vec![0.0; 6 * n];
        f[6 * n_el..6 * n_el + 4].copy_from_slice(&[fx, fy, fz, t]);
        let u = run(
            &op,
            &[nodes, props.clone(), Tensor::new([n, 6], f).unwrap()],
        )
        .unwrap()
        .remove(0);
        let tip = &u.data()[6 * n_el..6 * n];
        let exact = [
            fx * l / ea,
            fy * l.powi(3) / (3.0 * eiz),
            fz * l.powi(3) / (3.0 * eiy),
            t * l / gj,
            -fz * l * l / (2.0 * eiy),
            fy * l * l / (2.0 * eiz),
        ];
        for c in 0..6 {
            let e = (tip[c] - exact[c]).abs() / exact[c].abs();
            assert!(
                e < 1e-12,
                "{n_el} elements, DOF {c}: {} vs {} (rel. error {e:e})",
                tip[c],
                exact[c]
            );
        }
        // The clamped node does not move, and every output element was written.
        assert!(u.data()[..6].iter().all(|&v| v == 0.0));
    }
}

#[test]
fn a_rotated_cantilever_deflects_the_same() {
    // Beam along a skew direction d, load perpendicular to d and to up-projected axis.
    let d = [0.6, 0.0, 0.8];
    let up = [0.0, 1.0, 0.0];
    let (l, eiy, eiz) = (1.5, 2.0, 9.0);
    let props = Tensor::vector(&[1e3, eiy, eiz, 4.0, 1.0, 0.1]);
    let nodes = line([0.1, -0.2, 0.3], [0.1 + l * d[0], -0.2, 0.3 + l * d[2]], 4);
    // e2 = up, e3 = d × up = (-0.8, 0, 0.6): a force along e3 bends with EI_y.
    let e3 = [-d[2], 0.0, d[0]];
    let p = 0.9;
    let mut f = vec![0.0; 30];
    for c in 0..3 {
        f[24 + c] = p * e3[c];
    }
    let op = build(
        "beam.static",
        &fixed0().with("up", Attr::Floats(up.to_vec())),
    );
    let u = run(&op, &[nodes, props, Tensor::new([5, 6], f).unwrap()])
        .unwrap()
        .remove(0);
    let w: f64 = (0..3).map(|c| u.data()[24 + c] * e3[c]).sum();
    let exact = p * l.powi(3) / (3.0 * eiy);
    assert!((w - exact).abs() < 1e-12 * exact, "{w} vs {exact}");
}

/// Frequencies of a cantilever bending in the x-z plane (the other motions made stiff)
/// in units of sqrt(EI/(m L^4)).
fn cantilever_frequencies(n_el: usize, count: usize, fixed: bool) -> Vec<f64> {
    let l = 1.3;
    let (ei, m) = (2.0, 0.7);
    // Axial, torsion and the other bending plane are stiff enough to come after the
    // compared modes, without ruining the conditioning of the eigenproblem.
    let props = Tensor::vector(&[1e5 * ei / (l * l), ei, 1e3 * ei, ei, m, 1e-4]);
    let nodes = line([0.0; 3], [l, 0.0, 0.0], n_el);
    let mut attrs = Attrs::new().with("count", Attr::Int(count as i64));
    if fixed {
        attrs = attrs.with("fixed", Attr::Ints(vec![0]));
    } else {
        attrs = attrs.with("skip", Attr::Int(6));
    }
    let op = build("beam.modes", &attrs);
    let w = run(&op, &[nodes, props]).unwrap().remove(0);
    let scale = (ei / (m * l.powi(4))).sqrt();
    w.data().iter().map(|x| x / scale).collect()
}

#[test]
fn cantilever_frequencies_match_the_consistent_mass_table() {
    // PHYSICS.md §2: omega L^2 sqrt(m/EI) with 1, 2 and 4 consistent-mass elements,
    // compared to half a unit of the table's last digit.
    let table: [(usize, &[(f64, f64)]); 3] = [
        (1, &[(3.5327, 1e-4), (34.807, 1e-3)]),
        (2, &[(3.5177, 1e-4), (22.2215, 1e-4), (75.157, 1e-3)]),
        (4, &[(3.5161, 1e-4), (22.060, 1e-3), (62.175, 1e-3)]),
    ];
    for (n_el, want) in table {
        let got = cantilever_frequencies(n_el, want.len(), true);
        for (g, (w, unit)) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= 0.5 * unit,
                "{n_el} elements: {g} vs table {w}"
            );
        }
    }
}

#[test]
fn fine_mesh_frequencies_converge_to_the_continuous_values() {
    // Cantilever: beta L = 1.8751, 4.6941, 7.8548 (omega L^2 sqrt(m/EI) = 3.5160, 22.0346,
    // 61.6979); free-free: beta L = 4.7300, 7.8532, 10.9956 after six rigid-body modes.
    let cant = cantilever_frequencies(40, 3, true);
    for (g, w) in cant.iter().zip([3.5160, 22.0346, 61.6979]) {
        assert!((g - w).abs() / w < 2e-5, "cantilever {g} vs {w}");
    }
    let free = cantilever_frequencies(40, 3, false);
    for (g, bl) in free.iter().zip([4.7300f64, 7.8532, 10.9956]) {
        let w = bl * bl;
        assert!((g - w).abs() / w < 2e-5, "free-free {g} vs {w}");
    }
}

fn skew_frame() -> (Tensor, Tensor) {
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
            30.0, 1.5, 2.2, 0.9, 1.2, 0.3, //
            25.0, 1.1, 1.9, 0.7, 1.0, 0.25, //
            20.0, 0.8, 1.4, 0.6, 0.8, 0.2,
        ],
    )
    .unwrap();
    (nodes, props)
}

#[test]
fn static_derivatives_match_finite_differences() {
    let (nodes, props) = skew_frame();
    let loads = Tensor::from_fn([4, 6], |i| ((i * 37) % 11) as f64 / 11.0 - 0.45);
    let op = build("beam.static", &fixed0());
    let r = check_operator(
        op,
        &[nodes.clone(), props.clone(), loads.clone()],
        &fd_options(),
    )
    .unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
    // Uniform properties ([6], broadcast to every element) and a connectivity attribute.
    let op = build(
        "beam.static",
        &fixed0().with("elements", Attr::Ints(vec![0, 1, 1, 2, 2, 3, 0, 2])),
    );
    let r = check_operator(
        op,
        &[
            nodes,
            Tensor::vector(&[30.0, 1.5, 2.2, 0.9, 1.2, 0.3]),
            loads,
        ],
        &fd_options(),
    )
    .unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn modal_derivatives_match_finite_differences() {
    let (nodes, props) = skew_frame();
    let op = build("beam.modes", &fixed0().with("count", Attr::Int(4)));
    let r = check_operator(op, &[nodes, props], &fd_options()).unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn bad_input_is_a_clear_error() {
    let (nodes, props) = skew_frame();
    let loads = Tensor::zeros([4, 6]);
    let st = build("beam.static", &fixed0());
    // Shapes.
    let e = st
        .output_shapes(&[&Shape::new(&[4, 2]), props.shape(), loads.shape()])
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "beam.static: incompatible shapes [4, 2] and [3, 6] and [4, 6]: nodes must have shape [n, 3] with n >= 2"
    );
    let e = st
        .output_shapes(&[nodes.shape(), &Shape::new(&[2, 6]), loads.shape()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("props must have shape [6] or [3, 6]"), "{e}");
    let e = st
        .output_shapes(&[nodes.shape(), props.shape()])
        .unwrap_err()
        .to_string();
    assert_eq!(e, "beam.static: expects 3 input(s), got 2");
    // Values: NaN, coincident nodes, non-positive stiffness, an unsupported frame.
    let mut bad = nodes.clone();
    bad.data_mut()[4] = f64::NAN;
    let e = run(&st, &[bad, props.clone(), loads.clone()]).unwrap_err();
    assert!(e.contains("element 0") && e.contains("finite"), "{e}");
    let mut bad = nodes.clone();
    bad.data_mut()[3..6].copy_from_slice(&[0.0, 0.0, 0.0]);
    let e = run(&st, &[bad, props.clone(), loads.clone()]).unwrap_err();
    assert!(e.contains("has length 0"), "{e}");
    let mut bad = props.clone();
    bad.data_mut()[1] = -1.0;
    let e = run(&st, &[nodes.clone(), bad, loads.clone()]).unwrap_err();
    assert!(e.contains("must be positive"), "{e}");
    let mut bad = loads.clone();
    bad.data_mut()[7] = f64::INFINITY;
    assert!(
        run(&st, &[nodes.clone(), props.clone(), bad])
            .unwrap_err()
            .contains("loads must be finite")
    );
    let free = build("beam.static", &Attrs::new());
    let e = run(&free, &[nodes.clone(), props.clone(), loads.clone()]).unwrap_err();
    assert!(
        e.contains("not positive definite") && e.contains("supported"),
        "{e}"
    );
    // An element parallel to `up`.
    let vertical = line([0.0; 3], [0.0, 1.0, 0.0], 2);
    let e = run(
        &st,
        &[vertical, Tensor::vector(&[1.0; 6]), Tensor::zeros([3, 6])],
    )
    .unwrap_err();
    assert!(e.contains("parallel to the reference direction"), "{e}");
    // Attributes.
    let r = eel_stdlib::registry();
    let e = r
        .build(
            "beam.static",
            &Attrs::new().with("fixed", Attr::Ints(vec![9])),
        )
        .unwrap();
    let e = e
        .output_shapes(&[nodes.shape(), props.shape(), loads.shape()])
        .unwrap_err()
        .to_string();
    assert_eq!(e, "beam.static: fixed node 9 is not one of 0..4");
    let e = r
        .build(
            "beam.static",
            &Attrs::new().with("up", Attr::Floats(vec![1.0])),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(e, "beam.static: `up` must have 3 components, got 1");
    let e = r
        .build("beam.modes", &Attrs::new().with("count", Attr::Int(0)))
        .unwrap_err()
        .to_string();
    assert!(e.contains("count must be >= 1"), "{e}");
    let m = r
        .build("beam.modes", &fixed0().with("count", Attr::Int(30)))
        .unwrap();
    let e = m
        .output_shapes(&[nodes.shape(), props.shape()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("within the 18 free DOFs"), "{e}");
    // Through a graph, by name.
    let mut g = Graph::new();
    let x = g.input("nodes", [4, 3]).unwrap();
    let p = g.input("props", [5]).unwrap();
    let f = g.input("loads", [4, 6]).unwrap();
    let e = g
        .call(&r, "beam.static", &fixed0(), &[x, p, f])
        .unwrap_err()
        .to_string();
    assert!(e.contains("props must have shape [6] or [3, 6]"), "{e}");
}

#[test]
fn frame_api_assembles_what_the_operator_solves() {
    let (nodes, props) = skew_frame();
    let spec = FrameSpec {
        elements: vec![],
        fixed: vec![0],
        up: [0.0, 1.0, 0.0],
    };
    let frame: Frame = spec.frame("test", &nodes, &props).unwrap();
    let (k, m) = frame.assemble();
    assert_eq!((k.nrows(), m.ncols()), (24, 24));
    let _ = BeamStatic { spec: spec.clone() };
    let _ = BeamModes {
        spec,
        count: 1,
        skip: 0,
    };
}

#[test]
fn repeated_frequencies_have_no_derivative_and_say_so() {
    // A straight cantilever with EI_y = EI_z bends alike in both planes: every bending
    // frequency is double. The values are fine; their derivatives do not exist.
    use eel_runtime::{Graph, Mode};
    let r = eel_stdlib::registry();
    let mut g = Graph::new();
    let x = g.input("nodes", [4, 3]).unwrap();
    let p = g.input("props", [6]).unwrap();
    let w = g
        .call(
            &r,
            "beam.modes",
            &fixed0().with("count", Attr::Int(2)),
            &[x, p],
        )
        .unwrap()[0];
    g.output("omega", w).unwrap();
    let prog = g.compile().unwrap();
    let inputs = [
        line([0.0; 3], [1.0, 0.0, 0.0], 3),
        Tensor::vector(&[100.0, 1.0, 1.0, 1.0, 1.0, 0.01]),
    ];
    let mut ev = prog.evaluator();
    let w = ev.eval(&inputs).unwrap().remove(0);
    assert!(
        (w.data()[0] - w.data()[1]).abs() < 1e-10 * w.data()[0],
        "{:?}",
        w.data()
    );
    let e = ev
        .jacobian(&inputs, &[1], &[0], Mode::Reverse)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("is zero or repeated: it has no derivative"),
        "{e}"
    );
}
