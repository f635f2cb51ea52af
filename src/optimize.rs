//! Optimizing a compiled [`Model`]: one start from its initial design, or several
//! (the initial design plus seeded Latin-hypercube points within the bounds, run in
//! parallel), with eel's SQP or SLSQP. What `eelc optimize` does, without any I/O:
//! progress, recording and printing are an [`Observer`]'s business.
//!
//! ```
//! use eel::optimize::{NoObserver, Options};
//! let model = eel::compile_str("demo.eel", "design x = 1.5 in [0, 3]\nminimize (x - 2)^2").unwrap();
//! let outcome = eel::optimize(&model, &Options::default(), &mut NoObserver).unwrap();
//! let best = outcome.best().unwrap();
//! assert!((best.design[0].item().unwrap() - 2.0).abs() < 1e-6);
//!
//! // Four starts: the initial design and three Latin-hypercube points.
//! let opts = Options { starts: 4, ..Options::default() };
//! let outcome = eel::optimize(&model, &opts, &mut NoObserver).unwrap();
//! assert_eq!(outcome.starts.len(), 4);
//! assert_eq!(outcome.converged(), 4);
//! ```

use crate::{Diagnostic, Model, Tensor};
use eel_lang::ModelError;
use eel_lang::model::Evaluation;
use eel_lang::problem::ModelNlp;
use eel_runtime::optim::{self, Iterate, Nlp, OptimResult, Status, WarmStart};
use std::sync::Mutex;

/// The seed of the Latin-hypercube starts unless [`Options::seed`] says otherwise (the
/// seed `eelc optimize --starts N` uses).
pub const DEFAULT_SEED: u64 = 20_261_212;

/// The optimizers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Optimizer {
    /// eel's SQP (Clarabel QP subproblems, damped BFGS, L1 merit line search).
    #[default]
    Sqp,
    /// Kraft's SLSQP (ported; the same QP solver).
    Slsqp,
}

impl Optimizer {
    /// The name (`"sqp"`, `"slsqp"`), as `eelc optimize --optimizer` takes it and the
    /// history records it.
    pub fn name(self) -> &'static str {
        match self {
            Optimizer::Sqp => "sqp",
            Optimizer::Slsqp => "slsqp",
        }
    }
}

impl std::fmt::Display for Optimizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Automatic scaling of variables, objective and constraints from the starting point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AutoScale {
    /// On unless the model writes a `scale` (then the user's scaling is kept as it is).
    #[default]
    Auto,
    /// Always on (on top of written scales).
    On,
    /// Off.
    Off,
}

/// How to optimize (the options of `eelc optimize`; defaults in [`Options::default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// The optimizer (default SQP).
    pub optimizer: Optimizer,
    /// Iteration limit (major iterations, for both optimizers); `None` (the default) is
    /// `max(200, 10 n)` for `n` design numbers.
    pub max_iter: Option<usize>,
    /// Optimality tolerance (scaled KKT residual; default 1e-8).
    pub opt_tol: f64,
    /// Feasibility tolerance (largest constraint violation; default 1e-8).
    pub feas_tol: f64,
    /// Relative precision of the model's values, at least (SQP's line search; default
    /// 1e-15, [`optim::Options::function_precision`]).
    pub function_precision: f64,
    /// Automatic scaling (default [`AutoScale::Auto`]).
    pub auto_scale: AutoScale,
    /// Starting points: 1 (the default) is the initial design alone; `N > 1` adds `N - 1`
    /// Latin-hypercube points within the bounds ([`latin_hypercube`]), all run in
    /// parallel. 0 is read as 1.
    pub starts: usize,
    /// The seed of the Latin-hypercube points (default [`DEFAULT_SEED`]).
    pub seed: u64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            optimizer: Optimizer::Sqp,
            max_iter: None,
            opt_tol: 1e-8,
            feas_tol: 1e-8,
            function_precision: 1e-15,
            auto_scale: AutoScale::Auto,
            starts: 1,
            seed: DEFAULT_SEED,
        }
    }
}

