//! Automatic scaling of a problem from its starting point.
//!
//! Both optimizers work on the scaled problem
//!
//! ```text
//! x = D u,   f_s(u) = σ_f f(D u),   c_s(u) = Σ_c c(D u)
//! ```
//!
//! with diagonal factors chosen once, at the starting point x0, and kept for the whole run
//! (a resumed run reuses the recorded ones):
//!
//! - variables: `D_j` is the power of 2 nearest `|x0_j|` when `|x0_j|` lies outside
//!   `[0.1, 10]`, else 1 (a variable that starts at 0 is not scaled; its magnitude is
//!   unknown). Variables of order 1e-6 and 1e6 both become of order 1.
//! - objective and constraints: gradient-based scaling as in IPOPT
//!   (`nlp_scaling_method = gradient-based`, `nlp_scaling_max_gradient = 100`): with the
//!   gradients taken with respect to u, `σ = min(1, 100 / ‖∇‖∞)`, at least 1e-8, rounded
//!   down to a power of 2. Functions whose gradients are at most 100 are left alone.
//!
//! Powers of 2 make scaling and unscaling exact in floating point, so a problem whose
//! factors are all 1 is solved along exactly the same iterates as without scaling.
//! Every figure the optimizers report (x, f, c, feasibility) is in the problem's units;
//! the optimality measure is the scaled one (it is relative to the gradient norm).

use super::{Iterate, Nlp, OptimResult, Options, Point, Status, WarmStart, violation};

/// Scaling factors: `x = x_factor · u`, `f_s = f_factor · f`, `c_s = c_factor · c`.
#[derive(Clone, Debug, PartialEq)]
pub struct Scaling {
    /// Variable factors `D_j` (n).
    pub x: Vec<f64>,
    /// Objective factor σ_f.
    pub f: f64,
    /// Constraint factors (m).
    pub c: Vec<f64>,
}

fn pow2_near(v: f64) -> f64 {
    2f64.powi(v.log2().round() as i32)
}

fn pow2_below(v: f64) -> f64 {
    2f64.powi(v.log2().floor() as i32)
}

/// Largest gradient entry, at most; above it a function is scaled down.
pub const MAX_GRADIENT: f64 = 100.0;

impl Scaling {
    /// No scaling.
    pub fn identity(n: usize, m: usize) -> Scaling {
        Scaling {
            x: vec![1.0; n],
            f: 1.0,
            c: vec![1.0; m],
        }
    }

    /// The factors for a problem at its starting point `x0` with values `p` there.
    pub fn at_start(x0: &[f64], p: &Point) -> Scaling {
        let n = x0.len();
        let m = p.c.len();
        let x: Vec<f64> = x0
            .iter()
            .map(|&v| {
                let a = v.abs();
                if a.is_finite() && a > 0.0 && !(0.1..=10.0).contains(&a) {
                    pow2_near(a)
                } else {
                    1.0
                }
            })
            .collect();
        let factor = |g: &mut dyn Iterator<Item = f64>| {
            let gmax = g.fold(0.0f64, |a, v| a.max(v.abs()));
            if gmax.is_finite() && gmax > MAX_GRADIENT {
                pow2_below((MAX_GRADIENT / gmax).max(1e-8))
            } else {
                1.0
            }
        };
        let f = factor(&mut p.grad.iter().zip(&x).map(|(g, d)| g * d));
        let c = (0..m)
            .map(|i| factor(&mut (0..n).map(|j| p.jac[i * n + j] * x[j])))
            .collect();
        Scaling { x, f, c }
    }

    /// Whether every factor is 1.
    pub fn is_identity(&self) -> bool {
        self.f == 1.0 && self.x.iter().chain(&self.c).all(|&v| v == 1.0)
    }

    /// The factors as one vector `[x…, f, c…]` (for recording).
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = self.x.clone();
        v.push(self.f);
        v.extend(&self.c);
        v
    }

    /// The factors from [`Scaling::to_vec`]'s vector, if its length fits n and m and every
    /// factor is positive and finite.
    pub fn from_vec(v: &[f64], n: usize, m: usize) -> Option<Scaling> {
        if v.len() != n + 1 + m || v.iter().any(|&s| !(s.is_finite() && s > 0.0)) {
            return None;
        }
        Some(Scaling {
            x: v[..n].to_vec(),
            f: v[n],
            c: v[n + 1..].to_vec(),
        })
    }

    /// A one-paragraph summary for `--verbose`: the range of each kind of factor.
    pub fn describe(&self) -> String {
        let range = |v: &[f64]| {
            let (lo, hi) = v
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &s| (a.min(s), b.max(s)));
            if v.is_empty() {
                "none".to_string()
            } else if lo == hi {
                format!("{lo:e}")
            } else {
                format!("{lo:e} .. {hi:e}")
            }
        };
        let scaled = self.x.iter().filter(|&&s| s != 1.0).count();
        format!(
            "automatic scaling: variables {} ({scaled} of {} scaled), objective {:e}, constraints {}",
            range(&self.x),
            self.x.len(),
            self.f,
            range(&self.c)
        )
    }
}

/// The scaled view of a problem. The first evaluation at the starting point (made to
/// compute the factors) is kept and handed out once, so scaling costs no evaluation.
struct Scaled<'a> {
    inner: &'a mut dyn Nlp,
    s: Scaling,
    first: Option<(Vec<f64>, Point)>,
}

