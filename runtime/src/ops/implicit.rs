//! Implicit states: `x` defined by a residual `R(x, p) = 0`, where `R` is a compiled
//! sub-program. The forward pass solves for `x` (Newton with a backtracking line search,
//! nonlinear Gauss–Seidel for coupled disciplines, or a bracketed scalar search); the
//! derivatives come from the implicit function theorem at the converged state, never from
//! the iterations:
//!
//! ```text
//! R(x*(p), p) = 0   =>   dx*/dp = -(dR/dx)^{-1} dR/dp
//! reverse:  lambda = (dR/dx)^{-T} xbar,   pbar = -(dR/dp)^T lambda
//! forward:  xdot   = -(dR/dx)^{-1} (dR/dp) pdot
//! ```
//!
//! One transposed linear solve per reverse sweep, with the factorization of `dR/dx` at
//! `x*` kept from the forward pass. `dR/dx` is assembled densely by sweeps of the
//! residual program (forward mode when every residual operator has it); when it is large
//! (n >= 64) and at most 10 % full it is factored by a sparse LU (`faer`), otherwise by a
//! dense LU with partial pivoting. Because the residual is itself a program, implicit
//! operators nest: a residual may contain another implicit operator or a scan.
//!
//! The operator's inputs are the initial guesses of the states (one per state, which carry
//! no derivative) followed by the parameters; its outputs are the converged states. A solve
//! that does not converge is an error naming the method, the iteration count and the
//! residual norms; the graph attaches the source location.

use crate::error::{EvalError, OpError};
use crate::eval::{Evaluator, Mode};
use crate::operator::{DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses};
use crate::ops::call::check_program_inputs;
use crate::ops::solve::{factor_rows, solve_rows};
use crate::program::Program;
use crate::shape::Shape;
use crate::tensor::Tensor;
use faer::Mat;
use faer::linalg::solvers::{PartialPivLu, Solve};
use faer::sparse::linalg::solvers::Lu as SparseLu;
use faer::sparse::{SparseColMat, Triplet};
use std::sync::{Arc, Mutex};

/// The residual norms of a solve's last [`History::KEEP`] iterations (bounded memory
/// however many it takes).
#[derive(Default)]
struct History {
    last: std::collections::VecDeque<f64>,
    total: usize,
}

impl History {
    const KEEP: usize = 12;

    fn push(&mut self, r: f64) {
        if self.last.len() == Self::KEEP {
            self.last.pop_front();
        }
        self.last.push_back(r);
        self.total += 1;
    }

    /// "; residual norm per iteration: ..." (empty when nothing was recorded).
    fn describe(&self) -> String {
        if self.total == 0 {
            return String::new();
        }
        let skip = self.total - self.last.len();
        let mut out = String::from("; residual norm per iteration:");
        if skip > 0 {
            out.push_str(&format!(" ({skip} earlier omitted)"));
        }
        for (k, h) in self.last.iter().enumerate() {
            out.push_str(&format!(" {}: {h:.3e}", skip + k));
        }
        out
    }
}

/// A solve's wall-clock budget.
struct Budget {
    start: std::time::Instant,
    seconds: f64,
}

impl Budget {
    fn start(seconds: f64) -> Self {
        Budget {
            start: std::time::Instant::now(),
            seconds,
        }
    }

    /// Why the solve stops, once more than the budget has passed.
    fn spent(&self) -> Option<String> {
        let t = self.start.elapsed().as_secs_f64();
        (t > self.seconds).then(|| {
            format!(
                " (past its budget of {} s, max_seconds, after {t:.1} s)",
                self.seconds
            )
        })
    }
}

/// Options of Newton's method.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonOptions {
    /// Converged when `max |R| <= atol + rtol * max |R(x0)|`.
    pub atol: f64,
    /// Relative tolerance (see `atol`).
    pub rtol: f64,
    /// Iteration limit.
    pub max_iter: usize,
    /// Backtracking line search on `|R|_2` (halving, at most 30 times).
    pub line_search: bool,
    /// Wall-clock budget of one solve in seconds (infinite: none); a solve past it
    /// fails with its residual history.
    pub max_seconds: f64,
}