impl Options {
    /// The runtime optimizers' options for `model` (automatic scaling resolved: `Auto` is
    /// on unless the model [`writes_scale`]).
    pub fn optimizer_options(&self, model: &Model) -> optim::Options {
        optim::Options {
            max_iterations: self.max_iter,
            optimality_tol: self.opt_tol,
            feasibility_tol: self.feas_tol,
            function_precision: self.function_precision,
            auto_scale: match self.auto_scale {
                AutoScale::Auto => !writes_scale(model),
                AutoScale::On => true,
                AutoScale::Off => false,
            },
            ..Default::default()
        }
    }
}

/// Whether the model writes any `scale` (on a design, the objective or a constraint).
pub fn writes_scale(model: &Model) -> bool {
    model.designs.iter().any(|d| d.scale != 1.0)
        || model.objective.as_ref().is_some_and(|o| o.scale != 1.0)
        || model.constraints.iter().any(|c| c.scale != 1.0)
}

/// Seeded Latin-hypercube points in the box `[lb, ub]` (`n` points, one per stratum in
/// every coordinate). The same arguments give the same points.
pub fn latin_hypercube(lb: &[f64], ub: &[f64], n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = eel_runtime::check::Rng::new(seed);
    let dims = lb.len();
    let mut perms: Vec<Vec<usize>> = Vec::with_capacity(dims);
    for _ in 0..dims {
        let mut p: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            p.swap(i, j);
        }
        perms.push(p);
    }
    (0..n)
        .map(|k| {
            (0..dims)
                .map(|j| {
                    lb[j]
                        + (ub[j] - lb[j]) * (perms[j][k] as f64 + rng.uniform(0.0, 1.0)) / n as f64
                })
                .collect()
        })
        .collect()
}

/// Why a model cannot be optimized.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OptimizeError {
    /// The model states no optimization problem: no objective, or design variables
    /// without bounds (one diagnostic each, at the declaration).
    #[error("{}", not_optimizable(*no_objective, missing_bounds))]
    NotOptimizable {
        /// No `minimize` or `maximize`.
        no_objective: bool,
        /// A design variable without bounds: one error each.
        missing_bounds: Vec<Diagnostic>,
    },
    /// A resumed start point of the wrong size.
    #[error("the start point has {got} variables, the model {expected}")]
    StartSize {
        /// The model's number of design numbers.
        expected: usize,
        /// The given point's.
        got: usize,
    },
}

fn not_optimizable(no_objective: bool, missing: &[Diagnostic]) -> String {
    let mut parts = Vec::new();
    if no_objective {
        parts.push("the model has no objective (`minimize` or `maximize`)".to_string());
    }
    parts.extend(missing.iter().map(|d| d.message.clone()));
    parts.join("; ")
}

/// Whether `model` states an optimization problem: an objective, and bounds on every
/// design variable.
pub fn check_optimizable(model: &Model) -> Result<(), OptimizeError> {
    let missing = model.missing_bounds();
    if model.objective.is_none() || !missing.is_empty() {
        return Err(OptimizeError::NotOptimizable {
            no_objective: model.objective.is_none(),
            missing_bounds: missing,
        });
    }
    Ok(())
}

/// Sees an optimization as it happens. With several starts the calls of different
/// starts interleave (they run in parallel; the calls are serialized), each naming its
/// start. Every method does nothing by default.
pub trait Observer: Send {
    /// Start `start` begins at `point`: the design numbers (SI, flattened in declaration
    /// order, row-major).
    fn start(&mut self, start: usize, point: &[f64]) {
        let _ = (start, point);
    }
    /// An accepted iterate of start `start` (iteration 0 is its starting point), in the
    /// optimizer's scaled variables (the model's `scale`s; see
    /// [`ModelNlp`]), with the optimizer's state for resuming.
    fn iterate(&mut self, start: usize, it: &Iterate) {
        let _ = (start, it);
    }
    /// Start `start` ended with `result`.
    fn finish(&mut self, start: usize, result: &OptimResult) {
        let _ = (start, result);
    }
}

