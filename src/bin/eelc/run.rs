//! `eelc run FILE`: evaluate a model at its initial design (after `--set`) and print its
//! reports, objective and constraints, as text or JSON (`eel::json::RunJson`).

use crate::common::{eval_failed, fmt_tensor, load, out, shown_text, unit};
use eel::Tensor;
use eel::runtime::EvalOptions;
use std::path::Path;
use std::process::ExitCode;

/// Runs `eelc run`.
pub fn run(file: &Path, sets: &[String], json_out: bool, trace: bool) -> ExitCode {
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    // A constant that folded to NaN or infinity was warned about at its source; with
    // `--trace-nan` it is the first producer, so it is the error.
    if trace && model.warnings.iter().any(eel::lang::is_nonfinite_constant) {
        eprintln!(
            "error: --trace-nan: a constant expression evaluates to NaN or infinity (see the warning above)"
        );
        return ExitCode::from(1);
    }
    let mut ev = model.program.evaluator();
    ev.options = EvalOptions {
        trace_nonfinite: trace,
    };
    let design = model.initial_design();
    let e = match model.evaluate(&mut ev, &design) {
        Ok(e) => e,
        Err(err) => {
            eval_failed(&model, &err);
            return ExitCode::from(1);
        }
    };
    if json_out {
        let doc = eel::json::RunJson::new(&file.display().to_string(), &model, &design, &e);
        out!("{}", eel::json::to_string_pretty(&doc));
        return ExitCode::SUCCESS;
    }
    for (r, t) in model.reports.iter().zip(&e.reports) {
        out!("{} = {}", r.label, shown_text(t, r.dim, r.display.as_ref()));
    }
    if let (Some(o), Some(v)) = (&model.objective, e.objective) {
        out!(
            "{} {} = {}",
            if o.maximize { "maximize" } else { "minimize" },
            o.label,
            shown_text(&Tensor::scalar(v), o.dim, o.display.as_ref())
        );
    }
    for (c, g) in model.constraints.iter().zip(&e.constraints) {
        out!(
            "subject to {}: g = {}{}",
            c.label,
            fmt_tensor(g),
            unit(c.dim)
        );
    }
    ExitCode::SUCCESS
}
