//! The panel method through the language: `models/panel/wing.eel` compiles, its lift
//! equals the direct solver's, and its derivative with respect to the speed is exact
//! (lift ∝ U²).

use eel::Tensor;
use eel_stdlib::panel::{mesh, solver};

fn wing() -> mesh::Mesh {
    let alpha = 4f64.to_radians();
    mesh::wing(1.0, 4.0, 0.12, 48, 17).map(|p| {
        let (s, c) = alpha.sin_cos();
        [c * p[0] - s * p[2], p[1], s * p[0] + c * p[2]]
    })
}

#[test]
fn wing_model_lift_and_its_speed_derivative() {
    let m = wing();
    let mut model = eel::compile_file("models/panel/wing.eel").unwrap();
    model
        .set_param("nodes", Tensor::new([49, 17, 3], m.nodes.clone()).unwrap())
        .unwrap();
    let mut ev = model.program.evaluator();
    let design = vec![Tensor::scalar(2.0)];
    let g = model
        .gradients(&mut ev, &design, eel::Mode::Reverse)
        .unwrap();
    let lift = -g.values.objective.unwrap();
    // The direct solver on the same mesh.
    let cfg = solver::Config {
        lifting: true,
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
    };
    let zeros = vec![0.0; m.nodes.len()];
    let p = solver::Problem {
        ni: 48,
        nj: 17,
        steps: 1,
        nodes: &m.nodes,
        vel: &zeros,
        speed: 2.0,
        dt: 1.0,
        f_inv: 1.0,
        f_fric: 1.0,
    };
    let sol = solver::solve(&cfg, &p, false, false).unwrap();
    assert!(
        (lift - sol.force[0][2]).abs() <= 1e-12 * lift.abs(),
        "{lift} vs {:?}",
        sol.force[0]
    );
    assert_eq!(g.values.reports[0].data(), &sol.force[0][..]);
    // Potential flow without friction: L ∝ U², so dL/dU = 2 L / U.
    let dlift = -g.objective.unwrap()[0].data()[0];
    let speed = 2.0;
    let exact = 2.0 * lift / speed;
    assert!(
        (dlift - exact).abs() <= 1e-9 * exact,
        "dL/dU = {dlift}, 2 L / U = {exact}"
    );
}
