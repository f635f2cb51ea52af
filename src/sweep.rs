//! Parameter and design studies (`eelc sweep`): evaluate a model, or optimize it, at every
//! point of a full-factorial grid over parameters and design variables, of a list of
//! values, or of a seeded Latin hypercube within the design bounds; record each point in
//! the SQLite history beside the optimization runs (resumable: a killed sweep continues
//! with the points it lacks); export CSV and SVG plots.
//!
//! A point is a set of `--set NAME=VALUE` settings (an axis value is a bare number, read
//! in the unit the quantity was written in, as [`crate::apply_set`] reads it), plus, for
//! a Latin-hypercube point, a whole design vector (SI). Every point is computed
//! independently and deterministically, so a sweep's results do not depend on the order
//! or the process in which its points run.
//!
//! ```
//! use eel::sweep::{Axis, Study};
//! let model = eel::compile_str("demo.eel", "param a = 1\ndesign x = 1.5 in [0, 3]\nminimize (x - a)^2").unwrap();
//! let study = Study { axes: vec![Axis::parse("a=0:2:3").unwrap()], ..Study::default() };
//! let points = study.points(&model).unwrap();
//! assert_eq!(points.len(), 3);
//! let r = eel::sweep::evaluate_point(&model, &study, &Default::default(), &points[2]);
//! assert_eq!(r.objective, Some(0.25)); // (1.5 - 2)^2
//! ```
//!
//! Tables (created in a history file the first time a sweep is recorded in it; the
//! history's schema version is unchanged, the tables are additional):
//!
//! ```sql
//! sweeps(id INTEGER PRIMARY KEY, model_path TEXT, model_hash TEXT,
//!        spec TEXT /* JSON: axes, lhs, seed, optimize, grad, set, options */,
//!        layout TEXT /* JSON: labels and sizes of axes, designs, objective, constraints,
//!                       reports */,
//!        points INTEGER, started_at TEXT, status TEXT /* running | finished */,
//!        finished_at TEXT)
//! sweep_points(sweep_id INTEGER, point INTEGER, coords BLOB /* f64 LE */,
//!              settings TEXT /* JSON array of NAME=VALUE */, status TEXT
//!              /* ok | failed | the optimizer's status */, error TEXT, objective REAL,
//!              constraints BLOB, reports BLOB, gradient BLOB /* f64 LE, or NULL */,
//!              design BLOB, iterations INTEGER, wall_time REAL /* seconds */,
//!              PRIMARY KEY (sweep_id, point))
//! ```
//!
//! A sweep is identified by its model text's hash and its `spec`: running the same
//! command against the same file again continues it.

use crate::history::{History, HistoryError};
use crate::optimize::{NoObserver, Options};
use crate::{Model, Tensor};
use serde::{Deserialize, Serialize};

/// Why a study cannot be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    /// A malformed `--over` axis.
    #[error("`--over {spec}`: {message}")]
    Axis {
        /// The axis as given.
        spec: String,
        /// What is wrong with it.
        message: String,
    },
    /// An axis names no parameter or design variable.
    #[error("`--over {name}=...`: the model has no parameter or design variable `{name}`")]
    UnknownAxis {
        /// The name.
        name: String,
    },
    /// A Latin hypercube over a model with an unbounded design variable, or without any.
    #[error("--lhs: {0}")]
    Lhs(String),
    /// Nothing to sweep.
    #[error("nothing to sweep: give --over NAME=... or --lhs N")]
    Empty,
    /// The study has too many points.
    #[error("the study has {0} points; at most 1000000 are allowed")]
    TooLarge(u128),
    /// A history error.
    #[error("{0}")]
    History(#[from] HistoryError),
}

impl From<rusqlite::Error> for SweepError {
    fn from(e: rusqlite::Error) -> Self {
        SweepError::History(HistoryError::Sqlite(e))
    }
}

