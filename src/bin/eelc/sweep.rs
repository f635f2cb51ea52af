//! `eelc sweep FILE`: evaluate (or, with `--optimize`, optimize at) every point of a study
//! (`eel::sweep`): full-factorial `--over` grids and lists, `--lhs N` Latin hypercubes.
//! Points run in parallel (rayon, or over MPI ranks with the `mpi` feature); each is
//! recorded in `--record FILE.db` as it finishes, so running the same command again
//! continues a killed sweep with the points it lacks. Prints a table or JSON, and writes
//! CSV and an SVG plot.

use crate::common::{load, out};
use crate::optimize::Progress;
use eel::history::History;
use eel::optimize::Options;
use eel::sweep::{Axis, Layout, Point, PointResult, PointRow, Study};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;
use std::time::Instant;

/// The options of `eelc sweep`.
#[derive(Clone)]
pub struct Args {
    /// The model.
    pub file: PathBuf,
    /// `--set`.
    pub sets: Vec<String>,
    /// `--over`.
    pub over: Vec<String>,
    /// `--lhs N`.
    pub lhs: Option<usize>,
    /// `--seed`.
    pub seed: u64,
    /// `--optimize`.
    pub optimize: bool,
    /// `--grad`.
    pub grad: bool,
    /// Optimizer options.
    pub opts: Options,
    /// `--record`.
    pub record: Option<PathBuf>,
    /// `--csv`.
    pub csv: Option<PathBuf>,
    /// `--svg`.
    pub svg: Option<PathBuf>,
    /// `--plot`.
    pub plot: String,
    /// `--json`.
    pub json: bool,
    /// Progress on stderr.
    pub progress: Progress,
}

/// The JSON of `eelc sweep --json`.
#[derive(Serialize)]
struct SweepJson<'a> {
    model: String,
    db: Option<String>,
    sweep: Option<i64>,
    coords: &'a [String],
    points: usize,
    resumed: usize,
    failed: usize,
    results: Vec<PointJson>,
}

#[derive(Serialize)]
struct PointJson {
    point: usize,
    coords: Vec<f64>,
    set: Vec<String>,
    status: String,
    error: Option<String>,
    objective: Option<f64>,
    constraints: BTreeMap<String, Vec<f64>>,
    reports: BTreeMap<String, Vec<f64>>,
    design: BTreeMap<String, Vec<f64>>,
    gradient: Option<Vec<f64>>,
    iterations: Option<usize>,
}

fn split(items: &[(String, usize)], v: &[f64]) -> BTreeMap<String, Vec<f64>> {
    let mut off = 0;
    let mut m = BTreeMap::new();
    for (n, k) in items {
        m.insert(
            n.clone(),
            v.get(off..off + k).map(<[f64]>::to_vec).unwrap_or_default(),
        );
        off += k;
    }
    m
}

/// Progress on stderr.
struct Bar {
    mode: Progress,
    total: usize,
    done: usize,
    failed: usize,
    started: Instant,
}

impl Bar {
    fn tick(&mut self, p: &Point, r: &PointResult) {
        self.done += 1;
        if r.status == "failed" {
            self.failed += 1;
        }
        match self.mode {
            Progress::Live => {
                let w = 30;
                let f = (w * self.done).checked_div(self.total).unwrap_or(w);
                eprint!(
                    "\r\x1b[2K[{}{}] {}/{} points, {} failed, {:.1} s",
                    "#".repeat(f),
                    ".".repeat(w - f),
                    self.done,
                    self.total,
                    self.failed,
                    self.started.elapsed().as_secs_f64()
                );
                if self.done == self.total {
                    eprintln!();
                }
            }
            Progress::Lines => eprintln!(
                "point {} ({}/{}) {}: {}{} in {:.2} s",
                p.index,
                self.done,
                self.total,
                p.settings.join(" "),
                r.status,
                r.objective
                    .map(|o| format!(", objective {o:.6e}"))
                    .unwrap_or_default(),
                r.wall_time
            ),
            _ => {}
        }
    }
}