impl Default for NewtonOptions {
    fn default() -> Self {
        NewtonOptions {
            atol: 1e-10,
            rtol: 0.0,
            max_iter: 50,
            line_search: true,
            max_seconds: f64::INFINITY,
        }
    }
}

/// Options of nonlinear Gauss–Seidel (block fixed-point) iteration.
#[derive(Clone, Debug, PartialEq)]
pub struct FixedPointOptions {
    /// Converged when `max |R| <= atol + rtol * max |R(x0)|`.
    pub atol: f64,
    /// Relative tolerance (see `atol`).
    pub rtol: f64,
    /// Sweep limit.
    pub max_iter: usize,
    /// Relaxation factor `omega` in `x_i <- (1 - omega) x_i + omega g_i(x)`.
    pub relax: f64,
    /// Wall-clock budget of one solve in seconds (see [`NewtonOptions::max_seconds`]).
    pub max_seconds: f64,
}

impl Default for FixedPointOptions {
    fn default() -> Self {
        FixedPointOptions {
            atol: 1e-10,
            rtol: 0.0,
            max_iter: 200,
            relax: 1.0,
            max_seconds: f64::INFINITY,
        }
    }
}

/// Options of the bracketed scalar search (Brent's method).
#[derive(Clone, Debug, PartialEq)]
pub struct BracketOptions {
    /// Lower end of the bracket.
    pub lo: f64,
    /// Upper end of the bracket.
    pub hi: f64,
    /// Converged when the bracket is narrower than `xtol * (1 + |x|)` or `|R| <= atol`.
    pub xtol: f64,
    /// Residual tolerance.
    pub atol: f64,
    /// Iteration limit.
    pub max_iter: usize,
    /// Wall-clock budget of one solve in seconds (see [`NewtonOptions::max_seconds`]).
    pub max_seconds: f64,
}

impl Default for BracketOptions {
    fn default() -> Self {
        BracketOptions {
            lo: 0.0,
            hi: 1.0,
            xtol: 1e-14,
            atol: 1e-12,
            max_iter: 200,
            max_seconds: f64::INFINITY,
        }
    }
}

/// How the state is found.
#[derive(Clone, Debug, PartialEq)]
pub enum Method {
    /// Newton's method with the Jacobian of the residual.
    Newton(NewtonOptions),
    /// Block Gauss–Seidel on `x_i = g_i(x, p)`; needs an update program whose outputs are
    /// the `g_i` (and whose residual is `x_i - g_i`).
    GaussSeidel(FixedPointOptions),
    /// Brent's method on a bracket, for one scalar state.
    Bracket(BracketOptions),
}

impl Method {
    fn label(&self) -> &'static str {
        match self {
            Method::Newton(_) => "newton",
            Method::GaussSeidel(_) => "gauss_seidel",
            Method::Bracket(_) => "bracket",
        }
    }
}

/// An implicit operator: states defined by `R(states, params) = 0`.
pub struct Implicit {
    name: String,
    residual: Arc<Program>,
    updates: Option<Arc<Program>>,
    n_states: usize,
    method: Method,
    /// Flattened state sizes and their offsets.
    sizes: Vec<usize>,
    spare: Mutex<Option<Work>>,
}

impl std::fmt::Debug for Implicit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Implicit")
            .field("name", &self.name)
            .field("n_states", &self.n_states)
            .field("method", &self.method)
            .finish_non_exhaustive()
    }
}

/// Evaluators reused between evaluations.
struct Work {
    res: Evaluator,
    upd: Option<Evaluator>,
}

/// A factorization of `dR/dx`.
enum Factor {
    Dense(PartialPivLu<f64>),
    Sparse(SparseLu<usize, f64>),
}

