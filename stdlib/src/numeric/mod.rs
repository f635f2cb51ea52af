//! The standard library's shared numerical toolkit: one scalar trait for generic
//! formulas ([`Real`]) with its forward ([`Dual`]) and reverse ([`Var`], on a [`Tape`])
//! differentiation types, the 3-vector helpers, and dense factorizations whose
//! parallelism is an explicit argument ([`dense`]), so that every physics family uses the
//! same singularity rule and results do not depend on a global thread setting.

pub mod dense;
mod dual;
mod real;
mod tape;

pub use dual::Dual;
pub use real::{Real, V3, add, cross, dot, norm, scale, sub, vals};
pub use tape::{Recording, Tape, Var};
