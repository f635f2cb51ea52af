//! Gradient-based optimization of smooth constrained problems
//!
//! ```text
//! minimize f(x)  subject to  cl <= c(x) <= cu,  lb <= x <= ub
//! ```
//!
//! where `cl == cu` marks an equality and infinite bounds (and bounds of magnitude at
//! least [`INFINITE_BOUND`]) are absent sides. Two optimizers share this interface:
//! [`sqp`] (written for eel: BFGS with Powell damping, QP subproblems solved by Clarabel,
//! an exact-penalty merit function with a backtracking line search and second-order
//! correction, elastic mode when the linearized constraints are inconsistent) and
//! [`slsqp`] (Kraft's SLSQP major iteration, ported: per-constraint penalties and an
//! interpolating line search, with the same QP solver). Both run on the automatically
//! scaled problem ([`scaling`]) unless [`Options::auto_scale`] is off, count iterations
//! the same way, report the same optimality measure, and end with a [`Status`] whose
//! meaning is exact (see its variants), never a panic; a failed evaluation at a trial
//! point makes the line search back off and is counted.
//!
//! Problems provide values and derivatives in one call per point ([`Nlp::evaluate`]), so a
//! model is run once per iterate.

pub mod scaling;
pub mod slsqp;
pub mod sqp;

use std::fmt;

/// Values and first derivatives of a problem at one point.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Objective value.
    pub f: f64,
    /// Objective gradient (n).
    pub grad: Vec<f64>,
    /// Constraint values (m).
    pub c: Vec<f64>,
    /// Constraint Jacobian, row-major (m x n).
    pub jac: Vec<f64>,
}

impl Point {
    /// Whether every value and derivative is finite (a usable evaluation).
    pub fn is_finite(&self) -> bool {
        self.f.is_finite()
            && self
                .c
                .iter()
                .chain(&self.grad)
                .chain(&self.jac)
                .all(|v| v.is_finite())
    }
}

/// A smooth nonlinear program.
pub trait Nlp {
    /// Number of variables.
    fn n(&self) -> usize;
    /// Variable bounds (`-inf` / `inf` where absent).
    fn bounds(&self) -> (Vec<f64>, Vec<f64>);
    /// Constraint bounds `(cl, cu)` (equal for an equality).
    fn constraint_bounds(&self) -> (Vec<f64>, Vec<f64>);
    /// Values and derivatives at `x`; an `Err` is a failed evaluation (the model failed or
    /// produced NaN), not a bug.
    fn evaluate(&mut self, x: &[f64]) -> Result<Point, String>;
}

/// How an optimization ended. Every status is a statement about the reported point
/// ([`OptimResult::x`], with the reported [`OptimResult::optimality`] and
/// [`OptimResult::feasibility`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Status {
    /// The reported point meets both tolerances: `optimality <= optimality_tol` and
    /// `feasibility <= feasibility_tol`. No other exit is called converged.
    Converged,
    /// The iteration limit was reached first.
    IterationLimit,
    /// The constraints cannot be satisfied from here: the reported point violates them
    /// and is a stationary point of the violation (the feasibility subproblem, which
    /// minimizes the linearized ℓ1 violation, predicts a reduction below 1e-6 of it).
    Infeasible,
    /// The objective decreases without bound on the feasible set: a feasible iterate with
    /// scaled `f < Options::unbounded_below`, or a QP subproblem reported dual
    /// infeasible (an unbounded descent direction) at a feasible point.
    Unbounded,
    /// The model could not be evaluated at the starting point.
    EvaluationFailed,
    /// The line search found no acceptable step along the QP direction (also after
    /// resetting the quasi-Newton matrix, and, at an infeasible point, after a
    /// feasibility-restoration step), and the point is neither converged nor a
    /// stationary point of the violation.
    LineSearchFailed,
    /// The QP subproblem could not be solved (neither it nor its elastic version).
    SubproblemFailed,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Status::Converged => "converged",
            Status::IterationLimit => "iteration limit",
            Status::Infeasible => "infeasible",
            Status::Unbounded => "unbounded",
            Status::EvaluationFailed => "evaluation failed",
            Status::LineSearchFailed => "line-search failure",
            Status::SubproblemFailed => "QP subproblem failed",
        };
        f.write_str(s)
    }
}

/// Settings shared by the optimizers (defaults in [`Options::default`]).
#[derive(Clone, Debug)]
pub struct Options {
    /// Iteration limit: major iterations (QP subproblems solved and steps accepted) for
    /// both optimizers. `None` (the default) is [`default_iteration_limit`]`(n)`,
    /// `max(200, 10 n)`.
    pub max_iterations: Option<usize>,
    /// Optimality tolerance on the scaled KKT residual (default 1e-8).
    pub optimality_tol: f64,
    /// Feasibility tolerance on the largest constraint violation (default 1e-8), judged
    /// in the problem's own units (after undoing automatic scaling).
    pub feasibility_tol: f64,
    /// Automatic scaling of variables, objective and constraints from the starting
    /// point ([`scaling`]); default on.
    pub auto_scale: bool,
    /// A feasible iterate whose objective (in the problem's units) is below this is
    /// reported [`Status::Unbounded`] (default -1e20).
    pub unbounded_below: f64,
    /// Relative precision of the objective and constraint values, at least (default
    /// 1e-15, round-off): SQP's line search does not try to measure a change of the merit
    /// function smaller than this times its magnitude — a predicted decrease below it
    /// takes the full step unless the merit function rises beyond it. SQP also measures
    /// the model's noise itself (Moré & Wild's difference table, eight evaluations, once)
    /// when a full step with a small predicted decrease is rejected, and uses the larger.
    pub function_precision: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            max_iterations: None,
            optimality_tol: 1e-8,
            feasibility_tol: 1e-8,
            auto_scale: true,
            unbounded_below: -1e20,
            function_precision: 1e-15,
        }
    }
}

