//! Derivative checks, for one operator or a whole program: reverse- and forward-mode
//! Jacobians against central finite differences with a relative step, reverse against
//! forward, and the dot-product test `<vjp(w), v> = <w, jvp(v)>` with seeded random
//! vectors. Every operator and every model is tested through this one harness.
//!
//! Error measures:
//! - finite differences, entry by entry: `|a - b| / max(|a|, |b|, 1e-3 * rowmax, 1e-300)`
//!   where `rowmax` is the largest magnitude in that output element's row (entries much
//!   smaller than the largest of their row are compared on the row's scale, since
//!   finite-difference noise is absolute; when [`check_operator`] checks one input of
//!   several alone, `rowmax` is that of the whole row, over all inputs);
//! - reverse against forward, row by row: `max_j |a_ij - b_ij| / rowmax_i` (both modes are
//!   exact, so they agree to rounding relative to the row's size);
//! - dot-product test: `|<vjp(w), v> - <w, jvp(v)>| / max(|lhs|, |rhs|)`.
//!
//! The default step is `h = 6e-6 * max(|x|, 1)`, close to the cube root of machine
//! epsilon, which balances truncation (O(h^2)) against round-off (O(eps/h)).

use crate::error::{EvalError, GraphError};
use crate::eval::{Jacobian, Mode};
use crate::graph::Graph;
use crate::operator::Operator;
use crate::program::Program;
use crate::shape::Shape;
use crate::tensor::Tensor;
use std::fmt;
use std::sync::Arc;

/// A small deterministic random generator (SplitMix64) for seeded test vectors.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }

    /// A tensor with entries uniform in `[lo, hi)`.
    pub fn tensor(&mut self, shape: impl Into<Shape>, lo: f64, hi: f64) -> Tensor {
        Tensor::from_fn(shape, |_| self.uniform(lo, hi))
    }
}

/// Settings of a derivative check.
#[derive(Clone, Debug)]
pub struct CheckOptions {
    /// Relative finite-difference step: `h = step * max(|x|, 1)` (default 6e-6).
    pub step: f64,
    /// Seed of the dot-product test vectors.
    pub seed: u64,
    /// A step study for [`check_program`]: multipliers of `step` at which the columns
    /// (inputs) with an entry whose error exceeds `retry_above` are differenced again;
    /// each entry keeps the finite difference that agrees best with the derivative, and
    /// the report says at which step. Empty (the default): one step only.
    ///
    /// One step cannot tell a wrong derivative from a function's computational noise: a
    /// function whose values carry relative noise `ε` (an ill-conditioned solve inside,
    /// say) has central differences in error by about `ε |f| / h`, so the best step is
    /// near `ε^(1/3)` rather than the machine's. A wrong derivative disagrees with the
    /// differences at every step (noise falls as `1/h`, truncation rises as `h²`; a bug
    /// does neither), so the best agreement over a few steps is still a sound check.
    pub retry: Vec<f64>,
    /// The error above which [`CheckOptions::retry`] applies.
    pub retry_above: f64,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            step: 6e-6,
            seed: 7,
            retry: Vec::new(),
            retry_above: f64::INFINITY,
        }
    }
}

/// The worst entry of a comparison.
#[derive(Clone, Debug, PartialEq)]
pub struct Worst {
    /// Row (output element).
    pub row: usize,
    /// Column (input element).
    pub col: usize,
    /// The derivative from the program.
    pub exact: f64,
    /// The reference value.
    pub reference: f64,
}

