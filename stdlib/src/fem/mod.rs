//! # fem: static nonlinear finite elements for the actuator module
//!
//! A nearly incompressible Neo-Hookean solid on linear tetrahedra (the paper's comparison
//! method, sec. III.B.1, and PHYSICS.md §5), or on quadratic tetrahedra built from the
//! same mesh (`element = "p2"`, free of the linear element's locking):
//! `psi = mu/2 (I_C - 3) - mu ln J + lambda/2 (ln J)^2`, material per cell (silicone and
//! a stiff constraint-plate material chosen by boxes), follower pressure on tagged chamber
//! surfaces (`+p` in one chamber, `-p` in the other, Nanson's formula with its load
//! stiffness), clamped node sets, Newton with line search and adaptive load stepping, and
//! sparse direct solves (faer). The derivatives of the outputs (displacements, bending
//! angle, applied work) with respect to node coordinates, material parameters and the
//! pressure come from the implicit function theorem: one transposed solve with the
//! converged tangent per pressure.
//!
//! - [`mesh`]: Gmsh `.msh` 4.1 / 2.2 reader and a structured box mesher;
//! - [`kernel`]: element and face kernels with their hand-derived derivatives;
//! - [`p2`]: the quadratic topology, shape functions, quadrature and face kernels;
//! - [`solid`]: the problem, assembly, Newton, adjoint pieces, bending angle, work;
//! - [`ops`]: the registered operators `fem.nodes`, `fem.solve`, `fem.csv`;
//! - [`vtk`]: legacy VTK export of the deformed mesh with stresses.
//!
//! The equations and the operator reference are in `docs/stdlib-fem.md`.

pub mod kernel;
pub mod mesh;
mod mesh_binary;
pub mod ops;
pub mod p2;
pub mod solid;
pub mod vtk;

pub use mesh::{Mesh, MeshError};

/// Errors of the FEM family: the standard library's shared
/// [`crate::error::PhysicsError`]. A mesh, material table or support set that does not
/// define a problem (an element with non-positive volume in the given coordinates, a
/// material index out of range, every DOF prescribed) is invalid input; a Newton solve
/// that does not converge or a singular tangent is a numerical failure.
pub type FemError = crate::error::PhysicsError;

/// Results of the FEM routines.
pub type FemResult<T> = Result<T, FemError>;
pub use ops::{Element, FemSolve, Setup, SolveConfig};
pub use solid::{NewtonSettings, Problem, Support};

use eel_runtime::Registry;

/// Registers the `fem.*` operators.
pub fn register(r: &mut Registry) {
    ops::register(r).expect("fem operator names are unique");
}
