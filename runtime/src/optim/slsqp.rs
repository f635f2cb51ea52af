//! Kraft's SLSQP major iteration, ported to safe Rust so that every iteration is
//! observed, recorded and resumable.
//!
//! D. Kraft, *A software package for sequential quadratic programming*, DFVLR-FB 88-28
//! (1988), routine `SLSQPB`: at iterate x with quasi-Newton matrix B and per-constraint
//! penalties r,
//!
//! 1. the QP `min ½ dᵀBd + ∇fᵀd` subject to the linearized constraints and the bounds
//!    gives the step d and multipliers u (an inconsistent linearization is relaxed);
//! 2. the penalties are updated as `r_i = max(|u_i|, ½ (r_i + |u_i|))`;
//! 3. the line search on the ℓ1 merit function `φ(x) = f(x) + Σ r_i |viol_i(x)|` starts at
//!    α = 1 and accepts when `φ(x + αd) − φ(x) ≤ 0.1 α Dφ` (Dφ = ∇fᵀd − Σ r_i |viol_i|),
//!    else sets `α ← max(Dφ α / (2 (Dφ α − Δφ)), 0.1) α` (quadratic interpolation, at
//!    least a factor 10 a trial), at most 10 trials;
//! 4. B is updated by BFGS with Powell's damping on the Lagrangian gradient difference.
//!    B starts as the identity, as in Kraft's code, but is rescaled to (yᵀy / sᵀy) I
//!    before its first update (not in Kraft's code: without it the 100-variable
//!    Rosenbrock of the hard-case suite does not converge in 1000 iterations); it is reset
//!    to the identity once when a line search fails.
//!
//! **Why a port, not the `slsqp` crate.** The crate (a c2rust translation of NLopt's
//! SLSQP) exposes only a `minimize` call: its reverse-communication routine, its
//! iteration counter, its multipliers and its BFGS factor are private, so the caller sees
//! function evaluations, not iterations, and cannot save or restore the state. Wrapping
//! the lower-level routine would mean vendoring about 4000 lines of `unsafe` c2rust code
//! into a workspace that forbids `unsafe`. The major iteration above is short, so it is
//! ported; Kraft's least-squares subproblem solver (LSQ: LSEI/LDP/NNLS on the LDLᵀ factor
//! of B) is replaced by the Clarabel QP that [`super::sqp`] uses, which solves the same
//! subproblem. What differs from [`super::sqp`] is Kraft's: the per-constraint penalties,
//! the interpolating line search without second-order correction.
//!
//! Statuses follow [`Status`]: converged only when the KKT residual (from the QP
//! multipliers) and the violation meet the tolerances at the reported point. Kraft's own
//! test (`|f − f0| < acc` with a small violation) is not a convergence test here.
//!
//! The state after each iterate (B, the penalties r, the previous objective) is in
//! [`Iterate::state`], so [`minimize_from`] continues a recorded run exactly as it would
//! have gone on.

use super::sqp::{
    Bounds, QpFail, STATIONARY_VIOLATION, damped_bfgs, failed_start, feasibility_step, kkt_measure,
    l1_violation, multiplier_term, qp_rows, qp_step, restoration_search, trial,
};
use super::{
    Iterate, Nlp, OptimResult, Options, Point, Status, WarmStart, effective_bounds, violation,
};

/// Minimizes `nlp` from `x0` (clipped into the bounds) with SLSQP. `observe` sees every
/// iterate (iteration 0 is the start).
pub fn minimize(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    minimize_from(nlp, x0, None, opts, observe)
}

/// Like [`minimize`], continuing from a recorded iterate `x0` with the state `warm` (from
/// [`Iterate::state`] of an SLSQP run).
pub fn minimize_from(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    warm: Option<&WarmStart>,
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    super::scaling::run_scaled(nlp, x0, warm, opts, observe, solve)
}

/// Per-constraint violations |viol_i|.
fn violations(c: &[f64], cl: &[f64], cu: &[f64]) -> Vec<f64> {
    c.iter()
        .zip(cl.iter().zip(cu))
        .map(|(&ci, (&l, &u))| (l - ci).max(0.0) + (ci - u).max(0.0))
        .collect()
}