/// One axis of a grid: a parameter's or design variable's values (bare numbers, in the
/// unit the quantity was written in).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    /// The parameter or design variable.
    pub name: String,
    /// Its values.
    pub values: Vec<f64>,
}

impl Axis {
    /// Parses `NAME=START:STOP:COUNT` (COUNT evenly spaced values, both ends included)
    /// or `NAME=V1,V2,...` (a list; one value is allowed).
    pub fn parse(spec: &str) -> Result<Axis, SweepError> {
        let bad = |m: &str| SweepError::Axis {
            spec: spec.to_string(),
            message: m.to_string(),
        };
        let Some((name, vals)) = spec.split_once('=') else {
            return Err(bad("expected NAME=START:STOP:COUNT or NAME=V1,V2,..."));
        };
        let name = name.trim();
        if name.is_empty() {
            return Err(bad("no name before `=`"));
        }
        let num = |s: &str| -> Result<f64, SweepError> {
            let v: f64 = s
                .trim()
                .parse()
                .map_err(|_| bad(&format!("`{}` is not a number", s.trim())))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(bad(&format!("`{}` is not a finite number", s.trim())))
            }
        };
        let values = if vals.contains(':') {
            let parts: Vec<&str> = vals.split(':').collect();
            if parts.len() != 3 {
                return Err(bad("a range is START:STOP:COUNT"));
            }
            let (a, b) = (num(parts[0])?, num(parts[1])?);
            let count: usize = parts[2]
                .trim()
                .parse()
                .map_err(|_| bad("COUNT must be a whole number >= 1"))?;
            if count == 0 || count > 1_000_000 {
                return Err(bad("COUNT must be between 1 and 1000000"));
            }
            if count == 1 {
                if a != b {
                    return Err(bad("a range of one value needs START = STOP"));
                }
                vec![a]
            } else {
                (0..count)
                    .map(|k| {
                        if k == count - 1 {
                            b
                        } else {
                            a + (b - a) * k as f64 / (count - 1) as f64
                        }
                    })
                    .collect()
            }
        } else {
            vals.split(',').map(num).collect::<Result<Vec<_>, _>>()?
        };
        Ok(Axis {
            name: name.to_string(),
            values,
        })
    }
}

/// What a sweep computes at each point.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Study {
    /// Grid axes (full factorial; the last axis varies fastest).
    pub axes: Vec<Axis>,
    /// Latin-hypercube points within the design bounds: `(count, seed)`; combined with
    /// grid axes, every grid point is run at every Latin-hypercube design.
    pub lhs: Option<(usize, u64)>,
    /// Optimize at each point (from the point's design) instead of evaluating.
    pub optimize: bool,
    /// Also compute the gradient of the objective and the constraints with respect to the
    /// design (at the evaluated point, or at the optimum).
    pub grad: bool,
    /// `--set` settings applied before every point.
    pub sets: Vec<String>,
}

/// One point of a study.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Its number (0-based, in study order).
    pub index: usize,
    /// Its coordinates: the axis values, then the Latin-hypercube design (SI), if any.
    pub coords: Vec<f64>,
    /// Its settings, `NAME=VALUE` (after the study's own `sets`).
    pub settings: Vec<String>,
    /// A design start (SI, flattened), for a Latin-hypercube point.
    pub design: Option<Vec<f64>>,
}

/// Names and sizes of what a sweep records (the columns of its CSV).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    /// The coordinate names: axes, then `design[k]` names of a Latin hypercube.
    pub coords: Vec<String>,
    /// Design variables: name and number of values.
    pub designs: Vec<(String, usize)>,
    /// The objective's label.
    pub objective: Option<String>,
    /// Constraints: label and number of values.
    pub constraints: Vec<(String, usize)>,
    /// Reports: label and number of values.
    pub reports: Vec<(String, usize)>,
}

