//! Validation of the Neo-Hookean solid against closed-form results (PHYSICS.md §5):
//! uniaxial stretch (the analytic table, P11 within 0.5 %), simple shear (P12 = mu gamma),
//! the linear-elasticity patch test on a distorted mesh, and a cantilever under a small
//! follower load against Euler-Bernoulli.

use eel_stdlib::fem::ops::{Element, MeshSource, Setup, SolveConfig};
use eel_stdlib::fem::solid::Stats;
use eel_stdlib::fem::{Mesh, NewtonSettings, Problem, Support};

fn lame(e: f64, nu: f64) -> (f64, f64) {
    (
        e / (2.0 * (1.0 + nu)),
        e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)),
    )
}

fn flat(m: &Mesh) -> Vec<f64> {
    m.nodes.iter().flatten().copied().collect()
}

fn problem(m: &Mesh, supports: Vec<Support>, steps: usize) -> Problem {
    let settings = NewtonSettings {
        steps,
        rtol: 1e-12,
        ..NewtonSettings::default()
    };
    Problem::new(
        m,
        vec![0; m.tets.len()],
        1,
        vec![],
        supports,
        (vec![], vec![]),
        settings,
    )
    .unwrap()
}

/// Uniaxial stretch `l1` of a unit cube with symmetry rollers on x = 0, y = 0, z = 0 and
/// the face x = 1 pulled: returns (l2 from the lateral faces, P11 from the reaction).
fn uniaxial(e: f64, nu: f64, l1: f64) -> (f64, f64, usize) {
    let m = Mesh::boxed([1.0, 1.0, 1.0], [2, 2, 2]).unwrap();
    let mut sup = Vec::new();
    for (i, p) in m.nodes.iter().enumerate() {
        for d in 0..3 {
            if p[d] == 0.0 {
                sup.push(Support {
                    node: i,
                    dir: d,
                    value: 0.0,
                });
            }
        }
        if p[0] == 1.0 {
            sup.push(Support {
                node: i,
                dir: 0,
                value: l1 - 1.0,
            });
        }
    }
    let pr = problem(&m, sup, 4);
    let (mu, lam) = lame(e, nu);
    let x = flat(&m);
    let sol = pr
        .solve(&x, &[mu], &[lam], 0.0, None, &mut Stats::default())
        .unwrap();
    // Lateral stretch at the corner (1, 1, 1); reaction = sum of internal forces on x = 1.
    let corner = m.nodes.iter().position(|p| *p == [1.0, 1.0, 1.0]).unwrap();
    let l2 = 1.0 + sol.u[3 * corner + 1];
    let geo = pr.geometries(&x).unwrap();
    let (r, _, _) = pr.residual(&x, &geo, &sol.u, &[mu], &[lam], 0.0).unwrap();
    let reaction: f64 = (0..m.nodes.len())
        .filter(|&i| m.nodes[i][0] == 1.0)
        .map(|i| r[3 * i])
        .sum();
    // Every element holds the same P11.
    for e in 0..m.tets.len() {
        let p = pr.piola(&x, &sol.u, &[mu], &[lam], e).unwrap();
        assert!(
            (p[0][0] - reaction).abs() <= 1e-8 * reaction.abs(),
            "element {e}: {} vs {reaction}",
            p[0][0]
        );
        assert!(p[1][1].abs() <= 1e-8 * reaction.abs() && p[2][2].abs() <= 1e-8 * reaction.abs());
    }
    (l2, reaction, sol.steps)
}

#[test]
fn uniaxial_stretch_matches_the_analytic_table() {
    // PHYSICS.md §5: (E, nu, l1) -> (l2, P11).
    let table = [
        (0.22e6, 0.499, 1.5, 0.81677, 77_437.0),
        (0.22e6, 0.499, 2.0, 0.70746, 128_400.0),
        (0.25e6, 0.42, 2.0, 0.73840, 152_058.0),
    ];
    for (e, nu, l1, l2_ref, p_ref) in table {
        let (l2, p11, steps) = uniaxial(e, nu, l1);
        let err = (p11 - p_ref).abs() / p_ref;
        println!(
            "E {e:e} nu {nu} l1 {l1}: l2 {l2:.6} (table {l2_ref}), P11 {p11:.2} Pa (table {p_ref}), rel. error {err:.2e}, {steps} load steps"
        );
        assert!(err <= 5e-3, "P11 {p11} vs {p_ref}");
        assert!((l2 - l2_ref).abs() <= 1e-5, "l2 {l2} vs {l2_ref}");
    }
}