/// An observer that ignores everything.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoObserver;

impl Observer for NoObserver {}

/// Counts every call (per start: iterates seen, whether it started and finished); for
/// tests and simple progress.
#[derive(Clone, Debug, Default)]
pub struct Counter {
    /// Starts begun.
    pub started: usize,
    /// Iterates seen (all starts).
    pub iterates: usize,
    /// Starts finished.
    pub finished: usize,
}

impl Observer for Counter {
    fn start(&mut self, _: usize, _: &[f64]) {
        self.started += 1;
    }
    fn iterate(&mut self, _: usize, _: &Iterate) {
        self.iterates += 1;
    }
    fn finish(&mut self, _: usize, _: &OptimResult) {
        self.finished += 1;
    }
}

/// The result of one start.
#[derive(Debug)]
pub struct StartOutcome {
    /// Its number (0 is the initial design, or the resumed point).
    pub start: usize,
    /// Where it started: the design numbers (SI, flattened).
    pub start_point: Vec<f64>,
    /// The optimizer's result (scaled variables and objective).
    pub result: OptimResult,
    /// The final design (SI), one tensor per design variable.
    pub design: Vec<Tensor>,
    /// The model evaluated at the final design (its objective in the model's units, its
    /// constraints and reports), or why it could not be evaluated.
    pub evaluation: Result<Evaluation, ModelError>,
}

impl StartOutcome {
    /// Whether it converged.
    pub fn converged(&self) -> bool {
        self.result.status == Status::Converged
    }

    /// The objective at the final design in the model's units (NaN when the model fails
    /// there).
    pub fn objective(&self) -> f64 {
        self.evaluation
            .as_ref()
            .ok()
            .and_then(|e| e.objective)
            .unwrap_or(f64::NAN)
    }

    /// The final design numbers (SI, flattened).
    pub fn design_flat(&self) -> Vec<f64> {
        self.design.iter().flat_map(|t| t.data().to_vec()).collect()
    }
}

/// The result of [`optimize`] (or [`resume`]).
#[derive(Debug)]
pub struct Outcome {
    /// The optimizer used.
    pub optimizer: Optimizer,
    /// The runtime options used (automatic scaling resolved).
    pub options: optim::Options,
    /// Every start, in order (one for a single start).
    pub starts: Vec<StartOutcome>,
    /// The converged start with the lowest scaled objective (`None` when none
    /// converged; only a converged start, both tolerances met, can be the best).
    pub best: Option<usize>,
}

impl Outcome {
    /// The best start ([`Outcome::best`]).
    pub fn best(&self) -> Option<&StartOutcome> {
        self.best.map(|b| &self.starts[b])
    }

    /// How many starts converged.
    pub fn converged(&self) -> usize {
        self.starts.iter().filter(|s| s.converged()).count()
    }
}

/// Optimizes `model` with `opts`: from its initial design (`opts.starts == 1`), or from
/// `opts.starts` points (the initial design and seeded Latin-hypercube points within the
/// bounds) in parallel. Every start is independent and deterministic, so the results do
/// not depend on the number of threads. `observer` sees every start, iterate and end.
///
/// A model without an objective or with unbounded design variables is an
/// [`OptimizeError::NotOptimizable`]; any numerical outcome (not converged, failed
/// evaluations) is a status in the [`Outcome`].
pub fn optimize(
    model: &Model,
    opts: &Options,
    observer: &mut dyn Observer,
) -> Result<Outcome, OptimizeError> {
    let points = start_points(model, opts)?;
    Ok(run_starts(model, opts, &points, None, observer))
}