/// Flattened element names: `name` for one value, `name[k]` for several.
fn element_names(items: &[(String, usize)]) -> Vec<String> {
    items
        .iter()
        .flat_map(|(n, k)| {
            if *k == 1 {
                vec![n.clone()]
            } else {
                (0..*k).map(|i| format!("{n}[{i}]")).collect()
            }
        })
        .collect()
}

impl Layout {
    /// The layout of a study of `model`.
    pub fn new(model: &Model, study: &Study) -> Layout {
        let designs: Vec<(String, usize)> = model
            .designs
            .iter()
            .map(|d| (d.name.clone(), d.initial.numel()))
            .collect();
        let mut coords: Vec<String> = study.axes.iter().map(|a| a.name.clone()).collect();
        if study.lhs.is_some() {
            coords.extend(element_names(&designs));
        }
        let shapes: Vec<usize> = model.program.outputs().map(|(_, s)| s.numel()).collect();
        let numel = |o: usize| shapes.get(o).copied().unwrap_or(1);
        Layout {
            coords,
            designs,
            objective: model.objective.as_ref().map(|o| o.label.clone()),
            constraints: model
                .constraints
                .iter()
                .map(|c| (c.label.clone(), numel(c.output)))
                .collect(),
            reports: model
                .reports
                .iter()
                .map(|r| (r.label.clone(), numel(r.output)))
                .collect(),
        }
    }
}

impl Study {
    /// Every point of the study for `model` (checks the axis names and, for a Latin
    /// hypercube, the bounds).
    pub fn points(&self, model: &Model) -> Result<Vec<Point>, SweepError> {
        if self.axes.is_empty() && self.lhs.is_none() {
            return Err(SweepError::Empty);
        }
        for a in &self.axes {
            if !model.params.iter().any(|p| p.name == a.name)
                && !model.designs.iter().any(|d| d.name == a.name)
            {
                return Err(SweepError::UnknownAxis {
                    name: a.name.clone(),
                });
            }
        }
        let mut total: u128 = 1;
        for a in &self.axes {
            total = total.saturating_mul(a.values.len() as u128);
        }
        if let Some((n, _)) = self.lhs {
            total = total.saturating_mul(n as u128);
        }
        if total > 1_000_000 {
            return Err(SweepError::TooLarge(total));
        }
        let designs: Vec<Option<Vec<f64>>> = match self.lhs {
            None => vec![None],
            Some((n, seed)) => {
                if n == 0 {
                    return Err(SweepError::Lhs("N must be at least 1".into()));
                }
                if model.designs.is_empty() {
                    return Err(SweepError::Lhs("the model has no design variables".into()));
                }
                let (mut lb, mut ub) = (Vec::new(), Vec::new());
                for d in &model.designs {
                    let (Some(l), Some(u)) = (&d.lower, &d.upper) else {
                        return Err(SweepError::Lhs(format!(
                            "design variable `{}` has no bounds",
                            d.name
                        )));
                    };
                    let k = d.initial.numel();
                    let get = |t: &Tensor, i: usize| {
                        if t.numel() == 1 {
                            t.data()[0]
                        } else {
                            t.data()[i]
                        }
                    };
                    for i in 0..k {
                        lb.push(get(l, i));
                        ub.push(get(u, i));
                    }
                }
                crate::optimize::latin_hypercube(&lb, &ub, n, seed)
                    .into_iter()
                    .map(Some)
                    .collect()
            }
        };
        let mut grid: Vec<Vec<f64>> = vec![vec![]];
        for a in &self.axes {
            grid = grid
                .into_iter()
                .flat_map(|g| {
                    a.values.iter().map(move |v| {
                        let mut g = g.clone();
                        g.push(*v);
                        g
                    })
                })
                .collect();
        }
        let mut points = Vec::new();
        for g in &grid {
            for d in &designs {
                let mut coords = g.clone();
                if let Some(d) = d {
                    coords.extend(d);
                }
                let settings = self
                    .axes
                    .iter()
                    .zip(g)
                    .map(|(a, v)| format!("{}={v}", a.name))
                    .collect();
                points.push(Point {
                    index: points.len(),
                    coords,
                    settings,
                    design: d.clone(),
                });
            }
        }
        Ok(points)
    }
}