impl Scaled<'_> {
    fn scale_point(&self, mut p: Point) -> Point {
        let n = self.s.x.len();
        p.f *= self.s.f;
        for (g, d) in p.grad.iter_mut().zip(&self.s.x) {
            *g *= self.s.f * d;
        }
        for (i, (c, sc)) in p.c.iter_mut().zip(&self.s.c).enumerate() {
            *c *= sc;
            for j in 0..n {
                p.jac[i * n + j] *= sc * self.s.x[j];
            }
        }
        p
    }
}

impl Nlp for Scaled<'_> {
    fn n(&self) -> usize {
        self.inner.n()
    }

    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (lb, ub) = self.inner.bounds();
        let div =
            |v: Vec<f64>| -> Vec<f64> { v.iter().zip(&self.s.x).map(|(b, d)| b / d).collect() };
        (div(lb), div(ub))
    }

    fn constraint_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let (cl, cu) = self.inner.constraint_bounds();
        let mul =
            |v: Vec<f64>| -> Vec<f64> { v.iter().zip(&self.s.c).map(|(b, s)| b * s).collect() };
        (mul(cl), mul(cu))
    }

    fn evaluate(&mut self, u: &[f64]) -> Result<Point, String> {
        let x: Vec<f64> = u.iter().zip(&self.s.x).map(|(a, d)| a * d).collect();
        if let Some((x0, p)) = self.first.take()
            && x0 == x
        {
            return Ok(self.scale_point(p));
        }
        let p = self.inner.evaluate(&x)?;
        Ok(self.scale_point(p))
    }
}

/// The inner optimizer's signature: problem, start, warm start, options, observer.
pub type Solver =
    fn(&mut dyn Nlp, &[f64], Option<&WarmStart>, &Options, &mut dyn FnMut(&Iterate)) -> OptimResult;

/// Runs `solver` on the automatically scaled problem (when `opts.auto_scale`, or with the
/// warm start's recorded scaling) and reports everything in the problem's units. The
/// scaling used is in every observed iterate's [`WarmStart::scaling`].
pub fn run_scaled(
    nlp: &mut dyn Nlp,
    x0: &[f64],
    warm: Option<&WarmStart>,
    opts: &Options,
    observe: &mut dyn FnMut(&Iterate),
    solver: Solver,
) -> OptimResult {
    let n = nlp.n();
    let (lb, ub) = nlp.bounds();
    let (cl, cu) = nlp.constraint_bounds();
    let m = cl.len();
    let x0: Vec<f64> = x0
        .iter()
        .zip(lb.iter().zip(&ub))
        .map(|(&v, (&l, &u))| v.max(l).min(u))
        .collect();
    let recorded = warm.and_then(|w| Scaling::from_vec(&w.scaling, n, m));
    let (s, first) = match recorded {
        Some(s) => (s, None),
        None if warm.is_none() && opts.auto_scale => match nlp.evaluate(&x0) {
            Ok(p) if p.is_finite() && p.c.len() == m && p.grad.len() == n => {
                (Scaling::at_start(&x0, &p), Some((x0.clone(), p)))
            }
            _ => {
                return OptimResult {
                    status: Status::EvaluationFailed,
                    x: x0,
                    f: f64::NAN,
                    c: vec![],
                    iterations: 0,
                    evaluations: 1,
                    failed_evaluations: 1,
                    optimality: f64::NAN,
                    feasibility: f64::NAN,
                };
            }
        },
        None => return solver(nlp, &x0, warm, opts, observe),
    };
    let u0: Vec<f64> = x0.iter().zip(&s.x).map(|(a, d)| a / d).collect();
    let cmin = s.c.iter().fold(1.0f64, |a, &v| a.min(v));
    let inner_opts = Options {
        feasibility_tol: opts.feasibility_tol * cmin,
        unbounded_below: opts.unbounded_below * s.f,
        ..opts.clone()
    };
    let sv = s.to_vec();
    let unscale_x = |u: &[f64]| -> Vec<f64> { u.iter().zip(&s.x).map(|(a, d)| a * d).collect() };
    let unscale_c = |c: &[f64]| -> Vec<f64> { c.iter().zip(&s.c).map(|(a, d)| a / d).collect() };
    let mut scaled = Scaled {
        inner: nlp,
        s: s.clone(),
        first,
    };
    let mut wrapped = |it: &Iterate| {
        let x = unscale_x(&it.x);
        let c = unscale_c(&it.c);
        let feasibility = if c.len() == m {
            violation(&x, &lb, &ub, &c, &cl, &cu)
        } else {
            it.feasibility
        };
        observe(&Iterate {
            x,
            f: it.f / s.f,
            c,
            feasibility,
            state: it.state.clone().map(|mut w| {
                w.scaling.clone_from(&sv);
                w
            }),
            ..it.clone()
        });
    };
    let mut r = solver(&mut scaled, &u0, warm, &inner_opts, &mut wrapped);
    r.x = unscale_x(&r.x);
    r.f /= s.f;
    r.c = unscale_c(&r.c);
    if r.c.len() == m {
        r.feasibility = violation(&r.x, &lb, &ub, &r.c, &cl, &cu);
    }
    r
}
