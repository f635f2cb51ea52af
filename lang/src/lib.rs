//! # eel-lang
//!
//! The `.eel` language front end: the grammar (`eel.pest`), the syntax tree with spans,
//! checks (names, shapes, units) and lowering to an [`eel_runtime::Graph`], collecting
//! every error as a [`Diagnostic`] with its source span.

pub mod ast;
pub mod diag;
pub mod parse;

pub use diag::{Diagnostic, Severity, SourceMap};
pub use eel_runtime as runtime;
