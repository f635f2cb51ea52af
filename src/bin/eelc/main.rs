//! `eelc`, the eel command line: `check` a model, `run` it, compute its total derivatives
//! (`grad`, with `--check` against finite differences), time it (`bench`), `optimize` it,
//! study it over parameters and designs (`sweep`), print a recorded `history`, list
//! the operators (`ops`), format models (`fmt`) and serve editors (`lsp`, the language
//! server).
//!
//! A thin layer over the `eel` library (`eel::apply_set`, `eel::optimize`, `eel::json`):
//! this file holds the command-line definitions and the dispatch, one module per
//! subcommand the printing.
//!
//! Exit codes: 0 success, 1 failed run (an evaluation error, a failed derivative check),
//! 2 bad input (diagnostics, a bad `--set`, an unknown operator).

mod common;

mod bench;
mod check;
mod fmt;
mod grad;
mod history;
mod lsp;
#[cfg(feature = "mpi")]
mod mpi;
mod ops;
mod optimize;
mod run;
mod sweep;

/// eelc's allocator: mimalloc keeps freed memory for reuse, where glibc's malloc returns
/// the top of the heap to the OS on every large free (`systrim`) and faults it back in
/// on the next evaluation. For a gradient of `sum(square(x))` over 10^5 numbers, page
/// faults were half of the time (docs/performance.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "eelc",
    version,
    about = "eel: declarative MDO models with exact total derivatives"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// The most elements one tensor of a model may have (all of them together: 4 times
    /// as many); larger shapes are compile errors at their declaration.
    #[arg(long, global = true, value_name = "N", default_value_t = eel::lang::DEFAULT_MAX_ELEMENTS)]
    max_elements: usize,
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
        /// Override a parameter or a design start: `NAME=VALUE` (VALUE may carry a unit,
        /// `0.3 [m/s]`; a bare number is in the unit the quantity was written in).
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
        /// Override a parameter or a design start: `NAME=VALUE`.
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
        /// at 6e-6 and differences a design number whose entries fail again at 3, 10, 30
        /// and 100 times that step (a step study: a noisy function's best step is larger);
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
        /// Override a parameter or a design start: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// Timed repetitions of each (after the untimed warm-up).
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Untimed warm-up: evaluation-and-gradient pairs until this many seconds have
        /// passed (at least one pair), so that the first-call costs and the thread pool's
        /// start (its threads are spread over the cores by the system's scheduler after a
        /// while) stay out of the timings.
        #[arg(long, default_value_t = 0.5, value_name = "SECONDS")]
        warmup: f64,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Optimize a model from its initial design; prints the status, the optimum and the
    /// constraints. A design variable without bounds is an error here.
    Optimize {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter or a design start: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        #[command(flatten)]
        solver: SolverArgs,
        #[command(flatten)]
        progress: ProgressArgs,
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
        /// Threads of this process's pool (default: one per core). Under MPI, choose
        /// ranks x threads <= cores.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        threads: Option<u64>,
    },
    /// Evaluate, or optimize at, every point of a study over parameters and design
    /// variables (grids, lists, Latin hypercubes); record, resume, export CSV and SVG.
    Sweep {
        /// The `.eel` file.
        file: PathBuf,
        /// Override a parameter or a design start at every point: `NAME=VALUE`.
        #[arg(long = "set", value_name = "NAME=VALUE")]
        set: Vec<String>,
        /// A grid axis: `NAME=START:STOP:COUNT` (COUNT evenly spaced values) or
        /// `NAME=V1,V2,...`, bare numbers in the unit NAME was written in. Several
        /// `--over` make a full-factorial grid (the last varies fastest).
        #[arg(long, value_name = "NAME=VALUES")]
        over: Vec<String>,
        /// N seeded Latin-hypercube design points within the design bounds (combined
        /// with `--over`: every grid point at every one).
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        lhs: Option<u64>,
        /// The seed of `--lhs`.
        #[arg(long, default_value_t = eel::optimize::DEFAULT_SEED)]
        seed: u64,
        /// Optimize at each point (from the point's design) instead of evaluating.
        #[arg(long)]
        optimize: bool,
        /// Also record the gradient of the objective and the constraints.
        #[arg(long)]
        grad: bool,
        /// With `--optimize`: the optimizer and its settings.
        #[command(flatten)]
        solver: SolverArgs,
        /// Record every point in this SQLite file as it finishes; the same command
        /// again continues the sweep with the points it lacks.
        #[arg(long, value_name = "FILE.db")]
        record: Option<PathBuf>,
        /// Write the points as CSV to this file.
        #[arg(long, value_name = "FILE.csv")]
        csv: Option<PathBuf>,
        /// Write a plot of `--plot` to this file (a line plot for one axis, a heat map
        /// for two).
        #[arg(long, value_name = "FILE.svg")]
        svg: Option<PathBuf>,
        /// What `--svg` plots: `objective`, or a scalar report's or constraint's label.
        #[arg(long, default_value = "objective")]
        plot: String,
        /// Threads of this process's pool (default: one per core).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        threads: Option<u64>,
        #[command(flatten)]
        progress: ProgressArgs,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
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
        /// Write a convergence plot to this file (with `--sweep`: the sweep's plot).
        #[arg(long, value_name = "FILE.svg")]
        svg: Option<PathBuf>,
        /// Show a recorded sweep instead of a run (its id; without one, the last).
        #[arg(long, value_name = "ID", num_args = 0..=1, default_missing_value = "0", conflicts_with = "run")]
        sweep: Option<i64>,
        /// With `--sweep`: what `--svg` plots (`objective`, or a scalar report's or
        /// constraint's label).
        #[arg(long, default_value = "objective", requires = "sweep")]
        plot: String,
    },
    /// Format `.eel` files in place (comments kept); with `--check`, list the files that
    /// would change and exit with 1 if any.
    Fmt {
        /// The `.eel` files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Change nothing: print the files that are not formatted.
        #[arg(long)]
        check: bool,
    },
    /// Run the language server (LSP over standard input and output) for editors:
    /// diagnostics, hover, go-to-definition, completion (docs/editors.md).
    Lsp,
    /// List the registered operators, or describe one.
    Ops {
        /// An operator name; without it, all operators are listed.
        name: Option<String>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

/// The optimizer and its settings (`eelc optimize`, `eelc sweep --optimize`).
#[derive(clap::Args)]
struct SolverArgs {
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
    /// Relative precision of the model's values, at least: the noise floor SQP's line
    /// search does not try to measure below (SQP also measures the noise itself).
    #[arg(long, default_value_t = 1e-15)]
    function_precision: f64,
    /// Automatic scaling of variables, objective and constraints from the initial
    /// design (`auto`: on unless the model writes a `scale`; `on`; `off`).
    #[arg(long, value_enum, default_value_t = AutoScale::Auto)]
    auto_scale: AutoScale,
}

impl SolverArgs {
    /// The library's options for `starts` starting points.
    fn options(&self, starts: usize) -> eel::optimize::Options {
        eel::optimize::Options {
            optimizer: self.optimizer.into(),
            max_iter: self.max_iter,
            opt_tol: self.opt_tol,
            feas_tol: self.feas_tol,
            function_precision: self.function_precision,
            auto_scale: self.auto_scale.into(),
            starts,
            ..Default::default()
        }
    }
}

/// Progress on stderr (`eelc optimize`, `eelc sweep`).
#[derive(clap::Args)]
struct ProgressArgs {
    /// No progress on stderr.
    #[arg(long)]
    quiet: bool,
    /// One progress line per iteration (or sweep point) on stderr, even when it is not a
    /// terminal (by default a live line is drawn on a terminal and nothing otherwise).
    #[arg(long, conflicts_with = "quiet")]
    verbose: bool,
}

impl ProgressArgs {
    fn progress(&self) -> optimize::Progress {
        if self.quiet {
            optimize::Progress::Quiet
        } else if self.verbose {
            optimize::Progress::Lines
        } else if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            optimize::Progress::Live
        } else {
            optimize::Progress::Quiet
        }
    }
}

