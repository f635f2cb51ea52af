//! `beam.body_displacements`: rigid-body motions of the beam move every body point
//! rigidly (exactly), points follow the interpolated bending, derivative checks, bad input.

use eel_runtime::testing::run_forward;
use eel_runtime::{Attrs, CheckOptions, Operator, Shape, Tensor, check_operator};
use std::sync::Arc;

/// Derivative-check tolerances (central differences, reverse vs forward mode).
const FD_TOL: f64 = 1e-6;
const AD_TOL: f64 = 1e-11;

fn op() -> Arc<dyn Operator> {
    eel_stdlib::registry()
        .build("beam.body_displacements", &Attrs::new())
        .unwrap()
}

fn run(inputs: &[Tensor]) -> Result<Tensor, String> {
    run_forward(op().as_ref(), inputs)
        .map(|mut o| o.remove(0))
        .map_err(|e| e.to_string())
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn bent_line() -> Tensor {
    Tensor::new(
        [4, 3],
        vec![0.0, 0.0, 0.0, 1.0, 0.1, 0.0, 2.0, 0.0, 0.2, 3.1, -0.1, 0.1],
    )
    .unwrap()
}

/// Body points around the line, some beyond its ends.
fn points() -> Tensor {
    let p = [
        [0.3, 0.4, -0.2],
        [1.4, -0.3, 0.25],
        [2.2, 0.35, 0.5],
        [2.9, 0.1, -0.3],
        [-0.4, 0.2, 0.1],
        [3.6, -0.2, 0.3],
    ];
    Tensor::new([6, 3], p.iter().flatten().copied().collect()).unwrap()
}

#[test]
fn rigid_motions_of_the_beam_move_the_body_rigidly() {
    let nodes = bent_line();
    let pts = points();
    // Step 0: a translation; step 1: a small rotation about an axis through c.
    let t = [0.1, -0.2, 0.3];
    let w = [0.02, -0.03, 0.05];
    let c = [0.5, 0.1, -0.2];
    let mut d = vec![0.0; 2 * 4 * 6];
    for i in 0..4 {
        d[6 * i..6 * i + 3].copy_from_slice(&t);
        let x = &nodes.data()[3 * i..3 * i + 3];
        let u = cross(w, [x[0] - c[0], x[1] - c[1], x[2] - c[2]]);
        d[24 + 6 * i..24 + 6 * i + 3].copy_from_slice(&u);
        d[24 + 6 * i + 3..24 + 6 * i + 6].copy_from_slice(&w);
    }
    let u = run(&[nodes, pts.clone(), Tensor::new([2, 4, 6], d).unwrap()]).unwrap();
    for j in 0..6 {
        let x = &pts.data()[3 * j..3 * j + 3];
        let rot = cross(w, [x[0] - c[0], x[1] - c[1], x[2] - c[2]]);
        for i in 0..3 {
            assert!(
                (u.data()[3 * j + i] - t[i]).abs() < 1e-15,
                "point {j} translation"
            );
            assert!(
                (u.data()[18 + 3 * j + i] - rot[i]).abs() < 1e-15,
                "point {j} rotation"
            );
        }
    }
}

#[test]
fn a_point_on_the_center_line_follows_the_interpolated_translation() {
    let nodes = Tensor::new([3, 3], vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).unwrap();
    // A point at x = 1.25 on the line, one off it at y = 0.2.
    let pts = Tensor::new([2, 3], vec![1.25, 0.0, 0.0, 1.25, 0.2, 0.0]).unwrap();
    let mut d = vec![0.0; 18];
    d[6 + 2] = 0.04; // node 1 moves along z
    d[12 + 2] = 0.08; // node 2 too
    d[6 + 3] = 0.1; // and node 1 twists about x
    let u = run(&[nodes, pts, Tensor::new([1, 3, 6], d).unwrap()]).unwrap();
    let w = 0.75 * 0.04 + 0.25 * 0.08;
    assert!((u.data()[2] - w).abs() < 1e-15);
    // Twist theta_x = 0.075 at s = 0.25: the offset point moves by theta × (0, 0.2, 0).
    assert!(
        (u.data()[5] - (w + 0.075 * 0.2)).abs() < 1e-15,
        "{:?}",
        u.data()
    );
}

#[test]
fn body_displacement_derivatives_match_finite_differences() {
    let d = Tensor::from_fn([3, 4, 6], |i| ((i * 29) % 13) as f64 / 13.0 * 0.1 - 0.05);
    let r = check_operator(op(), &[bent_line(), points(), d], &CheckOptions::default()).unwrap();
    println!("{r}");
    r.verify_both_modes(FD_TOL, AD_TOL).unwrap();
}

#[test]
fn bad_input_is_a_clear_error() {
    let o = op();
    let e = o
        .output_shapes(&[
            &Shape::new(&[4, 3]),
            &Shape::new(&[6, 2]),
            &Shape::new(&[3, 4, 6]),
        ])
        .unwrap_err()
        .to_string();
    assert!(e.contains("points must have shape [p, 3]"), "{e}");
    let e = o
        .output_shapes(&[
            &Shape::new(&[4, 3]),
            &Shape::new(&[6, 3]),
            &Shape::new(&[3, 5, 6]),
        ])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("displacement must have shape [steps, 4, 6]"),
        "{e}"
    );
    let mut n = bent_line();
    n.data_mut()[3..6].copy_from_slice(&[0.0, 0.0, 0.0]);
    let e = run(&[n, points(), Tensor::zeros([1, 4, 6])]).unwrap_err();
    assert_eq!(e, "beam.body_displacements: nodes 0 and 1 coincide");
    let mut p = points();
    p.data_mut()[0] = f64::NAN;
    assert!(
        run(&[bent_line(), p, Tensor::zeros([1, 4, 6])])
            .unwrap_err()
            .contains("points must be finite")
    );
}