#[test]
fn simple_shear_gives_p12_equal_to_mu_gamma() {
    let m = Mesh::boxed([1.0, 1.0, 1.0], [3, 3, 3]).unwrap();
    let gamma = 0.5;
    let mut sup = Vec::new();
    for (i, p) in m.nodes.iter().enumerate() {
        if p.iter().any(|&c| c == 0.0 || c == 1.0) {
            sup.push(Support {
                node: i,
                dir: 0,
                value: gamma * p[1],
            });
            sup.push(Support {
                node: i,
                dir: 1,
                value: 0.0,
            });
            sup.push(Support {
                node: i,
                dir: 2,
                value: 0.0,
            });
        }
    }
    let pr = problem(&m, sup, 2);
    let (mu, lam) = lame(0.22e6, 0.45);
    let x = flat(&m);
    let sol = pr
        .solve(&x, &[mu], &[lam], 0.0, None, &mut Stats::default())
        .unwrap();
    let mut worst = 0.0f64;
    for e in 0..m.tets.len() {
        let p = pr.piola(&x, &sol.u, &[mu], &[lam], e).unwrap();
        worst = worst.max((p[0][1] - mu * gamma).abs() / (mu * gamma));
        // J = 1 and P = mu (F - F^-T) = mu gamma (e1 e2 + e2 e1): P21 = mu gamma, no normal stress.
        assert!((p[1][0] - mu * gamma).abs() <= 1e-9 * mu * gamma, "{p:?}");
        for d in 0..3 {
            assert!(p[d][d].abs() <= 1e-9 * mu * gamma, "{p:?}");
        }
    }
    println!("simple shear gamma {gamma}: worst |P12 / (mu gamma) - 1| = {worst:.2e}");
    assert!(worst <= 1e-9, "{worst}");
}

#[test]
fn linear_patch_test_on_a_distorted_mesh() {
    let mut m = Mesh::boxed([1.0, 1.0, 1.0], [3, 3, 3]).unwrap();
    let mut rng = eel_runtime::check::Rng::new(3);
    let interior: Vec<usize> = (0..m.nodes.len())
        .filter(|&i| m.nodes[i].iter().all(|&c| c > 0.0 && c < 1.0))
        .collect();
    for &i in &interior {
        for d in 0..3 {
            m.nodes[i][d] += rng.uniform(-0.08, 0.08);
        }
    }
    let eps = [[1.0, 0.3, -0.2], [0.1, -0.5, 0.4], [0.25, 0.0, 0.7]].map(|r| r.map(|v| v * 1e-7));
    let field = |p: &[f64; 3], d: usize| (0..3).map(|j| eps[d][j] * p[j]).sum::<f64>();
    let mut sup = Vec::new();
    for (i, p) in m.nodes.iter().enumerate() {
        if !interior.contains(&i) {
            for d in 0..3 {
                sup.push(Support {
                    node: i,
                    dir: d,
                    value: field(p, d),
                });
            }
        }
    }
    let pr = problem(&m, sup, 1);
    let (mu, lam) = lame(1e6, 0.3);
    let x = flat(&m);
    let sol = pr
        .solve(&x, &[mu], &[lam], 0.0, None, &mut Stats::default())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut worst_u = 0.0f64;
    for &i in &interior {
        for d in 0..3 {
            worst_u = worst_u.max((sol.u[3 * i + d] - field(&m.nodes[i], d)).abs());
        }
    }
    // Linear elasticity: sigma = lambda tr(eps) I + 2 mu sym(eps), to first order.
    let tr = eps[0][0] + eps[1][1] + eps[2][2];
    let mut worst_s = 0.0f64;
    for e in 0..m.tets.len() {
        let p = pr.piola(&x, &sol.u, &[mu], &[lam], e).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let lin = lam * tr * f64::from(u8::from(i == j)) + mu * (eps[i][j] + eps[j][i]);
                worst_s = worst_s.max((p[i][j] - lin).abs());
            }
        }
    }
    let smax = 2.0 * mu * 1e-7;
    println!(
        "patch test: max |u - eps X| = {worst_u:.2e} (|u| ~ 1e-7), max |P - sigma_lin| / (2 mu |eps|) = {:.2e}",
        worst_s / smax
    );
    assert!(worst_u <= 1e-15, "{worst_u}");
    // Geometric nonlinearity contributes O(|eps|) relative = 1e-7.
    assert!(worst_s / smax <= 2e-6, "{}", worst_s / smax);
}