fn merit(p: &Point, r: &[f64], cl: &[f64], cu: &[f64]) -> f64 {
    p.f + violations(&p.c, cl, cu)
        .iter()
        .zip(r)
        .map(|(v, r)| v * r)
        .sum::<f64>()
}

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
    let m = cl.len();
    let limit = opts.iteration_limit(n);
    let mut x: Vec<f64> = x0
        .iter()
        .zip(lb.iter().zip(&ub))
        .map(|(&v, (&l, &u))| v.max(l).min(u))
        .collect();
    let (mut evaluations, mut failed) = match warm {
        Some(w) => (w.evaluations, w.failed_evaluations),
        None => (1, 0),
    };
    let mut p = match nlp.evaluate(&x) {
        Ok(p) if p.is_finite() => p,
        _ => return failed_start(x, evaluations, failed + 1),
    };
    let identity = |b: &mut Vec<f64>| {
        b.clear();
        b.extend((0..n * n).map(|k| if k % (n + 1) == 0 { 1.0 } else { 0.0 }));
    };
    let mut bmat = Vec::new();
    identity(&mut bmat);
    let mut r = vec![0.0; m];
    let mut iteration = 0;
    let mut step_len = 0.0;
    if let Some(w) = warm
        && w.hessian.len() == n * n
        && w.extra.len() == m + 1
    {
        bmat.clone_from(&w.hessian);
        r.copy_from_slice(&w.extra[..m]);
        step_len = w.extra[m];
        iteration = w.iteration;
    }
    let mut reset = false;
    let mut status = Status::SubproblemFailed;
    let mut optimality;
    loop {
        let feas = violation(&x, &lb, &ub, &p.c, &cl, &cu);
        let rows = qp_rows(&x, &lb, &ub, &p, &cl, &cu);
        let rmax = r.iter().fold(1.0f64, |a, &v| a.max(v));
        let step = match qp_step(&bmat, &p, &rows, n, (10.0 * rmax).max(100.0)) {
            Ok(s) => Some(s),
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
        optimality = step.as_ref().map_or(f64::NAN, |st| {
            kkt_measure(&bmat, &p.grad, st, &rows, opts.optimality_tol)
        });
        if !reset {
            let mut extra = r.clone();
            extra.push(step_len);
            observe(&Iterate {
                iteration,
                x: x.clone(),
                f: p.f,
                c: p.c.clone(),
                optimality,
                feasibility: feas,
                step: step_len,
                merit: merit(&p, &r, &cl, &cu),
                evaluations,
                failed_evaluations: failed,
                state: Some(WarmStart {
                    hessian: bmat.clone(),
                    penalty: r.first().copied().unwrap_or(0.0),
                    extra,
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
        // Kraft's penalty update, per constraint, from the QP multipliers.
        let mut u = vec![0.0f64; m];
        for (row, z) in rows.iter().zip(&step.z) {
            if let Some(i) = row.constraint {
                u[i] += z.abs();
            }
        }
        for (ri, ui) in r.iter_mut().zip(&u) {
            *ri = ui.max(0.5 * (*ri + ui));
        }
        let viols = violations(&p.c, &cl, &cu);
        let t0 = merit(&p, &r, &cl, &cu);
        let gd: f64 = p.grad.iter().zip(&step.d).map(|(a, b)| a * b).sum();
        let h3 = gd - viols.iter().zip(&r).map(|(v, r)| v * r).sum::<f64>();
        // Round-off of the merit function: relative to its value and to the size of its
        // terms (‖∇f‖∞ ‖x‖∞ estimates them).
        let gmax = p.grad.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let xmax = x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let roundoff = 1e-15 * t0.abs().max(1.0).max(gmax * xmax);
        let mut alpha = 1.0f64;
        let mut accepted = None;
        for line in 0..10 {
            let xt = trial(&x, &step.d, alpha, &lb, &ub);
            evaluations += 1;
            match nlp.evaluate(&xt) {
                Ok(pt) if pt.is_finite() => {
                    let t = merit(&pt, &r, &cl, &cu);
                    let h1 = t - t0;
                    let predicted = alpha * h3;
                    // Kraft's acceptance; below round-off (a step whose predicted change
                    // the merit function cannot resolve), the full step is taken if it
                    // does not raise the merit function beyond round-off.
                    if h1 <= 0.1 * predicted.min(0.0)
                        || (-predicted <= roundoff && line == 0 && h1 <= 10.0 * roundoff)
                    {
                        accepted = Some((xt, pt));
                        break;
                    }
                    let interp = if predicted < 0.0 {
                        predicted / (2.0 * (predicted - h1))
                    } else {
                        0.5
                    };
                    alpha *= interp.clamp(0.1, 0.9);
                }
                _ => {
                    failed += 1;
                    alpha *= 0.1;
                }
            }
        }
        let Some((xn, pn)) = accepted else {
            if !reset {
                identity(&mut bmat);
                reset = true;
                continue;
            }
            if feas > opts.feasibility_tol {
                match feasibility_step(&x, &lb, &ub, &p, &cl, &cu) {
                    Some((_, pred)) if pred <= STATIONARY_VIOLATION * viols.iter().sum::<f64>() => {
                        status = Status::Infeasible;
                        break;
                    }
                    Some((d, pred)) => {
                        let v0 = viols.iter().sum::<f64>();
                        let bounds = Bounds {
                            lb: &lb,
                            ub: &ub,
                            cl: &cl,
                            cu: &cu,
                        };
                        let restored = restoration_search(
                            nlp,
                            &x,
                            &d,
                            v0,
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
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let term_new = multiplier_term(&rows, &step, &pn, n);
        let y: Vec<f64> = (0..n)
            .map(|j| (pn.grad[j] + term_new[j]) - (p.grad[j] + step.constraint_term[j]))
            .collect();
        if iteration == 0 || reset {
            // B0 = (yᵀy / sᵀy) I before the first update (and after a reset), not in
            // Kraft's code: without it the 100-variable Rosenbrock of the hard-case
            // suite does not converge in 1000 iterations.
            let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
            let yy: f64 = y.iter().map(|a| a * a).sum();
            if sy > 0.0 && yy.is_finite() {
                let g = yy / sy;
                bmat.iter_mut().enumerate().for_each(|(k, v)| {
                    *v = if k % (n + 1) == 0 { g } else { 0.0 };
                });
            }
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
