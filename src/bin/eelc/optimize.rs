//! `eelc optimize FILE`: optimize a model with `eel::optimize` (one start, or `--starts N`
//! in parallel) and print the status, the optimum and the constraints, as text or JSON
//! (`eel::json::OptimizeJson`, `eel::json::MultiStartJson`).
//!
//! What the command adds to the library are its observers: progress on stderr
//! ([`Progress`]) and recording into a SQLite history (`--record`, `--resume`), both in
//! [`SingleObserver`]; each start of a multi-start recorded as its own run
//! ([`MultiObserver`]).

use crate::common::{design_lines, fmt_tensor, load, out, shown_text, unit};
use eel::history::History;
use eel::optimize::{Observer, OptimizeError, Options};
use eel::runtime::optim::{Iterate, OptimResult, Status};
use eel::{Model, Tensor, render};
use serde::Serialize;
use serde_json::Value as Json;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

/// How `optimize` shows progress on stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// Nothing.
    Quiet,
    /// One line redrawn in place (stderr is a terminal).
    Live,
    /// One line per iteration.
    Lines,
}

/// Where `optimize` records: the database, the run id and the run's lock.
struct Recording {
    db: History,
    run: i64,
    _lock: eel::history::RunLock,
}

/// Whether a model states an optimization problem (an objective, bounds on every design
/// variable); prints the diagnostics otherwise.
fn optimizable(model: &Model, file: &Path) -> bool {
    match eel::optimize::check_optimizable(model) {
        Ok(()) => true,
        Err(OptimizeError::NotOptimizable {
            no_objective,
            missing_bounds,
        }) => {
            if no_objective {
                eprintln!(
                    "error: {} has no objective (`minimize` or `maximize`)",
                    file.display()
                );
            }
            eprint!("{}", render::render(&model.sources, &missing_bounds));
            false
        }
        Err(e) => {
            eprintln!("error: {e}");
            false
        }
    }
}

/// The options a run is recorded with (`runs.options`; `--resume` compares `set`).
#[derive(Serialize)]
struct RecordedOptions<'a> {
    max_iter: Option<usize>,
    opt_tol: f64,
    feas_tol: f64,
    auto_scale: bool,
    set: &'a [String],
}

/// The options of one recorded start of a multi-start.
#[derive(Serialize)]
struct RecordedStart<'a> {
    start: usize,
    start_point: &'a [f64],
    set: &'a [String],
}

/// JSON text with keys in alphabetical order.
fn json_text<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .map(|v| v.to_string())
        .unwrap_or_default()
}

/// The observer of a single start: progress lines and the recording.
struct SingleObserver {
    progress: Progress,
    recording: Option<Recording>,
    /// Wall time already spent before a resumed run (seconds).
    wall_offset: f64,
    started: Instant,
    /// Test hook: a delay per iteration (`EEL_TEST_ITERATION_DELAY_MS`), so a test can
    /// kill a run mid-way.
    delay: Option<u64>,
    told_scaling: bool,
    /// The model writes `scale` and automatic scaling is off.
    written_scaling_only: bool,
}

impl Observer for SingleObserver {
    fn iterate(&mut self, _: usize, it: &Iterate) {
        if let Some(ms) = self.delay {
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        if !self.told_scaling && self.progress == Progress::Lines {
            // The scaling the run uses (recorded with its state), before the first line.
            self.told_scaling = true;
            let (n, m) = (it.x.len(), it.c.len());
            match it
                .state
                .as_ref()
                .and_then(|w| eel::runtime::optim::scaling::Scaling::from_vec(&w.scaling, n, m))
            {
                Some(s) => eprintln!("{}", s.describe()),
                None if self.written_scaling_only => eprintln!(
                    "automatic scaling: off (the model writes `scale`; --auto-scale on adds it)"
                ),
                None => eprintln!("automatic scaling: off"),
            }
        }
        if let Some(r) = &self.recording
            && let Err(e) = r.db.record(
                r.run,
                it,
                self.wall_offset + self.started.elapsed().as_secs_f64(),
            )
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
            self.started.elapsed().as_secs_f64()
        );
        match self.progress {
            Progress::Lines => eprintln!("{line}"),
            Progress::Live => eprint!("\r\x1b[2K{line}"),
            Progress::Quiet => {}
        }
    }

    fn finish(&mut self, _: usize, r: &OptimResult) {
        if self.progress == Progress::Live {
            eprintln!();
        }
        if let Some(rec) = &self.recording
            && let Err(e) = rec.db.finish(rec.run, &r.status.to_string())
        {
            eprintln!("warning: could not record the final status: {e}");
        }
    }
}

/// The observer of a multi-start: each start recorded as its own run (when recording).
struct MultiObserver<'a> {
    db: Option<History>,
    file: String,
    hash: String,
    optimizer: &'static str,
    sets: &'a [String],
    /// Per start: its run and when it started.
    runs: BTreeMap<usize, (i64, Instant)>,
}

impl Observer for MultiObserver<'_> {
    fn start(&mut self, start: usize, point: &[f64]) {
        let Some(db) = &self.db else { return };
        let options = json_text(&RecordedStart {
            start,
            start_point: point,
            set: self.sets,
        });
        if let Ok(run) = db.start_run(&self.file, &self.hash, self.optimizer, &options) {
            self.runs.insert(start, (run, Instant::now()));
        }
    }

    fn iterate(&mut self, start: usize, it: &Iterate) {
        if let (Some(db), Some((run, started))) = (&self.db, self.runs.get(&start)) {
            let _ = db.record(*run, it, started.elapsed().as_secs_f64());
        }
    }

    fn finish(&mut self, start: usize, r: &OptimResult) {
        if let (Some(db), Some((run, _))) = (&self.db, self.runs.get(&start)) {
            let _ = db.finish(*run, &r.status.to_string());
        }
    }
}

