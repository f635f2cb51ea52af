//! # eel-lang
//!
//! The `.eel` language front end: grammar, AST with spans, checks (names, shapes, units)
//! and lowering to an [`eel_runtime::Graph`]. This crate is the home of issue #3 and
//! holds no language yet; it exists so that the dependency direction
//! `lang -> runtime <- stdlib` is fixed in the workspace from the start.

pub use eel_runtime as runtime;
