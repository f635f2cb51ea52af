//! A sequential quadratic programming method written for eel.
//!
//! At iterate x with Lagrangian-Hessian approximation B, the step d solves the QP
//!
//! ```text
//! minimize ½ dᵀ B d + ∇f(x)ᵀ d
//! subject to  c_E(x) + J_E d = b_E                  (equalities)
//!             cl ≤ c_I(x) + J_I d ≤ cu  (finite sides)
//!             lb − x ≤ d ≤ ub − x
//! ```
//!
//! solved by Clarabel (interior point). If the linearized constraints are inconsistent,
//! the elastic QP adds nonnegative slacks to every constraint, penalized by ρ·Σ slack, so
//! that it always has a solution and drives the violation down. The step length comes
//! from a backtracking (halving) Armijo line search on the exact-penalty merit function
//! φ(x) = f(x) + ν·‖violation(x)‖₁ with ν ≥ 1.1·‖multipliers‖∞ (increased when needed,
//! never decreased); a failed evaluation at a trial point counts as a rejected step. A
//! rejected full step first gets one second-order correction (the QP again with the
//! constraint values c(x + d) − J d, against the Maratos effect). B is
//! updated by BFGS on the Lagrangian gradient with Powell's damping (θ so that
//! sᵀy ≥ 0.2 sᵀBs), which keeps it positive definite; B starts as the identity and is
//! rescaled to (yᵀy / sᵀy) I before its first update.
//!
//! Convergence: the KKT residual ‖∇f + Aᵀz‖∞ / max(1, ‖∇f‖∞) at the QP multipliers z (equal
//! to ‖B d‖∞ / max(1, ‖∇f‖∞)) and the constraint violation are below their tolerances, or,
//! at a feasible point, the step is negligible or its predicted decrease −∇fᵀd is below
//! the round-off of f (1e-15·max(1, |f|)).

use super::{
    Iterate, Nlp, OptimResult, Options, Point, Status, WarmStart, effective_bounds, violation,
};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};

