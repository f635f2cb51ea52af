//! The source–doublet panel solver (steady and unsteady, Dirichlet formulation) and its
//! exact adjoint. The equations are in `docs/stdlib-panel.md` and in the module docs of
//! [`crate::panel`]; this file holds the implementation.
//!
//! Forward, per time step `n`: panel geometry and source strengths from the nodes
//! (generic code, [`Real`]); the wake lines from the trailing-edge history; the dense
//! system `M μ = r` assembled row by row in parallel (each row independently, so the
//! result does not depend on the thread count); one LU (`faer`); post-processing
//! (surface velocity, unsteady Bernoulli, Thwaites friction, forces).
//!
//! Reverse, steps in reverse order: the O(N) parts are re-run on the tape ([`Var`]); the
//! LU of every step is kept by the forward solve if all of them fit in
//! [`Config::lu_budget`], otherwise the matrix and its LU are recomputed (then nothing of
//! size N² is kept between steps, only the doublet strengths of every step); `λ = M⁻ᵀ μ̄`; then one pass over all panel pairs,
//! column blocks in parallel, contracts `λ` with the hand-written kernel derivatives.

use super::PanelResult;
use super::kernel::{self, Panel, PanelBar};
use crate::error::PhysicsError;
use crate::numeric::dense::{DenseLu, FactorError, Par};
use crate::numeric::{Real, Tape, V3, Var, add, cross, dot, norm, scale, sub, vals};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Solver settings (the operator attributes).
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// The `i = 0` node row is a trailing edge with a Kutta condition and a wake.
    pub lifting: bool,
    /// Fluid density.
    pub rho: f64,
    /// Kinematic viscosity.
    pub nu: f64,
    /// Far-field distance in panel diameters (`<= 0`: exact formulas everywhere).
    pub far: f64,
    /// Most wake rows kept (`0`: all).
    pub wake_rows: usize,
    /// Length of the newest wake row as a fraction of `U dt`.
    pub first_wake: f64,
    /// Steady mode: one wake row of this length, no `dμ/dt`.
    pub steady_wake: Option<f64>,
    /// Thwaites skin friction on.
    pub friction: bool,
    /// Dynamic pressure of the friction force from `|V_kin|` (PHYSICS.md §4 as written)
    /// instead of the edge velocity `U_e = |Q|` (the default).
    pub friction_kinematic: bool,
    /// Width of the blend of the panels of a strip taken as its stagnation point, as a
    /// fraction of the strip's fastest edge velocity: panels within it of the slowest
    /// share the role with smoothly vanishing weights (`0`: the slowest panel alone,
    /// which makes the friction jump when two panels trade places).
    pub stagnation_blend: f64,
    /// The stagnation point of every strip is fixed at the nose, the middle of the around
    /// index (between panels `n/2 - 1` and `n/2` for even `n`, panel `n/2` for odd `n`),
    /// and Thwaites' method marches from it both ways, as the paper authors' code does
    /// (PHYSICS.md §8). No switching, so the friction is smooth in the geometry; but
    /// the marches no longer start where the flow divides once the body undulates.
    pub stagnation_nose: bool,
    /// Steps averaged for the mean outputs (the last ones).
    pub average_steps: usize,
    /// Reference point of the moments.
    pub moment_ref: [f64; 3],
    /// Order of the backward difference for `dμ/dt`: 1 (`(μ_n - μ_{n-1})/dt`) or 2
    /// (`(3μ_n - 4μ_{n-1} + μ_{n-2})/(2dt)`, first order at the second step).
    pub dmu_order: u8,
    /// Memory (bytes) the forward solve may use to keep every step's LU factorization for
    /// the adjoint (kept only if all steps fit; otherwise the adjoint recomputes them).
    pub lu_budget: usize,
}

