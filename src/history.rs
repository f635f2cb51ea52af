//! Optimization history in SQLite: run metadata, every iterate committed as it happens
//! (with the optimizer's state, so a killed run can be resumed), and the final status;
//! reading it back as a table, CSV, or an SVG convergence plot.
//!
//! Schema (version 1):
//!
//! ```sql
//! runs(id INTEGER PRIMARY KEY, model_path TEXT, model_hash TEXT, optimizer TEXT,
//!      options TEXT /* JSON */, started_at TEXT, status TEXT, finished_at TEXT)
//! iterates(run_id INTEGER, iteration INTEGER, x TEXT /* JSON, scaled */, f REAL,
//!          c TEXT /* JSON */, optimality REAL, feasibility REAL, step REAL, merit REAL,
//!          evaluations INTEGER, failed_evaluations INTEGER,
//!          wall_time REAL /* seconds since the run started */,
//!          hessian TEXT /* JSON or NULL */, penalty REAL, PRIMARY KEY (run_id, iteration))
//! ```

use eel_runtime::optim::{Iterate, WarmStart};
use rusqlite::{Connection, params};
use std::path::Path;

/// A history database.
pub struct History {
    conn: Connection,
}

/// One recorded iterate.
#[derive(Clone, Debug)]
pub struct Row {
    /// Iteration.
    pub iteration: usize,
    /// Scaled design vector.
    pub x: Vec<f64>,
    /// Scaled objective.
    pub f: f64,
    /// KKT residual.
    pub optimality: f64,
    /// Largest violation.
    pub feasibility: f64,
    /// Step length.
    pub step: f64,
    /// Merit function.
    pub merit: f64,
    /// Model evaluations so far.
    pub evaluations: usize,
    /// Failed evaluations so far (trial points the line search backed off from).
    pub failed_evaluations: usize,
    /// Seconds since the run started.
    pub wall_time: f64,
    /// Optimizer state, if recorded.
    pub state: Option<WarmStart>,
}

/// A recorded run.
#[derive(Clone, Debug)]
pub struct Run {
    /// Run id.
    pub id: i64,
    /// Model file.
    pub model_path: String,
    /// Hash of the model text.
    pub model_hash: String,
    /// Optimizer name.
    pub optimizer: String,
    /// Final status (`running` until it ends).
    pub status: String,
}

fn json_vec(v: &[f64]) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "[]".into())
}

fn parse_vec(s: &str) -> Vec<f64> {
    serde_json::from_str(s).unwrap_or_default()
}