/// A CSC matrix from a dense row-major m x n block (only the upper triangle with
/// `upper_only`, as Clarabel expects for P).
fn csc(m: usize, n: usize, dense: &[f64], upper_only: bool) -> CscMatrix<f64> {
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..n {
        for i in 0..m {
            if upper_only && i > j {
                continue;
            }
            let v = dense[i * n + j];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(m, n, colptr, rowval, nzval)
}

/// The QP's solution: step, multipliers of the constraint rows (in the order equality
/// rows, inequality rows), and the multiplier-weighted constraint-row gradient.
pub(super) struct QpStep {
    pub(super) d: Vec<f64>,
    /// Multiplier of every QP row (in `rows` order).
    pub(super) z: Vec<f64>,
    /// A row's contribution to ∇L: Σ z_r a_r (constraint rows only, not bounds).
    pub(super) constraint_term: Vec<f64>,
    /// Largest |multiplier| of a constraint row.
    pub(super) max_multiplier: f64,
    pub(super) elastic: bool,
}

/// A linear constraint row of the QP: `a·d (+ slack) {= | ≤} b` in Clarabel's form.
pub(super) struct Row {
    pub(super) a: Vec<f64>,
    pub(super) b: f64,
    /// Which constraint (for the elastic slack and multipliers); `None` for bounds.
    pub(super) constraint: Option<usize>,
    /// `a = sign · J_i` for constraint rows.
    pub(super) sign: f64,
    pub(super) equality: bool,
}

pub(super) fn qp_rows(
    x: &[f64],
    lb: &[f64],
    ub: &[f64],
    p: &Point,
    cl: &[f64],
    cu: &[f64],
) -> Vec<Row> {
    let n = x.len();
    let mut rows = Vec::new();
    for i in 0..cl.len() {
        let ji = &p.jac[i * n..(i + 1) * n];
        if cl[i] == cu[i] {
            // J d = cl − c
            rows.push(Row {
                a: ji.to_vec(),
                b: cl[i] - p.c[i],
                constraint: Some(i),
                sign: 1.0,
                equality: true,
            });
        }
    }
    for i in 0..cl.len() {
        if cl[i] == cu[i] {
            continue;
        }
        let ji = &p.jac[i * n..(i + 1) * n];
        if cu[i].is_finite() {
            // J d ≤ cu − c
            rows.push(Row {
                a: ji.to_vec(),
                b: cu[i] - p.c[i],
                constraint: Some(i),
                sign: 1.0,
                equality: false,
            });
        }
        if cl[i].is_finite() {
            // −J d ≤ c − cl
            rows.push(Row {
                a: ji.iter().map(|v| -v).collect(),
                b: p.c[i] - cl[i],
                constraint: Some(i),
                sign: -1.0,
                equality: false,
            });
        }
    }
    for j in 0..n {
        let mut e = vec![0.0; n];
        if ub[j].is_finite() {
            e[j] = 1.0;
            rows.push(Row {
                a: e.clone(),
                b: ub[j] - x[j],
                constraint: None,
                sign: 1.0,
                equality: false,
            });
        }
        if lb[j].is_finite() {
            e[j] = -1.0;
            rows.push(Row {
                a: e,
                b: x[j] - lb[j],
                constraint: None,
                sign: 1.0,
                equality: false,
            });
        }
    }
    rows
}

fn settings(tol: f64) -> DefaultSettings<f64> {
    DefaultSettings {
        verbose: false,
        max_iter: 200,
        tol_gap_abs: tol,
        tol_gap_rel: tol,
        tol_feas: tol,
        ..DefaultSettings::default()
    }
}

/// Solves the QP (or, with `rho`, its elastic version with one slack per constraint row).
/// Why a QP could not be solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum QpFail {
    /// Clarabel's certificate of dual infeasibility: the QP objective is unbounded below
    /// on its feasible set.
    DualInfeasible,
    /// Anything else (primal infeasibility, numerical failure).
    Other,
}

fn solve_qp(
    b_mat: &[f64],
    grad: &[f64],
    rows: &[Row],
    rho: Option<f64>,
) -> Result<(Vec<f64>, Vec<f64>), QpFail> {
    let n = grad.len();
    let m_rows = rows.len();
    // Elastic slacks: one per constraint row (bounds stay hard).
    let elastic_rows: Vec<usize> = match rho {
        Some(_) => (0..m_rows)
            .filter(|&r| rows[r].constraint.is_some())
            .collect(),
        None => vec![],
    };
    let ns = elastic_rows.len();
    let nv = n + 2 * ns; // equality rows get a pair of slacks (u − v), inequality rows use u only
    let mut pmat = vec![0.0; nv * nv];
    for i in 0..n {
        for j in 0..n {
            pmat[i * nv + j] = b_mat[i * n + j];
        }
    }
    let mut q = vec![0.0; nv];
    q[..n].copy_from_slice(grad);
    if let Some(rho) = rho {
        for v in q.iter_mut().skip(n) {
            *v = rho;
        }
    }
    // Rows: equality rows first (zero cone), then inequalities, then slack sign rows.
    let eq: Vec<usize> = (0..m_rows).filter(|&r| rows[r].equality).collect();
    let ineq: Vec<usize> = (0..m_rows).filter(|&r| !rows[r].equality).collect();
    let total = eq.len() + ineq.len() + 2 * ns;
    let mut a = vec![0.0; total * nv];
    let mut b = vec![0.0; total];
    let slack_of = |r: usize| elastic_rows.iter().position(|&e| e == r);
    for (k, &r) in eq.iter().chain(&ineq).enumerate() {
        a[k * nv..k * nv + n].copy_from_slice(&rows[r].a);
        b[k] = rows[r].b;
        if let Some(s) = slack_of(r) {
            // a·d − u + v = b (equality) or a·d − u ≤ b (inequality).
            a[k * nv + n + 2 * s] = -1.0;
            if rows[r].equality {
                a[k * nv + n + 2 * s + 1] = 1.0;
            }
        }
    }
    for s in 0..ns {
        // −u ≤ 0, −v ≤ 0
        let k = eq.len() + ineq.len() + 2 * s;
        a[k * nv + n + 2 * s] = -1.0;
        a[(k + 1) * nv + n + 2 * s + 1] = -1.0;
    }
    // Unused v slacks of inequality rows: keep them at zero through their sign row and a
    // tiny curvature so the QP stays strictly convex in them.
    for s in 0..ns {
        let i = n + 2 * s;
        pmat[i * nv + i] = 1e-10;
        pmat[(i + 1) * nv + i + 1] = 1e-10;
    }
    let p = csc(nv, nv, &pmat, true);
    let amat = csc(total, nv, &a, false);
    let mut cones = Vec::new();
    if !eq.is_empty() {
        cones.push(SupportedConeT::ZeroConeT(eq.len()));
    }
    if total > eq.len() {
        cones.push(SupportedConeT::NonnegativeConeT(total - eq.len()));
    }
    // Tight tolerances first; if Clarabel cannot reach them, looser ones, where an
    // "insufficient progress" stop still leaves an accurate enough iterate.
    let mut solved = None;
    let mut fail = QpFail::Other;
    for (k, tol) in [1e-12, 1e-10].into_iter().enumerate() {
        let mut solver = DefaultSolver::new(&p, &q, &amat, &b, &cones, settings(tol))
            .map_err(|_| QpFail::Other)?;
        solver.solve();
        let ok = match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => true,
            SolverStatus::InsufficientProgress => k == 1,
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
                fail = QpFail::DualInfeasible;
                false
            }
            _ => false,
        };
        if ok {
            solved = Some(solver);
            break;
        }
    }
    let solver = solved.ok_or(fail)?;
    let x = solver.solution.x[..n].to_vec();
    if x.iter().any(|v| !v.is_finite()) {
        return Err(QpFail::Other);
    }
    // Multipliers of the original rows in `rows` order.
    let mut z = vec![0.0; m_rows];
    for (k, &r) in eq.iter().chain(&ineq).enumerate() {
        z[r] = solver.solution.z[k];
    }
    Ok((x, z))
}

