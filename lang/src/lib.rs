//! # eel-lang
//!
//! The `.eel` language front end: the grammar (`eel.pest`), the syntax tree with spans,
//! checks (names, shapes, units) and lowering to an [`eel_runtime::Graph`], collecting
//! every error as a [`Diagnostic`] with its source span.

pub mod ast;
pub mod diag;
pub mod parse;
pub mod units;

pub use diag::{Diagnostic, Severity, SourceMap};
pub use eel_runtime as runtime;
pub(crate) mod lower;
pub mod model;
pub mod problem;

pub use model::{
    Constraint, DesignVar, Evaluation, Gradients, Model, ModelError, Objective, ParamVar, Report,
};

use eel_runtime::Registry;
use std::path::Path;

/// Compiles `.eel` source text. `name` is used in locations (`name:line:column`); files
/// it `use`s are looked up relative to `dir`, when given.
pub fn compile_str(
    name: &str,
    text: &str,
    dir: Option<&Path>,
    registry: &Registry,
) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    // Lowering recurses along expressions; a thread with a large stack keeps deeply
    // nested models (or long forward-reference chains) from overflowing.
    std::thread::scope(|s| {
        let worker = std::thread::Builder::new()
            .stack_size(256 << 20)
            .spawn_scoped(s, || {
                let mut l = lower::Lowerer::new(registry);
                l.sources.add(name, text);
                l.compile(dir.map(Path::to_path_buf))
            });
        match worker {
            Ok(h) => h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            Err(_) => {
                let mut l = lower::Lowerer::new(registry);
                l.sources.add(name, text);
                l.compile(dir.map(Path::to_path_buf))
            }
        }
    })
}

/// Compiles a `.eel` file. A missing or unreadable file is a diagnostic too.
pub fn compile_file(
    path: &Path,
    registry: &Registry,
) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    match std::fs::read_to_string(path) {
        Ok(text) => compile_str(&path.display().to_string(), &text, path.parent(), registry),
        Err(e) => {
            let mut sources = SourceMap::new();
            sources.add(&path.display().to_string(), "");
            let d = Diagnostic::error(
                ast::Span::default(),
                format!("cannot read `{}`: {e}", path.display()),
            );
            Err((sources, vec![d]))
        }
    }
}