/// The optimizers `eelc optimize` offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum OptimizerKind {
    /// eel's SQP (Clarabel QP subproblems, damped BFGS, L1 merit line search).
    Sqp,
    /// Kraft's SLSQP (ported to safe Rust; the same QP solver).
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

impl From<OptimizerKind> for eel::optimize::Optimizer {
    fn from(k: OptimizerKind) -> Self {
        match k {
            OptimizerKind::Sqp => eel::optimize::Optimizer::Sqp,
            OptimizerKind::Slsqp => eel::optimize::Optimizer::Slsqp,
        }
    }
}

impl From<AutoScale> for eel::optimize::AutoScale {
    fn from(a: AutoScale) -> Self {
        match a {
            AutoScale::Auto => eel::optimize::AutoScale::Auto,
            AutoScale::On => eel::optimize::AutoScale::On,
            AutoScale::Off => eel::optimize::AutoScale::Off,
        }
    }
}

/// Sizes the global rayon pool (`--threads`); the default is one thread per core.
fn set_threads(threads: Option<u64>) {
    if let Some(n) = threads
        && let Err(e) = rayon::ThreadPoolBuilder::new()
            .num_threads(n as usize)
            .build_global()
    {
        eprintln!("warning: --threads {n}: {e}");
    }
}

/// Runs a command on a thread of the global rayon pool (the caller waits), so that the
/// runtime's large elementwise kernels can split their loops over the pool: they run on
/// the calling thread alone when it is not one of the pool's.
fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    eel::lang::set_max_elements(cli.max_elements);
    match cli.command {
        Command::Check { file } => check::check(&file),
        Command::Lsp => lsp::lsp(),
        Command::Fmt { files, check } => fmt::fmt(&files, check),
        Command::Run {
            file,
            set,
            json,
            trace_nan,
        } => on_pool(|| run::run(&file, &set, json, trace_nan)),
        Command::Grad {
            file,
            set,
            check,
            tol,
            step,
            json,
        } => on_pool(|| grad::grad(&file, &set, check, tol, step, json)),
        Command::Bench {
            file,
            set,
            repeat,
            warmup,
            json,
        } => on_pool(|| bench::bench(&file, &set, repeat, warmup, json)),
        Command::Optimize {
            file,
            set,
            solver,
            progress,
            json,
            record,
            resume,
            run,
            starts,
            threads,
        } => {
            set_threads(threads);
            let opts = solver.options(starts as usize);
            #[cfg(feature = "mpi")]
            if starts > 1
                && let Some(world) = mpi::World::init()
            {
                return mpi::multistart(world, &file, &set, &opts, json, record.as_deref());
            }
            if starts > 1 {
                optimize::multistart(&file, &set, &opts, json, record.as_deref())
            } else {
                on_pool(|| {
                    optimize::optimize(
                        &file,
                        &set,
                        &opts,
                        progress.progress(),
                        json,
                        record.as_deref(),
                        resume.as_deref(),
                        run,
                    )
                })
            }
        }
        Command::History {
            db,
            run,
            csv,
            svg,
            sweep,
            plot,
        } => match sweep {
            Some(id) => history::sweep(&db, id, csv.as_deref(), svg.as_deref(), &plot),
            None => history::history(&db, run, csv.as_deref(), svg.as_deref()),
        },
        Command::Sweep {
            file,
            set,
            over,
            lhs,
            seed,
            optimize,
            grad,
            solver,
            record,
            csv,
            svg,
            plot,
            threads,
            progress,
            json,
        } => {
            set_threads(threads);
            let args = sweep::Args {
                file,
                sets: set,
                over,
                lhs: lhs.map(|n| n as usize),
                seed,
                optimize,
                grad,
                opts: solver.options(1),
                record,
                csv,
                svg,
                plot,
                json,
                progress: progress.progress(),
            };
            #[cfg(feature = "mpi")]
            if let Some(world) = mpi::World::init() {
                return if world.rank() == 0 {
                    sweep::sweep(&args, sweep::Exec::Mpi(world))
                } else {
                    sweep::worker(&args, world)
                };
            }
            sweep::sweep(&args, sweep::Exec::Local)
        }
        Command::Ops { name, json } => ops::ops(name.as_deref(), json),
    }
}
