//! Kraft's SLSQP (the paper's algorithm, as in PySLSQP and NLopt), through the `slsqp`
//! crate, behind the same [`Nlp`] interface.
//!
//! The crate takes inequality constraints `h(x) <= 0`; an equality `c = b` is passed as
//! the pair `c - b <= 0` and `b - c <= 0`, and two-sided constraints as their finite sides.
//! Each point is evaluated once: the objective and constraint callbacks at the same x share
//! one model evaluation through a cache.

use super::{Iterate, Nlp, OptimResult, Options, Point, Status, violation};
use std::cell::RefCell;

/// One side of a constraint as the crate's callback: `sign * (c_i - bound)`.
type SideFn<'a> = Box<dyn Fn(&[f64], Option<&mut [f64]>, &mut ()) -> f64 + 'a>;

struct Cache<'a> {
    nlp: &'a mut dyn Nlp,
    x: Vec<f64>,
    point: Option<Result<Point, String>>,
    evaluations: usize,
    failed: usize,
}

impl Cache<'_> {
    fn at(&mut self, x: &[f64]) -> Option<&Point> {
        if self.point.is_none() || self.x != x {
            self.x = x.to_vec();
            self.evaluations += 1;
            let r = self.nlp.evaluate(x);
            let ok = matches!(&r, Ok(p) if p.is_finite());
            if !ok {
                self.failed += 1;
            }
            self.point = Some(if ok {
                r
            } else {
                Err("failed evaluation".into())
            });
        }
        self.point.as_ref().and_then(|p| p.as_ref().ok())
    }
}

