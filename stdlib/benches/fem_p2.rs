//! The actuator module with linear (P1) and quadratic (P2) tetrahedra: the setup of
//! `models/eel/beam_calibration.eel` (E_s 0.25 MPa, nu_s 0.42; plate and end walls
//! E_c 0.8 GPa, nu_c 0.12; +p in 509, -p in 507; the mid-plane clamped; two initial
//! load steps) at 5, 15 and 30 kPa, solved as `fem.solve` does (in order of |p|, each
//! level continuing from the previous one). Reports the problem size, the bending angle
//! and work per pressure, Newton iterations, assembly and factorization times, the wall
//! time and the peak resident memory of the process.
//!
//! `cargo bench -p eel-stdlib --bench fem_p2` runs both elements; `FEM_ELEMENT=p1` or
//! `p2` runs one, `FEM_PRESSURES=5e3,15e3` changes the pressures. `FEM_BLOCK=1,2,3`
//! instead runs a box-mesh refinement sequence of the block actuator of
//! `stdlib/tests/fem_validation.rs` (80 x 20 x 20 mm, 8k x 2k x 5k cells, a stiff layer
//! at mid-height, +p below and -p above, 0.5 kPa) for the selected element(s).

use eel_stdlib::fem::ops::{Element, MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::solid::Stats;
use eel_stdlib::fem::{FemSolve, NewtonSettings};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

fn lame(e: f64, nu: f64) -> (f64, f64) {
    (
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    )
}

/// `models/eel/beam_calibration.eel`'s `fem.solve` attributes.
fn config(element: Element) -> SolveConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/eel/data/actuator_module.msh");
    let (e, t) = (1e-9, 0.001500001);
    SolveConfig {
        source: MeshSource::File(path.display().to_string()),
        scale: 1e-3,
        plus: vec![509],
        minus: vec![507],
        fix_box: vec![0.04 - e, 0.04 + e, -1.0, 1.0, -0.01, 0.01],
        fix_tags: vec![],
        rollers: Default::default(),
        body_force: vec![],
        traction_tags: vec![],
        traction: vec![],
        #[rustfmt::skip]
        stiff_box: vec![
            -1.0, 1.0, -1.0, 1.0, -t, t,
            -1.0, 0.006, -1.0, 1.0, -1.0, 1.0,
            0.074, 1.0, -1.0, 1.0, -1.0, 1.0,
        ],
        settings: NewtonSettings {
            steps: 2,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
        element,
    }
}

/// Peak resident set size of this process (Linux `VmHWM`), in MB.
fn peak_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn run(element: Element, pressures: &[f64]) {
    let t0 = Instant::now();
    let s = Arc::new(Setup::new(&config(element)).expect("module setup"));
    let pr = &s.problem;
    println!(
        "{element:?}: {} nodes ({} corners), {} tets, {} free dofs, {} tangent nonzeros; setup {:.2} s, peak memory {:.0} MB",
        pr.n_nodes,
        s.mesh.nodes.len(),
        s.mesh.tets.len(),
        pr.n_free(),
        pr.nnz(),
        t0.elapsed().as_secs_f64(),
        peak_mb()
    );
    let op = FemSolve::new(s.clone());
    let x0: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    let x = op.lift(&x0);
    let (mus, lams) = lame(0.25e6, 0.42);
    let (muc, lamc) = lame(0.8e9, 0.12);
    let (mu, lam) = ([mus, muc], [lams, lamc]);
    // As `FemSolve::solve_levels`: in order of |p|, each level continuing from the
    // previous one of the same sign; printed per level (a P2 level takes minutes).
    let mut order: Vec<usize> = (0..pressures.len()).collect();
    order.sort_by(|&a, &b| pressures[a].abs().total_cmp(&pressures[b].abs()));
    let mut prev: Option<(Vec<f64>, f64)> = None;
    let mut total = Stats::default();
    let t_all = Instant::now();
    for k in order {
        let p = pressures[k];
        let start = match &prev {
            Some((u, pp)) if pp.signum() == p.signum() => Some((u.as_slice(), *pp, 1.0)),
            _ => None,
        };
        let mut stats = Stats::default();
        let t = Instant::now();
        let sol = pr
            .solve(&x, &mu, &lam, p, start, &mut stats)
            .unwrap_or_else(|e| panic!("{e}"));
        let wall = t.elapsed().as_secs_f64();
        let a = pr.bending_angle(&x, &sol.u, None);
        let w = pr.work(&x, &sol.u, p, None).0;
        println!(
            "{element:?} p = {p:.0} Pa: angle {a:.5} rad ({:.3} deg), work {w:.5e} J; {} load steps, \
             {} Newton iterations, {wall:.1} s (assembly {:.1} s, factorizations and solves {:.1} s, \
             {:.1} s per factorization); peak memory {:.0} MB",
            a.to_degrees(),
            sol.steps,
            stats.factorizations,
            stats.assembly_time,
            stats.factor_time,
            stats.factor_time / stats.factorizations.max(1) as f64,
            peak_mb()
        );
        total.factorizations += stats.factorizations;
        total.assembly_time += stats.assembly_time;
        total.factor_time += stats.factor_time;
        prev = Some((sol.u, p));
    }
    println!(
        "{element:?}: {} Newton iterations over the {} pressures, wall {:.1} s (assembly {:.1} s, \
         factorizations and solves {:.1} s); peak memory {:.0} MB",
        total.factorizations,
        pressures.len(),
        t_all.elapsed().as_secs_f64(),
        total.assembly_time,
        total.factor_time,
        peak_mb()
    );
}

/// The block actuator's bending angle on the refinement `k`.
fn block(element: Element, k: usize) {
    let e = 1e-9;
    let c = SolveConfig {
        source: MeshSource::Box([0.08, 0.02, 0.02], [8 * k, 2 * k, 5 * k]),
        scale: 1.0,
        plus: vec![5],
        minus: vec![6],
        fix_box: vec![],
        fix_tags: vec![1],
        rollers: Default::default(),
        body_force: vec![],
        traction_tags: vec![],
        traction: vec![],
        stiff_box: vec![-1.0, 1.0, -1.0, 1.0, 0.008 - e, 0.012 + e],
        settings: NewtonSettings::default(),
        vtk: String::new(),
        element,
    };
    let t = Instant::now();
    let s = Setup::new(&c).expect("block setup");
    let pr = &s.problem;
    let x0: Vec<f64> = s.mesh.nodes.iter().flatten().copied().collect();
    let x = match &pr.quad {
        Some(q) => q.topo.lift(&x0),
        None => x0,
    };
    let (ms, ls) = lame(0.25e6, 0.45);
    let (mc, lc) = lame(2e6, 0.3);
    let mut stats = Stats::default();
    let sol = pr
        .solve(&x, &[ms, mc], &[ls, lc], 5e2, None, &mut stats)
        .unwrap_or_else(|e| panic!("{e}"));
    println!(
        "block {element:?} k = {k} ({} tets, {} free dofs): angle {:.5} rad; {} Newton iterations, {:.1} s",
        s.mesh.tets.len(),
        pr.n_free(),
        pr.bending_angle(&x, &sol.u, None),
        stats.factorizations,
        t.elapsed().as_secs_f64()
    );
}

fn main() {
    let which = std::env::var("FEM_ELEMENT").unwrap_or_default();
    if let Ok(ks) = std::env::var("FEM_BLOCK") {
        for (name, el) in [("p1", Element::P1), ("p2", Element::P2)] {
            if which.is_empty() || which == name {
                for k in ks.split(',') {
                    block(el, k.trim().parse().expect("a refinement level"));
                }
            }
        }
        return;
    }
    let pressures: Vec<f64> = std::env::var("FEM_PRESSURES")
        .ok()
        .map(|v| {
            v.split(',')
                .map(|p| p.trim().parse().expect("a pressure"))
                .collect()
        })
        .unwrap_or(vec![5e3, 15e3, 30e3]);
    for (name, el) in [("p1", Element::P1), ("p2", Element::P2)] {
        if which.is_empty() || which == name {
            run(el, &pressures);
        }
    }
}