/// The starting points of [`optimize`] (in the optimizer's scaled variables): the initial
/// design, then `opts.starts - 1` seeded Latin-hypercube points within the bounds.
pub fn start_points(model: &Model, opts: &Options) -> Result<Vec<Vec<f64>>, OptimizeError> {
    check_optimizable(model)?;
    let probe = ModelNlp::new(model);
    let mut points = vec![probe.start()];
    if opts.starts > 1 {
        let (lb, ub) = probe.bounds();
        points.extend(latin_hypercube(&lb, &ub, opts.starts - 1, opts.seed));
    }
    Ok(points)
}

/// Runs start `k` of [`optimize`] alone from `x0` (one of [`start_points`]), for callers
/// that distribute the starts themselves (`eelc` over MPI ranks); [`outcome`] gathers
/// them. The result is the one [`optimize`] gives for that start.
pub fn run_start(model: &Model, opts: &Options, k: usize, x0: &[f64]) -> StartOutcome {
    let ropts = opts.optimizer_options(model);
    one_start(model, opts.optimizer, &ropts, k, x0, None, &mut NoObserver)
}

/// The [`Outcome`] of starts run by [`run_start`] (in start order): picks the best.
pub fn outcome(model: &Model, opts: &Options, starts: Vec<StartOutcome>) -> Outcome {
    Outcome {
        optimizer: opts.optimizer,
        options: opts.optimizer_options(model),
        best: best_of(&starts),
        starts,
    }
}

fn best_of(starts: &[StartOutcome]) -> Option<usize> {
    starts
        .iter()
        .enumerate()
        .filter(|(_, s)| s.converged())
        .min_by(|a, b| a.1.result.f.total_cmp(&b.1.result.f))
        .map(|(k, _)| k)
}

/// What a start sends between processes (floats as their bits, so bit-exact).
#[derive(serde::Serialize, serde::Deserialize)]
struct StartWire {
    status: String,
    x: Vec<u64>,
    f: u64,
    c: Vec<u64>,
    iterations: usize,
    evaluations: usize,
    failed_evaluations: usize,
    optimality: u64,
    feasibility: u64,
    start_point: Vec<u64>,
}

/// A start's result as bytes, for [`decode_start`] in another process.
pub fn encode_start(s: &StartOutcome) -> Vec<u8> {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
    let r = &s.result;
    serde_json::to_vec(&StartWire {
        status: r.status.to_string(),
        x: bits(&r.x),
        f: r.f.to_bits(),
        c: bits(&r.c),
        iterations: r.iterations,
        evaluations: r.evaluations,
        failed_evaluations: r.failed_evaluations,
        optimality: r.optimality.to_bits(),
        feasibility: r.feasibility.to_bits(),
        start_point: bits(&s.start_point),
    })
    .unwrap_or_default()
}

/// Start `k` from the bytes of [`encode_start`]: the optimizer's result as sent, the
/// model evaluated again at its design here (deterministic, so equal to the sender's).
/// `None` for bytes that are not an encoded start.
pub fn decode_start(model: &Model, k: usize, bytes: &[u8]) -> Option<StartOutcome> {
    let w: StartWire = serde_json::from_slice(bytes).ok()?;
    let fl = |v: &[u64]| v.iter().map(|x| f64::from_bits(*x)).collect::<Vec<f64>>();
    let status = [
        Status::Converged,
        Status::IterationLimit,
        Status::Infeasible,
        Status::Unbounded,
        Status::EvaluationFailed,
        Status::LineSearchFailed,
        Status::SubproblemFailed,
    ]
    .into_iter()
    .find(|s| s.to_string() == w.status)?;
    let result = OptimResult {
        status,
        x: fl(&w.x),
        f: f64::from_bits(w.f),
        c: fl(&w.c),
        iterations: w.iterations,
        evaluations: w.evaluations,
        failed_evaluations: w.failed_evaluations,
        optimality: f64::from_bits(w.optimality),
        feasibility: f64::from_bits(w.feasibility),
    };
    let nlp = ModelNlp::new(model);
    let design = nlp.unflatten(&result.x);
    let mut ev = model.program.evaluator();
    let evaluation = model.evaluate(&mut ev, &design);
    Some(StartOutcome {
        start: k,
        start_point: fl(&w.start_point),
        result,
        design,
        evaluation,
    })
}

