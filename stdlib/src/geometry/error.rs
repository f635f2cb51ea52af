//! Errors of the geometry library (span-free; the operators wrap them in
//! [`eel_runtime::OpError`] with the operator's name).

use eel_runtime::OpError;

/// What went wrong in a geometry routine.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// A knot vector, degree, count or shape that does not define a B-spline.
    #[error("{0}")]
    Invalid(String),
    /// A volume file that cannot be read or parsed.
    #[error("{0}")]
    Io(String),
    /// A numerical failure (a projection or parameterization solve that did not converge,
    /// a singular fitting system).
    #[error("{0}")]
    Numerical(String),
}

impl GeometryError {
    /// A [`GeometryError::Invalid`].
    pub fn invalid(message: impl Into<String>) -> Self {
        GeometryError::Invalid(message.into())
    }

    /// A [`GeometryError::Numerical`].
    pub fn numerical(message: impl Into<String>) -> Self {
        GeometryError::Numerical(message.into())
    }

    /// As an operator error of `op` (numerical failures stay numerical, the rest are
    /// invalid input).
    pub fn at(self, op: &str) -> OpError {
        match self {
            GeometryError::Numerical(m) => OpError::numerical(op, m),
            GeometryError::Invalid(m) | GeometryError::Io(m) => OpError::invalid(op, m),
        }
    }
}

/// Results of the geometry library.
pub type GeoResult<T> = Result<T, GeometryError>;