impl Factor {
    /// Solves `J y = rhs` (or `J^T y = rhs`) in place.
    fn solve(&self, rhs: &mut [f64], transpose: bool) {
        let n = rhs.len();
        match self {
            Factor::Dense(lu) => solve_rows(lu, rhs, n, 1, transpose),
            Factor::Sparse(lu) => {
                let mut m = Mat::from_fn(n, 1, |i, _| rhs[i]);
                if transpose {
                    lu.solve_transpose_in_place(m.as_mut());
                } else {
                    lu.solve_in_place(m.as_mut());
                }
                for (i, r) in rhs.iter_mut().enumerate() {
                    *r = m[(i, 0)];
                }
            }
        }
    }
}

/// What the derivatives need: the residual linearized at the solution with respect to
/// everything, and the factorization of `dR/dx` there.
struct ImplicitSaved {
    ev: Mutex<Evaluator>,
    factor: Factor,
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(
        0.0f64,
        |m, x| if x.is_nan() { f64::NAN } else { m.max(x.abs()) },
    )
}

fn two_norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl Implicit {
    /// An implicit operator named `name` (a label for errors, such as `"solve"`).
    /// `residual` has the states as its first `n_states` inputs and then the parameters,
    /// and one output per state with that state's shape. `updates` (for Gauss–Seidel) has
    /// the same inputs and one output per state: the right-hand side `g_i` of
    /// `x_i = g_i(x, p)`.
    pub fn new(
        name: &str,
        residual: Arc<Program>,
        n_states: usize,
        updates: Option<Arc<Program>>,
        method: Method,
    ) -> Result<Self, OpError> {
        let ins: Vec<Shape> = residual.inputs().map(|(_, s)| s.clone()).collect();
        let outs: Vec<Shape> = residual.outputs().map(|(_, s)| s.clone()).collect();
        if n_states == 0 || ins.len() < n_states {
            return Err(OpError::invalid(
                name,
                format!(
                    "the residual program has {} input(s); it needs the {n_states} state(s) first",
                    ins.len()
                ),
            ));
        }
        if outs.len() != n_states {
            return Err(OpError::invalid(
                name,
                format!(
                    "{} residual(s) for {n_states} state(s): there must be one residual per state",
                    outs.len()
                ),
            ));
        }
        for (i, (s, r)) in ins.iter().zip(&outs).enumerate() {
            if s != r {
                return Err(OpError::invalid(
                    name,
                    format!("residual {i} has shape {r} but its state has shape {s}"),
                ));
            }
        }
        match (&method, &updates) {
            (Method::GaussSeidel(_), None) => {
                return Err(OpError::invalid(
                    name,
                    "Gauss-Seidel needs each equation in the form `state == expression`",
                ));
            }
            (Method::GaussSeidel(_), Some(u)) => {
                let uo: Vec<Shape> = u.outputs().map(|(_, s)| s.clone()).collect();
                let ui: Vec<Shape> = u.inputs().map(|(_, s)| s.clone()).collect();
                if uo != outs || ui != ins {
                    return Err(OpError::invalid(
                        name,
                        "the update program must have the residual's inputs and outputs",
                    ));
                }
            }
            (Method::Bracket(b), _) => {
                let n: usize = ins[..n_states].iter().map(Shape::numel).sum();
                if n != 1 {
                    return Err(OpError::invalid(
                        name,
                        format!(
                            "a bracketed search solves for one scalar; the state has {n} elements"
                        ),
                    ));
                }
                if b.lo.partial_cmp(&b.hi) != Some(std::cmp::Ordering::Less) {
                    return Err(OpError::invalid(
                        name,
                        format!("the bracket [{}, {}] is empty", b.lo, b.hi),
                    ));
                }
            }
            _ => {}
        }
        let sizes = ins[..n_states].iter().map(Shape::numel).collect();
        Ok(Implicit {
            name: name.to_string(),
            residual,
            updates,
            n_states,
            method,
            sizes,
            spare: Mutex::new(None),
        })
    }

    /// The method.
    pub fn method(&self) -> &Method {
        &self.method
    }

    fn n(&self) -> usize {
        self.sizes.iter().sum()
    }

    fn inner(&self, e: EvalError) -> OpError {
        OpError::numerical(&self.name, format!("residual evaluation failed: {e}"))
    }

    /// Splits a flat state into the residual program's state inputs (reusing `ins`).
    fn set_states(&self, ins: &mut [Tensor], x: &[f64]) {
        let mut off = 0;
        for (t, &n) in ins.iter_mut().zip(&self.sizes) {
            t.data_mut().copy_from_slice(&x[off..off + n]);
            off += n;
        }
    }

    fn flatten(&self, ts: &[Tensor]) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.n());
        for t in ts.iter().take(self.n_states) {
            v.extend_from_slice(t.data());
        }
        v
    }

    fn residual_at(
        &self,
        ev: &mut Evaluator,
        ins: &mut [Tensor],
        x: &[f64],
    ) -> Result<Vec<f64>, OpError> {
        self.set_states(ins, x);
        let out = ev.eval(ins).map_err(|e| self.inner(e))?;
        Ok(self.flatten(&out))
    }

    /// The dense Jacobian dR/dx at `x` (row-major) and its factorization.
    fn jacobian(
        &self,
        ev: &mut Evaluator,
        ins: &mut [Tensor],
        x: &[f64],
    ) -> Result<Factor, OpError> {
        self.set_states(ins, x);
        let idx: Vec<usize> = (0..self.n_states).collect();
        let j = ev
            .jacobian(ins, &idx, &idx, Mode::Auto)
            .map_err(|e| self.inner(e))?;
        let n = self.n();
        if let Some(bad) = j.data.iter().find(|v| !v.is_finite()) {
            return Err(OpError::numerical(
                &self.name,
                format!("the Jacobian of the residual has a non-finite entry ({bad})"),
            ));
        }
        let nnz = j.data.iter().filter(|v| **v != 0.0).count();
        if n >= 64 && nnz * 10 <= n * n {
            let mut trip = Vec::with_capacity(nnz);
            for r in 0..n {
                for c in 0..n {
                    let v = j.data[r * n + c];
                    if v != 0.0 {
                        trip.push(Triplet {
                            row: r,
                            col: c,
                            val: v,
                        });
                    }
                }
            }
            let singular = |m: String| {
                OpError::numerical(
                    &self.name,
                    format!("the {n}x{n} Jacobian of the residual is singular ({m})"),
                )
            };
            let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trip)
                .map_err(|e| singular(format!("{e:?}")))?;
            let lu = a.sp_lu().map_err(|e| singular(format!("{e:?}")))?;
            return Ok(Factor::Sparse(lu));
        }
        let lu = factor_rows(&self.name, &j.data, n).map_err(|e| match e {
            OpError::Numerical { message, .. } => {
                OpError::numerical(&self.name, format!("Jacobian of the residual: {message}"))
            }
            e => e,
        })?;
        Ok(Factor::Dense(lu))
    }

    fn not_converged(&self, iters: usize, r0: f64, r: f64, why: &str) -> OpError {
        self.not_converged_after(iters, r0, r, why, &History::default())
    }

    /// [`Self::not_converged`] with the residual norms of the last iterations.
    fn not_converged_after(
        &self,
        iters: usize,
        r0: f64,
        r: f64,
        why: &str,
        history: &History,
    ) -> OpError {
        let shown = history.describe();
        OpError::numerical(
            &self.name,
            format!(
                "{} did not converge{why}: after {iters} iteration(s) the residual norm is {r:.3e} (initially {r0:.3e}){shown}",
                self.method.label()
            ),
        )
    }

    fn newton(
        &self,
        o: &NewtonOptions,
        w: &mut Work,
        ins: &mut [Tensor],
        mut x: Vec<f64>,
    ) -> Result<Vec<f64>, OpError> {
        let mut r = self.residual_at(&mut w.res, ins, &x)?;
        let r0 = inf_norm(&r);
        if !r0.is_finite() {
            return Err(OpError::numerical(
                &self.name,
                "the residual is not finite at the initial guess",
            ));
        }
        let tol = o.atol + o.rtol * r0;
        let clock = Budget::start(o.max_seconds);
        let mut history = History::default();
        let mut k = 0;
        loop {
            let rn = inf_norm(&r);
            history.push(rn);
            if rn <= tol {
                return Ok(x);
            }
            if k >= o.max_iter {
                return Err(self.not_converged_after(k, r0, rn, "", &history));
            }
            if let Some(why) = clock.spent() {
                return Err(self.not_converged_after(k, r0, rn, &why, &history));
            }
            k += 1;
            let f = self.jacobian(&mut w.res, ins, &x)?;
            let mut d: Vec<f64> = r.iter().map(|v| -v).collect();
            f.solve(&mut d, false);
            let n0 = two_norm(&r);
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..=30 {
                let xt: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + alpha * b).collect();
                match self.residual_at(&mut w.res, ins, &xt) {
                    Ok(rt) => {
                        let nt = two_norm(&rt);
                        if nt.is_finite() && (!o.line_search || nt <= (1.0 - 1e-4 * alpha) * n0) {
                            accepted = Some((xt, rt));
                            break;
                        }
                    }
                    Err(e) if !o.line_search => return Err(e),
                    Err(_) => {}
                }
                if !o.line_search {
                    break;
                }
                alpha *= 0.5;
            }
            match accepted {
                Some((xt, rt)) => {
                    x = xt;
                    r = rt;
                }
                None => {
                    // The Newton direction does not decrease |R| (a singular or badly
                    // scaled problem, or a residual already at round-off above `atol`).
                    return Err(self.not_converged_after(
                        k,
                        r0,
                        rn,
                        " (the line search found no decrease)",
                        &history,
                    ));
                }
            }
        }
    }

    fn gauss_seidel(
        &self,
        o: &FixedPointOptions,
        w: &mut Work,
        ins: &mut [Tensor],
        mut x: Vec<f64>,
    ) -> Result<Vec<f64>, OpError> {
        let upd = w.upd.as_mut().expect("checked at construction");
        let mut r = self.residual_at(&mut w.res, ins, &x)?;
        let r0 = inf_norm(&r);
        if !r0.is_finite() {
            return Err(OpError::numerical(
                &self.name,
                "the residual is not finite at the initial guess",
            ));
        }
        let tol = o.atol + o.rtol * r0;
        let clock = Budget::start(o.max_seconds);
        let mut history = History::default();
        let mut k = 0;
        loop {
            let rn = inf_norm(&r);
            history.push(rn);
            if rn <= tol {
                return Ok(x);
            }
            if !rn.is_finite() {
                return Err(self.not_converged_after(
                    k,
                    r0,
                    rn,
                    " (the iteration diverged)",
                    &history,
                ));
            }
            if k >= o.max_iter {
                return Err(self.not_converged_after(k, r0, rn, "", &history));
            }
            if let Some(why) = clock.spent() {
                return Err(self.not_converged_after(k, r0, rn, &why, &history));
            }
            k += 1;
            let mut off = 0;
            for (i, &n) in self.sizes.iter().enumerate() {
                self.set_states(ins, &x);
                let g = upd.eval(ins).map_err(|e| self.inner(e))?;
                for (xj, gj) in x[off..off + n].iter_mut().zip(g[i].data()) {
                    *xj = (1.0 - o.relax) * *xj + o.relax * gj;
                }
                off += n;
            }
            r = self.residual_at(&mut w.res, ins, &x)?;
        }
    }

    fn bracket(
        &self,
        o: &BracketOptions,
        w: &mut Work,
        ins: &mut [Tensor],
    ) -> Result<Vec<f64>, OpError> {
        let mut f = |x: f64| -> Result<f64, OpError> {
            let r = self.residual_at(&mut w.res, ins, &[x])?;
            Ok(r[0])
        };
        let (mut a, mut b) = (o.lo, o.hi);
        let (mut fa, mut fb) = (f(a)?, f(b)?);
        if !(fa.is_finite() && fb.is_finite()) {
            return Err(OpError::numerical(
                &self.name,
                format!(
                    "the residual is not finite at the bracket ends: R({a}) = {fa}, R({b}) = {fb}"
                ),
            ));
        }
        if fa == 0.0 {
            return Ok(vec![a]);
        }
        if fb == 0.0 {
            return Ok(vec![b]);
        }
        if fa.signum() == fb.signum() {
            return Err(OpError::numerical(
                &self.name,
                format!(
                    "the residual does not change sign over the bracket [{a}, {b}]: R({a}) = {fa:.6e}, R({b}) = {fb:.6e}"
                ),
            ));
        }
        // Brent's method (inverse quadratic interpolation, secant, bisection).
        let (mut c, mut fc) = (a, fa);
        let mut d = b - a;
        let mut e = d;
        let clock = Budget::start(o.max_seconds);
        for k in 0..o.max_iter {
            if let Some(why) = clock.spent() {
                return Err(self.not_converged(k, fa.abs().max(fc.abs()), fb.abs(), &why));
            }
            if fb.signum() == fc.signum() {
                c = a;
                fc = fa;
                d = b - a;
                e = d;
            }
            if fc.abs() < fb.abs() {
                a = b;
                b = c;
                c = a;
                fa = fb;
                fb = fc;
                fc = fa;
            }
            let tol1 = 2.0 * f64::EPSILON * b.abs() + 0.5 * o.xtol * (1.0 + b.abs());
            let xm = 0.5 * (c - b);
            if xm.abs() <= tol1 || fb.abs() <= o.atol {
                return Ok(vec![b]);
            }
            if e.abs() >= tol1 && fa.abs() > fb.abs() {
                let s = fb / fa;
                let (mut p, mut q);
                if a == c {
                    p = 2.0 * xm * s;
                    q = 1.0 - s;
                } else {
                    let qq = fa / fc;
                    let r = fb / fc;
                    p = s * (2.0 * xm * qq * (qq - r) - (b - a) * (r - 1.0));
                    q = (qq - 1.0) * (r - 1.0) * (s - 1.0);
                }
                if p > 0.0 {
                    q = -q;
                }
                p = p.abs();
                let min1 = 3.0 * xm * q - (tol1 * q).abs();
                let min2 = (e * q).abs();
                if 2.0 * p < min1.min(min2) {
                    e = d;
                    d = p / q;
                } else {
                    d = xm;
                    e = d;
                }
            } else {
                d = xm;
                e = d;
            }
            a = b;
            fa = fb;
            b += if d.abs() > tol1 { d } else { tol1.copysign(xm) };
            fb = f(b)?;
            if !fb.is_finite() {
                return Err(OpError::numerical(
                    &self.name,
                    format!("the residual is not finite at x = {b}"),
                ));
            }
        }
        Err(self.not_converged(o.max_iter, fa.abs().max(fc.abs()), fb.abs(), ""))
    }

    fn work(&self) -> Work {
        Work {
            res: self.residual.evaluator(),
            upd: self.updates.as_ref().map(|u| u.evaluator()),
        }
    }
}