pub(super) fn qp_step(
    b_mat: &[f64],
    p: &Point,
    rows: &[Row],
    n: usize,
    rho: f64,
) -> Result<QpStep, QpFail> {
    let (d, z, elastic) = match solve_qp(b_mat, &p.grad, rows, None) {
        Ok((d, z)) => (d, z, false),
        Err(QpFail::DualInfeasible) => return Err(QpFail::DualInfeasible),
        Err(QpFail::Other) => {
            let (d, z) = solve_qp(b_mat, &p.grad, rows, Some(rho))?;
            (d, z, true)
        }
    };
    let mut term = vec![0.0; n];
    let mut max_multiplier = 0.0f64;
    for (r, row) in rows.iter().enumerate() {
        if row.constraint.is_some() {
            max_multiplier = max_multiplier.max(z[r].abs());
            for j in 0..n {
                term[j] += z[r] * row.a[j];
            }
        }
    }
    Ok(QpStep {
        d,
        z,
        constraint_term: term,
        max_multiplier,
        elastic,
    })
}

/// The feasibility subproblem at `x`: minimize the linearized ℓ1 violation plus ½‖d‖²
/// (elastic QP with a zero objective gradient and the identity Hessian). Returns the step
/// and the reduction of the ℓ1 violation it predicts; a prediction below 1e-6 of the
/// violation marks a stationary point of the violation.
pub(super) fn feasibility_step(
    x: &[f64],
    lb: &[f64],
    ub: &[f64],
    p: &Point,
    cl: &[f64],
    cu: &[f64],
) -> Option<(Vec<f64>, f64)> {
    let n = x.len();
    let rows = qp_rows(x, lb, ub, p, cl, cu);
    let mut eye = vec![0.0; n * n];
    for i in 0..n {
        eye[i * n + i] = 1.0;
    }
    let (d, _) = solve_qp(&eye, &vec![0.0; n], &rows, Some(1.0)).ok()?;
    let lin: Vec<f64> = (0..p.c.len())
        .map(|i| p.c[i] + (0..n).map(|j| p.jac[i * n + j] * d[j]).sum::<f64>())
        .collect();
    let predicted = l1_violation(&p.c, cl, cu) - l1_violation(&lin, cl, cu);
    Some((d, predicted))
}

/// Relative predicted reduction of the violation below which a point is a stationary
/// point of the violation.
pub(super) const STATIONARY_VIOLATION: f64 = 1e-6;

/// The trial point `x + α d`, clipped into the bounds.
/// Variable and constraint bounds of a problem.
pub(super) struct Bounds<'a> {
    pub(super) lb: &'a [f64],
    pub(super) ub: &'a [f64],
    pub(super) cl: &'a [f64],
    pub(super) cu: &'a [f64],
}

/// The backtracking search along a feasibility-restoration direction `d` (both
/// optimizers): halving from a full step down to 1e-10, the first trial point whose l1
/// violation falls below `viol - 1e-4 a pred`, with its evaluation and step `a`.
#[allow(clippy::too_many_arguments)]
pub(super) fn restoration_search(
    nlp: &mut dyn Nlp,
    x: &[f64],
    d: &[f64],
    viol: f64,
    pred: f64,
    b: &Bounds<'_>,
    evaluations: &mut usize,
    failed: &mut usize,
) -> Option<(Vec<f64>, Point, f64)> {
    let mut a = 1.0;
    while a >= 1e-10 {
        let xt = trial(x, d, a, b.lb, b.ub);
        *evaluations += 1;
        match nlp.evaluate(&xt) {
            Ok(pt) if pt.is_finite() => {
                if l1_violation(&pt.c, b.cl, b.cu) <= viol - 1e-4 * a * pred {
                    return Some((xt, pt, a));
                }
            }
            _ => *failed += 1,
        }
        a *= 0.5;
    }
    None
}

/// The noise of the merit function `φ = f + ν ‖violation‖₁` near `x` along `d`, by the
/// difference table of Moré & Wild ("Estimating computational noise", SIAM J. Sci.
/// Comput. 33, 2011): φ at `x + j τ d`, j = 0..8 (`phi0` at j = 0), τ = 1e-2 of the QP
/// step; the k-th differences of a smooth function over so short a segment are far below
/// rounding, so they measure the noise, `σ_k² = (k!)² / (2k)! · mean((Δ^k φ)²)`; the
/// estimate is the larger of k = 3 and 4. `None` when a point fails to evaluate.
#[allow(clippy::too_many_arguments)]
fn merit_noise(
    nlp: &mut dyn Nlp,
    x: &[f64],
    d: &[f64],
    phi0: f64,
    nu: f64,
    b: &Bounds<'_>,
    evaluations: &mut usize,
    failed: &mut usize,
) -> Option<f64> {
    let mut phi = vec![phi0];
    for j in 1..=8 {
        let xt = trial(x, d, 1e-2 * j as f64, b.lb, b.ub);
        *evaluations += 1;
        match nlp.evaluate(&xt) {
            Ok(pt) if pt.is_finite() => phi.push(pt.f + nu * l1_violation(&pt.c, b.cl, b.cu)),
            _ => {
                *failed += 1;
                return None;
            }
        }
    }
    let mut table = phi;
    let mut sigma = 0.0f64;
    // (k!)^2 / (2k)!
    let gamma = [1.0, 0.5, 1.0 / 6.0, 1.0 / 20.0, 1.0 / 70.0];
    for (k, g) in gamma.iter().enumerate().skip(1) {
        table = table.windows(2).map(|w| w[1] - w[0]).collect();
        if k >= 3 {
            let mean = table.iter().map(|v| v * v).sum::<f64>() / table.len() as f64;
            sigma = sigma.max((g * mean).sqrt());
        }
    }
    sigma.is_finite().then_some(sigma)
}

