//! The error type shared by the physics families (span-free): [`PhysicsError`], with the
//! family names [`crate::geometry::GeometryError`], [`crate::panel::PanelError`],
//! [`crate::fem::FemError`] and [`crate::beam::BeamError`] for it.
//!
//! Three kinds, because a user fixes them differently: **invalid input** (a mesh that
//! does not define a problem — degenerate or inverted cells, inward normals, a bad knot
//! vector, a parameter out of its range), **I/O** (a file that cannot be read or written)
//! and **numerical failure** (a singular system for valid input, a solver that did not
//! converge, a non-finite result). The operators turn one into an
//! [`eel_runtime::OpError`] with their name ([`PhysicsError::at`]); invalid input and I/O
//! become `OpError::Invalid`, numerical failures `OpError::Numerical`. Above the
//! operator, the language attaches the call's source span.

use crate::numeric::dense::FactorError;
use eel_runtime::OpError;

/// What went wrong in a physics routine.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PhysicsError {
    /// Input that does not define a valid problem (a bad mesh, shape, value or setting).
    #[error("{0}")]
    Invalid(String),
    /// A file that cannot be read, parsed or written.
    #[error("{0}")]
    Io(String),
    /// A numerical failure on valid input (a singular system, a solve that did not
    /// converge, a non-finite result).
    #[error("{0}")]
    Numerical(String),
}

impl PhysicsError {
    /// A [`PhysicsError::Invalid`].
    pub fn invalid(message: impl Into<String>) -> Self {
        PhysicsError::Invalid(message.into())
    }

    /// A [`PhysicsError::Io`].
    pub fn io(message: impl Into<String>) -> Self {
        PhysicsError::Io(message.into())
    }

    /// A [`PhysicsError::Numerical`].
    pub fn numerical(message: impl Into<String>) -> Self {
        PhysicsError::Numerical(message.into())
    }

    /// The message.
    pub fn message(&self) -> &str {
        match self {
            PhysicsError::Invalid(m) | PhysicsError::Io(m) | PhysicsError::Numerical(m) => m,
        }
    }

    /// The same error with `prefix: ` before its message (where it happened: a time
    /// step, a panel, a file), keeping its kind.
    pub fn context(self, prefix: impl std::fmt::Display) -> Self {
        let wrap = |m: String| format!("{prefix}: {m}");
        match self {
            PhysicsError::Invalid(m) => PhysicsError::Invalid(wrap(m)),
            PhysicsError::Io(m) => PhysicsError::Io(wrap(m)),
            PhysicsError::Numerical(m) => PhysicsError::Numerical(wrap(m)),
        }
    }

    /// As an operator error of `op` (numerical failures stay numerical; invalid input
    /// and I/O are invalid input).
    pub fn at(self, op: &str) -> OpError {
        match self {
            PhysicsError::Numerical(m) => OpError::numerical(op, m),
            PhysicsError::Invalid(m) | PhysicsError::Io(m) => OpError::invalid(op, m),
        }
    }
}

impl From<FactorError> for PhysicsError {
    /// A failed factorization is a numerical failure.
    fn from(e: FactorError) -> Self {
        PhysicsError::Numerical(e.to_string())
    }
}

/// Results of the physics routines.
pub type PhysResult<T> = Result<T, PhysicsError>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_map_to_operator_errors_and_keep_their_kind_under_context() {
        let e = PhysicsError::invalid("degenerate panel").context("step 3");
        assert_eq!(e, PhysicsError::Invalid("step 3: degenerate panel".into()));
        assert!(matches!(e.at("panel.unsteady"), OpError::Invalid { .. }));
        let n = PhysicsError::numerical("singular").context("step 0");
        match n.at("panel.unsteady") {
            OpError::Numerical { op, message } => {
                assert_eq!(op, "panel.unsteady");
                assert_eq!(message, "step 0: singular");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            PhysicsError::io("x").at("fem.mesh"),
            OpError::Invalid { .. }
        ));
        let f: PhysicsError = FactorError::Singular { n: 3, ratio: 0.0 }.into();
        assert!(matches!(f, PhysicsError::Numerical(_)));
    }
}