/// Minimizes `nlp` from `x0` with SLSQP. Variables are clipped into their bounds first;
/// infinite bounds are passed as ±1e20.
pub fn minimize(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
) -> OptimResult {
    let n = nlp.n();
    let (lb, ub) = nlp.bounds();
    let (cl, cu) = nlp.constraint_bounds();
    let bounds: Vec<(f64, f64)> = lb
        .iter()
        .zip(&ub)
        .map(|(&l, &u)| (l.max(-1e20), u.min(1e20)))
        .collect();
    let x0: Vec<f64> = x0
        .iter()
        .zip(&bounds)
        .map(|(&v, &(l, u))| v.max(l).min(u))
        .collect();
    // (constraint index, sign, bound): sign * (c_i - bound) <= 0
    let mut sides: Vec<(usize, f64, f64)> = Vec::new();
    for i in 0..cl.len() {
        if cu[i].is_finite() {
            sides.push((i, 1.0, cu[i]));
        }
        if cl[i].is_finite() {
            sides.push((i, -1.0, cl[i]));
        }
    }
    let cache = RefCell::new(Cache {
        nlp,
        x: vec![],
        point: None,
        evaluations: 0,
        failed: 0,
    });
    let iterates = RefCell::new(0usize);
    let objective = |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| -> f64 {
        let mut c = cache.borrow_mut();
        match c.at(x) {
            Some(p) => {
                if let Some(g) = g {
                    g.copy_from_slice(&p.grad);
                }
                p.f
            }
            None => {
                if let Some(g) = g {
                    g.iter_mut().for_each(|v| *v = 0.0);
                }
                f64::NAN
            }
        }
    };
    let side_fns: Vec<SideFn<'_>> = sides
        .iter()
        .map(|&(i, sign, bound)| {
            let cache = &cache;
            Box::new(move |x: &[f64], g: Option<&mut [f64]>, _: &mut ()| -> f64 {
                let mut c = cache.borrow_mut();
                match c.at(x) {
                    Some(p) => {
                        if let Some(g) = g {
                            for j in 0..n {
                                g[j] = sign * p.jac[i * n + j];
                            }
                        }
                        sign * (p.c[i] - bound)
                    }
                    None => f64::NAN,
                }
            }) as SideFn<'_>
        })
        .collect();
    let tols = slsqp::StopTols {
        ftol_rel: opts.optimality_tol * 1e-2,
        ftol_abs: 0.0,
        xtol_rel: opts.optimality_tol * 1e-2,
        xtol_abs: vec![],
    };
    // The crate counts objective evaluations; allow a line search per iteration.
    let maxeval = opts.iteration_limit(n) * 10;
    // NLopt's SLSQP may stop with "roundoff limited" before the optimum; restarting from
    // where it stopped (which resets its quasi-Newton matrix) usually finishes the job.
    // A stop is accepted when the KKT residual at the point is below the tolerance.
    let mut start = x0.clone();
    let mut outcome = slsqp::minimize(
        objective,
        &start,
        &bounds,
        &side_fns,
        (),
        maxeval,
        Some(tols.clone()),
    );
    for _ in 0..5 {
        let Err((slsqp::FailStatus::RoundoffLimited, x, _)) = &outcome else {
            break;
        };
        let optimal = {
            let mut c = cache.borrow_mut();
            c.evaluations += 1;
            let nlp: &mut dyn Nlp = &mut *c.nlp;
            super::sqp::kkt_residual(nlp, x).is_some_and(|r| r <= 1e2 * opts.optimality_tol)
        };
        if optimal || *x == start {
            break;
        }
        start = x.clone();
        cache.borrow_mut().point = None;
        outcome = slsqp::minimize(
            objective,
            &start,
            &bounds,
            &side_fns,
            (),
            maxeval,
            Some(tols.clone()),
        );
    }
    let (ok, status, x) = match outcome {
        Ok((s, x, _)) => (true, s, x),
        Err((e, x, _)) => {
            let st = match e {
                slsqp::FailStatus::RoundoffLimited => Status::LineSearchFailed,
                _ => Status::SubproblemFailed,
            };
            // NLopt's SLSQP reports "roundoff limited" when its line search cannot improve
            // on a point that already meets the tolerances to working precision; at a
            // feasible point that is convergence.
            if matches!(e, slsqp::FailStatus::RoundoffLimited) {
                let kkt = {
                    let mut c = cache.borrow_mut();
                    c.evaluations += 1;
                    let nlp: &mut dyn Nlp = &mut *c.nlp;
                    super::sqp::kkt_residual(nlp, &x)
                };
                cache.borrow_mut().point = None;
                let mut c = cache.borrow_mut();
                if let (Some(p), Some(kkt)) = (c.at(&x), kkt) {
                    let (f, cv) = (p.f, p.c.clone());
                    let feasibility = violation(&x, &lb, &ub, &cv, &cl, &cu);
                    if feasibility <= opts.feasibility_tol.sqrt()
                        && kkt <= 1e2 * opts.optimality_tol
                    {
                        let evaluations = c.evaluations;
                        let failed = c.failed;
                        drop(c);
                        observe(&Iterate {
                            iteration: 1,
                            x: x.clone(),
                            f,
                            c: cv.clone(),
                            optimality: f64::NAN,
                            feasibility,
                            step: 1.0,
                            merit: f,
                            evaluations,
                            failed_evaluations: failed,
                            state: None,
                        });
                        return OptimResult {
                            status: Status::Converged,
                            x,
                            f,
                            c: cv,
                            iterations: 1,
                            evaluations,
                            failed_evaluations: failed,
                            optimality: f64::NAN,
                            feasibility,
                        };
                    }
                }
            }
            let mut c = cache.borrow_mut();
            let failed_start = c.at(&x0).is_none();
            drop(c);
            let status = if failed_start {
                Status::EvaluationFailed
            } else {
                st
            };
            let mut c = cache.borrow_mut();
            let (f, cv) = c.at(&x).map_or((f64::NAN, vec![]), |p| (p.f, p.c.clone()));
            let feasibility = if cv.is_empty() {
                f64::NAN
            } else {
                violation(&x, &lb, &ub, &cv, &cl, &cu)
            };
            return OptimResult {
                status,
                x,
                f,
                c: cv,
                iterations: *iterates.borrow(),
                evaluations: c.evaluations,
                failed_evaluations: c.failed,
                optimality: f64::NAN,
                feasibility,
            };
        }
    };
    let mut c = cache.borrow_mut();
    let (f, cv) = c.at(&x).map_or((f64::NAN, vec![]), |p| (p.f, p.c.clone()));
    let feasibility = violation(&x, &lb, &ub, &cv, &cl, &cu);
    let status = match status {
        slsqp::SuccessStatus::MaxEvalReached | slsqp::SuccessStatus::MaxTimeReached => {
            Status::IterationLimit
        }
        _ if ok && feasibility <= opts.feasibility_tol.sqrt() => Status::Converged,
        _ => Status::Infeasible,
    };
    observe(&Iterate {
        iteration: 1,
        x: x.clone(),
        f,
        c: cv.clone(),
        optimality: f64::NAN,
        feasibility,
        step: 1.0,
        merit: f,
        evaluations: c.evaluations,
        failed_evaluations: c.failed,
        state: None,
    });
    OptimResult {
        status,
        x,
        f,
        c: cv,
        iterations: 1,
        evaluations: c.evaluations,
        failed_evaluations: c.failed,
        optimality: f64::NAN,
        feasibility,
    }
}