/// `eelc optimize --starts N` (N > 1).
pub fn multistart(
    file: &Path,
    sets: &[String],
    opts: &Options,
    json_out: bool,
    record: Option<&Path>,
) -> ExitCode {
    let Some(model) = load(file, sets) else {
        return ExitCode::from(2);
    };
    if !optimizable(&model, file) {
        return ExitCode::from(2);
    }
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let db = match record.map(History::create).transpose() {
        Ok(h) => h,
        Err(e) => {
            eprintln!(
                "error: cannot record into {}: {e}",
                record.map_or(String::new(), |p| p.display().to_string())
            );
            return ExitCode::from(2);
        }
    };
    let mut observer = MultiObserver {
        db,
        file: file.display().to_string(),
        hash: eel::history::model_hash(&text),
        optimizer: opts.optimizer.name(),
        sets,
        runs: BTreeMap::new(),
    };
    let outcome = match eel::optimize(&model, opts, &mut observer) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    print_multistart(file, &model, &outcome, json_out)
}

/// Prints a multi-start's outcome (table or JSON); the exit code.
pub fn print_multistart(
    file: &Path,
    model: &Model,
    outcome: &eel::Outcome,
    json_out: bool,
) -> ExitCode {
    let best = outcome.best;
    if json_out {
        let doc = eel::json::MultiStartJson::new(&file.display().to_string(), model, outcome);
        out!("{}", eel::json::to_string_pretty(&doc));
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
        for (k, s) in outcome.starts.iter().enumerate() {
            let r = &s.result;
            out!(
                "{:>5}  {:<20} {:>20.12e} {:>6} {:>6} {:>10.2e} {:>10.2e}{}",
                k,
                r.status.to_string(),
                s.objective(),
                r.iterations,
                r.evaluations,
                r.optimality,
                r.feasibility,
                if Some(k) == best { "  <- best" } else { "" }
            );
        }
        // Starts that failed: the error and the design it failed at.
        for (k, s) in outcome.starts.iter().enumerate() {
            if s.result.status != Status::EvaluationFailed {
                continue;
            }
            if let Err(e) = &s.evaluation {
                eprintln!(
                    "start {k} fails at {}: {e}",
                    design_lines(model, &s.design).join(", ")
                );
            }
        }
        out!(
            "{} of {} start(s) converged",
            outcome.converged(),
            outcome.starts.len()
        );
        if let Some(b) = outcome.best() {
            for line in design_lines(model, &b.design) {
                out!("{line}");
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

/// `eelc optimize` from one start (the initial design, or a resumed run's checkpoint).
#[allow(clippy::too_many_arguments)]
pub fn optimize(
    file: &Path,
    sets: &[String],
    opts: &Options,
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
    let n = eel::lang::problem::ModelNlp::new(&model).start().len();
    let ropts = opts.optimizer_options(&model);
    let text = std::fs::read_to_string(file).unwrap_or_default();
    let hash = eel::history::model_hash(&text);
    let optimizer_name = opts.optimizer.name();
    let mut from = None;
    let mut wall_offset = 0.0;
    let options_json = json_text(&RecordedOptions {
        max_iter: opts.max_iter,
        opt_tol: opts.opt_tol,
        feas_tol: opts.feas_tol,
        auto_scale: ropts.auto_scale,
        set: sets,
    });
    let recording = match (record, resume) {
        (Some(db), _) => {
            let started = History::create(db).and_then(|h| {
                let run = h.start_run(
                    &file.display().to_string(),
                    &hash,
                    optimizer_name,
                    &options_json,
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
            let h = match History::open(db) {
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
            if last.x.len() != n {
                eprintln!(
                    "error: cannot resume: run {} has {} variables, the model {}",
                    run.id,
                    last.x.len(),
                    n
                );
                return ExitCode::from(2);
            }
            let run_id = run.id;
            drop(h);
            let opened = History::open_read_write(db).and_then(|h| {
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
            wall_offset = last.wall_time;
            from = Some((last.x, state));
            Some(rec)
        }
        (None, None) => None,
    };
    let mut observer = SingleObserver {
        progress,
        recording,
        wall_offset,
        started: Instant::now(),
        delay: std::env::var("EEL_TEST_ITERATION_DELAY_MS")
            .ok()
            .and_then(|v| v.parse::<u64>().ok()),
        told_scaling: false,
        written_scaling_only: eel::optimize::writes_scale(&model) && !ropts.auto_scale,
    };
    let single = Options {
        starts: 1,
        ..opts.clone()
    };
    let outcome = match &from {
        Some((x0, warm)) => eel::optimize::resume(&model, &single, x0, warm, &mut observer),
        None => eel::optimize(&model, &single, &mut observer),
    };
    let outcome = match outcome {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let s = &outcome.starts[0];
    let r = &s.result;
    if let Err(e) = &s.evaluation {
        // The design is printed with the status below.
        eprintln!("error: the model fails at the design below: {e}");
    }
    if json_out {
        let doc =
            eel::json::OptimizeJson::new(&file.display().to_string(), &model, optimizer_name, s);
        out!("{}", eel::json::to_string_pretty(&doc));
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
                shown_text(&Tensor::scalar(s.objective()), o.dim, o.display.as_ref())
            );
        }
        for line in design_lines(&model, &s.design) {
            out!("{line}");
        }
        if let Ok(v) = &s.evaluation {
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
    if r.status == Status::Converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