/// Continues one start from a recorded point `x0` (scaled, as in [`Iterate::x`]) with the
/// optimizer's state `warm` (from [`Iterate::state`]), exactly as the interrupted run
/// would have (its iteration limit counts from the original iteration 0). Ignores
/// `opts.starts`; the optimizer must be the one that recorded `warm`.
pub fn resume(
    model: &Model,
    opts: &Options,
    x0: &[f64],
    warm: &WarmStart,
    observer: &mut dyn Observer,
) -> Result<Outcome, OptimizeError> {
    check_optimizable(model)?;
    let n = ModelNlp::new(model).start().len();
    if x0.len() != n {
        return Err(OptimizeError::StartSize {
            expected: n,
            got: x0.len(),
        });
    }
    Ok(run_starts(
        model,
        opts,
        &[x0.to_vec()],
        Some(warm),
        observer,
    ))
}

/// Runs every start (in parallel when there are several) and picks the best.
fn run_starts(
    model: &Model,
    opts: &Options,
    points: &[Vec<f64>],
    warm: Option<&WarmStart>,
    observer: &mut dyn Observer,
) -> Outcome {
    use rayon::prelude::*;
    let ropts = opts.optimizer_options(model);
    let starts: Vec<StartOutcome> = if points.len() == 1 {
        vec![one_start(
            model,
            opts.optimizer,
            &ropts,
            0,
            &points[0],
            warm,
            observer,
        )]
    } else {
        let shared = Mutex::new(observer);
        points
            .par_iter()
            .enumerate()
            .map(|(k, x0)| {
                let mut locked = Locked(&shared);
                one_start(model, opts.optimizer, &ropts, k, x0, warm, &mut locked)
            })
            .collect()
    };
    let best = best_of(&starts);
    Outcome {
        optimizer: opts.optimizer,
        options: ropts,
        starts,
        best,
    }
}

/// An observer shared by parallel starts: each call takes the lock.
struct Locked<'a, 'o>(&'a Mutex<&'o mut dyn Observer>);

impl Observer for Locked<'_, '_> {
    fn start(&mut self, start: usize, point: &[f64]) {
        if let Ok(mut o) = self.0.lock() {
            o.start(start, point);
        }
    }
    fn iterate(&mut self, start: usize, it: &Iterate) {
        if let Ok(mut o) = self.0.lock() {
            o.iterate(start, it);
        }
    }
    fn finish(&mut self, start: usize, result: &OptimResult) {
        if let Ok(mut o) = self.0.lock() {
            o.finish(start, result);
        }
    }
}

/// One start: the optimizer from `x0` (scaled), then the model at the result.
fn one_start(
    model: &Model,
    which: Optimizer,
    ropts: &optim::Options,
    k: usize,
    x0: &[f64],
    warm: Option<&WarmStart>,
    observer: &mut dyn Observer,
) -> StartOutcome {
    let mut nlp = ModelNlp::new(model);
    let flat = |x: &[f64]| -> Vec<f64> {
        nlp.unflatten(x)
            .iter()
            .flat_map(|t| t.data().to_vec())
            .collect()
    };
    let start_point = flat(x0);
    observer.start(k, &start_point);
    let mut observe = |it: &Iterate| observer.iterate(k, it);
    let result = match which {
        Optimizer::Sqp => optim::sqp::minimize_from(&mut nlp, x0, warm, ropts, &mut observe),
        Optimizer::Slsqp => optim::slsqp::minimize_from(&mut nlp, x0, warm, ropts, &mut observe),
    };
    observer.finish(k, &result);
    let design = nlp.unflatten(&result.x);
    let mut ev = model.program.evaluator();
    let evaluation = model.evaluate(&mut ev, &design);
    StartOutcome {
        start: k,
        start_point,
        result,
        design,
        evaluation,
    }
}
