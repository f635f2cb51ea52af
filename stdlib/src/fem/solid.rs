//! The static nonlinear solid: a problem definition (mesh, material per cell, follower
//! pressure faces, Dirichlet supports), parallel sparse assembly of the residual and
//! tangent, Newton's method with a backtracking line search and adaptive load stepping,
//! sparse direct solves (faer: Cholesky when the tangent is symmetric positive definite,
//! LU otherwise), and the pieces of the implicit-function-theorem adjoint.
//!
//! Residual on the free degrees of freedom, at load factor `t`:
//! `R(u) = sum_e r_e(u) + sum_faces (s p_t / 3) a_f(X + u) = 0`, where `s = ±1` is the
//! face's chamber sign, `p_t = t p` and prescribed displacements are `t u_D`.
//!
//! Newton: `K du = -R`, `u <- u + alpha du` with `alpha` halved until no element inverts
//! and either `|R(u + alpha du)| <= (1 - 1e-4 alpha) |R(u)|` or
//! `|du · R(u + alpha du)| <= |du · R(u)| / 2` (the projected residual, Bonet & Wood's
//! line-search criterion). Converged when `|R|_2 <= rtol * max(|f_int|_2, |f_pressure|_2)`
//! over all degrees of freedom, or when the Newton step is below `1e-13 |u|_inf` (the
//! residual has reached its round-off floor). A load
//! step that does not converge within `max_iter` iterations is halved (at most `max_cuts`
//! times in a row); a step that converges in at most 4 iterations doubles the next one.
//! The total number of Newton iterations is bounded by `max_total` and the solve's time
//! by `max_seconds`, so a solve always ends; a failure reports its residual history.

use super::kernel::{self, Geo};
use super::mesh::{FACES, Mesh};
use super::p2::{self, Geo10, NQ, NQF, TetPoint, Topology, TriPoint};
use super::{FemError, FemResult};
use faer::linalg::solvers::SolveCore;
use faer::sparse::linalg::solvers::{Llt, Lu, SymbolicLlt, SymbolicLu};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Conj, MatMut, Side};
use rayon::prelude::*;
use std::collections::HashMap;
use std::fmt;

mod adjoint;
mod assembly;
mod body;
mod newton;
mod outputs;
mod setup;

/// Newton and load-stepping settings.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonSettings {
    /// Initial number of load steps (the step size adapts).
    pub steps: usize,
    /// Newton iterations per load step before the step is cut.
    pub max_iter: usize,
    /// Relative residual tolerance.
    pub rtol: f64,
    /// Consecutive step cuts allowed.
    pub max_cuts: usize,
    /// Bound on the total number of Newton iterations of one solve.
    pub max_total: usize,
    /// Wall-clock budget of one solve in seconds: past it, the solve stops with its
    /// residual history (a bound on time whatever the cost of an iteration).
    pub max_seconds: f64,
}

impl Default for NewtonSettings {
    fn default() -> Self {
        NewtonSettings {
            steps: 1,
            max_iter: 20,
            rtol: 1e-10,
            max_cuts: 10,
            max_total: 400,
            max_seconds: 50.0,
        }
    }
}

/// One Newton iteration of the history: load factor, iteration in its step, residual
/// norm before the update, and the line-search step length taken.
#[derive(Clone, Debug, PartialEq)]
pub struct HistoryEntry {
    /// Load factor of the step.
    pub load: f64,
    /// Iteration within the step.
    pub iter: usize,
    /// `|R|_2`.
    pub residual: f64,
    /// Line-search step length (0 if no step was taken).
    pub alpha: f64,
}

/// Why a solve failed, with its residual history.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveFailure {
    /// What went wrong: invalid input (an inverted element in the given coordinates) or a
    /// numerical failure (Newton did not converge, a singular tangent).
    pub error: FemError,
    /// Every Newton iteration taken.
    pub history: Vec<HistoryEntry>,
}

impl SolveFailure {
    /// As an operator error of `op`, keeping the kind and the residual history.
    pub fn at(&self, op: &str) -> eel_runtime::OpError {
        let message = self.to_string();
        match &self.error {
            FemError::Numerical(_) => FemError::numerical(message),
            _ => FemError::invalid(message),
        }
        .at(op)
    }
}

impl fmt::Display for SolveFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.history.is_empty() {
            return write!(f, "{}", self.error);
        }
        write!(
            f,
            "{}; residual history (load factor, iteration, |R|):",
            self.error
        )?;
        let n = self.history.len();
        let skip = n.saturating_sub(30);
        if skip > 0 {
            write!(f, " ({skip} earlier iterations omitted)")?;
        }
        for h in &self.history[skip..] {
            write!(f, " ({:.4}, {}, {:.3e})", h.load, h.iter, h.residual)?;
        }
        Ok(())
    }
}

/// A prescribed displacement component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// Node.
    pub node: usize,
    /// Component (0, 1, 2).
    pub dir: usize,
    /// Value at full load (scaled by the load factor).
    pub value: f64,
}