/// Where the results go as they arrive: the database (when recording) and the progress.
struct Sink {
    db: Option<(History, i64)>,
    bar: Bar,
    results: Vec<PointResult>,
    delay: Option<u64>,
}

impl Sink {
    fn take(&mut self, p: &Point, r: PointResult) {
        if let Some((db, id)) = &self.db
            && let Err(e) = db.record_point(*id, p, &r)
        {
            eprintln!("warning: could not record point {}: {e}", p.index);
        }
        self.bar.tick(p, &r);
        self.results.push(r);
        if let Some(ms) = self.delay {
            // Test hook: a delay after each recorded point, so a test can kill a sweep.
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
    }
}

/// How the points are computed: in this process, or farmed out over MPI ranks.
pub enum Exec {
    /// In this process (rayon).
    Local,
    /// Over MPI ranks; this process is rank 0.
    #[cfg(feature = "mpi")]
    Mpi(crate::mpi::World),
}

/// Runs `eelc sweep` (on rank 0, or alone).
pub fn sweep(a: &Args, exec: Exec) -> ExitCode {
    let Some(model) = load(&a.file, &a.sets) else {
        return ExitCode::from(2);
    };
    let Some((study, points)) = study(a, &model, false) else {
        return ExitCode::from(2);
    };
    let layout = Layout::new(&model, &study);
    let text = std::fs::read_to_string(&a.file).unwrap_or_default();
    let spec = spec_text(a, &model, &study);
    let mut recorded: Vec<usize> = Vec::new();
    let db = match &a.record {
        None => None,
        Some(path) => {
            let opened = History::create(path).and_then(|h| {
                let (id, existed) = h.find_or_start_sweep(
                    &a.file.display().to_string(),
                    &eel::history::model_hash(&text),
                    &spec,
                    &layout,
                    points.len(),
                )?;
                let lock = h.lock_sweep(id).map_err(|e| match e {
                    eel::history::HistoryError::Locked(p, _) => {
                        eel::history::HistoryError::Corrupted(
                            p,
                            format!("sweep {id} is being recorded by another process"),
                        )
                    }
                    e => e,
                })?;
                if existed {
                    recorded = h.recorded_points(id)?;
                }
                Ok((h, id, lock))
            });
            match opened {
                Ok(d) => Some(d),
                Err(e) => {
                    eprintln!("error: cannot record into {}: {e}", path.display());
                    return ExitCode::from(2);
                }
            }
        }
    };
    let missing: Vec<usize> = (0..points.len())
        .filter(|k| recorded.binary_search(k).is_err())
        .collect();
    let (db, sweep_id, _lock) = match db {
        Some((h, id, lock)) => (Some(h), Some(id), Some(lock)),
        None => (None, None, None),
    };
    if let Some(id) = sweep_id
        && !recorded.is_empty()
        && a.progress != Progress::Quiet
    {
        eprintln!(
            "resuming sweep {id}: {} of {} points recorded, computing {}",
            recorded.len(),
            points.len(),
            missing.len()
        );
    }
    let sink = Mutex::new(Sink {
        db: db.zip(sweep_id),
        bar: Bar {
            mode: a.progress,
            total: missing.len(),
            done: 0,
            failed: 0,
            started: Instant::now(),
        },
        results: Vec::new(),
        delay: std::env::var("EEL_TEST_POINT_DELAY_MS")
            .ok()
            .and_then(|v| v.parse::<u64>().ok()),
    });
    let work = |k: usize| eel::sweep::evaluate_point(&model, &study, &a.opts, &points[k]);
    match exec {
        Exec::Local => {
            use rayon::prelude::*;
            missing.par_iter().for_each(|&k| {
                let r = work(k);
                if let Ok(mut s) = sink.lock() {
                    s.take(&points[k], r);
                }
            });
        }
        #[cfg(feature = "mpi")]
        Exec::Mpi(world) => {
            crate::mpi::farm(
                &world,
                &missing,
                &|k| eel::sweep::encode(&work(k)),
                &mut |k, bytes| {
                    let Some(p) = points.get(k) else { return };
                    let r = eel::sweep::decode(&bytes).unwrap_or_else(|| PointResult {
                        point: k,
                        status: "failed".into(),
                        error: Some("a rank sent an unreadable result".into()),
                        ..PointResult::default()
                    });
                    if let Ok(mut s) = sink.lock() {
                        s.take(p, r);
                    }
                },
            );
        }
    }
    let sink = sink.into_inner().unwrap_or_else(|e| e.into_inner());
    // Every point's row: from the database when recording (the resumed ones included).
    let rows: Vec<PointRow> = match &sink.db {
        Some((h, id)) => {
            if let Err(e) = h.finish_sweep(*id) {
                eprintln!("warning: could not mark the sweep finished: {e}");
            }
            match h.sweep_rows(*id) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("error: cannot read the sweep back: {e}");
                    return ExitCode::from(1);
                }
            }
        }
        None => {
            let mut res = sink.results;
            res.sort_by_key(|r| r.point);
            res.into_iter()
                .map(|r| PointRow {
                    coords: points[r.point].coords.clone(),
                    settings: points[r.point].settings.clone(),
                    result: r,
                })
                .collect()
        }
    };
    report(a, &layout, &rows, sweep_id, recorded.len(), points.len())
}