/// FNV-1a of the model text, as hex (identifies the model a run belongs to).
pub fn model_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl History {
    /// Opens a history file for recording, creating it and its tables if needed.
    pub fn create(path: &Path) -> rusqlite::Result<History> {
        Self::open(path)
    }

    /// Opens (creating if needed) a history file.
    pub fn open(path: &Path) -> rusqlite::Result<History> {
        let conn = Connection::open(path)?;
        conn.execute_batch(
            "PRAGMA journal_mode = WAL;
             PRAGMA synchronous = NORMAL;
             CREATE TABLE IF NOT EXISTS runs (
                 id INTEGER PRIMARY KEY, model_path TEXT NOT NULL, model_hash TEXT NOT NULL,
                 optimizer TEXT NOT NULL, options TEXT NOT NULL, started_at TEXT NOT NULL,
                 status TEXT NOT NULL, finished_at TEXT);
             CREATE TABLE IF NOT EXISTS iterates (
                 run_id INTEGER NOT NULL, iteration INTEGER NOT NULL, x TEXT NOT NULL, f REAL,
                 c TEXT NOT NULL, optimality REAL, feasibility REAL, step REAL, merit REAL,
                 evaluations INTEGER NOT NULL, failed_evaluations INTEGER NOT NULL DEFAULT 0,
                 wall_time REAL NOT NULL, hessian TEXT, penalty REAL,
                 PRIMARY KEY (run_id, iteration));",
        )?;
        Ok(History { conn })
    }

    /// Starts a run; returns its id.
    pub fn start_run(
        &self,
        model_path: &str,
        model_hash: &str,
        optimizer: &str,
        options: &str,
    ) -> rusqlite::Result<i64> {
        let now = format!("{:?}", std::time::SystemTime::now());
        self.conn.execute(
            "INSERT INTO runs (model_path, model_hash, optimizer, options, started_at, status) VALUES (?1, ?2, ?3, ?4, ?5, 'running')",
            params![model_path, model_hash, optimizer, options, now],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Records an iterate (committed immediately). A repeated iteration number replaces
    /// the earlier row (a resumed run re-records its starting iterate).
    pub fn record(&self, run: i64, it: &Iterate, wall_time: f64) -> rusqlite::Result<()> {
        let (hessian, penalty) = match &it.state {
            Some(s) => (Some(json_vec(&s.hessian)), Some(s.penalty)),
            None => (None, None),
        };
        let nan = |v: f64| if v.is_finite() { Some(v) } else { None };
        self.conn.execute(
            "INSERT OR REPLACE INTO iterates (run_id, iteration, x, f, c, optimality, feasibility, step, merit, evaluations, wall_time, hessian, penalty, failed_evaluations)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
            params![
                run,
                it.iteration as i64,
                json_vec(&it.x),
                nan(it.f),
                json_vec(&it.c),
                nan(it.optimality),
                nan(it.feasibility),
                nan(it.step),
                nan(it.merit),
                it.evaluations as i64,
                wall_time,
                hessian,
                penalty,
                it.failed_evaluations as i64
            ],
        )?;
        Ok(())
    }

    /// Records the final status.
    pub fn finish(&self, run: i64, status: &str) -> rusqlite::Result<()> {
        let now = format!("{:?}", std::time::SystemTime::now());
        self.conn.execute(
            "UPDATE runs SET status = ?1, finished_at = ?2 WHERE id = ?3",
            params![status, now, run],
        )?;
        Ok(())
    }

    /// All runs, oldest first.
    pub fn runs(&self) -> rusqlite::Result<Vec<Run>> {
        let mut st = self.conn.prepare(
            "SELECT id, model_path, model_hash, optimizer, status FROM runs ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok(Run {
                id: r.get(0)?,
                model_path: r.get(1)?,
                model_hash: r.get(2)?,
                optimizer: r.get(3)?,
                status: r.get(4)?,
            })
        })?;
        rows.collect()
    }

    /// The iterates of a run, in order.
    pub fn iterates(&self, run: i64) -> rusqlite::Result<Vec<Row>> {
        let mut st = self.conn.prepare(
            "SELECT iteration, x, f, optimality, feasibility, step, merit, evaluations, wall_time, hessian, penalty, failed_evaluations
             FROM iterates WHERE run_id = ?1 ORDER BY iteration",
        )?;
        let rows = st.query_map([run], |r| {
            let iteration: i64 = r.get(0)?;
            let x: String = r.get(1)?;
            let hessian: Option<String> = r.get(9)?;
            let penalty: Option<f64> = r.get(10)?;
            let evaluations: i64 = r.get(7)?;
            let failed: i64 = r.get(11)?;
            let get = |i: usize| -> rusqlite::Result<f64> {
                Ok(r.get::<_, Option<f64>>(i)?.unwrap_or(f64::NAN))
            };
            Ok(Row {
                iteration: iteration as usize,
                x: parse_vec(&x),
                f: get(2)?,
                optimality: get(3)?,
                feasibility: get(4)?,
                step: get(5)?,
                merit: get(6)?,
                evaluations: evaluations as usize,
                failed_evaluations: failed as usize,
                wall_time: get(8)?,
                state: hessian.zip(penalty).map(|(h, p)| WarmStart {
                    hessian: parse_vec(&h),
                    penalty: p,
                    extra: vec![],
                    scaling: vec![],
                    iteration: iteration as usize,
                    evaluations: evaluations as usize,
                    failed_evaluations: failed as usize,
                }),
            })
        })?;
        rows.collect()
    }

    /// The rows as CSV.
    pub fn csv(rows: &[Row]) -> String {
        let mut s = String::from(
            "iteration,f,optimality,feasibility,step,merit,evaluations,failed_evaluations,wall_time,x\n",
        );
        for r in rows {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},\"{}\"\n",
                r.iteration,
                r.f,
                r.optimality,
                r.feasibility,
                r.step,
                r.merit,
                r.evaluations,
                r.failed_evaluations,
                r.wall_time,
                r.x.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            ));
        }
        s
    }

    /// A convergence plot: the objective (linear) and the optimality and feasibility
    /// measures (log scale) against the iteration.
    pub fn svg(rows: &[Row], title: &str) -> String {
        let (w, h, pad) = (720.0, 420.0, 56.0);
        let n = rows.len().max(2) as f64 - 1.0;
        let px = |i: usize| pad + (w - 2.0 * pad) * i as f64 / n;
        let fin = |v: f64| v.is_finite();
        let fs: Vec<f64> = rows.iter().map(|r| r.f).filter(|v| fin(*v)).collect();
        let (fmin, fmax) = fs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let span = if fmax > fmin { fmax - fmin } else { 1.0 };
        let top = pad;
        let mid = h / 2.0;
        let fy = |v: f64| top + (mid - top - 10.0) * (1.0 - (v - fmin) / span);
        let logs: Vec<f64> = rows
            .iter()
            .flat_map(|r| [r.optimality, r.feasibility])
            .filter(|v| fin(*v) && *v > 0.0)
            .map(f64::log10)
            .collect();
        let (lmin, lmax) = logs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let (lmin, lmax) = if lmin.is_finite() {
            (lmin.floor(), lmax.ceil().max(lmin.floor() + 1.0))
        } else {
            (-12.0, 0.0)
        };
        let ly = |v: f64| {
            mid + 10.0
                + (h - pad - mid - 10.0) * (lmax - v.max(10f64.powf(lmin)).log10()) / (lmax - lmin)
        };
        let path = |pts: Vec<(f64, f64)>| {
            pts.iter()
                .enumerate()
                .map(|(k, (x, y))| format!("{}{x:.1},{y:.1}", if k == 0 { "M" } else { " L" }))
                .collect::<String>()
        };
        let fpath = path(
            rows.iter()
                .enumerate()
                .filter(|(_, r)| fin(r.f))
                .map(|(i, r)| (px(i), fy(r.f)))
                .collect(),
        );
        let opath = path(
            rows.iter()
                .enumerate()
                .filter(|(_, r)| fin(r.optimality) && r.optimality > 0.0)
                .map(|(i, r)| (px(i), ly(r.optimality)))
                .collect(),
        );
        let vpath = path(
            rows.iter()
                .enumerate()
                .filter(|(_, r)| fin(r.feasibility))
                .map(|(i, r)| (px(i), ly(r.feasibility.max(1e-300))))
                .collect(),
        );
        format!(
            r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{pad}" y="24" font-size="15">{title}</text>
<text x="{pad}" y="{t1}">objective: {fmin:.6e} … {fmax:.6e}</text>
<path d="{fpath}" fill="none" stroke="#1f77b4" stroke-width="2"/>
<text x="{pad}" y="{t2}">optimality (orange) and feasibility (green), log10 from {lmin} to {lmax}</text>
<path d="{opath}" fill="none" stroke="#ff7f0e" stroke-width="2"/>
<path d="{vpath}" fill="none" stroke="#2ca02c" stroke-width="2" stroke-dasharray="5,3"/>
<line x1="{pad}" y1="{axis}" x2="{x2}" y2="{axis}" stroke="black"/>
<text x="{x2}" y="{axis_t}" text-anchor="end">iteration {last}</text>
</svg>
"##,
            t1 = top - 6.0,
            t2 = mid + 4.0,
            axis = h - pad,
            x2 = w - pad,
            axis_t = h - pad + 16.0,
            last = rows.last().map_or(0, |r| r.iteration),
        )
    }
}
