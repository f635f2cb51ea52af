//! Typed errors of the runtime: operator errors (span-free), graph-building errors and
//! evaluation errors. Numerical *outcomes* of solvers are statuses elsewhere; these are
//! for bad input and broken invariants.

use crate::shape::Shape;
use std::fmt;

fn shapes_list(shapes: &[Shape]) -> String {
    shapes
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(" and ")
}

/// An error raised by one operator. It names the operator but carries no source span;
/// the graph (and above it the language) attaches the location.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpError {
    /// The input shapes are incompatible with the operator.
    #[error("{op}: incompatible shapes {}: {reason}", shapes_list(.shapes))]
    Shape {
        /// Operator name.
        op: String,
        /// The input shapes that were given.
        shapes: Vec<Shape>,
        /// What is wrong with them.
        reason: String,
    },
    /// Wrong number of inputs.
    #[error("{op}: expects {expected} input(s), got {got}")]
    Arity {
        /// Operator name.
        op: String,
        /// The accepted count, in words ("2", "at least 1").
        expected: String,
        /// The count given.
        got: usize,
    },
    /// A bad configuration argument or value.
    #[error("{op}: {message}")]
    Invalid {
        /// Operator name.
        op: String,
        /// What is wrong.
        message: String,
    },
    /// The operator has no derivative in the requested mode.
    #[error("{op}: no {mode}-mode derivative is implemented")]
    NoDerivative {
        /// Operator name.
        op: String,
        /// "forward" or "reverse".
        mode: &'static str,
    },
    /// A numerical failure inside the operator (singular matrix, failed inner solve).
    #[error("{op}: {message}")]
    Numerical {
        /// Operator name.
        op: String,
        /// What failed.
        message: String,
    },
    /// A derivative asked for a value the operator did not declare in `Operator::uses`.
    #[error(
        "{op}: derivative needs {what}, which was not retained (declare it in `Operator::uses`)"
    )]
    NotRetained {
        /// Operator name.
        op: String,
        /// Which value.
        what: String,
    },
    /// A step of a fused kernel produced NaN or infinity while non-finite values are
    /// traced: names the original operator and its source label.
    #[error("{op} produced {value} at element {index}{location}")]
    NonFinite {
        /// The original operator's name.
        op: String,
        /// Its source label.
        location: Location,
        /// Row-major element index.
        index: usize,
        /// The value (NaN or ±inf).
        value: f64,
    },
    /// No operator of this name is registered.
    #[error("unknown operator `{name}`{}", did_you_mean(.suggestion))]
    UnknownOperator {
        /// The name asked for.
        name: String,
        /// A close registered name, if any.
        suggestion: Option<String>,
    },
}

fn did_you_mean(s: &Option<String>) -> String {
    s.as_ref()
        .map(|s| format!(" (did you mean `{s}`?)"))
        .unwrap_or_default()
}

impl OpError {
    /// An [`OpError::Invalid`].
    pub fn invalid(op: &str, message: impl Into<String>) -> Self {
        OpError::Invalid {
            op: op.to_string(),
            message: message.into(),
        }
    }

    /// An [`OpError::Shape`].
    pub fn shape(op: &str, shapes: &[&Shape], reason: impl Into<String>) -> Self {
        OpError::Shape {
            op: op.to_string(),
            shapes: shapes.iter().map(|s| (*s).clone()).collect(),
            reason: reason.into(),
        }
    }

    /// An [`OpError::Arity`].
    pub fn arity(op: &str, expected: impl Into<String>, got: usize) -> Self {
        OpError::Arity {
            op: op.to_string(),
            expected: expected.into(),
            got,
        }
    }

    /// An [`OpError::Numerical`].
    pub fn numerical(op: &str, message: impl Into<String>) -> Self {
        OpError::Numerical {
            op: op.to_string(),
            message: message.into(),
        }
    }
}

/// Where a node came from: a free-form label the builder sets (the language layer puts
/// `file:line:column` here).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Location(pub Option<String>);

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.0 {
            Some(l) => write!(f, " at {l}"),
            None => Ok(()),
        }
    }
}

/// An error while building or compiling a graph.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GraphError {
    /// An operator rejected its inputs when the node was added.
    #[error("{source}{location}")]
    Op {
        /// The operator's error (names the operator and shapes).
        source: OpError,
        /// The builder's label for the node.
        location: Location,
    },
    /// A value id that does not belong to this graph.
    #[error("value #{0} does not exist in this graph")]
    UnknownValue(usize),
    /// Two inputs or two outputs with the same name.
    #[error("duplicate {kind} name `{name}`")]
    DuplicateName {
        /// "input" or "output".
        kind: &'static str,
        /// The repeated name.
        name: String,
    },
    /// Constant folding evaluated an operator and it failed.
    #[error("while folding constants: {source}{location}")]
    Fold {
        /// The operator's error.
        source: OpError,
        /// The builder's label for the node.
        location: Location,
    },
}

/// An error while evaluating a program or its derivatives.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// Wrong number of input tensors.
    #[error("program expects {expected} input(s), got {got}")]
    InputCount {
        /// Declared inputs.
        expected: usize,
        /// Given inputs.
        got: usize,
    },
    /// An input tensor with the wrong shape.
    #[error("input `{name}` must have shape {expected}, got {got}")]
    InputShape {
        /// Input name.
        name: String,
        /// Declared shape.
        expected: Shape,
        /// Given shape.
        got: Shape,
    },
    /// An input tensor holding NaN or infinity (reported when tracing non-finite values).
    #[error("input `{name}` holds a non-finite value ({value}) at element {index}")]
    NonFiniteInput {
        /// Input name.
        name: String,
        /// The offending value.
        value: f64,
        /// Its row-major index.
        index: usize,
    },
    /// The first node that produced NaN or infinity (with `EvalOptions::trace_nonfinite`).
    #[error("{op} produced {value} in output {output} at element {index}{location}")]
    NonFinite {
        /// Operator name.
        op: String,
        /// The node's source label.
        location: Location,
        /// Which output of the node.
        output: usize,
        /// Row-major element index.
        index: usize,
        /// The value (NaN or ±inf).
        value: f64,
    },
    /// An operator failed at run time.
    #[error("{source}{location}")]
    Op {
        /// The operator's error.
        source: OpError,
        /// The node's source label.
        location: Location,
    },
    /// A derivative request that does not fit the program.
    #[error("derivative request: {0}")]
    Request(String),
}