/// The result at one point.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointResult {
    /// The point's number.
    pub point: usize,
    /// `ok` (evaluated), `failed` (see `error`), or the optimizer's status (`converged`,
    /// `iteration limit`, ...) with `--optimize`.
    pub status: String,
    /// Why the point failed.
    pub error: Option<String>,
    /// The objective (model units, SI).
    pub objective: Option<f64>,
    /// The constraint values, flattened (SI).
    pub constraints: Vec<f64>,
    /// The report values, flattened (SI).
    pub reports: Vec<f64>,
    /// With `grad`: d objective / d design, then each constraint element's gradient, all
    /// flattened (SI).
    pub gradient: Option<Vec<f64>>,
    /// The design evaluated (the optimum with `optimize`), flattened (SI).
    pub design: Vec<f64>,
    /// Optimizer iterations (with `optimize`).
    pub iterations: Option<usize>,
    /// Seconds the point took.
    pub wall_time: f64,
}

fn flat(ts: &[Tensor]) -> Vec<f64> {
    ts.iter().flat_map(|t| t.data().to_vec()).collect()
}

fn failed(point: usize, e: impl std::fmt::Display, started: std::time::Instant) -> PointResult {
    PointResult {
        point,
        status: "failed".into(),
        error: Some(e.to_string()),
        wall_time: started.elapsed().as_secs_f64(),
        ..PointResult::default()
    }
}