/// The outcome of a derivative check.
#[derive(Clone, Debug)]
pub struct CheckReport {
    /// What was checked.
    pub label: String,
    /// Jacobian size (rows = output elements, cols = input elements).
    pub size: (usize, usize),
    /// Largest error of the reverse-mode Jacobian against central differences.
    pub fd_error: f64,
    /// Where it occurred.
    pub fd_worst: Option<Worst>,
    /// The step (absolute) of the finite difference at the worst entry.
    pub fd_step: Option<f64>,
    /// The error at the base step, when a step study ([`CheckOptions::retry`]) changed it.
    pub fd_error_base: Option<f64>,
    /// Largest error of reverse against forward mode (if forward mode is available).
    pub fwd_rev_error: Option<f64>,
    /// Relative mismatch of the dot-product test (if forward mode is available).
    pub dot_error: Option<f64>,
    /// The reverse-mode Jacobian.
    pub jacobian: Jacobian,
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {}x{} Jacobian, fd error {:.2e}",
            self.label, self.size.0, self.size.1, self.fd_error
        )?;
        if let Some(w) = &self.fd_worst {
            write!(
                f,
                " (at [{}, {}]: exact {:e}, fd {:e}",
                w.row, w.col, w.exact, w.reference
            )?;
            if let Some(h) = self.fd_step {
                write!(f, ", step {h:.1e}")?;
            }
            write!(f, ")")?;
        }
        if let Some(e) = self.fd_error_base {
            write!(f, " [{e:.2e} at the base step]")?;
        }
        match self.fwd_rev_error {
            Some(e) => write!(f, ", fwd/rev {e:.2e}")?,
            None => write!(f, ", no forward mode")?,
        }
        if let Some(e) = self.dot_error {
            write!(f, ", dot test {e:.2e}")?;
        }
        Ok(())
    }
}

impl CheckReport {
    /// `Ok` if the finite-difference error is at most `fd_tol` and the forward/reverse and
    /// dot-product errors (where available) at most `ad_tol`; otherwise the report as text.
    pub fn verify(&self, fd_tol: f64, ad_tol: f64) -> Result<(), String> {
        let ok = self.fd_error <= fd_tol
            && self.fwd_rev_error.is_none_or(|e| e <= ad_tol)
            && self.dot_error.is_none_or(|e| e <= ad_tol);
        if ok {
            Ok(())
        } else {
            Err(format!(
                "derivative check failed (fd tol {fd_tol:e}, ad tol {ad_tol:e}): {self}"
            ))
        }
    }

    /// Like [`CheckReport::verify`] but also requires forward mode to be present.
    pub fn verify_both_modes(&self, fd_tol: f64, ad_tol: f64) -> Result<(), String> {
        if self.fwd_rev_error.is_none() || self.dot_error.is_none() {
            return Err(format!("forward mode missing: {self}"));
        }
        self.verify(fd_tol, ad_tol)
    }
}

/// The largest magnitude in each row of `a` and `b` together.
fn row_max(a: &Jacobian, b: &[f64]) -> Vec<f64> {
    (0..a.rows)
        .map(|r| {
            let row = r * a.cols..(r + 1) * a.cols;
            a.data[row.clone()]
                .iter()
                .chain(&b[row])
                .fold(0.0f64, |m, x| m.max(x.abs()))
        })
        .collect()
}

/// Entrywise error with a floor relative to the row (finite differences).
fn compare_fd(a: &Jacobian, b: &[f64], floor: Option<&[f64]>) -> (f64, Option<Worst>) {
    let mut rmax = row_max(a, b);
    if let Some(f) = floor {
        rmax.iter_mut().zip(f).for_each(|(r, f)| *r = r.max(*f));
    }
    let mut worst = (0.0, None);
    for (i, (&x, &y)) in a.data.iter().zip(b).enumerate() {
        let e = entry_error(x, y, rmax[i / a.cols]);
        if e > worst.0 || e.is_nan() {
            worst = (
                e,
                Some(Worst {
                    row: i / a.cols,
                    col: i % a.cols,
                    exact: x,
                    reference: y,
                }),
            );
        }
    }
    worst
}

/// The error of one entry `x` against its finite difference `y` on a row of scale `rmax`.
fn entry_error(x: f64, y: f64, rmax: f64) -> f64 {
    let d = (x - y).abs();
    if d == 0.0 {
        0.0
    } else {
        d / x.abs().max(y.abs()).max(1e-3 * rmax).max(1e-300)
    }
}