pub(super) fn trial(x: &[f64], d: &[f64], alpha: f64, lb: &[f64], ub: &[f64]) -> Vec<f64> {
    x.iter()
        .zip(d)
        .zip(lb.iter().zip(ub))
        .map(|((&xi, &di), (&l, &u))| (xi + alpha * di).max(l).min(u))
        .collect()
}

/// ‖violation of the nonlinear constraints‖₁.
pub(super) fn l1_violation(c: &[f64], cl: &[f64], cu: &[f64]) -> f64 {
    c.iter()
        .zip(cl.iter().zip(cu))
        .map(|(&ci, (&l, &u))| (l - ci).max(0.0) + (ci - u).max(0.0))
        .sum()
}

/// Minimizes `nlp` from `x0` (clipped into the bounds). `observe` sees every accepted
/// iterate as it happens (for recording).
pub fn minimize(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    minimize_from(nlp, x0, None, opts, observe)
}

/// Like [`minimize`], continuing from a recorded iterate `x0` with the optimizer state
/// `warm` (from [`Iterate::state`]): the run proceeds as the interrupted one would have.
/// The iteration limit counts from iteration 0 of the original run; the recorded
/// iterate's evaluation is not counted again.
pub fn minimize_from(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    warm: Option<&WarmStart>,
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    super::scaling::run_scaled(nlp, x0, warm, opts, observe, solve)
}

pub(super) fn failed_start(x: Vec<f64>, evaluations: usize, failed: usize) -> OptimResult {
    OptimResult {
        status: Status::EvaluationFailed,
        x,
        f: f64::NAN,
        c: vec![],
        iterations: 0,
        evaluations,
        failed_evaluations: failed,
        optimality: f64::NAN,
        feasibility: f64::NAN,
    }
}

