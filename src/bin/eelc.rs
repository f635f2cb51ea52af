//! `eelc`, the eel command line: `check` a model, `run` it, compute its total derivatives
//! (`grad`, with `--check` against finite differences), and list the operators (`ops`).
//!
//! Exit codes: 0 success, 1 failed run (an evaluation error, a failed derivative check),
//! 2 bad input (diagnostics, a bad `--set`, an unknown operator).

use clap::{Parser, Subcommand};
use eel::lang::units::{Dim, display_unit};
use eel::runtime::{Arity, Attr, CheckOptions, EvalOptions, Mode, OpInfo, Tensor};
use eel::{Model, render};
use serde_json::{Value as Json, json};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `println!` that ignores a closed stdout (`eelc run --json m.eel | head`).
macro_rules! out {
    ($($t:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

#[derive(Parser)]
#[command(
    name = "eelc",
    version,
    about = "eel: declarative MDO models with exact total derivatives"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Parse and check a model; print every diagnostic.
    Check {
        /// The `.eel` file.
        file: PathBuf,
    },
    /// Evaluate a model at its initial design: reports, objective and constraints.
    Run {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter: `NAME=VALUE` (VALUE may carry a unit, `0.3 [m/s]`).
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Machine-readable output (schema in docs/cli.md).
        #[arg(long)]
        json: bool,
        /// Stop at the first node that produces NaN or infinity and name its source line.
        #[arg(long)]
        trace_nan: bool,
    },
    /// Total derivatives of the objective and constraints with respect to the design.
    Grad {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Compare with central finite differences and the other mode; exit 1 above `--tol`.
        #[arg(long)]
        check: bool,
        /// Tolerance of `--check` (relative error).
        #[arg(long, default_value_t = 1e-5)]
        tol: f64,
        /// Relative step of the central differences of `--check`:
        /// `h = step * max(|x|, 1)` for each design number. Without it, the check starts
        /// at 6e-6 and differences a design number whose entries fail again at 10 and
        /// 100 times that step (a step study: a noisy function's best step is larger);
        /// each entry is judged at its best step, which the check names.
        #[arg(long)]
        step: Option<f64>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Time one evaluation and one gradient (values and every derivative of the objective
    /// and constraints) at the initial design, in this process; prints medians and their
    /// ratio.
    Bench {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Timed repetitions of each (after one untimed warm-up of each).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Optimize a model from its initial design; prints the status, the optimum and the
    /// constraints. A design variable without bounds is an error here.
    Optimize {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// The optimizer.
        #[arg(long, value_enum, default_value_t = OptimizerKind::Sqp)]
        optimizer: OptimizerKind,
        /// Iteration limit (major iterations, for both optimizers). Default:
        /// max(200, 10 n) for n design numbers.
        #[arg(long)]
        max_iter: Option<usize>,
        /// Optimality tolerance (scaled KKT residual).
        #[arg(long, default_value_t = 1e-8)]
        opt_tol: f64,
        /// Feasibility tolerance (largest scaled constraint violation).
        #[arg(long, default_value_t = 1e-8)]
        feas_tol: f64,
        /// Automatic scaling of variables, objective and constraints from the initial
        /// design (`auto`: on unless the model writes a `scale`; `on`; `off`).
        #[arg(long, value_enum, default_value_t = AutoScale::Auto)]
        auto_scale: AutoScale,
        /// No progress on stderr.
        #[arg(long)]
        quiet: bool,
        /// One progress line per iteration on stderr, even when it is not a terminal
        /// (by default a live line is drawn on a terminal and nothing otherwise).
        #[arg(long, conflicts_with = "quiet")]
        verbose: bool,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
        /// Record every iterate in this SQLite file (each committed as it happens).
        #[arg(long, value_name = "FILE.db")]
        record: Option<PathBuf>,
        /// Continue a recorded run in FILE.db (the last run of this model, or `--run N`)
        /// from its last checkpoint (with the optimizer's state), recording into the same
        /// run. The optimizer and the `--set` values must be those of the run.
        #[arg(long, value_name = "FILE.db", conflicts_with = "record")]
        resume: Option<PathBuf>,
        /// With `--resume`: the run to continue.
        #[arg(long, requires = "resume")]
        run: Option<i64>,
        /// Run from N starting points (the initial design and N-1 seeded Latin-hypercube
        /// points within the bounds) in parallel, and report the best converged one.
        #[arg(long, default_value_t = 1, conflicts_with = "resume", value_parser = clap::value_parser!(u64).range(1..))]
        starts: u64,
    },
    /// Print a recorded optimization history; export it as CSV or an SVG plot.
    History {
        /// The SQLite file written by `eelc optimize --record`.
        db: PathBuf,
        /// Which run (default: the last).
        #[arg(long)]
        run: Option<i64>,
        /// Write the iterates as CSV to this file.
        #[arg(long, value_name = "FILE.csv")]
        csv: Option<PathBuf>,
        /// Write a convergence plot to this file.
        #[arg(long, value_name = "FILE.svg")]
        svg: Option<PathBuf>,
    },
    /// List the registered operators, or describe one.
    Ops {
        /// An operator name; without it, all operators are listed.
        name: Option<String>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// The optimizers `eelc optimize` offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum OptimizerKind {
    /// eel's SQP (Clarabel QP subproblems, damped BFGS, L1 merit line search).
    Sqp,
    /// Kraft's SLSQP (the `slsqp` crate).
    Slsqp,
}

/// `--auto-scale`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum AutoScale {
    /// On unless the model writes a `scale` (then the user's scaling is kept as it is).
    Auto,
    /// Always on (on top of written scales).
    On,
    /// Off.
    Off,
}

/// Whether the model writes any `scale` (on a design, the objective or a constraint).
fn writes_scale(model: &Model) -> bool {
    model.designs.iter().any(|d| d.scale != 1.0)
        || model.objective.as_ref().is_some_and(|o| o.scale != 1.0)
        || model.constraints.iter().any(|c| c.scale != 1.0)
}

/// The optimizer options of `eelc optimize`.
fn optim_options(
    model: &Model,
    max_iter: Option<usize>,
    opt_tol: f64,
    feas_tol: f64,
    auto_scale: AutoScale,
) -> eel::runtime::optim::Options {
    eel::runtime::optim::Options {
        max_iterations: max_iter,
        optimality_tol: opt_tol,
        feasibility_tol: feas_tol,
        auto_scale: match auto_scale {
            AutoScale::Auto => !writes_scale(model),
            AutoScale::On => true,
            AutoScale::Off => false,
        },
        ..Default::default()
    }
}

/// Whether a model states an optimization problem (an objective, bounds on every design
/// variable); prints the diagnostics otherwise.
fn optimizable(model: &Model, file: &Path) -> bool {
    let missing = model.missing_bounds();
    if model.objective.is_none() {
        eprintln!(
            "error: {} has no objective (`minimize` or `maximize`)",
            file.display()
        );
    }
    eprint!("{}", render::render(&model.sources, &missing));
    model.objective.is_some() && missing.is_empty()
}

/// Seeded Latin-hypercube points in the box `[lb, ub]` (`n` points, one per stratum in
/// every coordinate).
fn latin_hypercube(lb: &[f64], ub: &[f64], n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = eel::runtime::check::Rng::new(seed);
    let dims = lb.len();
    let mut perms: Vec<Vec<usize>> = Vec::with_capacity(dims);
    for _ in 0..dims {
        let mut p: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            p.swap(i, j);
        }
        perms.push(p);
    }
    (0..n)
        .map(|k| {
            (0..dims)
                .map(|j| {
                    lb[j]
                        + (ub[j] - lb[j]) * (perms[j][k] as f64 + rng.uniform(0.0, 1.0)) / n as f64
                })
                .collect()
        })
        .collect()
}

#[allow(clippy::too_many_arguments)]
fn multistart(
    file: &Path,
    sets: &[String],
    which: OptimizerKind,
    max_iter: Option<usize>,
    opt_tol: f64,
    feas_tol: f64,
    auto_scale: AutoScale,
    starts: usize,
    json_out: bool,
    record: Option<&Path>,
) -> ExitCode {
    use eel::runtime::optim::{Nlp, Status};
    use rayon::prelude::*;
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    if !optimizable(&model, file) {
        return ExitCode::from(2);
    }
    let probe = eel::lang::problem::ModelNlp::new(&model);
    let (lb, ub) = probe.bounds();
    let mut points = vec![probe.start()];
    points.extend(latin_hypercube(&lb, &ub, starts - 1, 20_261_212));
    let opts = optim_options(&model, max_iter, opt_tol, feas_tol, auto_scale);
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let hash = eel::history::model_hash(&text);
    let db = match record.map(eel::history::History::create).transpose() {
        Ok(h) => h.map(std::sync::Mutex::new),
        Err(e) => {
            eprintln!(
                "error: cannot record into {}: {e}",
                record.map_or(String::new(), |p| p.display().to_string())
            );
            return ExitCode::from(2);
        }
    };
    let name = format!("{which:?}").to_lowercase();
    let flat = |x: &[f64]| -> Vec<f64> {
        probe
            .unflatten(x)
            .iter()
            .flat_map(|t| t.data().to_vec())
            .collect()
    };
    let points_flat: Vec<Vec<f64>> = points.iter().map(|x| flat(x)).collect();
    // Every start is independent and deterministic, so results do not depend on the
    // number of threads.
    let results: Vec<_> = points
        .par_iter()
        .enumerate()
        .map(|(k, x0)| {
            let run = db.as_ref().and_then(|d| {
                let d = d.lock().ok()?;
                d.start_run(
                    &file.display().to_string(),
                    &hash,
                    &name,
                    &json!({"start": k, "start_point": points_flat[k], "set": sets}).to_string(),
                )
                .ok()
            });
            let started = std::time::Instant::now();
            let mut observe = |it: &eel::runtime::optim::Iterate| {
                if let (Some(d), Some(run)) = (&db, run)
                    && let Ok(d) = d.lock()
                {
                    let _ = d.record(run, it, started.elapsed().as_secs_f64());
                }
            };
            let mut nlp = eel::lang::problem::ModelNlp::new(&model);
            let r = match which {
                OptimizerKind::Sqp => {
                    eel::runtime::optim::sqp::minimize(&mut nlp, x0, &opts, &mut observe)
                }
                OptimizerKind::Slsqp => {
                    eel::runtime::optim::slsqp::minimize(&mut nlp, x0, &opts, &mut observe)
                }
            };
            if let (Some(d), Some(run)) = (&db, run)
                && let Ok(d) = d.lock()
            {
                let _ = d.finish(run, &r.status.to_string());
            }
            r
        })
        .collect();
    // Only a converged start (both tolerances met at its point) can be the best.
    let best = results
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status == Status::Converged)
        .min_by(|a, b| a.1.f.total_cmp(&b.1.f))
        .map(|(k, _)| k);
    // The objective of each start in the model's units.
    let objective = |x: &[f64]| -> f64 {
        let mut ev = model.program.evaluator();
        model
            .evaluate(&mut ev, &probe.unflatten(x))
            .ok()
            .and_then(|v| v.objective)
            .unwrap_or(f64::NAN)
    };
    let fvals: Vec<f64> = results.iter().map(|r| objective(&r.x)).collect();
    let converged = results
        .iter()
        .filter(|r| r.status == Status::Converged)
        .count();
    if json_out {
        let v = json!({
            "model": file.display().to_string(),
            "optimizer": name,
            "starts": results.iter().zip(&points_flat).zip(&fvals).enumerate().map(|(k, ((r, x0), f))| json!({
                "start": k,
                "start_point": x0,
                "status": r.status.to_string(),
                "objective": f,
                "f_scaled": r.f,
                "iterations": r.iterations,
                "evaluations": r.evaluations,
                "optimality": r.optimality,
                "feasibility": r.feasibility,
                "design": flat(&r.x),
            })).collect::<Vec<_>>(),
            "converged": converged,
            "best": best,
            "best_design": best.map(|b| {
                let design = probe.unflatten(&results[b].x);
                model.designs.iter().zip(&design).map(|(d, x)| json!({"name": d.name, "value": tensor_json(x, d.dim)})).collect::<Vec<_>>()
            }),
            "best_objective": best.map(|b| fvals[b]),
        });
        out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        out!(
            "{:>5}  {:<20} {:>20} {:>6} {:>6} {:>10} {:>10}",
            "start",
            "status",
            "objective",
            "iters",
            "evals",
            "optimality",
            "violation"
        );
        for (k, r) in results.iter().enumerate() {
            out!(
                "{:>5}  {:<20} {:>20.12e} {:>6} {:>6} {:>10.2e} {:>10.2e}{}",
                k,
                r.status.to_string(),
                fvals[k],
                r.iterations,
                r.evaluations,
                r.optimality,
                r.feasibility,
                if Some(k) == best { "  <- best" } else { "" }
            );
        }
        // Starts that failed: the error and the design it failed at.
        for (k, r) in results.iter().enumerate() {
            if r.status != Status::EvaluationFailed {
                continue;
            }
            let design = probe.unflatten(&r.x);
            let at: Vec<String> = model
                .designs
                .iter()
                .zip(&design)
                .map(|(d, x)| {
                    let (v, u) = d.display(x);
                    format!("{} = {}{u}", d.name, fmt_tensor(&v))
                })
                .collect();
            let mut ev = model.program.evaluator();
            if let Err(e) = model.evaluate(&mut ev, &design) {
                eprintln!("start {k} fails at {}: {e}", at.join(", "));
            }
        }
        out!("{converged} of {} start(s) converged", results.len());
        if let Some(b) = best {
            let design = probe.unflatten(&results[b].x);
            for (d, x) in model.designs.iter().zip(&design) {
                let (v, u) = d.display(x);
                out!("{} = {}{u}", d.name, fmt_tensor(&v));
            }
        } else {
            eprintln!("error: no start converged");
        }
    }
    if best.is_some() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

/// How `optimize` shows progress on stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Progress {
    /// Nothing.
    Quiet,
    /// One line redrawn in place (stderr is a terminal).
    Live,
    /// One line per iteration.
    Lines,
}

/// Where `optimize` records: the database, the run id and the run's lock.
struct Recording {
    db: eel::history::History,
    run: i64,
    _lock: eel::history::RunLock,
}

fn history(db: &Path, run: Option<i64>, csv: Option<&Path>, svg: Option<&Path>) -> ExitCode {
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

#[allow(clippy::too_many_arguments)]
fn optimize(
    file: &Path,
    sets: &[String],
    which: OptimizerKind,
    max_iter: Option<usize>,
    opt_tol: f64,
    feas_tol: f64,
    auto_scale: AutoScale,
    progress: Progress,
    json_out: bool,
    record: Option<&Path>,
    resume: Option<&Path>,
    run_id: Option<i64>,
) -> ExitCode {
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    if !optimizable(&model, file) {
        return ExitCode::from(2);
    }
    let mut nlp = eel::lang::problem::ModelNlp::new(&model);
    let mut x0 = nlp.start();
    let opts = optim_options(&model, max_iter, opt_tol, feas_tol, auto_scale);
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let hash = eel::history::model_hash(&text);
    let optimizer_name = format!("{which:?}").to_lowercase();
    let mut warm = None;
    let mut wall_offset = 0.0;
    let options_json = |auto: bool| json!({"max_iter": max_iter, "opt_tol": opt_tol, "feas_tol": feas_tol, "auto_scale": auto, "set": sets});
    let recording = match (record, resume) {
        (Some(db), _) => {
            let started = eel::history::History::create(db).and_then(|h| {
                let run = h.start_run(
                    &file.display().to_string(),
                    &hash,
                    &optimizer_name,
                    &options_json(opts.auto_scale).to_string(),
                )?;
                let lock = h.lock_run(run)?;
                Ok(Recording {
                    db: h,
                    run,
                    _lock: lock,
                })
            });
            match started {
                Ok(r) => Some(r),
                Err(e) => {
                    eprintln!("error: cannot record into {}: {e}", db.display());
                    return ExitCode::from(2);
                }
            }
        }
        (None, Some(db)) => {
            // Everything is checked on a read-only connection first: a refused resume
            // writes nothing.
            let h = match eel::history::History::open(db) {
                Ok(h) => h,
                Err(e) => {
                    eprintln!("error: cannot resume: {e}");
                    return ExitCode::from(2);
                }
            };
            let runs = match h.runs() {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: cannot resume: {} is corrupted: {e}", db.display());
                    return ExitCode::from(2);
                }
            };
            let chosen = match run_id {
                Some(id) => runs.iter().find(|r| r.id == id),
                None => runs.iter().rev().find(|r| r.model_hash == hash),
            };
            let Some(run) = chosen else {
                match run_id {
                    Some(id) => eprintln!("error: cannot resume: {} has no run {id}", db.display()),
                    None => eprintln!(
                        "error: cannot resume: {} holds no run of this model (its text changed, or it was never recorded)",
                        db.display()
                    ),
                }
                return ExitCode::from(2);
            };
            if run.model_hash != hash {
                eprintln!(
                    "error: cannot resume: run {} was recorded for {} with another model text",
                    run.id, run.model_path
                );
                return ExitCode::from(2);
            }
            if run.optimizer != optimizer_name {
                eprintln!(
                    "error: cannot resume: run {} was recorded with --optimizer {}, not {optimizer_name}",
                    run.id, run.optimizer
                );
                return ExitCode::from(2);
            }
            let recorded: Json = serde_json::from_str(&run.options).unwrap_or(Json::Null);
            let recorded_sets: Vec<String> = recorded["set"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter_map(|v| v.as_str().map(String::from))
                        .collect()
                })
                .unwrap_or_default();
            if recorded_sets != sets {
                eprintln!(
                    "error: cannot resume: run {} was recorded with --set {:?}, this command has --set {:?}",
                    run.id, recorded_sets, sets
                );
                return ExitCode::from(2);
            }
            let Some((last, state)) = h.checkpoint(run.id).ok().flatten() else {
                eprintln!(
                    "error: cannot resume: run {} in {} has no checkpoint",
                    run.id,
                    db.display()
                );
                return ExitCode::from(2);
            };
            if last.x.len() != x0.len() {
                eprintln!(
                    "error: cannot resume: run {} has {} variables, the model {}",
                    run.id,
                    last.x.len(),
                    x0.len()
                );
                return ExitCode::from(2);
            }
            let run_id = run.id;
            drop(h);
            let opened = eel::history::History::open_read_write(db).and_then(|h| {
                let lock = h.lock_run(run_id)?;
                h.reopen_run(run_id, last.iteration)?;
                Ok(Recording {
                    db: h,
                    run: run_id,
                    _lock: lock,
                })
            });
            let rec = match opened {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: cannot resume: {e}");
                    return ExitCode::from(2);
                }
            };
            if progress != Progress::Quiet {
                eprintln!("resuming run {run_id} from iteration {}", last.iteration);
            }
            x0.clone_from(&last.x);
            warm = Some(state);
            wall_offset = last.wall_time;
            Some(rec)
        }
        (None, None) => None,
    };
    let started = std::time::Instant::now();
    // Test hook: slow each iteration down so a test can kill a run mid-way.
    let delay = std::env::var("EEL_TEST_ITERATION_DELAY_MS")
        .ok()
        .and_then(|v| v.parse::<u64>().ok());
    let mut told_scaling = false;
    let mut observe = |it: &eel::runtime::optim::Iterate| {
        if let Some(ms) = delay {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        if !told_scaling && progress == Progress::Lines {
            // The scaling the run uses (recorded with its state), before the first line.
            told_scaling = true;
            let (n, m) = (it.x.len(), it.c.len());
            match it
                .state
                .as_ref()
                .and_then(|w| eel::runtime::optim::scaling::Scaling::from_vec(&w.scaling, n, m))
            {
                Some(s) => eprintln!("{}", s.describe()),
                None if writes_scale(&model) && !opts.auto_scale => eprintln!(
                    "automatic scaling: off (the model writes `scale`; --auto-scale on adds it)"
                ),
                None => eprintln!("automatic scaling: off"),
            }
        }
        if let Some(r) = &recording
            && let Err(e) =
                r.db.record(r.run, it, wall_offset + started.elapsed().as_secs_f64())
        {
            eprintln!("warning: could not record iteration {}: {e}", it.iteration);
        }
        let line = format!(
            "iter {:>4}  f {:>+.10e}  feas {:.2e}  opt {:.2e}  step {:.2e}  evals {:>4}  {:.2}s",
            it.iteration,
            it.f,
            it.feasibility,
            it.optimality,
            it.step,
            it.evaluations,
            started.elapsed().as_secs_f64()
        );
        match progress {
            Progress::Lines => eprintln!("{line}"),
            Progress::Live => eprint!("\r\x1b[2K{line}"),
            Progress::Quiet => {}
        }
    };
    let r = match which {
        OptimizerKind::Sqp => eel::runtime::optim::sqp::minimize_from(
            &mut nlp,
            &x0,
            warm.as_ref(),
            &opts,
            &mut observe,
        ),
        OptimizerKind::Slsqp => eel::runtime::optim::slsqp::minimize_from(
            &mut nlp,
            &x0,
            warm.as_ref(),
            &opts,
            &mut observe,
        ),
    };
    if progress == Progress::Live {
        eprintln!();
    }
    if let Some(rec) = &recording
        && let Err(e) = rec.db.finish(rec.run, &r.status.to_string())
    {
        eprintln!("warning: could not record the final status: {e}");
    }
    let design = nlp.unflatten(&r.x);
    let mut ev = model.program.evaluator();
    let values = match model.evaluate(&mut ev, &design) {
        Ok(v) => Some(v),
        Err(e) => {
            // The design is printed with the status below.
            eprintln!("error: the model fails at the design below: {e}");
            None
        }
    };
    let fval = values
        .as_ref()
        .and_then(|v| v.objective)
        .unwrap_or(f64::NAN);
    if json_out {
        let v = json!({
            "model": file.display().to_string(),
            "optimizer": format!("{which:?}").to_lowercase(),
            "status": r.status.to_string(),
            "iterations": r.iterations,
            "evaluations": r.evaluations,
            "failed_evaluations": r.failed_evaluations,
            "objective": model.objective.as_ref().map(|o| json!({"label": o.label, "value": shown_json(&Tensor::scalar(fval), o.dim, o.display.as_ref())})),
            "design": model.designs.iter().zip(&design).map(|(d, x)| json!({"name": d.name, "value": tensor_json(x, d.dim)})).collect::<Vec<_>>(),
            "constraints": values.as_ref().map(|v| model.constraints.iter().zip(&v.constraints).map(|(c, g)| json!({"label": c.label, "value": tensor_json(g, c.dim), "lower": c.lower, "upper": c.upper})).collect::<Vec<_>>()),
            "feasibility": r.feasibility,
            "optimality": r.optimality,
        });
        out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
    } else {
        out!(
            "status: {} after {} iteration(s), {} model evaluation(s) ({} failed); optimality {:.2e}, feasibility {:.2e}",
            r.status,
            r.iterations,
            r.evaluations,
            r.failed_evaluations,
            r.optimality,
            r.feasibility
        );
        if let Some(o) = &model.objective {
            out!(
                "{} {} = {}",
                if o.maximize { "maximize" } else { "minimize" },
                o.label,
                shown_text(&Tensor::scalar(fval), o.dim, o.display.as_ref())
            );
        }
        for (d, x) in model.designs.iter().zip(&design) {
            let (v, u) = d.display(x);
            out!("{} = {}{u}", d.name, fmt_tensor(&v));
        }
        if let Some(v) = &values {
            for (c, g) in model.constraints.iter().zip(&v.constraints) {
                out!(
                    "subject to {}: g = {}{}",
                    c.label,
                    fmt_tensor(g),
                    unit(c.dim)
                );
            }
        }
    }
    if r.status == eel::runtime::optim::Status::Converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn attr_text(a: &Attr) -> String {
    match a {
        Attr::Int(i) => i.to_string(),
        Attr::Float(x) => format!("{x:?}"),
        Attr::Bool(b) => b.to_string(),
        Attr::Str(s) => format!("{s:?}"),
        Attr::Ints(v) => format!("{v:?}"),
        Attr::Floats(v) => format!("{v:?}"),
    }
}

fn inputs_text(a: &Arity) -> String {
    match a {
        Arity::Fixed(names) => names.join(", "),
        Arity::Variadic(min) => format!("x... (at least {min})"),
    }
}

fn to_json(op: &OpInfo) -> serde_json::Value {
    let inputs = match &op.inputs {
        Arity::Fixed(names) => serde_json::json!({ "names": names }),
        Arity::Variadic(min) => serde_json::json!({ "variadic": true, "min": min }),
    };
    let attrs: Vec<_> = op
        .attrs
        .iter()
        .map(|a| {
            serde_json::json!({
                "name": a.name,
                "kind": a.kind.to_string(),
                "default": a.default.as_ref().map(attr_text),
            })
        })
        .collect();
    serde_json::json!({ "name": op.name, "summary": op.summary, "inputs": inputs, "attributes": attrs })
}

fn describe(op: &OpInfo) -> String {
    let attrs: Vec<String> = op
        .attrs
        .iter()
        .map(|a| match &a.default {
            Some(d) => format!("{}: {} = {}", a.name, a.kind, attr_text(d)),
            None => format!("{}: {} (required)", a.name, a.kind),
        })
        .collect();
    let mut s = format!("{}({})", op.name, inputs_text(&op.inputs));
    if !attrs.is_empty() {
        s.push_str(&format!(" [{}]", attrs.join(", ")));
    }
    format!("{s}\n    {}", op.summary)
}

/// Compiles a file, printing diagnostics; `None` means bad input (exit 2).
fn load(file: &Path, sets: &[String]) -> Option<Model> {
    let mut model = match eel::compile_file(file) {
        Ok(m) => m,
        Err(e) => {
            eprint!("{}", render::render(&e.sources, &e.diagnostics));
            let n = e.diagnostics.iter().filter(|d| d.is_error()).count();
            eprintln!(
                "error: {} could not be compiled ({n} error{})",
                file.display(),
                if n == 1 { "" } else { "s" }
            );
            return None;
        }
    };
    if !model.warnings.is_empty() {
        eprint!("{}", render::render(&model.sources, &model.warnings));
    }
    for s in sets {
        if let Err(msg) = apply_set(&mut model, s) {
            eprintln!("error: {msg}");
            return None;
        }
    }
    Some(model)
}

/// `NAME=VALUE`: VALUE is an .eel expression known at compile time (a number, an array,
/// with or without a unit); a bare number is read in the unit the parameter was written in.
fn apply_set(model: &mut Model, s: &str) -> Result<(), String> {
    let Some((name, value)) = s.split_once('=') else {
        return Err(format!("`--set {s}`: expected NAME=VALUE"));
    };
    let (name, value) = (name.trim(), value.trim());
    let Some(p) = model.params.iter().find(|p| p.name == name) else {
        let names: Vec<&str> = model.params.iter().map(|p| p.name.as_str()).collect();
        let hint = eel::runtime::registry::closest(name, names.into_iter())
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
        return Err(format!(
            "`--set {s}`: the model has no parameter `{name}`{hint}"
        ));
    };
    let (dim, written) = (p.dim, p.written_scale);
    let tiny = eel::compile_str("--set", &format!("report {value}")).map_err(|e| {
        format!(
            "`--set {s}`: {}",
            e.diagnostics
                .first()
                .map_or(String::new(), |d| d.message.clone())
        )
    })?;
    let r = &tiny.reports[0];
    let out = tiny
        .program
        .evaluator()
        .eval(&[])
        .map_err(|e| format!("`--set {s}`: {e}"))?;
    let mut v = out[r.output].clone();
    if r.dim.is_dimensionless() && !dim.is_dimensionless() {
        v.scale(written);
    } else if r.dim != dim {
        return Err(format!(
            "`--set {s}`: `{name}` is in [{}], the value is in [{}]",
            display_unit(dim),
            display_unit(r.dim)
        ));
    }
    model
        .set_param(name, v)
        .map_err(|e| format!("`--set {s}`: {e}"))
}

fn unit(d: Dim) -> String {
    if d.is_dimensionless() {
        String::new()
    } else {
        format!(" [{}]", display_unit(d))
    }
}

fn fmt_tensor(t: &Tensor) -> String {
    match t.item() {
        Some(v) if t.shape().is_scalar() => format!("{v:.10e}"),
        _ if t.numel() <= 12 => format!(
            "{} {}",
            t.shape(),
            t.data()
                .iter()
                .map(|v| format!("{v:.6e}"))
                .collect::<Vec<_>>()
                .join(" ")
        ),
        _ => format!(
            "{} ({} values, max |x| {:.6e})",
            t.shape(),
            t.numel(),
            t.max_abs()
        ),
    }
}

/// A value in its display unit (`in [unit]`) or SI, as JSON.
fn shown_json(t: &Tensor, d: Dim, display: Option<&(String, f64)>) -> Json {
    let (v, u) = eel::lang::model::shown(t, d, display);
    json!({ "shape": v.dims(), "value": v.data(), "unit": if u == "1" { "1".to_string() } else { u } })
}

/// A value in its display unit (`in [unit]`) or SI, as text: `1.2e0 [J/m]`.
fn shown_text(t: &Tensor, d: Dim, display: Option<&(String, f64)>) -> String {
    let (v, u) = eel::lang::model::shown(t, d, display);
    if u == "1" {
        fmt_tensor(&v)
    } else {
        format!("{} [{u}]", fmt_tensor(&v))
    }
}

fn tensor_json(t: &Tensor, d: Dim) -> Json {
    json!({ "shape": t.dims(), "value": t.data(), "unit": if d.is_dimensionless() { "1".to_string() } else { display_unit(d) } })
}

fn run(file: &Path, sets: &[String], json_out: bool, trace: bool) -> ExitCode {
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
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
        let v = json!({
            "model": file.display().to_string(),
            "design": model.designs.iter().zip(&design).map(|(d, x)| json!({"name": d.name, "value": tensor_json(x, d.dim)})).collect::<Vec<_>>(),
            "objective": model.objective.as_ref().map(|o| json!({
                "label": o.label, "sense": if o.maximize { "maximize" } else { "minimize" },
                "value": shown_json(&Tensor::scalar(e.objective.unwrap_or(f64::NAN)), o.dim, o.display.as_ref())})),
            "constraints": model.constraints.iter().zip(&e.constraints).map(|(c, g)| json!({
                "label": c.label, "value": tensor_json(g, c.dim), "lower": c.lower, "upper": c.upper,
                "satisfied": g.data().iter().all(|&x| c.lower.is_none_or(|l| x >= l - 1e-9 * l.abs().max(1.0)) && c.upper.is_none_or(|u| x <= u + 1e-9 * u.abs().max(1.0)))})).collect::<Vec<_>>(),
            "reports": model.reports.iter().zip(&e.reports).map(|(r, t)| json!({"label": r.label, "value": shown_json(t, r.dim, r.display.as_ref())})).collect::<Vec<_>>(),
        });
        out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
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

fn grad(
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
                retry: vec![10.0, 100.0],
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
        let v = json!({
            "model": file.display().to_string(),
            "objective": model.objective.as_ref().zip(g.objective.as_ref()).map(|(o, gr)| json!({
                "label": o.label,
                "value": shown_json(&Tensor::scalar(g.values.objective.unwrap_or(f64::NAN)), o.dim, o.display.as_ref()),
                "gradient": gr.iter().enumerate().map(|(i, t)| json!({"design": dname(i), "value": tensor_json(t, o.dim.div(model.designs[i].dim))})).collect::<Vec<_>>()})),
            "constraints": model.constraints.iter().zip(&g.constraints).zip(&g.values.constraints).map(|((c, rows), val)| json!({
                "label": c.label,
                "value": tensor_json(val, c.dim),
                "jacobian": rows.iter().enumerate().map(|(i, t)| json!({"design": dname(i), "value": tensor_json(t, c.dim.div(model.designs[i].dim))})).collect::<Vec<_>>()})).collect::<Vec<_>>(),
            "check": report.as_ref().map(|r| json!({"fd_error": r.fd_error, "fd_step": r.fd_step, "fd_error_base_step": r.fd_error_base, "fwd_rev_error": r.fwd_rev_error, "dot_error": r.dot_error, "tolerance": tol, "step": step.unwrap_or(CheckOptions::default().step), "step_study": step.is_none()})),
        });
        out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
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

/// Prints a failed evaluation: as a source diagnostic at the failing call when the error
/// names one, else as text.
fn eval_failed(model: &Model, err: &(dyn std::error::Error + 'static)) {
    let eval = err
        .downcast_ref::<eel::lang::ModelError>()
        .and_then(|m| match m {
            eel::lang::ModelError::Eval(e) => Some(e),
            _ => None,
        })
        .or_else(|| err.downcast_ref::<eel::runtime::EvalError>());
    match eval.and_then(|e| model.diagnose(e)) {
        Some(d) => eprint!("{}", render::render(&model.sources, &[d])),
        None => eprintln!("error: evaluation failed: {err}"),
    }
}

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

fn bench(file: &Path, sets: &[String], repeat: usize, json_out: bool) -> ExitCode {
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
        let v = json!({
            "model": file.display().to_string(),
            "threads": threads,
            "repeat": repeat,
            "compile_seconds": compile,
            "evaluation_seconds": e,
            "gradient_seconds": g,
            "ratio": g / e,
            "evaluations": evals,
            "gradients": grads,
        });
        out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Check { file } => match load(&file, &[]) {
            Some(m) => {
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
                    eprint!("{}", render::render(&m.sources, &unbounded));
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
            None => ExitCode::from(2),
        },
        Command::Run {
            file,
            set,
            json,
            trace_nan,
        } => run(&file, &set, json, trace_nan),
        Command::Grad {
            file,
            set,
            check,
            tol,
            step,
            json,
        } => grad(&file, &set, check, tol, step, json),
        Command::Bench {
            file,
            set,
            repeat,
            json,
        } => bench(&file, &set, repeat, json),
        Command::Optimize {
            file,
            set,
            optimizer,
            max_iter,
            opt_tol,
            feas_tol,
            auto_scale,
            json,
            record,
            starts,
            ..
        } if starts > 1 => multistart(
            &file,
            &set,
            optimizer,
            max_iter,
            opt_tol,
            feas_tol,
            auto_scale,
            starts as usize,
            json,
            record.as_deref(),
        ),
        Command::Optimize {
            file,
            set,
            optimizer,
            max_iter,
            opt_tol,
            feas_tol,
            auto_scale,
            quiet,
            verbose,
            json,
            record,
            resume,
            run,
            ..
        } => optimize(
            &file,
            &set,
            optimizer,
            max_iter,
            opt_tol,
            feas_tol,
            auto_scale,
            if quiet {
                Progress::Quiet
            } else if verbose {
                Progress::Lines
            } else if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
                Progress::Live
            } else {
                Progress::Quiet
            },
            json,
            record.as_deref(),
            resume.as_deref(),
            run,
        ),
        Command::History { db, run, csv, svg } => history(&db, run, csv.as_deref(), svg.as_deref()),
        Command::Ops { name, json } => {
            let registry = eel::stdlib::registry();
            let ops: Vec<&OpInfo> = match &name {
                Some(n) => match registry.get(n) {
                    Ok(op) => vec![op],
                    Err(e) => {
                        eprintln!("error: {e}");
                        return ExitCode::from(2);
                    }
                },
                None => registry.iter().collect(),
            };
            if json {
                let v: Vec<_> = ops.iter().map(|o| to_json(o)).collect();
                out!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            } else {
                for op in ops {
                    out!("{}", describe(op));
                }
            }
            ExitCode::SUCCESS
        }
    }
}