/// The quadratic (P2) discretization of a [`Problem`]: its topology, the 6-node pressure
/// triangles (parallel to [`Problem::faces`]) and the quadrature rules.
#[derive(Debug)]
pub struct Quadratic {
    /// Edges, mid nodes and 10-node tetrahedra.
    pub topo: Topology,
    /// The 6-node triangle of each pressure face.
    pub faces: Vec<[usize; 6]>,
    rule: [TetPoint; NQ],
    frule: [TriPoint; NQF],
}

/// Integration-point geometries of all elements, from [`Problem::geometries`]; only the
/// problem that made them can use them.
#[derive(Clone, Debug)]
pub enum Geos {
    /// Linear tetrahedra: one geometry each.
    Linear(Vec<Geo>),
    /// Quadratic tetrahedra: one geometry per integration point.
    Quadratic(Vec<Geo10>),
}

/// A solid problem on a fixed mesh topology. Node coordinates, material parameters and
/// the pressure are arguments of its methods, so that the same problem serves the
/// solve, its derivatives and finite-difference checks.
#[derive(Debug)]
pub struct Problem {
    /// Number of nodes (with the mid-edge nodes of a quadratic problem).
    pub n_nodes: usize,
    /// Tetrahedra (their corner nodes).
    pub tets: Vec<[usize; 4]>,
    /// The quadratic discretization, or `None` for linear tetrahedra.
    pub quad: Option<Quadratic>,
    /// Material index of each tetrahedron.
    pub material: Vec<usize>,
    /// Number of materials.
    pub n_materials: usize,
    /// Pressure faces: corner nodes (right-hand normal out of the solid) and chamber sign.
    pub faces: Vec<([usize; 3], f64)>,
    /// Prescribed displacement components.
    pub supports: Vec<Support>,
    /// Dead body force per unit reference volume of each material (N/m^3; empty: none),
    /// scaled by the load factor of the prescribed values.
    pub body: Vec<[f64; 3]>,
    /// Dead tractions per unit reference area (Pa): corner triangles and their traction
    /// vectors, scaled by the load factor of the prescribed values.
    pub tractions: Vec<([usize; 3], [f64; 3])>,
    /// Nodes of the back (min x) and front (max x) end faces, for the bending angle.
    pub end_faces: (Vec<usize>, Vec<usize>),
    /// Solver settings.
    pub settings: NewtonSettings,
    /// Free index of each degree of freedom (`usize::MAX` if prescribed).
    free_of: Vec<usize>,
    /// Free degrees of freedom.
    n_free: usize,
    /// CSC pattern of the free-free tangent.
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Gather lists: for value slot `k`, sources `src[src_ptr[k]..src_ptr[k+1]]` index
    /// the concatenated element (144 each) and face (81 each) matrices.
    src_ptr: Vec<usize>,
    src: Vec<u32>,
    /// Whether the lower triangle of each column is stored first (always true here).
    symbolic_lu: std::sync::OnceLock<FemResult<SymbolicLu<usize>>>,
    symbolic_llt: std::sync::OnceLock<FemResult<SymbolicLlt<usize>>>,
}

/// A factorized tangent.
pub enum Factor {
    /// Cholesky (symmetric positive definite tangent).
    Llt(Llt<usize, f64>),
    /// LU with partial pivoting.
    Lu(Box<Lu<usize, f64>>),
}

impl fmt::Debug for Factor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Factor::Llt(_) => "Factor::Llt",
            Factor::Lu(_) => "Factor::Lu",
        })
    }
}

impl Factor {
    /// Solves `K x = b` (or `K^T x = b`) in place.
    pub fn solve(&self, b: &mut [f64], transpose: bool) {
        let n = b.len();
        let m = MatMut::from_column_major_slice_mut(b, n, 1);
        match (self, transpose) {
            (Factor::Llt(f), false) => f.solve_in_place_with_conj(Conj::No, m),
            (Factor::Llt(f), true) => f.solve_transpose_in_place_with_conj(Conj::No, m),
            (Factor::Lu(f), false) => f.solve_in_place_with_conj(Conj::No, m),
            (Factor::Lu(f), true) => f.solve_transpose_in_place_with_conj(Conj::No, m),
        }
    }

    /// "Cholesky" or "LU".
    pub fn kind(&self) -> &'static str {
        match self {
            Factor::Llt(_) => "Cholesky",
            Factor::Lu(_) => "LU",
        }
    }
}

/// A converged state.
#[derive(Debug)]
pub struct Solution {
    /// Displacements (all degrees of freedom, node-major).
    pub u: Vec<f64>,
    /// Newton history of the whole solve.
    pub history: Vec<HistoryEntry>,
    /// Number of load steps taken.
    pub steps: usize,
}

/// Timing and counts of a solve, for benchmarks.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Tangent assemblies.
    pub assemblies: usize,
    /// Seconds in tangent assembly (element matrices and gather).
    pub assembly_time: f64,
    /// Numeric factorizations.
    pub factorizations: usize,
    /// Seconds in factorizations and solves.
    pub factor_time: f64,
}

fn node_of(x: &[f64], n: usize) -> [f64; 3] {
    [x[3 * n], x[3 * n + 1], x[3 * n + 2]]
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

pub(crate) fn dotv(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