/// The SQP iteration on the (already scaled) problem.
fn solve(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    warm: Option<&WarmStart>,
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    let n = nlp.n();
    let (lb, ub) = nlp.bounds();
    let (lb, ub) = effective_bounds(&lb, &ub);
    let (cl, cu) = nlp.constraint_bounds();
    let (cl, cu) = effective_bounds(&cl, &cu);
    let bounds = Bounds {
        lb: &lb,
        ub: &ub,
        cl: &cl,
        cu: &cu,
    };
    let limit = opts.iteration_limit(n);
    let mut x: Vec<f64> = x0
        .iter()
        .zip(lb.iter().zip(&ub))
        .map(|(&v, (&l, &u))| v.max(l).min(u))
        .collect();
    // A resumed run re-evaluates its recorded point, which the recorded run counted.
    let (mut evaluations, mut failed) = match warm {
        Some(w) => (w.evaluations, w.failed_evaluations),
        None => (1, 0),
    };
    let mut p = match nlp.evaluate(&x) {
        Ok(p) if p.is_finite() => p,
        _ => return failed_start(x, evaluations, failed + 1),
    };
    let mut bmat = vec![0.0; n * n];
    for i in 0..n {
        bmat[i * n + i] = 1.0;
    }
    let mut nu = 1.0f64;
    let mut optimality;
    let mut iteration = 0;
    // Whether B has been scaled to the problem (before the first BFGS update).
    let mut scaled = false;
    // Step length of the line search that produced the current iterate.
    let mut step_len = 0.0;
    // The merit function's measured noise relative to its scale (0: not measured yet;
    // `merit_noise`, once, where a small predicted decrease was rejected).
    let mut noise_rel = 0.0f64;
    if let Some(w) = warm
        && w.hessian.len() == n * n
    {
        bmat.clone_from(&w.hessian);
        nu = w.penalty;
        iteration = w.iteration;
        scaled = w.extra.first().is_none_or(|&v| v != 0.0);
        step_len = w.extra.get(1).copied().unwrap_or(f64::NAN);
        noise_rel = w.extra.get(2).copied().unwrap_or(0.0);
    }
    // Whether B was reset to the identity at the current iterate (after a failed line
    // search); a second failure there is final.
    let mut reset = false;
    // Consecutive steps whose predicted decrease was below round-off.
    let mut tiny_steps = 0;
    let mut status = Status::SubproblemFailed;
    loop {
        let feas = violation(&x, &lb, &ub, &p.c, &cl, &cu);
        let rows = qp_rows(&x, &lb, &ub, &p, &cl, &cu);
        let rho = (10.0 * nu).max(100.0);
        let step = match qp_step(&bmat, &p, &rows, n, rho) {
            Ok(s) => Some(s),
            // A descent ray of the QP at a feasible point (to the round-off of the
            // constraint values at this magnitude of x).
            Err(QpFail::DualInfeasible)
                if feas
                    <= opts.feasibility_tol
                        + 1e-12 * x.iter().fold(1.0f64, |a, v| a.max(v.abs())) =>
            {
                status = Status::Unbounded;
                None
            }
            Err(_) => {
                let stationary = feas > opts.feasibility_tol
                    && feasibility_step(&x, &lb, &ub, &p, &cl, &cu).is_some_and(|(_, pred)| {
                        pred <= STATIONARY_VIOLATION * l1_violation(&p.c, &cl, &cu)
                    });
                status = if stationary {
                    Status::Infeasible
                } else {
                    Status::SubproblemFailed
                };
                None
            }
        };
        // KKT residual at the QP multipliers: ∇f + Σ z a  (bounds included) = −B d.
        optimality = step.as_ref().map_or(f64::NAN, |st| {
            kkt_measure(&bmat, &p.grad, st, &rows, opts.optimality_tol)
        });
        let merit = p.f + nu * l1_violation(&p.c, &cl, &cu);
        if !reset {
            observe(&Iterate {
                iteration,
                x: x.clone(),
                f: p.f,
                c: p.c.clone(),
                optimality,
                feasibility: feas,
                step: step_len,
                merit,
                evaluations,
                failed_evaluations: failed,
                state: Some(WarmStart {
                    hessian: bmat.clone(),
                    penalty: nu,
                    extra: vec![f64::from(u8::from(scaled)), step_len, noise_rel],
                    scaling: vec![],
                    iteration,
                    evaluations,
                    failed_evaluations: failed,
                }),
            });
        }
        let Some(step) = step else {
            break;
        };
        if feas <= opts.feasibility_tol && optimality <= opts.optimality_tol && !step.elastic {
            status = Status::Converged;
            break;
        }
        if feas <= opts.feasibility_tol && p.f < opts.unbounded_below {
            status = Status::Unbounded;
            break;
        }
        if iteration >= limit {
            status = Status::IterationLimit;
            break;
        }
        // Penalty parameter of the merit function.
        if nu < 1.1 * step.max_multiplier {
            nu = (1.5 * step.max_multiplier).max(2.0 * nu);
        }
        let viol = l1_violation(&p.c, &cl, &cu);
        let merit = p.f + nu * viol;
        let gd: f64 = p.grad.iter().zip(&step.d).map(|(a, b)| a * b).sum();
        let dir_deriv = gd - nu * viol;
        // A predicted decrease below the round-off of the merit function: the line search
        // cannot measure it. The full step is taken if it does not raise the merit
        // function beyond round-off (at most 5 such steps in a row), so that the point
        // can still reach the optimality tolerance; otherwise the line search fails.
        // Round-off of the merit function: relative to its value and to the size of its
        // terms (‖∇f‖∞ ‖x‖∞ estimates them).
        let gmax = p.grad.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let xmax = x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let scale = merit.abs().max(1.0).max(gmax * xmax);
        let roundoff = opts.function_precision.max(noise_rel).max(1e-15) * scale;
        let negligible = -dir_deriv <= roundoff;
        let mut alpha = 1.0;
        let mut accepted = None;
        if negligible {
            tiny_steps += 1;
            if tiny_steps <= 5 {
                let xt = trial(&x, &step.d, 1.0, &lb, &ub);
                evaluations += 1;
                match nlp.evaluate(&xt) {
                    Ok(pt) if pt.is_finite() => {
                        let vt = l1_violation(&pt.c, &cl, &cu);
                        let mt = pt.f + nu * vt;
                        // The merit function does not rise beyond round-off, or the
                        // objective does not and the point stays within the tolerance.
                        if mt <= merit + 10.0 * roundoff
                            || (pt.f <= p.f + 10.0 * roundoff
                                && vt <= viol.max(opts.feasibility_tol))
                        {
                            accepted = Some((xt, pt));
                        }
                    }
                    _ => failed += 1,
                }
            }
        } else {
            tiny_steps = 0;
        }
        // Backtracking line search.
        while alpha >= 1e-10 && !negligible {
            let xt = trial(&x, &step.d, alpha, &lb, &ub);
            evaluations += 1;
            match nlp.evaluate(&xt) {
                Ok(pt) if pt.is_finite() => {
                    let mt = pt.f + nu * l1_violation(&pt.c, &cl, &cu);
                    if mt <= merit + 1e-4 * alpha * dir_deriv.min(0.0)
                        || (dir_deriv >= 0.0 && mt <= merit)
                    {
                        accepted = Some((xt, pt));
                        break;
                    }
                    // A small predicted decrease rejected by the full step: measure the
                    // model's noise once. If the prediction is below it, the line search
                    // cannot measure it — the full step is taken if the merit function
                    // does not rise beyond the noise, as for a negligible one above.
                    if alpha == 1.0 && noise_rel == 0.0 && -dir_deriv <= 1e-8 * scale {
                        let sigma = merit_noise(
                            nlp,
                            &x,
                            &step.d,
                            merit,
                            nu,
                            &bounds,
                            &mut evaluations,
                            &mut failed,
                        );
                        if let Some(sigma) = sigma {
                            // Three standard deviations; at least the round-off.
                            noise_rel = (3.0 * sigma / scale).max(1e-15);
                            let floor = noise_rel * scale;
                            if -dir_deriv <= floor {
                                if mt <= merit + 10.0 * floor {
                                    accepted = Some((xt, pt));
                                }
                                break;
                            }
                        }
                    }
                    // Second-order correction (Nocedal & Wright, sec. 18.3): a rejected
                    // full step is often rejected only for the curvature of the
                    // constraints (the Maratos effect). Re-solve the QP with the
                    // constraint values c(x + d) - J d and try x + d_soc once.
                    if alpha == 1.0 && !step.elastic && !p.c.is_empty() {
                        let m = p.c.len();
                        let mut corrected = p.clone();
                        for i in 0..m {
                            let jd: f64 = (0..n).map(|j| p.jac[i * n + j] * step.d[j]).sum();
                            corrected.c[i] = pt.c[i] - jd;
                        }
                        let rows2 = qp_rows(&x, &lb, &ub, &corrected, &cl, &cu);
                        if let Ok(soc) = qp_step(&bmat, &corrected, &rows2, n, rho)
                            && !soc.elastic
                        {
                            let xs = trial(&x, &soc.d, 1.0, &lb, &ub);
                            evaluations += 1;
                            match nlp.evaluate(&xs) {
                                Ok(ps) if ps.is_finite() => {
                                    let ms = ps.f + nu * l1_violation(&ps.c, &cl, &cu);
                                    if ms <= merit + 1e-4 * dir_deriv.min(0.0) {
                                        accepted = Some((xs, ps));
                                        break;
                                    }
                                }
                                _ => failed += 1,
                            }
                        }
                    }
                }
                _ => failed += 1,
            }
            alpha *= 0.5;
        }
        let Some((xn, pn)) = accepted else {
            if !reset {
                // The quasi-Newton matrix may have lost the problem's curvature: start it
                // again from the identity (rescaled at the next update) and retry.
                bmat.iter_mut().enumerate().for_each(|(k, v)| {
                    *v = if k % (n + 1) == 0 { 1.0 } else { 0.0 };
                });
                scaled = false;
                reset = true;
                continue;
            }
            if feas > opts.feasibility_tol {
                // Feasibility restoration: a step that reduces the violation alone. At a
                // stationary point of the violation the problem is (locally) infeasible.
                match feasibility_step(&x, &lb, &ub, &p, &cl, &cu) {
                    Some((_, pred)) if pred <= STATIONARY_VIOLATION * viol => {
                        status = Status::Infeasible;
                        break;
                    }
                    Some((d, pred)) => {
                        let restored = restoration_search(
                            nlp,
                            &x,
                            &d,
                            viol,
                            pred,
                            &bounds,
                            &mut evaluations,
                            &mut failed,
                        );
                        if let Some((xt, pt, a)) = restored {
                            x = xt;
                            p = pt;
                            iteration += 1;
                            step_len = a;
                            reset = false;
                            continue;
                        }
                    }
                    None => {}
                }
            }
            status = Status::LineSearchFailed;
            break;
        };
        // BFGS update of the Lagrangian Hessian with Powell damping.
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        // ∇L(x) = ∇f(x) + term(x); ∇L(x+) uses the Jacobian at x+ with the same multipliers.
        let term_new = multiplier_term(&rows, &step, &pn, n);
        let y: Vec<f64> = (0..n)
            .map(|j| (pn.grad[j] + term_new[j]) - (p.grad[j] + step.constraint_term[j]))
            .collect();
        if !scaled {
            // Before the first update, B0 = (yᵀy / sᵀy) I (Nocedal & Wright, eq. 6.20):
            // the identity knows nothing of the problem's curvature, and its first QP
            // steps are as long as the gradient is large.
            let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
            let yy: f64 = y.iter().map(|a| a * a).sum();
            if sy > 0.0 && yy.is_finite() {
                let g = yy / sy;
                for i in 0..n {
                    for j in 0..n {
                        bmat[i * n + j] = if i == j { g } else { 0.0 };
                    }
                }
            }
            scaled = true;
        }
        damped_bfgs(&mut bmat, &s, &y, n);
        x = xn;
        p = pn;
        iteration += 1;
        step_len = alpha;
        reset = false;
    }
    let feasibility = violation(&x, &lb, &ub, &p.c, &cl, &cu);
    OptimResult {
        status,
        x,
        f: p.f,
        c: p.c,
        iterations: iteration,
        evaluations,
        failed_evaluations: failed,
        optimality,
        feasibility,
    }
}

