//! # eel-lang
//!
//! The `.eel` language front end: the grammar (`eel.pest`), the syntax tree with spans,
//! checks (names, shapes, units) and lowering to an [`eel_runtime::Graph`], collecting
//! every error as a [`Diagnostic`] with its source span.

pub mod ast;
pub(crate) mod data;
pub mod diag;
pub mod ide;
pub mod parse;
pub mod units;

pub use diag::{Diagnostic, Severity, SourceMap};
pub use eel_runtime as runtime;
pub(crate) mod lower;
pub use lower::{
    DEFAULT_MAX_ELEMENTS, MAX_SOURCE_BYTES, TOTAL_FACTOR, max_elements, set_max_elements,
};
pub mod model;
pub mod problem;

pub use model::{
    Constraint, DesignVar, Evaluation, Gradients, Model, ModelError, Objective, ParamVar, Report,
};

use eel_runtime::Registry;

/// The start of the warning for a constant expression that folds to NaN or infinity from
/// finite operands (`sqrt(-4)`); `eelc run --trace-nan` makes it an error.
pub const NONFINITE_CONSTANT: &str = "this constant expression evaluates to";

/// Whether `d` is the warning of a constant expression that evaluates to NaN or infinity.
pub fn is_nonfinite_constant(d: &Diagnostic) -> bool {
    d.message.starts_with(NONFINITE_CONSTANT)
}
use std::path::Path;

/// Compiles `.eel` source text. `name` is used in locations (`name:line:column`); files
/// it `use`s are looked up relative to `dir`, when given.
pub fn compile_str(
    name: &str,
    text: &str,
    dir: Option<&Path>,
    registry: &Registry,
) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    compile_recording(name, text, dir, registry, None)
}

/// [`compile_str`], recording the type of every declared name into `recorder` when
/// given (editor support, [`ide`]).
pub(crate) fn compile_recording(
    name: &str,
    text: &str,
    dir: Option<&Path>,
    registry: &Registry,
    recorder: Option<lower::Recorder>,
) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let run = || {
        let mut l = lower::Lowerer::new(registry);
        l.recorder = recorder.clone();
        l.sources.add(name, text);
        l.compile(dir.map(Path::to_path_buf))
    };
    // Lowering recurses along expressions; a thread with a large stack keeps deeply
    // nested models (or long forward-reference chains) from overflowing.
    std::thread::scope(|s| {
        let worker = std::thread::Builder::new()
            .stack_size(256 << 20)
            .spawn_scoped(s, run);
        match worker {
            Ok(h) => h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
            Err(_) => run(),
        }
    })
}

/// Compiles a `.eel` file. A missing or unreadable file is a diagnostic too.
pub fn compile_file(
    path: &Path,
    registry: &Registry,
) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    let shown = path.display().to_string();
    match lower::read_source(path) {
        Ok(text) => compile_str(&shown, &text, path.parent(), registry),
        Err(lower::ReadError::Io(e)) => {
            let mut sources = SourceMap::new();
            sources.add(&shown, "");
            let d = Diagnostic::error(ast::Span::default(), format!("cannot read `{shown}`: {e}"));
            Err((sources, vec![d]))
        }
        Err(lower::ReadError::Utf8 { text, at }) => {
            let mut sources = SourceMap::new();
            let id = sources.add(&shown, &text);
            Err((sources, vec![lower::utf8_diagnostic(id, at)]))
        }
    }
}