/// Sets a model's design start from flattened SI numbers.
fn set_design(model: &mut Model, x: &[f64]) -> Result<(), String> {
    let mut k = 0;
    let names: Vec<(String, crate::runtime::Shape)> = model
        .designs
        .iter()
        .map(|d| (d.name.clone(), d.initial.shape().clone()))
        .collect();
    for (name, shape) in names {
        let n = shape.numel();
        let data = x.get(k..k + n).ok_or("design vector too short")?.to_vec();
        k += n;
        let t = Tensor::new(shape, data).map_err(|e| e.to_string())?;
        model
            .set_design_start(&name, t)
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Computes one point: `base` (with the study's `sets` already applied) with the point's
/// settings (and design), evaluated at its design, or optimized from it (`opts`, one
/// start). A failure (a bad setting, an evaluation error) is a `failed` result with its
/// error, never a panic.
pub fn evaluate_point(base: &Model, study: &Study, opts: &Options, p: &Point) -> PointResult {
    let started = std::time::Instant::now();
    let mut model = base.clone();
    for s in &p.settings {
        if let Err(e) = crate::apply_set(&mut model, s) {
            return failed(p.index, e, started);
        }
    }
    if let Some(x) = &p.design
        && let Err(e) = set_design(&mut model, x)
    {
        return failed(p.index, e, started);
    }
    let mut out = PointResult {
        point: p.index,
        status: "ok".into(),
        ..PointResult::default()
    };
    let design = if study.optimize {
        let single = Options {
            starts: 1,
            ..opts.clone()
        };
        let outcome = match crate::optimize(&model, &single, &mut NoObserver) {
            Ok(o) => o,
            Err(e) => return failed(p.index, e, started),
        };
        let s = &outcome.starts[0];
        out.status = s.result.status.to_string();
        out.iterations = Some(s.result.iterations);
        s.design.clone()
    } else {
        model.initial_design()
    };
    let mut ev = model.program.evaluator();
    let values = if study.grad {
        match model.gradients(&mut ev, &design, crate::Mode::Auto) {
            Ok(g) => {
                let mut gr = Vec::new();
                if let Some(o) = &g.objective {
                    gr.extend(flat(o));
                }
                for c in &g.constraints {
                    gr.extend(flat(c));
                }
                out.gradient = Some(gr);
                g.values
            }
            Err(e) => return failed(p.index, e, started),
        }
    } else {
        match model.evaluate(&mut ev, &design) {
            Ok(v) => v,
            Err(e) => return failed(p.index, e, started),
        }
    };
    out.objective = values.objective;
    out.constraints = flat(&values.constraints);
    out.reports = flat(&values.reports);
    out.design = flat(&design);
    out.wall_time = started.elapsed().as_secs_f64();
    out
}

/// A [`PointResult`] as bytes (for sending between processes; floats bit-exact).
pub fn encode(r: &PointResult) -> Vec<u8> {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
    let w = Wire {
        point: r.point,
        status: r.status.clone(),
        error: r.error.clone(),
        objective: r.objective.map(f64::to_bits),
        constraints: bits(&r.constraints),
        reports: bits(&r.reports),
        gradient: r.gradient.as_deref().map(bits),
        design: bits(&r.design),
        iterations: r.iterations,
        wall_time: r.wall_time.to_bits(),
    };
    serde_json::to_vec(&w).unwrap_or_default()
}

/// The inverse of [`encode`]; `None` for bytes that are not an encoded result.
pub fn decode(b: &[u8]) -> Option<PointResult> {
    let w: Wire = serde_json::from_slice(b).ok()?;
    let fl = |v: &[u64]| v.iter().map(|x| f64::from_bits(*x)).collect::<Vec<f64>>();
    Some(PointResult {
        point: w.point,
        status: w.status,
        error: w.error,
        objective: w.objective.map(f64::from_bits),
        constraints: fl(&w.constraints),
        reports: fl(&w.reports),
        gradient: w.gradient.as_deref().map(fl),
        design: fl(&w.design),
        iterations: w.iterations,
        wall_time: f64::from_bits(w.wall_time),
    })
}

#[derive(Serialize, Deserialize)]
struct Wire {
    point: usize,
    status: String,
    error: Option<String>,
    objective: Option<u64>,
    constraints: Vec<u64>,
    reports: Vec<u64>,
    gradient: Option<Vec<u64>>,
    design: Vec<u64>,
    iterations: Option<usize>,
    wall_time: u64,
}

const TABLES: &str = "CREATE TABLE IF NOT EXISTS sweeps (
         id INTEGER PRIMARY KEY, model_path TEXT NOT NULL, model_hash TEXT NOT NULL,
         spec TEXT NOT NULL, layout TEXT NOT NULL, points INTEGER NOT NULL,
         started_at TEXT NOT NULL, status TEXT NOT NULL, finished_at TEXT);
     CREATE TABLE IF NOT EXISTS sweep_points (
         sweep_id INTEGER NOT NULL, point INTEGER NOT NULL, coords BLOB NOT NULL,
         settings TEXT NOT NULL, status TEXT NOT NULL, error TEXT, objective REAL,
         constraints BLOB NOT NULL, reports BLOB NOT NULL, gradient BLOB,
         design BLOB NOT NULL, iterations INTEGER, wall_time REAL NOT NULL,
         PRIMARY KEY (sweep_id, point));";

fn blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn unblob(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect()
}

/// A recorded sweep.
#[derive(Clone, Debug)]
pub struct SweepRun {
    /// Its id.
    pub id: i64,
    /// The model file.
    pub model_path: String,
    /// Hash of the model text.
    pub model_hash: String,
    /// The study (JSON text of [`Spec`]).
    pub spec: String,
    /// What it records.
    pub layout: Layout,
    /// Number of points in the study.
    pub points: usize,
    /// Start time (RFC 3339).
    pub started_at: String,
    /// `running` or `finished`.
    pub status: String,
}

/// What identifies a sweep: the study and the optimizer options (stored as JSON).
#[derive(Clone, Debug, Serialize)]
pub struct Spec<'a> {
    /// The study.
    pub study: &'a Study,
    /// With `optimize`: optimizer, iteration limit, tolerances, scaling.
    pub options: Option<String>,
}

/// A recorded point (as read back).
#[derive(Clone, Debug)]
pub struct PointRow {
    /// Coordinates.
    pub coords: Vec<f64>,
    /// Settings.
    pub settings: Vec<String>,
    /// The result.
    pub result: PointResult,
}

/// The sweeps of a history file.
impl History {
    /// Creates the sweep tables if they are missing.
    pub fn ensure_sweep_tables(&self) -> rusqlite::Result<()> {
        self.connection().execute_batch(TABLES)
    }

    /// The sweep of this model text and spec, if one was recorded; otherwise a new one.
    /// Returns its id and whether it existed.
    pub fn find_or_start_sweep(
        &self,
        model_path: &str,
        model_hash: &str,
        spec: &str,
        layout: &Layout,
        points: usize,
    ) -> rusqlite::Result<(i64, bool)> {
        self.ensure_sweep_tables()?;
        let c = self.connection();
        let found: Option<i64> = c
            .query_row(
                "SELECT id FROM sweeps WHERE model_hash = ?1 AND spec = ?2 ORDER BY id DESC LIMIT 1",
                rusqlite::params![model_hash, spec],
                |r| r.get(0),
            )
            .ok();
        if let Some(id) = found {
            c.execute(
                "UPDATE sweeps SET status = 'running', finished_at = NULL WHERE id = ?1 AND status != 'finished'",
                [id],
            )?;
            return Ok((id, true));
        }
        c.execute(
            "INSERT INTO sweeps (model_path, model_hash, spec, layout, points, started_at, status)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'running')",
            rusqlite::params![
                model_path,
                model_hash,
                spec,
                serde_json::to_string(layout).unwrap_or_default(),
                points as i64,
                crate::history::now_rfc3339()
            ],
        )?;
        Ok((c.last_insert_rowid(), false))
    }

    /// The points of sweep `id` already recorded.
    pub fn recorded_points(&self, id: i64) -> rusqlite::Result<Vec<usize>> {
        let mut st = self
            .connection()
            .prepare("SELECT point FROM sweep_points WHERE sweep_id = ?1 ORDER BY point")?;
        let rows = st.query_map([id], |r| r.get::<_, i64>(0))?;
        rows.map(|r| r.map(|v| v as usize)).collect()
    }

    /// Records one point (committed at once; a repeated point replaces the earlier row).
    pub fn record_point(&self, id: i64, p: &Point, r: &PointResult) -> rusqlite::Result<()> {
        self.connection().execute(
            "INSERT OR REPLACE INTO sweep_points (sweep_id, point, coords, settings, status, error,
                 objective, constraints, reports, gradient, design, iterations, wall_time)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            rusqlite::params![
                id,
                p.index as i64,
                blob(&p.coords),
                serde_json::to_string(&p.settings).unwrap_or_default(),
                r.status,
                r.error,
                r.objective.filter(|v| v.is_finite()),
                blob(&r.constraints),
                blob(&r.reports),
                r.gradient.as_deref().map(blob),
                blob(&r.design),
                r.iterations.map(|v| v as i64),
                r.wall_time
            ],
        )?;
        Ok(())
    }

    /// Marks sweep `id` finished.
    pub fn finish_sweep(&self, id: i64) -> rusqlite::Result<()> {
        self.connection().execute(
            "UPDATE sweeps SET status = 'finished', finished_at = ?1 WHERE id = ?2",
            rusqlite::params![crate::history::now_rfc3339(), id],
        )?;
        Ok(())
    }

    /// All sweeps, oldest first (none when the file has no sweep tables).
    pub fn sweeps(&self) -> rusqlite::Result<Vec<SweepRun>> {
        let has: i64 = self.connection().query_row(
            "SELECT count(*) FROM sqlite_master WHERE name = 'sweeps'",
            [],
            |r| r.get(0),
        )?;
        if has == 0 {
            return Ok(vec![]);
        }
        let mut st = self.connection().prepare(
            "SELECT id, model_path, model_hash, spec, layout, points, started_at, status FROM sweeps ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            let layout: String = r.get(4)?;
            let points: i64 = r.get(5)?;
            Ok(SweepRun {
                id: r.get(0)?,
                model_path: r.get(1)?,
                model_hash: r.get(2)?,
                spec: r.get(3)?,
                layout: serde_json::from_str(&layout).unwrap_or_default(),
                points: points as usize,
                started_at: r.get(6)?,
                status: r.get(7)?,
            })
        })?;
        rows.collect()
    }

    /// The recorded points of sweep `id`, in point order.
    pub fn sweep_rows(&self, id: i64) -> rusqlite::Result<Vec<PointRow>> {
        let mut st = self.connection().prepare(
            "SELECT point, coords, settings, status, error, objective, constraints, reports,
                    gradient, design, iterations, wall_time
             FROM sweep_points WHERE sweep_id = ?1 ORDER BY point",
        )?;
        let rows = st.query_map([id], |r| {
            let point: i64 = r.get(0)?;
            let coords: Vec<u8> = r.get(1)?;
            let settings: String = r.get(2)?;
            let constraints: Vec<u8> = r.get(6)?;
            let reports: Vec<u8> = r.get(7)?;
            let gradient: Option<Vec<u8>> = r.get(8)?;
            let design: Vec<u8> = r.get(9)?;
            let iterations: Option<i64> = r.get(10)?;
            Ok(PointRow {
                coords: unblob(&coords),
                settings: serde_json::from_str(&settings).unwrap_or_default(),
                result: PointResult {
                    point: point as usize,
                    status: r.get(3)?,
                    error: r.get(4)?,
                    objective: r.get(5)?,
                    constraints: unblob(&constraints),
                    reports: unblob(&reports),
                    gradient: gradient.as_deref().map(unblob),
                    design: unblob(&design),
                    iterations: iterations.map(|v| v as usize),
                    wall_time: r.get(11)?,
                },
            })
        })?;
        rows.collect()
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// A sweep's points as CSV: point, the coordinates, status, objective, every constraint
/// and report element, the design, the gradient (when recorded), error, wall time.
pub fn csv(layout: &Layout, rows: &[PointRow]) -> String {
    let cons = element_names(&layout.constraints);
    let reps = element_names(&layout.reports);
    let des = element_names(&layout.designs);
    let grad = rows.iter().any(|r| r.result.gradient.is_some());
    let mut head: Vec<String> = vec!["point".into()];
    head.extend(layout.coords.iter().cloned());
    head.push("status".into());
    head.push("objective".into());
    head.extend(cons.iter().map(|c| format!("constraint {c}")));
    head.extend(reps.iter().map(|c| format!("report {c}")));
    head.extend(des.iter().map(|c| format!("design {c}")));
    if grad {
        head.extend(des.iter().map(|d| format!("d objective/d {d}")));
        for c in &cons {
            head.extend(des.iter().map(|d| format!("d {c}/d {d}")));
        }
    }
    head.push("error".into());
    head.push("wall_time".into());
    let mut s = head
        .iter()
        .map(|h| csv_field(h))
        .collect::<Vec<_>>()
        .join(",");
    s.push('\n');
    let pad =
        |v: &[f64], n: usize| -> Vec<String> { (0..n).map(|k| num(v.get(k).copied())).collect() };
    for row in rows {
        let r = &row.result;
        let mut f: Vec<String> = vec![r.point.to_string()];
        f.extend(pad(&row.coords, layout.coords.len()));
        f.push(csv_field(&r.status));
        f.push(num(r.objective));
        f.extend(pad(&r.constraints, cons.len()));
        f.extend(pad(&r.reports, reps.len()));
        f.extend(pad(&r.design, des.len()));
        if grad {
            let g = r.gradient.clone().unwrap_or_default();
            f.extend(pad(&g, des.len() * (1 + cons.len())));
        }
        f.push(csv_field(r.error.as_deref().unwrap_or("")));
        f.push(r.wall_time.to_string());
        s.push_str(&f.join(","));
        s.push('\n');
    }
    s
}

/// The values of `quantity` (`objective`, or a scalar report's or constraint's label) at
/// each row (NaN where a point failed).
pub fn values_of(layout: &Layout, rows: &[PointRow], quantity: &str) -> Result<Vec<f64>, String> {
    if quantity == "objective" || layout.objective.as_deref() == Some(quantity) {
        return Ok(rows
            .iter()
            .map(|r| r.result.objective.unwrap_or(f64::NAN))
            .collect());
    }
    let find = |items: &[(String, usize)]| -> Option<(usize, usize)> {
        let mut off = 0;
        for (n, k) in items {
            if n == quantity {
                return Some((off, *k));
            }
            off += k;
        }
        None
    };
    let pick = |off: usize, k: usize, get: &dyn Fn(&PointRow) -> &Vec<f64>| {
        if k != 1 {
            return Err(format!(
                "`{quantity}` has {k} values; only a single number can be plotted"
            ));
        }
        Ok(rows
            .iter()
            .map(|r| get(r).get(off).copied().unwrap_or(f64::NAN))
            .collect())
    };
    if let Some((off, k)) = find(&layout.reports) {
        return pick(off, k, &|r| &r.result.reports);
    }
    if let Some((off, k)) = find(&layout.constraints) {
        return pick(off, k, &|r| &r.result.constraints);
    }
    let names: Vec<&str> = std::iter::once("objective")
        .chain(layout.reports.iter().map(|r| r.0.as_str()))
        .chain(layout.constraints.iter().map(|r| r.0.as_str()))
        .collect();
    Err(format!(
        "no objective, report or constraint `{quantity}` (there are: {})",
        names.join(", ")
    ))
}

/// The SVG plot of a sweep: `quantity` against the coordinate for a one-axis study (a
/// line plot), or over two grid axes (a heat map). Other studies cannot be plotted.
pub fn svg(
    layout: &Layout,
    rows: &[PointRow],
    quantity: &str,
    title: &str,
) -> Result<String, String> {
    let z = values_of(layout, rows, quantity)?;
    match layout.coords.len() {
        1 => {
            let mut pts: Vec<(f64, f64)> = rows
                .iter()
                .zip(&z)
                .map(|(r, v)| (r.coords.first().copied().unwrap_or(f64::NAN), *v))
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let s = crate::plot::Series::new(quantity, pts);
            crate::plot::line_plot(title, &layout.coords[0], quantity, &[s], false)
                .map_err(|e| e.to_string())
        }
        2 => {
            let mut xs: Vec<f64> = rows.iter().map(|r| r.coords[0]).collect();
            let mut ys: Vec<f64> = rows.iter().map(|r| r.coords[1]).collect();
            for v in [&mut xs, &mut ys] {
                v.sort_by(f64::total_cmp);
                v.dedup();
            }
            if xs.len() * ys.len() > rows.len().max(1) * 4 {
                return Err(
                    "the points do not lie on a grid (a heat map needs two --over axes)".into(),
                );
            }
            let mut grid = vec![vec![f64::NAN; xs.len()]; ys.len()];
            for (r, v) in rows.iter().zip(&z) {
                let i = xs.partition_point(|x| *x < r.coords[0]);
                let j = ys.partition_point(|y| *y < r.coords[1]);
                if i < xs.len() && j < ys.len() {
                    grid[j][i] = *v;
                }
            }
            crate::plot::heat_map(
                title,
                &layout.coords[0],
                &layout.coords[1],
                quantity,
                &xs,
                &ys,
                &grid,
            )
            .map_err(|e| e.to_string())
        }
        n => Err(format!(
            "a plot needs one or two coordinates; this sweep has {n} ({})",
            layout.coords.join(", ")
        )),
    }
}