/// The optimality measure both optimizers report: the KKT residual
/// max(‖∇f + Σ z_r a_r‖∞, max_r |z_r s_r|) / max(1, ‖∇f‖∞) at the QP multipliers z (the
/// first term equals ‖B d‖∞; s_r ≥ 0 is the slack at x of inequality row r, so the second
/// is the complementarity error), or, when
/// that is above `tol`, the smaller residual at least-squares multipliers of the QP's
/// active rows ([`polished_kkt`]).
pub(super) fn kkt_measure(
    bmat: &[f64],
    grad: &[f64],
    step: &QpStep,
    rows: &[Row],
    tol: f64,
) -> f64 {
    let n = grad.len();
    let bd = (0..n).map(|i| (0..n).map(|j| bmat[i * n + j] * step.d[j]).sum::<f64>());
    let gnorm = grad.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    // Complementarity at x: a multiplier on an inequality row that is not active at x
    // (slack b_r > 0) is no KKT multiplier of the nonlinear problem.
    let comp = rows
        .iter()
        .zip(&step.z)
        .filter(|(r, _)| !r.equality)
        .fold(0.0f64, |m, (r, z)| m.max((z * r.b.max(0.0)).abs()));
    let mut optimality = bd.fold(0.0f64, |m, v| m.max(v.abs())).max(comp) / gnorm;
    if optimality > tol && !step.elastic {
        // The QP's own accuracy limits ‖B d‖ near the solution; least-squares
        // multipliers of its active rows may certify the point.
        if let Some(r) = polished_kkt(grad, rows, &step.z) {
            optimality = optimality.min(r.max(comp) / gnorm);
        }
    }
    optimality
}

