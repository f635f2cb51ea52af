//! # eel
//!
//! The facade of eel: compile `.eel` models ([`compile_file`], [`compile_str`]) against the
//! standard library's operator registry, evaluate them and their derivatives, or build
//! graphs directly with the runtime. The `eelc` binary is a thin command line over it;
//! what it does is here for anyone embedding eel:
//!
//! - [`apply_set`] ([`set`]): `NAME=VALUE` settings of parameters and design starts
//!   (`eelc --set`), with units, bounds and "did you mean";
//! - [`optimize()`] ([`mod@optimize`]): SQP or SLSQP from the initial design or from
//!   seeded Latin-hypercube starts in parallel, reporting to an
//!   [`Observer`] (progress and recording are observers; the
//!   optimizers do no I/O);
//! - [`json`]: the JSON documents of `eelc run`, `grad`, `optimize`, `bench` and `ops` as
//!   typed serde structs;
//! - [`history`]: the SQLite optimization history; [`render`]: diagnostics as text;
//! - [`sweep`]: parameter and design studies (grids, lists, Latin hypercubes),
//!   recorded and resumable;
//! - [`plot`]: every plot as SVG (convergence, line plots, heat maps).
//!
//! ```
//! let model = eel::compile_str("demo.eel", "design x = 1.5 in [0, 3]\nminimize (x - 2)^2").unwrap();
//! let mut ev = model.program.evaluator();
//! let g = model.gradients(&mut ev, &model.initial_design(), eel::Mode::Auto).unwrap();
//! assert!((g.objective.unwrap()[0].item().unwrap() - (-1.0)).abs() < 1e-12);
//!
//! // Start the design elsewhere and optimize.
//! let mut model = model;
//! eel::apply_set(&mut model, "x=0.5").unwrap();
//! let outcome = eel::optimize(&model, &Default::default(), &mut eel::optimize::NoObserver).unwrap();
//! assert!((outcome.best().unwrap().design[0].item().unwrap() - 2.0).abs() < 1e-6);
//! ```

pub mod history;
pub mod json;
pub mod optimize;
pub mod plot;
pub mod render;
pub mod set;
pub mod sweep;

pub use optimize::{Observer, Outcome, optimize};
pub use set::{SetError, apply_set};

pub use eel_lang as lang;
pub use eel_lang::{Diagnostic, Model, SourceMap};
pub use eel_runtime as runtime;
pub use eel_runtime::{Evaluator, Graph, Mode, Program, Registry, Tensor};
pub use eel_stdlib as stdlib;

/// A model that failed to compile: its sources and every diagnostic.
#[derive(Debug)]
pub struct CompileError {
    /// The sources, for rendering.
    pub sources: SourceMap,
    /// All diagnostics (errors and warnings).
    pub diagnostics: Vec<Diagnostic>,
}

impl std::fmt::Display for CompileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for d in &self.diagnostics {
            write!(f, "{}", self.sources.render_plain(d))?;
        }
        Ok(())
    }
}

impl std::error::Error for CompileError {}

/// Compiles a `.eel` file with the standard library.
pub fn compile_file(path: impl AsRef<std::path::Path>) -> Result<Model, CompileError> {
    eel_lang::compile_file(path.as_ref(), &eel_stdlib::registry()).map_err(
        |(sources, diagnostics)| CompileError {
            sources,
            diagnostics,
        },
    )
}

/// Compiles `.eel` source text with the standard library (`name` appears in locations).
pub fn compile_str(name: &str, text: &str) -> Result<Model, CompileError> {
    eel_lang::compile_str(name, text, None, &eel_stdlib::registry()).map_err(
        |(sources, diagnostics)| CompileError {
            sources,
            diagnostics,
        },
    )
}