/// The study of the command line and its points; `None` after printing why not (unless
/// `quiet`: the workers of an MPI run leave that to rank 0).
fn study(a: &Args, model: &eel::Model, quiet: bool) -> Option<(Study, Vec<Point>)> {
    let say = |e: &dyn std::fmt::Display| {
        if !quiet {
            eprintln!("error: {e}");
        }
    };
    let mut axes = Vec::new();
    for o in &a.over {
        match Axis::parse(o) {
            Ok(ax) => axes.push(ax),
            Err(e) => {
                say(&e);
                return None;
            }
        }
    }
    let study = Study {
        axes,
        lhs: a.lhs.map(|n| (n, a.seed)),
        optimize: a.optimize,
        grad: a.grad,
        sets: a.sets.clone(),
    };
    if a.optimize
        && let Err(e) = eel::optimize::check_optimizable(model)
    {
        say(&format!("--optimize: {e}"));
        return None;
    }
    match study.points(model) {
        Ok(p) => Some((study, p)),
        Err(e) => {
            say(&e);
            None
        }
    }
}

/// The spec that identifies a sweep in the database.
fn spec_text(a: &Args, model: &eel::Model, study: &Study) -> String {
    let options = a.optimize.then(|| {
        let o = a.opts.optimizer_options(model);
        format!(
            "{} max_iter={:?} opt_tol={} feas_tol={} auto_scale={}",
            a.opts.optimizer, a.opts.max_iter, a.opts.opt_tol, a.opts.feas_tol, o.auto_scale
        )
    });
    serde_json::to_string(&eel::sweep::Spec { study, options }).unwrap_or_default()
}