/// The KKT residual ‖∇f + Σ λ_r a_r‖∞ with least-squares multipliers λ on the QP rows
/// whose multipliers z are nonzero (relative 1e-8 of the largest), provided every
/// inequality multiplier comes out nonnegative and each row's complementarity
/// |λ_r b_r| is below the residual; `None` otherwise. A certificate independent of the
/// accuracy of the QP step.
pub(super) fn polished_kkt(grad: &[f64], rows: &[Row], z: &[f64]) -> Option<f64> {
    let n = grad.len();
    let zmax = z.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let act: Vec<usize> = (0..rows.len())
        .filter(|&r| z[r].abs() > 1e-8 * zmax && z[r] != 0.0)
        .collect();
    let k = act.len();
    if k == 0 || k > n {
        return None;
    }
    // Normal equations (A Aᵀ) λ = −A g, solved by Cholesky.
    let mut gm = vec![0.0; k * k];
    let mut rhs = vec![0.0; k];
    for (a, &ra) in act.iter().enumerate() {
        for (b, &rb) in act.iter().enumerate() {
            gm[a * k + b] = rows[ra].a.iter().zip(&rows[rb].a).map(|(u, v)| u * v).sum();
        }
        rhs[a] = -rows[ra].a.iter().zip(grad).map(|(u, v)| u * v).sum::<f64>();
    }
    let tr = (0..k).map(|i| gm[i * k + i]).fold(0.0f64, f64::max);
    for i in 0..k {
        gm[i * k + i] += 1e-14 * tr;
    }
    // In-place Cholesky (lower triangle).
    for j in 0..k {
        let mut d = gm[j * k + j];
        for l in 0..j {
            d -= gm[j * k + l] * gm[j * k + l];
        }
        if d <= 0.0 || !d.is_finite() {
            return None;
        }
        let d = d.sqrt();
        gm[j * k + j] = d;
        for i in j + 1..k {
            let mut v = gm[i * k + j];
            for l in 0..j {
                v -= gm[i * k + l] * gm[j * k + l];
            }
            gm[i * k + j] = v / d;
        }
    }
    let mut lam = rhs;
    for i in 0..k {
        for l in 0..i {
            lam[i] -= gm[i * k + l] * lam[l];
        }
        lam[i] /= gm[i * k + i];
    }
    for i in (0..k).rev() {
        for l in i + 1..k {
            lam[i] -= gm[l * k + i] * lam[l];
        }
        lam[i] /= gm[i * k + i];
    }
    let mut r = grad.to_vec();
    for (a, &ra) in act.iter().enumerate() {
        for j in 0..n {
            r[j] += lam[a] * rows[ra].a[j];
        }
    }
    let res = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (a, &ra) in act.iter().enumerate() {
        if !rows[ra].equality && lam[a] < 0.0 {
            return None;
        }
        if (lam[a] * rows[ra].b).abs() > res.max(1e-300) && !rows[ra].equality {
            // Complementarity: the row must be (nearly) active at x.
            if (lam[a] * rows[ra].b).abs() > 1e-10 * lam[a].abs().max(1.0) {
                return None;
            }
        }
    }
    Some(res)
}