/// The inputs of one solve. `nodes` and `vel` are `[steps, n_around + 1, n_along, 3]`.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a> {
    /// Panels around.
    pub ni: usize,
    /// Nodes along.
    pub nj: usize,
    /// Time steps.
    pub steps: usize,
    /// Node positions per step (body frame moving with the swim speed).
    pub nodes: &'a [f64],
    /// Node velocities per step (deformation velocity in that frame).
    pub vel: &'a [f64],
    /// Swim speed `U` (the body moves toward `+x`; the free stream is `-U x̂`).
    pub speed: f64,
    /// Time step.
    pub dt: f64,
    /// Scale of the pressure force.
    pub f_inv: f64,
    /// Scale of the friction force.
    pub f_fric: f64,
}

impl Problem<'_> {
    fn n_panels(&self) -> usize {
        self.ni * (self.nj - 1)
    }
    fn stride(&self) -> usize {
        (self.ni + 1) * self.nj * 3
    }
}

/// The wake of one step: node lines `[rows + 1][n_along]` and strengths `[rows][n_along - 1]`.
pub type WakeSnapshot = (Vec<Vec<[f64; 3]>>, Vec<Vec<f64>>);

/// Centroid, unit normal, area and the two tangent axes of a quad.
type QuadGeo<T> = (V3<T>, V3<T>, T, V3<T>, V3<T>);

/// Per column block of the reverse pass: panel cotangents, strength cotangents, and
/// the cotangents of every collocation point.
type BlockBars = (Vec<PanelBar>, Vec<f64>, Vec<[f64; 3]>);

/// The forward results.
#[derive(Clone, Debug, Default)]
pub struct Solution {
    /// Net force per step.
    pub force: Vec<[f64; 3]>,
    /// Net moment per step.
    pub moment: Vec<[f64; 3]>,
    /// Scaled pressure force per step.
    pub pressure: Vec<[f64; 3]>,
    /// Scaled friction force per step.
    pub friction: Vec<[f64; 3]>,
    /// Doublet strengths per step.
    pub mu: Vec<Vec<f64>>,
    /// Source strengths per step.
    pub sigma: Vec<Vec<f64>>,
    /// Pressure coefficients per step (`(p - p∞) / (½ ρ |V_kin|²)`).
    pub cp: Vec<Vec<f64>>,
    /// Wake node lines per step (`[rows + 1][n_along]`) and wake strengths per row.
    pub wake: Vec<WakeSnapshot>,
    /// LU factorizations per step (only when asked for and within `lu_budget`).
    pub lu: Vec<Lu>,
}

/// Cotangents of the per-step outputs.
#[derive(Clone, Debug, Default)]
pub struct OutputBars {
    /// Of the net force per step.
    pub force: Vec<[f64; 3]>,
    /// Of the net moment per step.
    pub moment: Vec<[f64; 3]>,
    /// Of the scaled pressure force per step.
    pub pressure: Vec<[f64; 3]>,
    /// Of the scaled friction force per step.
    pub friction: Vec<[f64; 3]>,
}

/// Cotangents of the inputs.
#[derive(Clone, Debug, Default)]
pub struct Gradient {
    /// Of the nodes.
    pub nodes: Vec<f64>,
    /// Of the node velocities.
    pub vel: Vec<f64>,
    /// Of the speed.
    pub speed: f64,
    /// Of the time step.
    pub dt: f64,
    /// Of the pressure scale.
    pub f_inv: f64,
    /// Of the friction scale.
    pub f_fric: f64,
}

/// Geometry and kinematics of one panel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geo<T> {
    pub r: [V3<T>; 4],
    pub c: V3<T>,
    pub n: V3<T>,
    pub area: T,
    pub l: V3<T>,
    pub m: V3<T>,
    pub vkin: V3<T>,
    pub sigma: T,
}

mod adjoint;
mod friction;
mod geometry;
mod linear;
mod post;
mod solve;

pub use adjoint::adjoint;
pub use friction::thwaites;
use friction::*;
pub(crate) use geometry::body;
use geometry::*;
pub use linear::Lu;
use linear::*;
pub(crate) use post::post;
pub use solve::{solve, validate, volume};
