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
    if let Some(p) = svg {
        let drawn =
            eel::history::History::svg(&rows, &format!("{} — {}", r.model_path, r.optimizer))
                .map_err(|e| e.to_string())
                .and_then(|s| std::fs::write(p, s).map_err(|e| e.to_string()));
        if let Err(e) = drawn {
            eprintln!("error: cannot write {}: {e}", p.display());
            return ExitCode::from(1);
        }
    }
    ExitCode::SUCCESS
}

/// `eelc history FILE.db --sweep [ID]`: print a recorded sweep (the last for ID 0) and
/// export it as CSV or an SVG plot.
pub fn sweep(db: &Path, id: i64, csv: Option<&Path>, svg: Option<&Path>, plot: &str) -> ExitCode {
    let h = match eel::history::History::open(db) {
        Ok(h) => h,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let sweeps = match h.sweeps() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {} is corrupted: {e}", db.display());
            return ExitCode::from(2);
        }
    };
    let Some(s) = (if id == 0 {
        sweeps.last()
    } else {
        sweeps.iter().find(|s| s.id == id)
    }) else {
        eprintln!(
            "error: no such sweep in {} (sweeps: {})",
            db.display(),
            sweeps
                .iter()
                .map(|s| s.id.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        return ExitCode::from(2);
    };
    let rows = match h.sweep_rows(s.id) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {} is corrupted: {e}", db.display());
            return ExitCode::from(2);
        }
    };
    out!(
        "sweep {} of {} (started {}): {}, {} of {} point(s) recorded",
        s.id,
        s.model_path,
        s.started_at,
        s.status,
        rows.len(),
        s.points
    );
    let mut head = format!("{:>5}", "point");
    for c in &s.layout.coords {
        head.push_str(&format!(" {c:>14}"));
    }
    out!("{head} {:<18} {:>18}", "status", "objective");
    for r in &rows {
        let mut line = format!("{:>5}", r.result.point);
        for c in &r.coords {
            line.push_str(&format!(" {c:>14.6e}"));
        }
        out!(
            "{line} {:<18} {:>18}",
            r.result.status,
            r.result
                .objective
                .map(|o| format!("{o:.10e}"))
                .unwrap_or_else(|| "-".into())
        );
    }
    match crate::sweep::write_exports(&s.layout, &rows, csv, svg, plot, &s.model_path) {
        Ok(()) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}