/// Σ z_r a_r(x+) for the constraint rows of the QP: each row's Jacobian recomputed at
/// the new point, with the multipliers of the QP at the old one.
pub(super) fn multiplier_term(rows: &[Row], step: &QpStep, pn: &Point, n: usize) -> Vec<f64> {
    let mut term = vec![0.0; n];
    for (row, &z) in rows.iter().zip(&step.z) {
        if let Some(i) = row.constraint {
            for j in 0..n {
                term[j] += z * row.sign * pn.jac[i * n + j];
            }
        }
    }
    term
}

pub(super) fn damped_bfgs(b: &mut [f64], s: &[f64], y: &[f64], n: usize) {
    let bs: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| b[i * n + j] * s[j]).sum())
        .collect();
    let sbs: f64 = s.iter().zip(&bs).map(|(a, c)| a * c).sum();
    let sy: f64 = s.iter().zip(y).map(|(a, c)| a * c).sum();
    if sbs <= 1e-300 {
        return;
    }
    let theta = if sy >= 0.2 * sbs {
        1.0
    } else {
        0.8 * sbs / (sbs - sy)
    };
    let r: Vec<f64> = (0..n)
        .map(|i| theta * y[i] + (1.0 - theta) * bs[i])
        .collect();
    let sr: f64 = s.iter().zip(&r).map(|(a, c)| a * c).sum();
    if sr <= 1e-300 {
        return;
    }
    for i in 0..n {
        for j in 0..n {
            b[i * n + j] += r[i] * r[j] / sr - bs[i] * bs[j] / sbs;
        }
    }
}

/// A first-order optimality measure at `x` for any optimizer's result: the step of the QP
/// with the identity Hessian, `‖d‖∞ / max(1, ‖x‖∞)`, which is zero exactly at KKT points
/// of the linearized problem. `None` if the point cannot be evaluated or the QP fails.
pub fn kkt_residual(nlp: &mut dyn Nlp, x: &[f64]) -> Option<f64> {
    let n = nlp.n();
    let (lb, ub) = nlp.bounds();
    let (cl, cu) = nlp.constraint_bounds();
    let p = nlp.evaluate(x).ok()?;
    let rows = qp_rows(x, &lb, &ub, &p, &cl, &cu);
    let mut eye = vec![0.0; n * n];
    for i in 0..n {
        eye[i * n + i] = 1.0;
    }
    let (d, _) = solve_qp(&eye, &p.grad, &rows, None).ok()?;
    let xnorm = x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    Some(d.iter().fold(0.0f64, |m, v| m.max(v.abs())) / xnorm)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f(x) = 1 + x0^2 + 3 x1, plus uniform noise in [-a, a] (a hash of x's bits): the
    /// standard deviation is a / sqrt(3).
    struct Noisy(f64);

    impl Nlp for Noisy {
        fn n(&self) -> usize {
            2
        }
        fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
            (vec![f64::NEG_INFINITY; 2], vec![f64::INFINITY; 2])
        }
        fn constraint_bounds(&self) -> (Vec<f64>, Vec<f64>) {
            (vec![], vec![])
        }
        fn evaluate(&mut self, x: &[f64]) -> Result<Point, String> {
            let mut h: u64 = 0x9e37_79b9_7f4a_7c15;
            for v in x {
                h = (h ^ v.to_bits()).wrapping_mul(0xbf58_476d_1ce4_e5b9);
                h ^= h >> 31;
            }
            let u = (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
            Ok(Point {
                f: 1.0 + x[0] * x[0] + 3.0 * x[1] + self.0 * u,
                grad: vec![2.0 * x[0], 3.0],
                c: vec![],
                jac: vec![],
            })
        }
    }

    /// The difference-table estimate is within a factor 3 of the noise's standard
    /// deviation for noise of 1e-12 to 1e-6, and at round-off for an exact function.
    #[test]
    fn the_merit_noise_estimate_finds_the_noise_level() {
        let (lb, ub) = (vec![f64::NEG_INFINITY; 2], vec![f64::INFINITY; 2]);
        let b = Bounds {
            lb: &lb,
            ub: &ub,
            cl: &[],
            cu: &[],
        };
        let x = [0.3, -0.2];
        let d = [1e-3, 2e-3];
        for a in [1e-12, 1e-9, 1e-6] {
            let mut nlp = Noisy(a);
            let phi0 = nlp.evaluate(&x).unwrap().f;
            let (mut ev, mut failed) = (0, 0);
            let s = merit_noise(&mut nlp, &x, &d, phi0, 1.0, &b, &mut ev, &mut failed).unwrap();
            let std = a / 3f64.sqrt();
            assert!(
                s > std / 3.0 && s < 3.0 * std,
                "noise {a}: estimate {s}, std {std}"
            );
            assert_eq!((ev, failed), (8, 0));
        }
        let mut exact = Noisy(0.0);
        let phi0 = exact.evaluate(&x).unwrap().f;
        let (mut ev, mut failed) = (0, 0);
        let s = merit_noise(&mut exact, &x, &d, phi0, 1.0, &b, &mut ev, &mut failed).unwrap();
        assert!(s < 1e-14, "exact function: estimate {s}");
    }
}
