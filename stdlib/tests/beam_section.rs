//! `beam.section`, `beam.actuator_loads` and `beam.power`: a composite rectangle against
//! the hand calculation, a fine ellipse against the closed forms (area, Saint-Venant
//! torsion, semi-ellipse chamber), derivative checks, and bad input.

use eel_runtime::testing::run_forward;
use eel_runtime::{Attr, Attrs, CheckOptions, Operator, Shape, Tensor, check_operator};
use std::f64::consts::PI;
use std::sync::Arc;

/// Derivative-check tolerances: central differences, reverse vs forward mode.
const FD_TOL: f64 = 1e-6;
const AD_TOL: f64 = 1e-11;

fn build(name: &str, attrs: &Attrs) -> Arc<dyn Operator> {
    eel_stdlib::registry().build(name, attrs).unwrap()
}

fn run(op: &Arc<dyn Operator>, inputs: &[Tensor]) -> Result<Vec<Tensor>, String> {
    run_forward(op.as_ref(), inputs).map_err(|e| e.to_string())
}

/// Silicone E = 0.6 MPa, nu = 0.49, rho = 1100; FR4 E = 24 GPa, nu = 0.12, rho = 1850,
/// 0.381 mm thick (PHYSICS.md §2).
fn materials() -> Tensor {
    Tensor::vector(&[0.6e6, 0.49, 1100.0, 24e9, 0.12, 1850.0, 0.381e-3])
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn composite_rectangle_matches_the_hand_calculation() {
    // Width b along z, height h along y, centered at (y0, 0), counter-clockwise in (y, z)
    // but given clockwise here: orientation must not matter.
    let (b, h, y0) = (0.04, 0.067, 0.003);
    let pts = [
        [y0 - h / 2.0, -b / 2.0],
        [y0 - h / 2.0, b / 2.0],
        [y0 + h / 2.0, b / 2.0],
        [y0 + h / 2.0, -b / 2.0],
    ];
    let [es, nus, rs, ep, nup, rp, t] = [0.6e6, 0.49, 1100.0, 24e9, 0.12, 1850.0, 0.381e-3];
    let out = run(
        &build("beam.section", &Attrs::new()),
        &[
            Tensor::new([4, 2], pts.iter().flatten().copied().collect()).unwrap(),
            materials(),
        ],
    )
    .unwrap();
    let (p, c) = (out[0].data(), out[1].data());
    // Hand calculation: the plate (t × h at z = 0) replaces the silicone it overlaps.
    let ea = es * b * h + (ep - es) * h * t;
    let eiy = es * h * b.powi(3) / 12.0 + (ep - es) * h * t.powi(3) / 12.0;
    // About the neutral axis y = y0 (both parts are centered there).
    let eiz = es * b * h.powi(3) / 12.0 + (ep - es) * t * h.powi(3) / 12.0;
    let rho_a = rs * b * h + (rp - rs) * h * t;
    let rho_j = rs * b * h * (b * b + h * h) / 12.0 + (rp - rs) * h * t * (t * t + h * h) / 12.0;
    // Torsion: Saint-Venant's estimate for the silicone, plus the plate's h t^3/3.
    let gs = es / (2.0 * (1.0 + nus));
    let gp = ep / (2.0 * (1.0 + nup));
    let gj = gs * (b * h).powi(4) / (4.0 * PI * PI * b * h * (b * b + h * h) / 12.0)
        + (gp - gs) * h * t.powi(3) / 3.0;
    for (i, (got, want)) in p.iter().zip([ea, eiy, eiz, gj, rho_a, rho_j]).enumerate() {
        assert!(rel(*got, want) < 1e-12, "property {i}: {got} vs {want}");
    }
    // Chamber side z > 0: area b h / 2, centroid at b/4.
    assert!(
        rel(c[0], b * h / 2.0) < 1e-12 && rel(c[1], b / 4.0) < 1e-12,
        "{c:?}"
    );
}

fn ellipse(a: f64, b: f64, m: usize, y0: f64, wobble: f64) -> Vec<f64> {
    (0..m)
        .flat_map(|i| {
            // Offset by half a step so that no point lies on z = 0.
            let t = 2.0 * PI * (i as f64 + 0.5) / m as f64;
            let r = 1.0 + wobble * (3.0 * t).sin();
            [y0 + a * r * t.cos(), b * r * t.sin()]
        })
        .collect()
}

#[test]
fn a_fine_ellipse_matches_the_closed_forms() {
    // Semi-axes a (height) and b (half-width), without plate: A = pi a b,
    // I_y = pi a b^3/4, J = pi a^3 b^3/(a^2 + b^2) (Saint-Venant, exact for an ellipse),
    // chamber A_half = pi a b/2 at zbar = 4 b/(3 pi). The polygon's error is O(1/m^2).
    let (a, b, m) = (0.0335, 0.020, 4000);
    let mat = Tensor::vector(&[1.0, 0.5, 1.0, 1.0, 0.5, 1.0, 0.0]);
    let out = run(
        &build("beam.section", &Attrs::new()),
        &[
            Tensor::new([m, 2], ellipse(a, b, m, 0.0, 0.0)).unwrap(),
            mat,
        ],
    )
    .unwrap();
    let (p, c) = (out[0].data(), out[1].data());
    let area = PI * a * b;
    let g = 1.0 / 3.0;
    let checks = [
        ("EA", p[0], area),
        ("EI_y", p[1], PI * a * b.powi(3) / 4.0),
        ("EI_z", p[2], PI * a.powi(3) * b / 4.0),
        ("GJ", p[3], g * PI * a.powi(3) * b.powi(3) / (a * a + b * b)),
        ("rho_A", p[4], area),
        ("A_half", c[0], area / 2.0),
        ("zbar", c[1], 4.0 * b / (3.0 * PI)),
    ];
    for (name, got, want) in checks {
        assert!(rel(got, want) < 1e-5, "{name}: {got} vs {want}");
    }
    // PHYSICS.md's semi-ellipse estimate for the robot: A_half ~ 1.05e-3 m^2,
    // zbar ~ 8.5 mm, so M_max = 2 p A_half zbar.
    assert!(
        (c[0] - 1.05e-3).abs() < 0.01e-3 && (c[1] - 8.5e-3).abs() < 0.05e-3,
        "{c:?}"
    );
}

#[test]
fn section_derivatives_match_finite_differences() {
    // Two wobbly, shifted sections in one batch; SI-like magnitudes would make the FD
    // steps meaningless, so lengths are in decimetres here.
    let mut pts = ellipse(0.335, 0.2, 16, 0.02, 0.05);
    pts.extend(ellipse(0.3, 0.25, 16, -0.03, 0.08));
    let pts = Tensor::new([2, 16, 2], pts).unwrap();
    let mat = Tensor::vector(&[1.0, 0.45, 1.1, 40.0, 0.12, 1.85, 0.0381]);
    let r = check_operator(
        build("beam.section", &Attrs::new()),
        &[pts, mat],
        &CheckOptions::default(),
    )
    .unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn actuator_loads_are_equal_and_opposite_travelling_moments() {
    let attrs = Attrs::new()
        .with("nodes", Attr::Int(6))
        .with("modules", Attr::Ints(vec![0, 2, 3, 5]))
        .with("steps", Attr::Int(8));
    let op = build("beam.actuator_loads", &attrs);
    let f = run(&op, &[Tensor::vector(&[2.0, 3.0])]).unwrap().remove(0);
    assert_eq!(f.dims(), &[8, 6, 6]);
    let phi = 2.0 * PI / 3.0;
    for n in 0..8 {
        let at = |node: usize, c: usize| f.data()[n * 36 + 6 * node + c];
        let t = 2.0 * PI * n as f64 / 8.0;
        assert!((at(2, 4) - 2.0 * t.cos()).abs() < 1e-15);
        assert!((at(0, 4) + 2.0 * t.cos()).abs() < 1e-15);
        assert!((at(5, 4) - 3.0 * (t - phi).cos()).abs() < 1e-15);
        // Only y-moments; no net moment.
        let net: f64 = (0..6).map(|i| at(i, 4)).sum();
        assert!(net.abs() < 1e-15);
        for i in 0..6 {
            for c in [0, 1, 2, 3, 5] {
                assert_eq!(at(i, c), 0.0);
            }
        }
    }
    let r = check_operator(op, &[Tensor::vector(&[2.0, 3.0])], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn actuator_phases_set_each_modules_lag() {
    let attrs = |phases: Vec<f64>| {
        Attrs::new()
            .with("nodes", Attr::Int(6))
            .with("modules", Attr::Ints(vec![0, 2, 3, 5]))
            .with("steps", Attr::Int(8))
            .with("phases", Attr::Floats(phases))
    };
    // The default wave is phases [0, 2π/3].
    let amp = [Tensor::vector(&[2.0, 3.0])];
    let wave = run(&build("beam.actuator_loads", &attrs(vec![])), &amp).unwrap();
    let same = run(
        &build("beam.actuator_loads", &attrs(vec![0.0, 2.0 * PI / 3.0])),
        &amp,
    )
    .unwrap();
    assert_eq!(wave[0].data(), same[0].data());
    // The second module in phase with the first, then leading it by a quarter period.
    for (lag, label) in [(0.0, "in phase"), (-PI / 2.0, "leading")] {
        let op = build("beam.actuator_loads", &attrs(vec![0.0, lag]));
        let f = run(&op, &amp).unwrap().remove(0);
        for n in 0..8 {
            let t = 2.0 * PI * n as f64 / 8.0;
            let m = f.data()[n * 36 + 6 * 5 + 4];
            assert!(
                (m - 3.0 * (t - lag).cos()).abs() < 1e-15,
                "{label}: step {n}"
            );
        }
        let r = check_operator(op, &amp, &CheckOptions::default()).unwrap();
        r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
    }
    // One lag per module, finite.
    let e = eel_stdlib::registry()
        .build("beam.actuator_loads", &attrs(vec![0.0]))
        .unwrap_err();
    assert!(e.to_string().contains("one lag per module (2)"), "{e}");
    let e = eel_stdlib::registry()
        .build("beam.actuator_loads", &attrs(vec![0.0, f64::NAN]))
        .unwrap_err();
    assert!(e.to_string().contains("finite"), "{e}");
}

/// The lags as the second input: the same loads as the attribute `phases` (bit for bit),
/// the moment `M_i cos(2π n/steps - φ_i)` at a lag the attributes cannot express per call,
/// derivatives with respect to amplitudes and lags (central differences within 1e-6,
/// forward/reverse and dot-product within 1e-11), and the two ways of giving the lags
/// together refused.
#[test]
fn actuator_lags_as_an_input_vary_and_differentiate() {
    let base = || {
        Attrs::new()
            .with("nodes", Attr::Int(7))
            .with("modules", Attr::Ints(vec![0, 2, 3, 5, 4, 6]))
            .with("steps", Attr::Int(9))
    };
    let amp = Tensor::vector(&[2.0, -3.0, 1.5]);
    let lags = Tensor::vector(&[0.3, 2.0, 4.4]);
    let op = build("beam.actuator_loads", &base());
    let by_input = run(&op, &[amp.clone(), lags.clone()]).unwrap();
    let by_attr = run(
        &build(
            "beam.actuator_loads",
            &base().with("phases", Attr::Floats(lags.data().to_vec())),
        ),
        std::slice::from_ref(&amp),
    )
    .unwrap();
    assert_eq!(by_input[0].data(), by_attr[0].data());
    for n in 0..9 {
        let t = 2.0 * PI * n as f64 / 9.0;
        // Module 2 joins nodes 4 and 6: +m at node 6, -m at node 4 (y-moment).
        let m = by_input[0].data()[n * 42 + 6 * 6 + 4];
        assert!((m - 1.5 * (t - 4.4).cos()).abs() < 1e-15, "step {n}");
    }
    let r = check_operator(op, &[amp.clone(), lags.clone()], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
    // The lag derivative by hand at one entry: d m_2(n = 1) / d φ_2 = M_2 sin(θ).
    let h = 1e-6;
    let mut up = lags.clone();
    up.data_mut()[2] += h;
    let mut down = lags.clone();
    down.data_mut()[2] -= h;
    let op = build("beam.actuator_loads", &base());
    let f = |l: &Tensor| run(&op, &[amp.clone(), l.clone()]).unwrap()[0].data()[42 + 6 * 6 + 4];
    let fd = (f(&up) - f(&down)) / (2.0 * h);
    let exact = 1.5 * (2.0 * PI / 9.0 - 4.4).sin();
    assert!((fd - exact).abs() < 1e-8, "{fd} vs {exact}");
    // Both ways at once, and a wrong shape.
    let twice = build(
        "beam.actuator_loads",
        &base().with("phases", Attr::Floats(vec![0.0, 1.0, 2.0])),
    );
    let e = twice
        .output_shapes(&[&Shape::new(&[3]), &Shape::new(&[3])])
        .unwrap_err()
        .to_string();
    assert!(e.contains("given twice"), "{e}");
    let op = build("beam.actuator_loads", &base());
    let e = op
        .output_shapes(&[&Shape::new(&[3]), &Shape::new(&[2])])
        .unwrap_err()
        .to_string();
    assert!(e.contains("lags must have shape [3]"), "{e}");
    let mut bad = lags.clone();
    bad.data_mut()[0] = f64::NAN;
    assert!(run(&op, &[amp, bad]).unwrap_err().contains("lags"));
}

#[test]
fn power_is_load_times_velocity_and_has_exact_derivatives() {
    let f = Tensor::from_fn([5, 3, 6], |i| ((i * 13) % 7) as f64 - 3.0);
    let v = Tensor::from_fn([5, 3, 6], |i| ((i * 5) % 11) as f64 / 11.0 - 0.5);
    let op = build("beam.power", &Attrs::new());
    let out = run(&op, &[f.clone(), v.clone()]).unwrap();
    let hist: Vec<f64> = (0..5)
        .map(|n| {
            (0..18)
                .map(|j| f.data()[n * 18 + j] * v.data()[n * 18 + j])
                .sum()
        })
        .collect();
    assert_eq!(out[1].data(), &hist[..]);
    assert!((out[0].item().unwrap() - hist.iter().sum::<f64>() / 5.0).abs() < 1e-15);
    let r = check_operator(op, &[f, v], &CheckOptions::default()).unwrap();
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn bad_input_is_a_clear_error() {
    let r = eel_stdlib::registry();
    let sec = build("beam.section", &Attrs::new());
    let e = sec
        .output_shapes(&[&Shape::new(&[5, 3]), &Shape::new(&[7])])
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "beam.section: incompatible shapes [5, 3] and [7]: points must have shape [m, 2] or [sections, m, 2] (y, z)"
    );
    let e = sec
        .output_shapes(&[&Shape::new(&[5, 2]), &Shape::new(&[6])])
        .unwrap_err()
        .to_string();
    assert!(e.contains("materials must have shape [7]"), "{e}");
    // A section entirely on one side of its center plane.
    let above = Tensor::new([3, 2], vec![0.0, 0.1, 1.0, 0.1, 0.5, 0.5]).unwrap();
    let e = run(&sec, &[above, materials()]).unwrap_err();
    assert!(
        e.contains("section 0") && e.contains("does not cross its center plane"),
        "{e}"
    );
    let mut nan = Tensor::new([4, 2], ellipse(1.0, 1.0, 4, 0.0, 0.0)).unwrap();
    nan.data_mut()[3] = f64::NAN;
    assert!(
        run(&sec, &[nan, materials()])
            .unwrap_err()
            .contains("points must be finite")
    );
    let mut m = materials();
    m.data_mut()[0] = -1.0;
    let ok = Tensor::new([4, 2], ellipse(1.0, 1.0, 4, 0.0, 0.0)).unwrap();
    assert!(
        run(&sec, &[ok, m])
            .unwrap_err()
            .contains("must be finite with E > 0")
    );
    // Actuator attributes.
    let e = r
        .build(
            "beam.actuator_loads",
            &Attrs::new()
                .with("nodes", Attr::Int(4))
                .with("modules", Attr::Ints(vec![0, 7])),
        )
        .unwrap_err()
        .to_string();
    assert_eq!(
        e,
        "beam.actuator_loads: module (0, 7) must join two distinct nodes of 0..4"
    );
    let e = r
        .build(
            "beam.actuator_loads",
            &Attrs::new().with("nodes", Attr::Int(4)),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing required attribute `modules`"), "{e}");
    let op = r
        .build(
            "beam.actuator_loads",
            &Attrs::new()
                .with("nodes", Attr::Int(4))
                .with("modules", Attr::Ints(vec![0, 1])),
        )
        .unwrap();
    assert!(
        op.output_shapes(&[&Shape::new(&[2])])
            .unwrap_err()
            .to_string()
            .contains("amplitudes must have shape [1]")
    );
    assert_eq!(
        run(&op, &[Tensor::vector(&[f64::NAN])]).unwrap_err(),
        "beam.actuator_loads: amplitudes must be finite (got NaN or infinity)"
    );
    let p = build("beam.power", &Attrs::new());
    let mut v = Tensor::zeros([4, 3, 6]);
    v.data_mut()[7] = f64::INFINITY;
    assert!(
        run(&p, &[Tensor::zeros([4, 3, 6]), v])
            .unwrap_err()
            .contains("velocity must be finite")
    );
    let e = p
        .output_shapes(&[&Shape::new(&[4, 3, 6]), &Shape::new(&[4, 2, 6])])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("loads and velocity must both have shape [steps, n, 6]"),
        "{e}"
    );
}