/// Row-normwise error (reverse against forward).
fn compare_rows(a: &Jacobian, b: &[f64]) -> f64 {
    let rmax = row_max(a, b);
    let mut worst = 0.0f64;
    for (i, (&x, &y)) in a.data.iter().zip(b).enumerate() {
        let d = (x - y).abs();
        if d > 0.0 || d.is_nan() {
            let e = d / rmax[i / a.cols].max(1e-300);
            worst = if e.is_nan() { e } else { worst.max(e) };
        }
    }
    worst
}

/// Checks the derivatives of outputs `of` with respect to inputs `wrt` of a program at
/// `inputs`.
pub fn check_program(
    prog: &Arc<Program>,
    inputs: &[Tensor],
    wrt: &[usize],
    of: &[usize],
    opts: &CheckOptions,
) -> Result<CheckReport, EvalError> {
    check_program_scaled(prog, inputs, wrt, of, opts, None).map(|(r, _)| r)
}

/// [`check_program`] with a floor on each row's scale (the row maxima of a check with
/// respect to more inputs), and returning this check's row maxima.
fn check_program_scaled(
    prog: &Arc<Program>,
    inputs: &[Tensor],
    wrt: &[usize],
    of: &[usize],
    opts: &CheckOptions,
    floor: Option<&[f64]>,
) -> Result<(CheckReport, Vec<f64>), EvalError> {
    let mut ev = prog.evaluator();
    let jac = ev.jacobian(inputs, wrt, of, Mode::Reverse)?;
    let fwd = match ev.jacobian(inputs, wrt, of, Mode::Forward) {
        Ok(j) => Some(j),
        Err(EvalError::Op {
            source: crate::error::OpError::NoDerivative { .. },
            ..
        }) => None,
        Err(e) => return Err(e),
    };

    // Central differences, column by column.
    let mut fd = vec![0.0; jac.rows * jac.cols];
    let mut steps = vec![0.0; jac.rows * jac.cols];
    let mut x: Vec<Tensor> = inputs.to_vec();
    let columns: Vec<(usize, usize)> = wrt
        .iter()
        .flat_map(|&i| (0..inputs[i].numel()).map(move |e| (i, e)))
        .collect();
    // One column of central differences at relative step `step`: (values, h).
    let mut difference = |x: &mut Vec<Tensor>, (i, e): (usize, usize), step: f64| {
        let x0 = x[i].data()[e];
        let h = step * x0.abs().max(1.0);
        x[i].data_mut()[e] = x0 + h;
        let fp = ev.eval(x);
        x[i].data_mut()[e] = x0 - h;
        let fm = ev.eval(x);
        x[i].data_mut()[e] = x0;
        let (fp, fm) = (fp?, fm?);
        let mut out = Vec::with_capacity(jac.rows);
        for &o in of {
            for (p, m) in fp[o].data().iter().zip(fm[o].data()) {
                out.push((p - m) / (2.0 * h));
            }
        }
        Ok::<_, EvalError>((out, h))
    };
    for (col, &c) in columns.iter().enumerate() {
        let (d, h) = difference(&mut x, c, opts.step)?;
        for (row, v) in d.into_iter().enumerate() {
            fd[row * jac.cols + col] = v;
            steps[row * jac.cols + col] = h;
        }
    }
    let (base_error, _) = compare_fd(&jac, &fd, floor);
    let rmax = row_max(&jac, &fd);
    let mut fd_error_base = None;
    if base_error > opts.retry_above && !opts.retry.is_empty() {
        let mut scale = rmax.clone();
        if let Some(f) = floor {
            scale.iter_mut().zip(f).for_each(|(r, f)| *r = r.max(*f));
        }
        let err = |k: usize, v: f64| entry_error(jac.data[k], v, scale[k / jac.cols]);
        for (col, &c) in columns.iter().enumerate() {
            let failing = (0..jac.rows)
                .any(|r| err(r * jac.cols + col, fd[r * jac.cols + col]) > opts.retry_above);
            if !failing {
                continue;
            }
            for &m in &opts.retry {
                let (d, h) = difference(&mut x, c, opts.step * m)?;
                for (row, v) in d.into_iter().enumerate() {
                    let k = row * jac.cols + col;
                    if err(k, v) < err(k, fd[k]) {
                        fd[k] = v;
                        steps[k] = h;
                    }
                }
            }
        }
        fd_error_base = Some(base_error);
    }
    let (fd_error, fd_worst) = compare_fd(&jac, &fd, floor);
    let fd_step = fd_worst.as_ref().map(|w| steps[w.row * jac.cols + w.col]);

    let (fwd_rev_error, dot_error) = match &fwd {
        Some(fj) => {
            let e = compare_rows(&jac, &fj.data);
            let mut rng = Rng::new(opts.seed);
            let out = ev.linearize(inputs, wrt, of)?;
            let w: Vec<Tensor> = of
                .iter()
                .map(|&o| rng.tensor(out[o].shape().clone(), -1.0, 1.0))
                .collect();
            let v: Vec<Tensor> = wrt
                .iter()
                .map(|&i| rng.tensor(inputs[i].shape().clone(), -1.0, 1.0))
                .collect();
            let g = ev.vjp(&w)?;
            let t = ev.jvp(&v)?;
            let lhs: f64 = g.iter().zip(&v).map(|(a, b)| a.dot(b)).sum();
            let rhs: f64 = w.iter().zip(&t).map(|(a, b)| a.dot(b)).sum();
            let d = (lhs - rhs).abs();
            let dot = if d == 0.0 {
                0.0
            } else {
                d / lhs.abs().max(rhs.abs()).max(1e-300)
            };
            (Some(e), Some(dot))
        }
        None => (None, None),
    };
    Ok((
        CheckReport {
            label: "program".into(),
            size: (jac.rows, jac.cols),
            fd_error,
            fd_worst,
            fd_step,
            fd_error_base,
            fwd_rev_error,
            dot_error,
            jacobian: jac,
        },
        rmax,
    ))
}

