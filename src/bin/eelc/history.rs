//! `eelc history FILE.db`: print a recorded optimization run's iterates (read-only) and
//! export them as CSV or an SVG plot.

use crate::common::out;
use std::path::Path;
use std::process::ExitCode;

/// Runs `eelc history`.
pub fn history(db: &Path, run: Option<i64>, csv: Option<&Path>, svg: Option<&Path>) -> ExitCode {
    // Read-only: nothing is created or written, whatever the file is.
    let h = match eel::history::History::open(db) {
        Ok(h) => h,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let runs = match h.runs() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {} is corrupted: {e}", db.display());
            return ExitCode::from(2);
        }
    };
    let Some(r) = (match run {
        Some(id) => runs.iter().find(|r| r.id == id),
        None => runs.last(),
    }) else {
        eprintln!(
            "error: no such run in {} (runs: {})",
            db.display(),
            runs.iter()
                .map(|r| r.id.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        return ExitCode::from(2);
    };
    let rows = match h.iterates(r.id) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {} is corrupted: {e}", db.display());
            return ExitCode::from(2);
        }
    };
    out!(
        "run {} of {} ({}, started {}): {}, {} iterate(s)",
        r.id,
        r.model_path,
        r.optimizer,
        r.started_at,
        r.status,
        rows.len()
    );
    out!(
        "{:>5} {:>18} {:>10} {:>11} {:>9} {:>6} {:>9}",
        "iter",
        "f (scaled)",
        "optimality",
        "feasibility",
        "step",
        "evals",
        "time [s]"
    );
    for row in &rows {
        out!(
            "{:>5} {:>18.10e} {:>10.2e} {:>11.2e} {:>9.2e} {:>6} {:>9.3}",
            row.iteration,
            row.f,
            row.optimality,
            row.feasibility,
            row.step,
            row.evaluations,
            row.wall_time
        );
    }
    if let Some(p) = csv
        && let Err(e) = std::fs::write(p, eel::history::History::csv(&rows))
    {
        eprintln!("error: cannot write {}: {e}", p.display());
        return ExitCode::from(1);
    }
    if let Some(p) = svg
        && let Err(e) = std::fs::write(
            p,
            eel::history::History::svg(&rows, &format!("{} — {}", r.model_path, r.optimizer)),
        )
    {
        eprintln!("error: cannot write {}: {e}", p.display());
        return ExitCode::from(1);
    }
    ExitCode::SUCCESS
}
