//! `eelc bench FILE`: time one evaluation and one gradient (values and every derivative
//! of the objective and constraints) at the initial design, in this process; print the
//! medians and their ratio, as text or JSON (`eel::json::BenchJson`).

use crate::common::{eval_failed, load, out};
use eel::runtime::Mode;
use std::path::Path;
use std::process::ExitCode;

/// Median of timings (seconds).
fn median(mut t: Vec<f64>) -> f64 {
    t.sort_by(f64::total_cmp);
    let n = t.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        t[n / 2]
    } else {
        (t[n / 2 - 1] + t[n / 2]) / 2.0
    }
}

/// Runs `eelc bench`.
pub fn bench(file: &Path, sets: &[String], repeat: usize, json_out: bool) -> ExitCode {
    let started = std::time::Instant::now();
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    let compile = started.elapsed().as_secs_f64();
    let mut ev = model.program.evaluator();
    let design = model.initial_design();
    let repeat = repeat.max(1);
    let mut evals = Vec::with_capacity(repeat);
    let mut grads = Vec::with_capacity(repeat);
    for k in 0..=repeat {
        let t = std::time::Instant::now();
        if let Err(err) = model.evaluate(&mut ev, &design) {
            eval_failed(&model, &err);
            return ExitCode::from(1);
        }
        let e = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        if let Err(err) = model.gradients(&mut ev, &design, Mode::Auto) {
            eval_failed(&model, &err);
            return ExitCode::from(1);
        }
        let g = t.elapsed().as_secs_f64();
        if k > 0 {
            evals.push(e);
            grads.push(g);
        }
    }
    let (e, g) = (median(evals.clone()), median(grads.clone()));
    let threads = rayon::current_num_threads();
    if json_out {
        let doc = eel::json::BenchJson {
            model: file.display().to_string(),
            threads,
            repeat,
            compile_seconds: compile,
            evaluation_seconds: e,
            gradient_seconds: g,
            ratio: g / e,
            evaluations: evals,
            gradients: grads,
        };
        out!("{}", eel::json::to_string_pretty(&doc));
    } else {
        out!(
            "{}: {threads} threads, {repeat} repetitions (medians)",
            file.display()
        );
        out!("  compile      {compile:.3} s");
        out!("  evaluation   {e:.3} s");
        out!("  gradient     {g:.3} s  (values and all derivatives of objective and constraints)");
        out!("  gradient / evaluation = {:.2}", g / e);
    }
    ExitCode::SUCCESS
}