fn cantilever_tip(cells: [usize; 3]) -> (f64, f64) {
    // L = 1, b = h = 0.1, clamped at x = 0, a follower pressure on the top face z = h.
    let (l, h) = (1.0, 0.1);
    let e = 1e7;
    let p = 100.0; // q = p b = 10 N/m: tip deflection q L^4 / (8 E I) = 1.5e-3 L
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
            rtol: 1e-12,
            ..NewtonSettings::default()
        },
        vtk: String::new(),
        element: Element::P1,
    };
    let s = Setup::new(&c).unwrap();
    let pr = &s.problem;
    let x = flat(&s.mesh);
    let (mu, lam) = lame(e, 0.0);
    let sol = pr
        .solve(&x, &[mu], &[lam], p, None, &mut Stats::default())
        .unwrap();
    let tip: Vec<usize> = (0..s.mesh.nodes.len())
        .filter(|&i| s.mesh.nodes[i][0] == l)
        .collect();
    let w = tip.iter().map(|&i| sol.u[3 * i + 2]).sum::<f64>() / tip.len() as f64;
    let i = h * h * h * h / 12.0;
    let eb = -(p * h) * l.powi(4) / (8.0 * e * i);
    (w, eb)
}

#[test]
fn cantilever_under_a_small_load_approaches_euler_bernoulli() {
    let mut errs = Vec::new();
    for cells in [[20, 2, 2], [40, 4, 4], [80, 8, 8]] {
        let t0 = std::time::Instant::now();
        let (w, eb) = cantilever_tip(cells);
        let err = (w - eb).abs() / eb.abs();
        println!(
            "cantilever {cells:?}: tip deflection {w:.5e}, Euler-Bernoulli {eb:.5e}, rel. error {err:.3} ({:.1} s)",
            t0.elapsed().as_secs_f64()
        );
        errs.push(err);
    }
    // Linear tetrahedra are stiff in bending (shear locking: 44 %, 17 %, 4.4 % measured);
    // the error must shrink with every refinement and the finest mesh (8 tetrahedron
    // layers through the depth) be within 5 % of Euler-Bernoulli (Timoshenko's shear
    // correction for L/h = 10 and nu = 0 is +0.8 %, inside that margin).
    assert!(errs[1] < errs[0] && errs[2] < errs[1], "{errs:?}");
    assert!(errs[2] <= 0.05, "{errs:?}");
}

#[test]
fn bending_angle_converges_under_mesh_refinement() {
    // The block actuator of models/fem/calibration.eel at 0.5 kPa, on three meshes.
    let e = 1e-9;
    let mut angles = Vec::new();
    for k in [1, 2, 3] {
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
            element: Element::P1,
        };
        let s = Setup::new(&c).unwrap();
        let x = flat(&s.mesh);
        let (ms, ls) = lame(0.25e6, 0.45);
        let (mc, lc) = lame(2e6, 0.3);
        let sol = s
            .problem
            .solve(&x, &[ms, mc], &[ls, lc], 5e2, None, &mut Stats::default())
            .unwrap();
        angles.push(s.problem.bending_angle(&x, &sol.u, None));
    }
    let (d1, d2) = ((angles[1] - angles[0]).abs(), (angles[2] - angles[1]).abs());
    println!(
        "bending angle at 0.5 kPa on 1x, 2x, 3x refined meshes: {angles:?} (changes {d1:.3e}, {d2:.3e})"
    );
    // Monotone and contracting: the change from 2x to 3x is smaller than from 1x to 2x.
    assert!(d2 < d1, "{angles:?}");
    assert!(
        (angles[1] - angles[0]).signum() == (angles[2] - angles[1]).signum(),
        "{angles:?}"
    );
}
