//! `eelc grad FILE`: the exact total derivatives of the objective and constraints with
//! respect to every design variable at the initial design, optionally checked against
//! central differences (`--check`, with a step study unless `--step`), as text or JSON
//! (`eel::json::GradJson`).

use crate::common::{eval_failed, fmt_tensor, load, out, shown_text};
use eel::Tensor;
use eel::runtime::{CheckOptions, Mode};
use std::path::Path;
use std::process::ExitCode;

/// Runs `eelc grad`.
pub fn grad(
    file: &Path,
    sets: &[String],
    check: bool,
    tol: f64,
    step: Option<f64>,
    json_out: bool,
) -> ExitCode {
    if let Some(step) = step
        && !(step > 0.0 && step.is_finite())
    {
        eprintln!("error: `--step` must be a positive number, got {step}");
        return ExitCode::from(2);
    }
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    let mut ev = model.program.evaluator();
    let design = model.initial_design();
    let g = match model.gradients(&mut ev, &design, Mode::Auto) {
        Ok(g) => g,
        Err(err) => {
            eval_failed(&model, &err);
            return ExitCode::from(1);
        }
    };
    let mut report = None;
    if check {
        let opts = match step {
            Some(step) => CheckOptions {
                step,
                ..CheckOptions::default()
            },
            None => CheckOptions {
                retry: vec![3.0, 10.0, 30.0, 100.0],
                retry_above: tol,
                ..CheckOptions::default()
            },
        };
        match model.check_derivatives(&design, &opts) {
            Ok(r) => report = r,
            Err(err) => {
                eprintln!("error: derivative check failed to run: {err}");
                return ExitCode::from(1);
            }
        }
    }
    let dname = |i: usize| model.designs[i].name.clone();
    if json_out {
        let doc = eel::json::GradJson::new(
            &file.display().to_string(),
            &model,
            &g,
            report.as_ref(),
            tol,
            step,
        );
        out!("{}", eel::json::to_string_pretty(&doc));
    } else {
        if let (Some(o), Some(gr)) = (&model.objective, &g.objective) {
            out!(
                "objective {} = {}",
                o.label,
                shown_text(
                    &Tensor::scalar(g.values.objective.unwrap_or(f64::NAN)),
                    o.dim,
                    o.display.as_ref()
                )
            );
            for (i, t) in gr.iter().enumerate() {
                out!("  d/d{} = {}", dname(i), fmt_tensor(t));
            }
        }
        for (c, rows) in model.constraints.iter().zip(&g.constraints) {
            out!("constraint {}", c.label);
            for (i, t) in rows.iter().enumerate() {
                out!("  d/d{} = {}", dname(i), fmt_tensor(t));
            }
        }
        if let Some(r) = &report {
            out!(
                "check: worst relative error vs central differences {:.3e}{}, reverse vs forward {}, dot-product test {} (tolerance {tol:e})",
                r.fd_error,
                match (r.fd_error_base, r.fd_step) {
                    (Some(b), Some(h)) =>
                        format!(" (at step {h:.1e}; {b:.3e} at the base step: a step study)"),
                    _ => String::new(),
                },
                r.fwd_rev_error.map_or("n/a".into(), |e| format!("{e:.3e}")),
                r.dot_error.map_or("n/a".into(), |e| format!("{e:.3e}")),
            );
        }
    }
    if let Some(r) = report
        && r.verify(tol, 1e-10).is_err()
    {
        eprintln!("error: derivative check failed: {r}");
        return ExitCode::from(1);
    }
    ExitCode::SUCCESS
}
