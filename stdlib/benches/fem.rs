//! The actuator module at 20 kPa (issue 9's figures): mesh load, Newton history, solve
//! time, the adjoint of the bending angle (one transposed solve with the converged
//! tangent) and its cost relative to the forward solve, assembly rate with 1 and 2
//! threads, a finite-difference check of the adjoint (pressure and a random node
//! perturbation), and a VTK file of the deformed module.
//!
//! `cargo bench -p eel-stdlib --bench fem` (set `FEM_PRESSURE` to change the pressure).

use eel_stdlib::fem::ops::{Element, MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::solid::Stats;
use eel_stdlib::fem::{FemSolve, NewtonSettings, vtk};
use std::path::Path;
use std::time::Instant;

fn lame(e: f64, nu: f64) -> (f64, f64) {
    (
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    )
}

/// The module's configuration (PHYSICS.md §5; millimetre mesh scaled to metres).
pub fn module_config() -> SolveConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/eel/data/actuator_module.msh");
    let e = 1e-9;
    SolveConfig {
        source: MeshSource::File(path.display().to_string()),
        scale: 1e-3,
        plus: vec![509],
        minus: vec![507],
        // Mid-plane x = 40 mm, |z| <= 10 mm, clamped.
        fix_box: vec![0.04 - e, 0.04 + e, -1.0, 1.0, -0.01, 0.01],
        fix_tags: vec![],
        rollers: Default::default(),
        body_force: vec![],
        traction_tags: vec![],
        traction: vec![],
        // Constraint plate |z| <= 1.5 mm and the end walls (6 mm) are fiberglass.
        stiff_box: vec![
            -1.0,
            1.0,
            -1.0,
            1.0,
            -0.0015 - e,
            0.0015 + e, //
            -1.0,
            0.006,
            -1.0,
            1.0,
            -1.0,
            1.0, //
            0.074,
            1.0,
            -1.0,
            1.0,
            -1.0,
            1.0,
        ],
        settings: NewtonSettings {
            steps: 2,
            rtol: 1e-10,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
        element: Element::P1,
    }
}

fn main() {
    let p: f64 = std::env::var("FEM_PRESSURE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20e3);
    let t0 = Instant::now();
    let s = Setup::new(&module_config()).expect("module setup");
    let pr = &s.problem;
    println!(
        "module: {} nodes, {} tets, {} pressure faces, {} free dofs, {} nonzeros, {} stiff cells; setup {:.2} s",
        s.mesh.nodes.len(),
        s.mesh.tets.len(),
        pr.faces.len(),
        pr.n_free(),
        pr.nnz(),
        pr.material.iter().filter(|&&m| m == 1).count(),
        t0.elapsed().as_secs_f64()
    );
    let x: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    let (mus, lams) = lame(0.25e6, 0.42);
    let (muc, lamc) = lame(0.8e9, 0.12);
    let (mu, lam) = ([mus, muc], [lams, lamc]);

    // Assembly rate, 1 and 2 threads.
    let geo = pr.geometries(&x).unwrap();
    let u0 = vec![0.0; x.len()];
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let best = (0..3)
            .map(|_| {
                let t = Instant::now();
                pool.install(|| pr.tangent(&x, &geo, &u0, &mu, &lam, p).unwrap());
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        println!(
            "tangent assembly, {threads} thread(s): {:.3} s, {:.0} tets/s",
            best,
            s.mesh.tets.len() as f64 / best
        );
    }

    // Forward solve.
    let mut stats = Stats::default();
    let t = Instant::now();
    let sol = pr
        .solve(&x, &mu, &lam, p, None, &mut stats)
        .unwrap_or_else(|e| panic!("{e}"));
    let forward = t.elapsed().as_secs_f64();
    let angle = pr.bending_angle(&x, &sol.u, None);
    let (work, _) = pr.work(&x, &sol.u, p, None);
    println!(
        "p = {p} Pa: bending angle {:.4} rad ({:.2} deg), work {:.4e} J; {} load steps, {} Newton iterations, {:.2} s \
         (assembly {:.2} s in {} tangents, factor+solve {:.2} s in {} factorizations)",
        angle,
        angle.to_degrees(),
        work,
        sol.steps,
        stats.factorizations,
        forward,
        stats.assembly_time,
        stats.assemblies,
        stats.factor_time,
        stats.factorizations
    );
    println!("Newton history (load factor, iteration, |R|, step):");
    for h in &sol.history {
        println!(
            "  {:.4} {:2} {:.3e} {}",
            h.load, h.iter, h.residual, h.alpha
        );
    }

    // Adjoints of the bending angle and of the work (one transposed solve each).
    let t = Instant::now();
    let fac = pr.factor_at(&x, &sol.u, &mu, &lam, p).unwrap();
    let refactor = t.elapsed().as_secs_f64();
    let adjoint = |of_work: bool| {
        let t = Instant::now();
        let mut gu = vec![0.0; x.len()];
        let mut gx = vec![0.0; x.len()];
        let mut gp = 0.0;
        if of_work {
            gp += pr.work(&x, &sol.u, p, Some((&mut gu, &mut gx, 1.0))).1;
        } else {
            pr.bending_angle(&x, &sol.u, Some((&mut gu, &mut gx, 1.0)));
        }
        let mut l = pr.restrict(&gu);
        fac.solve(&mut l, true);
        let neg: Vec<f64> = pr.prolong(&l).iter().map(|v| -v).collect();
        let (mut gmu, mut glam) = (vec![0.0; 2], vec![0.0; 2]);
        gp += pr
            .residual_vjp(&x, &sol.u, &mu, &lam, p, &neg, &mut gx, &mut gmu, &mut glam)
            .unwrap();
        (gx, gmu, gp, t.elapsed().as_secs_f64())
    };
    let (gxa, gmua, gpa, ta) = adjoint(false);
    let (gxw, gmuw, gpw, _) = adjoint(true);
    println!(
        "adjoint ({}): converged-tangent factorization {:.2} s, transposed solve + partials {:.3} s; \
         adjoint / forward = {:.3} (with the refactorization {:.3})",
        fac.kind(),
        refactor,
        ta,
        ta / forward,
        (ta + refactor) / forward
    );

    // Finite-difference checks from the converged state: pressure, silicone mu and a
    // random perturbation of every node.
    let solve_at = |x: &[f64], mu: &[f64], q: f64| {
        let mut st = Stats::default();
        let r = pr
            .solve(x, mu, &lam, q, Some((&sol.u, p, 1.0)), &mut st)
            .unwrap();
        (pr.bending_angle(x, &r.u, None), pr.work(x, &r.u, q, None).0)
    };
    let report = |what: &str, exact: (f64, f64), plus: (f64, f64), minus: (f64, f64), h: f64| {
        for (name, e, fp, fm) in [
            ("angle", exact.0, plus.0, minus.0),
            ("work", exact.1, plus.1, minus.1),
        ] {
            let fd = (fp - fm) / (2.0 * h);
            println!(
                "FD check d {name} / d {what}: adjoint {e:.8e}, central difference {fd:.8e}, rel. error {:.2e}",
                (e - fd).abs() / fd.abs()
            );
        }
    };
    let h = 1e-3 * p;
    report(
        "p",
        (gpa, gpw),
        solve_at(&x, &mu, p + h),
        solve_at(&x, &mu, p - h),
        h,
    );
    let hm = 1e-4 * mu[0];
    report(
        "mu_s",
        (gmua[0], gmuw[0]),
        solve_at(&x, &[mu[0] + hm, mu[1]], p),
        solve_at(&x, &[mu[0] - hm, mu[1]], p),
        hm,
    );
    let mut rng = eel_runtime::check::Rng::new(11);
    let dx: Vec<f64> = (0..x.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let hx = 1e-7; // m, against elements of about 1 mm
    let xp: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a + hx * b).collect();
    let xm: Vec<f64> = x.iter().zip(&dx).map(|(a, b)| a - hx * b).collect();
    let dot = |g: &[f64]| g.iter().zip(&dx).map(|(a, b)| a * b).sum::<f64>();
    report(
        "X (random direction)",
        (dot(&gxa), dot(&gxw)),
        solve_at(&xp, &mu, p),
        solve_at(&xm, &mu, p),
        hx,
    );

    // Through the operator, as a model evaluates it: value, then value and gradient of
    // the angle with respect to every input (forward with the converged-tangent
    // factorization, then one reverse sweep).
    let setup = std::sync::Arc::new(Setup::new(&module_config()).unwrap());
    let mut g = eel_runtime::Graph::new();
    let xv = g.input("X", [s.mesh.nodes.len(), 3]).unwrap();
    let muv = g.input("mu", [2]).unwrap();
    let lamv = g.input("lambda", [2]).unwrap();
    let pv = g.input("p", []).unwrap();
    let outs = g
        .apply(
            std::sync::Arc::new(FemSolve::new(setup)),
            &[xv, muv, lamv, pv],
        )
        .unwrap();
    g.output("angle", outs[1]).unwrap();
    let prog = g.compile().unwrap();
    let mut ev = prog.evaluator();
    let inputs = vec![
        eel_runtime::Tensor::new([s.mesh.nodes.len(), 3], x.clone()).unwrap(),
        eel_runtime::Tensor::vector(&mu),
        eel_runtime::Tensor::vector(&lam),
        eel_runtime::Tensor::scalar(p),
    ];
    let t = Instant::now();
    ev.eval(&inputs).unwrap();
    let t_eval = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (_, grad) = ev.gradient(&inputs, &[0, 1, 2, 3], 0).unwrap();
    let t_grad = t.elapsed().as_secs_f64();
    println!(
        "operator: evaluation {t_eval:.2} s, value + gradient {t_grad:.2} s: (gradient - evaluation) time / evaluation time = {:.3} \
         (d angle / d p = {:.6e})",
        (t_grad - t_eval) / t_eval,
        grad[3].item().unwrap()
    );

    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/fem_module.vtk");
    let st = pr.stresses(&x, &sol.u, &mu, &lam).unwrap();
    vtk::write(&out, &s.mesh.tets, &x, &sol.u, &st, &pr.material).unwrap();
    println!("deformed mesh written to {}", out.display());
}