impl Operator for Implicit {
    fn name(&self) -> &str {
        &self.name
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        check_program_inputs(&self.name, &self.residual, inputs)?;
        let want: Vec<&Shape> = self.residual.inputs().map(|(_, s)| s).collect();
        Ok(want[..self.n_states].iter().map(|s| (*s).clone()).collect())
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let mut ins: Vec<Tensor> = inputs.iter().map(|t| (*t).clone()).collect();
        if let Some((i, t)) = inputs
            .iter()
            .enumerate()
            .skip(self.n_states)
            .find(|(_, t)| !t.is_finite())
        {
            return Err(OpError::numerical(
                &self.name,
                format!(
                    "parameter {} of the solve is not finite ({})",
                    i - self.n_states,
                    t.shape()
                ),
            ));
        }
        let mut w = {
            let mut slot = self.spare.lock().unwrap_or_else(|p| p.into_inner());
            slot.take().unwrap_or_else(|| self.work())
        };
        let x0 = self.flatten(&ins);
        let result = match &self.method {
            Method::Newton(o) => self.newton(o, &mut w, &mut ins, x0),
            Method::GaussSeidel(o) => self.gauss_seidel(o, &mut w, &mut ins, x0),
            Method::Bracket(o) => self.bracket(o, &mut w, &mut ins),
        };
        let saved = match result {
            Ok(x) => {
                let mut off = 0;
                for (o, &n) in outputs.iter_mut().zip(&self.sizes) {
                    o.data_mut().copy_from_slice(&x[off..off + n]);
                    off += n;
                }
                if save {
                    let factor = self.jacobian(&mut w.res, &mut ins, &x)?;
                    let mut ev = self.residual.evaluator();
                    self.set_states(&mut ins, &x);
                    let all: Vec<usize> = (0..self.residual.n_inputs()).collect();
                    let of: Vec<usize> = (0..self.n_states).collect();
                    ev.linearize(&ins, &all, &of).map_err(|e| self.inner(e))?;
                    Some(Box::new(ImplicitSaved {
                        ev: Mutex::new(ev),
                        factor,
                    })
                        as Box<dyn std::any::Any + Send + Sync>)
                } else {
                    None
                }
            }
            Err(e) => {
                *self.spare.lock().unwrap_or_else(|p| p.into_inner()) = Some(w);
                return Err(e);
            }
        };
        *self.spare.lock().unwrap_or_else(|p| p.into_inner()) = Some(w);
        Ok(saved)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let s = args.saved::<ImplicitSaved>()?;
        let mut lam = self.flatten(cot);
        s.factor.solve(&mut lam, true);
        let mut w: Vec<Tensor> = Vec::with_capacity(self.n_states);
        let mut off = 0;
        for (i, &n) in self.sizes.iter().enumerate() {
            w.push(Tensor::new(
                args.output_shape(i).clone(),
                lam[off..off + n].to_vec(),
            )?);
            off += n;
        }
        let mut ev = s.ev.lock().unwrap_or_else(|p| p.into_inner());
        let g = ev.vjp(&w).map_err(|e| self.inner(e))?;
        Ok(g.into_iter()
            .enumerate()
            .map(|(i, mut t)| {
                (i >= self.n_states && wanted[i]).then(|| {
                    t.scale(-1.0);
                    t
                })
            })
            .collect())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let s = args.saved::<ImplicitSaved>()?;
        let v: Vec<Tensor> = tan
            .iter()
            .enumerate()
            .map(|(i, t)| match t {
                Some(t) if i >= self.n_states => (*t).clone(),
                _ => Tensor::zeros(args.input_shape(i).clone()),
            })
            .collect();
        let mut ev = s.ev.lock().unwrap_or_else(|p| p.into_inner());
        let rdot = ev.jvp(&v).map_err(|e| self.inner(e))?;
        let mut d: Vec<f64> = self.flatten(&rdot).iter().map(|x| -x).collect();
        s.factor.solve(&mut d, false);
        let mut out = OutputTangents::new();
        let mut off = 0;
        for (i, &n) in self.sizes.iter().enumerate() {
            out.push(Tensor::new(
                args.output_shape(i).clone(),
                d[off..off + n].to_vec(),
            )?);
            off += n;
        }
        Ok(out)
    }

    fn has_jvp(&self) -> bool {
        self.residual.instrs.iter().all(|i| i.op.has_jvp())
    }

    fn foldable(&self) -> bool {
        true
    }
}