/// Errors of [`check_operator`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckError {
    /// The operator rejected the input shapes.
    #[error(transparent)]
    Graph(#[from] GraphError),
    /// Evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
}

/// Checks one operator at `inputs`: all outputs with respect to all inputs together and
/// with respect to each input alone.
pub fn check_operator(
    op: Arc<dyn Operator>,
    inputs: &[Tensor],
    opts: &CheckOptions,
) -> Result<CheckReport, CheckError> {
    let name = op.name().to_string();
    let mut g = Graph::new();
    let vals: Vec<_> = inputs
        .iter()
        .enumerate()
        .map(|(i, t)| g.input(&format!("x{i}"), t.shape().clone()))
        .collect::<Result<_, _>>()?;
    let outs = g.apply(op, &vals)?;
    for (j, v) in outs.iter().enumerate() {
        g.output(&format!("y{j}"), *v)?;
    }
    let prog = g.compile()?;
    let wrt: Vec<usize> = (0..inputs.len()).collect();
    let of: Vec<usize> = (0..outs.len()).collect();
    let (mut r, rmax) = check_program_scaled(&prog, inputs, &wrt, &of, opts, None)?;
    r.label = name;
    if inputs.len() > 1 {
        // Each input alone too: the others are then constants, which exercises the
        // partial `wanted` sets, the `None` tangents and the minimal retention of `uses`.
        let mut offset = 0;
        for i in 0..inputs.len() {
            // Rows are compared on the scale of the whole row (all inputs), so that a
            // column whose derivative is exactly zero is not judged by FD noise alone.
            let (ri, _) = check_program_scaled(&prog, inputs, &[i], &of, opts, Some(&rmax))?;
            if ri.fd_error > r.fd_error || ri.fd_error.is_nan() {
                r.fd_error = ri.fd_error;
                r.fd_worst = ri.fd_worst.map(|w| Worst {
                    col: w.col + offset,
                    ..w
                });
            }
            let worse = |a: Option<f64>, b: Option<f64>| match (a, b) {
                (Some(a), Some(b)) => Some(if b > a || b.is_nan() { b } else { a }),
                (a, None) | (None, a) => a,
            };
            r.fwd_rev_error = worse(r.fwd_rev_error, ri.fwd_rev_error);
            r.dot_error = worse(r.dot_error, ri.dot_error);
            offset += inputs[i].numel();
        }
    }
    Ok(r)
}