/// Prints the results and writes the exports; the exit code.
fn report(
    a: &Args,
    layout: &Layout,
    rows: &[PointRow],
    sweep_id: Option<i64>,
    resumed: usize,
    total: usize,
) -> ExitCode {
    let failed = rows.iter().filter(|r| r.result.status == "failed").count();
    if a.json {
        let doc = SweepJson {
            model: a.file.display().to_string(),
            db: a.record.as_ref().map(|p| p.display().to_string()),
            sweep: sweep_id,
            coords: &layout.coords,
            points: total,
            resumed,
            failed,
            results: rows
                .iter()
                .map(|r| PointJson {
                    point: r.result.point,
                    coords: r.coords.clone(),
                    set: r.settings.clone(),
                    status: r.result.status.clone(),
                    error: r.result.error.clone(),
                    objective: r.result.objective,
                    constraints: split(&layout.constraints, &r.result.constraints),
                    reports: split(&layout.reports, &r.result.reports),
                    design: split(&layout.designs, &r.result.design),
                    gradient: r.result.gradient.clone(),
                    iterations: r.result.iterations,
                })
                .collect(),
        };
        out!("{}", eel::json::to_string_pretty(&doc));
    } else {
        let mut head = format!("{:>5}", "point");
        for c in &layout.coords {
            head.push_str(&format!(" {c:>14}"));
        }
        head.push_str(&format!(" {:<18} {:>18}", "status", "objective"));
        out!("{head}");
        for r in rows {
            let mut line = format!("{:>5}", r.result.point);
            for c in &r.coords {
                line.push_str(&format!(" {c:>14.6e}"));
            }
            line.push_str(&format!(
                " {:<18} {:>18}",
                r.result.status,
                r.result
                    .objective
                    .map(|o| format!("{o:.10e}"))
                    .unwrap_or_else(|| "-".into())
            ));
            out!("{line}");
        }
        for r in rows {
            if let Some(e) = &r.result.error {
                eprintln!(
                    "point {} ({}) failed: {e}",
                    r.result.point,
                    r.settings.join(" ")
                );
            }
        }
        out!(
            "{} point(s), {} failed{}",
            rows.len(),
            failed,
            sweep_id
                .map(|id| format!(
                    "; sweep {id} in {}",
                    a.record
                        .as_deref()
                        .map_or(String::new(), |p| p.display().to_string())
                ))
                .unwrap_or_default()
        );
    }
    if let Err(code) = export(a, layout, rows) {
        return code;
    }
    if failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

/// Writes `--csv` and `--svg`.
fn export(a: &Args, layout: &Layout, rows: &[PointRow]) -> Result<(), ExitCode> {
    write_exports(
        layout,
        rows,
        a.csv.as_deref(),
        a.svg.as_deref(),
        &a.plot,
        &a.file.display().to_string(),
    )
}

/// Writes a sweep's CSV and SVG (shared with `eelc history --sweep`).
pub fn write_exports(
    layout: &Layout,
    rows: &[PointRow],
    csv: Option<&Path>,
    svg: Option<&Path>,
    plot: &str,
    title: &str,
) -> Result<(), ExitCode> {
    if let Some(p) = csv
        && let Err(e) = std::fs::write(p, eel::sweep::csv(layout, rows))
    {
        eprintln!("error: cannot write {}: {e}", p.display());
        return Err(ExitCode::from(1));
    }
    if let Some(p) = svg {
        let drawn = eel::sweep::svg(layout, rows, plot, title)
            .and_then(|s| std::fs::write(p, s).map_err(|e| e.to_string()));
        if let Err(e) = drawn {
            eprintln!("error: cannot write {}: {e}", p.display());
            return Err(ExitCode::from(2));
        }
    }
    Ok(())
}

/// A worker rank of an MPI sweep: the same model and points, computing what rank 0
/// hands out.
#[cfg(feature = "mpi")]
pub fn worker(a: &Args, world: crate::mpi::World) -> ExitCode {
    let model = match eel::compile_file(&a.file) {
        Ok(mut m) => {
            for s in &a.sets {
                if eel::apply_set(&mut m, s).is_err() {
                    crate::mpi::serve(&world, &|_| Vec::new());
                    return ExitCode::from(2);
                }
            }
            m
        }
        Err(_) => {
            crate::mpi::serve(&world, &|_| Vec::new());
            return ExitCode::from(2);
        }
    };
    let Some((study, points)) = study(a, &model, true) else {
        crate::mpi::serve(&world, &|_| Vec::new());
        return ExitCode::from(2);
    };
    crate::mpi::serve(&world, &|k| {
        points.get(k).map_or_else(Vec::new, |p| {
            eel::sweep::encode(&eel::sweep::evaluate_point(&model, &study, &a.opts, p))
        })
    });
    ExitCode::SUCCESS
}