/// The default iteration limit for `n` variables: `max(200, 10 n)`. A quasi-Newton
/// method needs of the order of n iterations to build its Hessian approximation
/// (a 100-variable Rosenbrock takes about 470), so a fixed limit stops large problems
/// short.
pub fn default_iteration_limit(n: usize) -> usize {
    200.max(10 * n)
}

impl Options {
    /// The iteration limit for `n` variables.
    pub fn iteration_limit(&self, n: usize) -> usize {
        self.max_iterations
            .unwrap_or_else(|| default_iteration_limit(n))
    }
}

/// Bounds whose magnitude is at least this are treated as absent (as IPOPT's
/// `nlp_lower_bound_inf`): `-1e20 <= x` constrains nothing and only spoils the QP's
/// numbers.
pub const INFINITE_BOUND: f64 = 1e20;

/// `b` with sides of magnitude at least [`INFINITE_BOUND`] replaced by infinities.
pub fn effective_bounds(lb: &[f64], ub: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let clean = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .map(|&b| {
                if b >= INFINITE_BOUND {
                    f64::INFINITY
                } else if b <= -INFINITE_BOUND {
                    f64::NEG_INFINITY
                } else {
                    b
                }
            })
            .collect()
    };
    (clean(lb), clean(ub))
}

/// One accepted iterate, passed to the observer as it happens.
#[derive(Clone, Debug)]
pub struct Iterate {
    /// Iteration number (0 is the starting point).
    pub iteration: usize,
    /// The point.
    pub x: Vec<f64>,
    /// Objective.
    pub f: f64,
    /// Constraint values.
    pub c: Vec<f64>,
    /// KKT residual at this iterate (scaled; see the optimizers' optimality measure), NaN
    /// where the QP subproblem could not be solved.
    pub optimality: f64,
    /// Largest constraint or bound violation.
    pub feasibility: f64,
    /// Step length of the line search that produced it.
    pub step: f64,
    /// Merit function value.
    pub merit: f64,
    /// Model evaluations so far.
    pub evaluations: usize,
    /// Failed evaluations (trial points where the model failed) so far.
    pub failed_evaluations: usize,
    /// The optimizer's state at this iterate, for resuming (both optimizers: the
    /// Hessian approximation, the penalties, the automatic scaling); resuming from it
    /// continues exactly as the run would have.
    pub state: Option<WarmStart>,
}

/// What an optimizer needs to continue from a recorded iterate exactly as it would have.
#[derive(Clone, Debug, PartialEq)]
pub struct WarmStart {
    /// Row-major n x n approximation of the Lagrangian Hessian (in the optimizer's
    /// scaled variables).
    pub hessian: Vec<f64>,
    /// Penalty parameter of the merit function (SQP), or the first of SLSQP's
    /// per-constraint penalties.
    pub penalty: f64,
    /// Further optimizer-specific numbers (SLSQP: its per-constraint penalties and the
    /// previous objective); empty for SQP.
    pub extra: Vec<f64>,
    /// The automatic scaling the run used (`[]` when off): the run must continue with
    /// the same scaling, not one recomputed at the resumed point.
    pub scaling: Vec<f64>,
    /// Iteration number of the recorded iterate.
    pub iteration: usize,
    /// Model evaluations up to it.
    pub evaluations: usize,
    /// Failed evaluations up to it.
    pub failed_evaluations: usize,
}

/// The result of an optimization.
#[derive(Clone, Debug)]
pub struct OptimResult {
    /// How it ended.
    pub status: Status,
    /// Best point (the last accepted iterate).
    pub x: Vec<f64>,
    /// Objective there.
    pub f: f64,
    /// Constraint values there.
    pub c: Vec<f64>,
    /// Iterations.
    pub iterations: usize,
    /// Model evaluations (including failed ones).
    pub evaluations: usize,
    /// Failed evaluations the line search backed off from.
    pub failed_evaluations: usize,
    /// KKT residual at the reported point (the figure the status is judged on; NaN where
    /// the QP subproblem could not be solved there).
    pub optimality: f64,
    /// Final largest constraint or bound violation.
    pub feasibility: f64,
}

/// Largest violation of `cl <= c <= cu` and `lb <= x <= ub`.
pub fn violation(x: &[f64], lb: &[f64], ub: &[f64], c: &[f64], cl: &[f64], cu: &[f64]) -> f64 {
    let mut v = 0.0f64;
    for ((&xi, &l), &u) in x.iter().zip(lb).zip(ub) {
        v = v.max(l - xi).max(xi - u);
    }
    for ((&ci, &l), &u) in c.iter().zip(cl).zip(cu) {
        v = v.max(l - ci).max(ci - u);
    }
    v.max(0.0)
}
