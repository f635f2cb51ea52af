//! The static method end to end (`models/eel/static*.eel`, docs/eel-static.md): the FEM
//! mesh follows the design (exactly the mesh file's nodes on the baseline, through both
//! mesh maps), the calibrated thrust factor trims the baseline and is the one the models
//! use, and the static model's adjoint gradient matches central differences along a
//! direction (every FEM, geometry and panel derivative in one chain).
//!
//! One evaluation takes about 20 s in release mode (the FEM module solve dominates).

mod robot_common;

use eel::runtime::{Mode, Tensor};
use robot_common::{compile, param, report};

#[test]
fn the_static_calibration_trims_the_baseline_on_the_unmoved_mesh() {
    let cal = compile("static_calibration.eel");
    let mut ev = cal.program.evaluator();
    let out = cal.evaluate(&mut ev, &[]).unwrap();
    let get = |l: &str| report(&cal, &out, l).data()[0];
    let k = get("inviscid_scale");
    let (fp, ff) = (get("robot.pressure_force"), get("robot.friction_force"));
    eprintln!("static inviscid_scale = {k:.6}, F_p = {fp:.4e} N, F_f = {ff:.4e} N");
    assert!(fp > 0.0 && ff < 0.0, "thrust {fp}, friction {ff}");
    assert!(k >= 1.0 && k.is_finite());
    // The real mesh's round trip through the volume (geometry.embed on the baseline's
    // control points): < 1e-9 m for every node, inside or outside the rounded body.
    let trip = get("embed_round_trip");
    assert!(trip < 1e-9, "embed round trip {trip:e} m");
    // The model's FEM nodes: its height 6.672 cm is the baseline's rounded to 4 digits
    // (2.3e-5 relative), which stretches the 66.7 mm tall mesh by 7.7e-7 m.
    let motion = get("robot.mesh_motion");
    assert!(motion < 1e-6, "mesh motion at the baseline {motion:e} m");
    // The work surrogate is positive, the bending angle of the module plausible (4.3 deg
    // at 22.6 kPa with the updated materials).
    assert!(get("robot.work") > 0.0);
    let angle = get("robot.angle").abs();
    assert!(angle > 0.05 && angle < 0.1, "bending angle {angle} rad");
    for m in ["static.eel", "static_control.eel"] {
        let used = param(&compile(m), "inviscid_scale");
        assert!(
            (used - k).abs() <= 1e-3 * k,
            "{m} uses inviscid_scale = {used}, the calibration gives {k:.5}: rerun `eelc run models/eel/static_calibration.eel`"
        );
    }
}

#[test]
fn the_static_model_gradient_matches_central_differences_along_a_direction() {
    let model = compile("static.eel");
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    let g = model.gradients(&mut ev, &design, Mode::Reverse).unwrap();
    let power = report(&model, &g.values, "robot.power").data()[0];
    let cot = g.values.objective.unwrap();
    assert!(power > 0.0 && (cot - power / 0.3).abs() <= 1e-12 * cot);
    // A direction touching every design variable, scaled to each one's size.
    let dir: Vec<Tensor> = design
        .iter()
        .enumerate()
        .map(|(i, t)| {
            Tensor::new(
                t.shape().clone(),
                t.data()
                    .iter()
                    .enumerate()
                    .map(|(j, x)| (0.3 + 0.17 * ((3 * i + j) % 5) as f64) * x.abs().max(0.1))
                    .collect(),
            )
            .unwrap()
        })
        .collect();
    let dot = |grad: &[Tensor]| -> f64 {
        grad.iter()
            .zip(&dir)
            .map(|(a, b)| {
                a.data()
                    .iter()
                    .zip(b.data())
                    .map(|(x, y)| x * y)
                    .sum::<f64>()
            })
            .sum()
    };
    let exact_f = dot(g.objective.as_ref().unwrap());
    let exact_c = dot(&g.constraints[0]);
    let h = 1e-4;
    let mut at = |s: f64| -> (f64, f64) {
        let x: Vec<Tensor> = design
            .iter()
            .zip(&dir)
            .map(|(a, d)| {
                let v = a
                    .data()
                    .iter()
                    .zip(d.data())
                    .map(|(x, y)| x + s * y)
                    .collect();
                Tensor::new(a.shape().clone(), v).unwrap()
            })
            .collect();
        let out = model.evaluate(&mut ev, &x).unwrap();
        (out.objective.unwrap(), out.constraints[0].data()[0])
    };
    let (fp, cp) = at(h);
    let (fm, cm) = at(-h);
    let fd_f = (fp - fm) / (2.0 * h);
    let fd_c = (cp - cm) / (2.0 * h);
    let ef = (fd_f - exact_f).abs() / exact_f.abs();
    let ec = (fd_c - exact_c).abs() / exact_c.abs();
    eprintln!(
        "objective: adjoint {exact_f:.8e}, fd {fd_f:.8e} ({ef:.2e}); constraint: adjoint {exact_c:.8e}, fd {fd_c:.8e} ({ec:.2e})"
    );
    // Central differences with a relative step 1e-4: truncation O(h^2) ~ 1e-8, the FEM's
    // and the panel method's solve tolerances ~ 1e-10 / h; stated tolerance 1e-5.
    assert!(
        ef <= 1e-5 && ec <= 1e-5,
        "objective {ef:e}, constraint {ec:e}"
    );
}
