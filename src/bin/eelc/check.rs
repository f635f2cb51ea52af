//! `eelc check FILE`: compile a model, print its diagnostics (and a warning per design
//! variable without bounds) and a one-line summary.

use crate::common::{load, out};
use std::path::Path;
use std::process::ExitCode;

/// Runs `eelc check`.
pub fn check(file: &Path) -> ExitCode {
    let Some(m) = load(file, &[]) else {
        return ExitCode::from(2);
    };
    // Optimizers need bounds; `check` points out the missing ones.
    let unbounded: Vec<eel::Diagnostic> = m
        .missing_bounds()
        .into_iter()
        .map(|mut d| {
            d.severity = eel::lang::Severity::Warning;
            d
        })
        .collect();
    if !unbounded.is_empty() {
        eprint!("{}", eel::render::render(&m.sources, &unbounded));
    }
    out!(
        "{}: ok — {} design variable(s), {} parameter(s), {}, {} constraint(s), {} report(s); {} graph nodes compiled into {} instructions",
        file.display(),
        m.designs.len(),
        m.params.len(),
        if m.objective.is_some() {
            "an objective"
        } else {
            "no objective"
        },
        m.constraints.len(),
        m.reports.len(),
        m.graph_nodes,
        m.program.stats().instructions
    );
    ExitCode::SUCCESS
}
