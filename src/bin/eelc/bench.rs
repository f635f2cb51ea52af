//! `eelc bench FILE`: time one evaluation and one gradient (values and every derivative
//! of the objective and constraints) at the initial design, in this process, after an
//! untimed warm-up (`--warmup SECONDS`, at least one pair); print the medians and their
//! ratio, as text or JSON (`eel::json::BenchJson`).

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
pub fn bench(file: &Path, sets: &[String], repeat: usize, warmup: f64, json_out: bool) -> ExitCode {
    if !(warmup.is_finite() && warmup >= 0.0) {
        eprintln!("error: `--warmup` must be a number of seconds >= 0, got {warmup}");
        return ExitCode::from(2);
    }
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
    // Warm-up pairs (untimed) until `warmup` seconds have passed, at least one.
    let warm = std::time::Instant::now();
    let mut warmups = 0;
    while warmups == 0 || warm.elapsed().as_secs_f64() < warmup {
        if let Err(err) = model
            .evaluate(&mut ev, &design)
            .and_then(|_| model.gradients(&mut ev, &design, Mode::Auto))
        {
            eval_failed(&model, &err);
            return ExitCode::from(1);
        }
        warmups += 1;
    }
    for _ in 0..repeat {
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
        evals.push(e);
        grads.push(g);
    }
    let (e, g) = (median(evals.clone()), median(grads.clone()));
    let threads = rayon::current_num_threads();
    if json_out {
        let doc = eel::json::BenchJson {
            model: file.display().to_string(),
            threads,
            repeat,
            warmups,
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
            "{}: {threads} threads, {repeat} repetitions after {warmups} untimed (medians)",
            file.display()
        );
        out!("  compile      {compile:.3} s");
        out!("  evaluation   {e:.3} s");
        out!("  gradient     {g:.3} s  (values and all derivatives of objective and constraints)");
        out!("  gradient / evaluation = {:.2}", g / e);
    }
    ExitCode::SUCCESS
}
