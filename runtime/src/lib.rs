//! # eel-runtime
//!
//! The runtime of eel: dense tensors with static shapes, a graph builder, compilation into
//! an immutable [`Program`] (dead code removed, constants folded, common subexpressions
//! merged, buffers planned), evaluation without re-tracing, exact total derivatives in
//! reverse and forward mode, and derivative checks.
//!
//! ```
//! use eel_runtime::{Graph, Tensor};
//! let mut g = Graph::new();
//! let x = g.input("x", [3]).unwrap();
//! let s = g.sin(x).unwrap();
//! let y = g.sum(s, &[], false).unwrap();
//! g.output("y", y).unwrap();
//! let prog = g.compile().unwrap();
//! let mut ev = prog.evaluator();
//! let (value, grad) = ev.gradient(&[Tensor::vector(&[0.0, 1.0, 2.0])], &[0], 0).unwrap();
//! assert!((value - (1f64.sin() + 2f64.sin())).abs() < 1e-15);
//! assert!((grad[0].data()[1] - 1f64.cos()).abs() < 1e-15);
//! ```
//!
//! The runtime does no I/O and knows no physics and no language; see
//! `docs/ARCHITECTURE.md` for the code map and invariants.

pub mod attrs;
pub mod check;
pub mod contract;
pub mod error;
pub mod eval;
pub(crate) mod fuse;
pub mod graph;
pub mod operator;
pub mod ops;
pub mod optim;
pub mod program;
pub mod registry;
pub mod shape;
pub mod tensor;
#[cfg(feature = "testing")]
pub mod testing;
pub mod units;

pub use check::{CheckOptions, CheckReport, check_operator, check_program};
pub use error::{EvalError, GraphError, Location, OpError};
pub use eval::{EvalOptions, Evaluator, Jacobian, Mode};
pub use graph::{Graph, Value};
pub use operator::{DerivArgs, InputUse, Operator, Saved, Uses};
pub use program::{CompileOptions, CompileStats, Program};
pub use registry::{Arity, Attr, AttrKind, AttrSpec, AttrUnit, Attrs, OpInfo, Registry};
pub use shape::Shape;
pub use tensor::Tensor;
pub use units::{Dim, FaultKind, InUnit, OutUnit, UnitFault, UnitRule, UnitSig, Units};
