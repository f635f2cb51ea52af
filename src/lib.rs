//! # eel
//!
//! The facade of eel: re-exports the runtime (tensors, graphs, programs, derivatives),
//! and the standard library's operator registry. The `eelc` binary is built on it.

pub use eel_runtime as runtime;
pub use eel_runtime::{Evaluator, Graph, Mode, Program, Registry, Tensor};
pub use eel_stdlib as stdlib;
