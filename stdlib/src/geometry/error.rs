//! Errors of the geometry library: the standard library's shared [`PhysicsError`] under
//! its family name (span-free; the operators wrap them in [`eel_runtime::OpError`] with
//! the operator's name through [`PhysicsError::at`]).

pub use crate::error::PhysicsError;

/// What went wrong in a geometry routine: a knot vector, degree, count or shape that does
/// not define a B-spline (`Invalid`), a volume file that cannot be read (`Io`), a
/// projection or fitting solve that failed (`Numerical`).
pub type GeometryError = PhysicsError;

/// Results of the geometry library.
pub type GeoResult<T> = Result<T, GeometryError>;
