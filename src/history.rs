//! Optimization history in SQLite: run metadata, every iterate committed as it happens,
//! checkpoints of the optimizer's state (so a killed run can be resumed), and the final
//! status; reading it back as a table, CSV, or an SVG convergence plot.
//!
//! Schema (version 2; the file is marked with `PRAGMA application_id = 0x45454C31`,
//! "EEL1", and `user_version = 2`):
//!
//! ```sql
//! runs(id INTEGER PRIMARY KEY, model_path TEXT, model_hash TEXT, optimizer TEXT,
//!      options TEXT /* JSON: max_iter, tolerances, auto_scale, set */,
//!      started_at TEXT /* RFC 3339, UTC */, status TEXT, finished_at TEXT /* RFC 3339 */)
//! iterates(run_id INTEGER, iteration INTEGER, x BLOB /* f64 LE, optimizer's variables */,
//!          f REAL, c BLOB /* f64 LE */, optimality REAL, feasibility REAL, step REAL,
//!          merit REAL, evaluations INTEGER, failed_evaluations INTEGER,
//!          wall_time REAL /* seconds since the run started */,
//!          PRIMARY KEY (run_id, iteration))
//! checkpoints(run_id INTEGER PRIMARY KEY, iteration INTEGER, hessian BLOB /* n×n f64 LE */,
//!             penalty REAL, extra BLOB, scaling BLOB, evaluations INTEGER,
//!             failed_evaluations INTEGER)
//! ```
//!
//! The optimizer state (the n×n BFGS matrix, 8 n² bytes) is not stored with every
//! iterate: each run keeps one checkpoint, its latest, rewritten every
//! [`checkpoint_interval`] iterations (every iteration up to 30 variables, every 10th
//! above). A resumed run continues from that checkpoint; the iterates after it are
//! computed again, identically, and replace the recorded ones. A 100-variable run of
//! 471 iterations stays well under a megabyte.
//!
//! Opening: [`History::create`] (for `--record`) creates the tables in a new or empty
//! file, and refuses an SQLite file that is not an eel history ("foreign") rather than
//! adding tables to it; [`History::open`] opens an existing history read-only (for
//! `eelc history` and for checking a `--resume` before anything is written);
//! [`History::open_read_write`] for resuming. A file that is not SQLite or fails SQLite's
//! `quick_check` is reported as corrupted. A run being recorded holds a lock
//! ([`History::lock_run`]) that a second process cannot take.

use eel_runtime::optim::{Iterate, WarmStart};
use rusqlite::{Connection, OpenFlags, params};
use std::fmt;
use std::path::{Path, PathBuf};

/// `PRAGMA application_id` of an eel history ("EEL1").
pub const APPLICATION_ID: i64 = 0x4545_4C31;
/// Schema version (`PRAGMA user_version`).
pub const SCHEMA_VERSION: i64 = 2;

/// How often the optimizer state is checkpointed for `n` variables: every iteration up
/// to 30 variables, every 10th above (the state is 8 n² bytes).
pub fn checkpoint_interval(n: usize) -> usize {
    if n <= 30 { 1 } else { 10 }
}

/// Why a history file cannot be used.
#[derive(Debug)]
pub enum HistoryError {
    /// The file does not exist (reading).
    Missing(PathBuf),
    /// An SQLite file that is not an eel history.
    Foreign(PathBuf),
    /// Not an SQLite file, or damaged.
    Corrupted(PathBuf, String),
    /// An eel history of another schema version.
    Version(PathBuf, i64),
    /// The run is being recorded by another process.
    Locked(PathBuf, i64),
    /// Any other SQLite error.
    Sqlite(rusqlite::Error),
}

impl fmt::Display for HistoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HistoryError::Missing(p) => write!(f, "{} does not exist", p.display()),
            HistoryError::Foreign(p) => write!(
                f,
                "{} is an SQLite file but not an eel history; it is left untouched",
                p.display()
            ),
            HistoryError::Corrupted(p, e) => {
                write!(
                    f,
                    "{} is corrupted (not a readable SQLite file: {e})",
                    p.display()
                )
            }
            HistoryError::Version(p, v) => write!(
                f,
                "{} is an eel history of schema version {v}; this eelc reads version {SCHEMA_VERSION}",
                p.display()
            ),
            HistoryError::Locked(p, r) => write!(
                f,
                "run {r} in {} is being recorded by another process",
                p.display()
            ),
            HistoryError::Sqlite(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for HistoryError {}

impl From<rusqlite::Error> for HistoryError {
    fn from(e: rusqlite::Error) -> Self {
        HistoryError::Sqlite(e)
    }
}

/// A history database.
pub struct History {
    conn: Connection,
    path: PathBuf,
}

/// The lock on a run being recorded (released when dropped, or when the process dies).
pub struct RunLock {
    _conn: Connection,
    path: PathBuf,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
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
    /// Options (JSON text).
    pub options: String,
    /// Start time (RFC 3339).
    pub started_at: String,
    /// Final status (`running` until it ends).
    pub status: String,
}

fn blob(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn unblob(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect()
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

/// The current time as RFC 3339 text in UTC, to the millisecond
/// (`2026-12-17T13:45:00.123Z`).
pub fn now_rfc3339() -> String {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    rfc3339(d.as_secs() as i64, d.subsec_millis())
}

/// Seconds since the Unix epoch (and milliseconds) as RFC 3339 text in UTC.
pub fn rfc3339(secs: i64, millis: u32) -> String {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil date from days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

const SCHEMA: &str = "CREATE TABLE runs (
         id INTEGER PRIMARY KEY, model_path TEXT NOT NULL, model_hash TEXT NOT NULL,
         optimizer TEXT NOT NULL, options TEXT NOT NULL, started_at TEXT NOT NULL,
         status TEXT NOT NULL, finished_at TEXT);
     CREATE TABLE iterates (
         run_id INTEGER NOT NULL, iteration INTEGER NOT NULL, x BLOB NOT NULL, f REAL,
         c BLOB NOT NULL, optimality REAL, feasibility REAL, step REAL, merit REAL,
         evaluations INTEGER NOT NULL, failed_evaluations INTEGER NOT NULL DEFAULT 0,
         wall_time REAL NOT NULL, PRIMARY KEY (run_id, iteration));
     CREATE TABLE checkpoints (
         run_id INTEGER PRIMARY KEY, iteration INTEGER NOT NULL, hessian BLOB NOT NULL,
         penalty REAL NOT NULL, extra BLOB NOT NULL, scaling BLOB NOT NULL,
         evaluations INTEGER NOT NULL, failed_evaluations INTEGER NOT NULL);";

fn corrupted(path: &Path, e: &rusqlite::Error) -> HistoryError {
    HistoryError::Corrupted(path.to_path_buf(), e.to_string())
}

impl History {
    /// Checks that `conn` is a readable eel history of this schema version.
    fn verify(conn: &Connection, path: &Path) -> Result<(), HistoryError> {
        let check: String = conn
            .query_row("PRAGMA quick_check", [], |r| r.get(0))
            .map_err(|e| corrupted(path, &e))?;
        if check != "ok" {
            return Err(HistoryError::Corrupted(path.to_path_buf(), check));
        }
        let app: i64 = conn
            .query_row("PRAGMA application_id", [], |r| r.get(0))
            .map_err(|e| corrupted(path, &e))?;
        if app != APPLICATION_ID {
            return Err(HistoryError::Foreign(path.to_path_buf()));
        }
        let version: i64 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(|e| corrupted(path, &e))?;
        if version != SCHEMA_VERSION {
            return Err(HistoryError::Version(path.to_path_buf(), version));
        }
        Ok(())
    }

    /// Opens a history file for recording, creating it and its tables if it is new or an
    /// empty SQLite file. An SQLite file with other tables is refused untouched.
    pub fn create(path: &Path) -> Result<History, HistoryError> {
        let conn = Connection::open(path).map_err(|e| corrupted(path, &e))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let tables: i64 = conn
            .query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get(0))
            .map_err(|e| corrupted(path, &e))?;
        if tables == 0 {
            conn.execute_batch(&format!(
                "PRAGMA journal_mode = WAL; BEGIN; {SCHEMA}
                 PRAGMA application_id = {APPLICATION_ID}; PRAGMA user_version = {SCHEMA_VERSION}; COMMIT;"
            ))?;
        } else {
            Self::verify(&conn, path)?;
        }
        conn.execute_batch("PRAGMA synchronous = NORMAL;")?;
        Ok(History {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// Opens an existing history read-only (nothing is created or written).
    pub fn open(path: &Path) -> Result<History, HistoryError> {
        if !path.exists() {
            return Err(HistoryError::Missing(path.to_path_buf()));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| corrupted(path, &e))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        Self::verify(&conn, path)?;
        Ok(History {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// Opens an existing history for resuming a run in it.
    pub fn open_read_write(path: &Path) -> Result<History, HistoryError> {
        if !path.exists() {
            return Err(HistoryError::Missing(path.to_path_buf()));
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| corrupted(path, &e))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        Self::verify(&conn, path)?;
        conn.execute_batch("PRAGMA synchronous = NORMAL;")?;
        Ok(History {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// The SQLite connection (for the sweep tables of [`crate::sweep`]).
    pub(crate) fn connection(&self) -> &Connection {
        &self.conn
    }

    /// Takes the recording lock of sweep `id` (as [`History::lock_run`], the lock file
    /// `FILE.db-sweep-N.lock`).
    pub fn lock_sweep(&self, id: i64) -> Result<RunLock, HistoryError> {
        self.lock_named(&format!("-sweep-{id}.lock"), id)
    }

    /// Takes the recording lock of `run`: a lock file `FILE.db-run-N.lock` held in an
    /// exclusive SQLite transaction (released when the lock is dropped or the process
    /// dies). A second process gets [`HistoryError::Locked`].
    pub fn lock_run(&self, run: i64) -> Result<RunLock, HistoryError> {
        self.lock_named(&format!("-run-{run}.lock"), run)
    }

    fn lock_named(&self, suffix: &str, run: i64) -> Result<RunLock, HistoryError> {
        let mut name = self.path.as_os_str().to_owned();
        name.push(suffix);
        let path = PathBuf::from(name);
        let conn = Connection::open(&path)?;
        conn.busy_timeout(std::time::Duration::ZERO)?;
        let locked = conn.execute_batch(
            "PRAGMA locking_mode = EXCLUSIVE; BEGIN EXCLUSIVE; CREATE TABLE IF NOT EXISTS l(x);",
        );
        match locked {
            Ok(()) => Ok(RunLock { _conn: conn, path }),
            Err(rusqlite::Error::SqliteFailure(e, _))
                if e.code == rusqlite::ErrorCode::DatabaseBusy
                    || e.code == rusqlite::ErrorCode::DatabaseLocked =>
            {
                Err(HistoryError::Locked(self.path.clone(), run))
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Starts a run; returns its id.
    pub fn start_run(
        &self,
        model_path: &str,
        model_hash: &str,
        optimizer: &str,
        options: &str,
    ) -> rusqlite::Result<i64> {
        self.conn.execute(
            "INSERT INTO runs (model_path, model_hash, optimizer, options, started_at, status) VALUES (?1, ?2, ?3, ?4, ?5, 'running')",
            params![model_path, model_hash, optimizer, options, now_rfc3339()],
        )?;
        Ok(self.conn.last_insert_rowid())
    }

    /// Marks a resumed run as running again and drops its iterates after `iteration`
    /// (they are recomputed from the checkpoint).
    pub fn reopen_run(&self, run: i64, iteration: usize) -> rusqlite::Result<()> {
        self.conn.execute(
            "UPDATE runs SET status = 'running', finished_at = NULL WHERE id = ?1",
            [run],
        )?;
        self.conn.execute(
            "DELETE FROM iterates WHERE run_id = ?1 AND iteration > ?2",
            params![run, iteration as i64],
        )?;
        Ok(())
    }

    /// Records an iterate (committed immediately), and its optimizer state as the run's
    /// checkpoint every [`checkpoint_interval`] iterations. A repeated iteration number
    /// replaces the earlier row.
    pub fn record(&self, run: i64, it: &Iterate, wall_time: f64) -> rusqlite::Result<()> {
        let nan = |v: f64| if v.is_finite() { Some(v) } else { None };
        let tx = self.conn.unchecked_transaction()?;
        tx.execute(
            "INSERT OR REPLACE INTO iterates (run_id, iteration, x, f, c, optimality, feasibility, step, merit, evaluations, wall_time, failed_evaluations)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
            params![
                run,
                it.iteration as i64,
                blob(&it.x),
                nan(it.f),
                blob(&it.c),
                nan(it.optimality),
                nan(it.feasibility),
                nan(it.step),
                nan(it.merit),
                it.evaluations as i64,
                wall_time,
                it.failed_evaluations as i64
            ],
        )?;
        if let Some(s) = &it.state
            && it.iteration % checkpoint_interval(it.x.len()) == 0
        {
            tx.execute(
                "INSERT OR REPLACE INTO checkpoints (run_id, iteration, hessian, penalty, extra, scaling, evaluations, failed_evaluations)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    run,
                    it.iteration as i64,
                    blob(&s.hessian),
                    s.penalty,
                    blob(&s.extra),
                    blob(&s.scaling),
                    s.evaluations as i64,
                    s.failed_evaluations as i64
                ],
            )?;
        }
        tx.commit()
    }

    /// Records the final status.
    pub fn finish(&self, run: i64, status: &str) -> rusqlite::Result<()> {
        self.conn.execute(
            "UPDATE runs SET status = ?1, finished_at = ?2 WHERE id = ?3",
            params![status, now_rfc3339(), run],
        )?;
        Ok(())
    }

    /// All runs, oldest first.
    pub fn runs(&self) -> rusqlite::Result<Vec<Run>> {
        let mut st = self.conn.prepare(
            "SELECT id, model_path, model_hash, optimizer, status, options, started_at FROM runs ORDER BY id",
        )?;
        let rows = st.query_map([], |r| {
            Ok(Run {
                id: r.get(0)?,
                model_path: r.get(1)?,
                model_hash: r.get(2)?,
                optimizer: r.get(3)?,
                status: r.get(4)?,
                options: r.get(5)?,
                started_at: r.get(6)?,
            })
        })?;
        rows.collect()
    }

    /// The latest checkpoint of a run: the recorded iterate it belongs to and the state.
    pub fn checkpoint(&self, run: i64) -> rusqlite::Result<Option<(Row, WarmStart)>> {
        let mut st = self.conn.prepare(
            "SELECT iteration, hessian, penalty, extra, scaling, evaluations, failed_evaluations
             FROM checkpoints WHERE run_id = ?1",
        )?;
        let mut q = st.query_map([run], |r| {
            let iteration: i64 = r.get(0)?;
            let hessian: Vec<u8> = r.get(1)?;
            let extra: Vec<u8> = r.get(3)?;
            let scaling: Vec<u8> = r.get(4)?;
            let evaluations: i64 = r.get(5)?;
            let failed: i64 = r.get(6)?;
            Ok(WarmStart {
                hessian: unblob(&hessian),
                penalty: r.get(2)?,
                extra: unblob(&extra),
                scaling: unblob(&scaling),
                iteration: iteration as usize,
                evaluations: evaluations as usize,
                failed_evaluations: failed as usize,
            })
        })?;
        let Some(state) = q.next().transpose()? else {
            return Ok(None);
        };
        let row = self
            .iterates(run)?
            .into_iter()
            .find(|r| r.iteration == state.iteration);
        Ok(row.map(|r| (r, state)))
    }

    /// The iterates of a run, in order.
    pub fn iterates(&self, run: i64) -> rusqlite::Result<Vec<Row>> {
        let mut st = self.conn.prepare(
            "SELECT iteration, x, f, optimality, feasibility, step, merit, evaluations, wall_time, failed_evaluations
             FROM iterates WHERE run_id = ?1 ORDER BY iteration",
        )?;
        let rows = st.query_map([run], |r| {
            let iteration: i64 = r.get(0)?;
            let x: Vec<u8> = r.get(1)?;
            let evaluations: i64 = r.get(7)?;
            let failed: i64 = r.get(9)?;
            let get = |i: usize| -> rusqlite::Result<f64> {
                Ok(r.get::<_, Option<f64>>(i)?.unwrap_or(f64::NAN))
            };
            Ok(Row {
                iteration: iteration as usize,
                x: unblob(&x),
                f: get(2)?,
                optimality: get(3)?,
                feasibility: get(4)?,
                step: get(5)?,
                merit: get(6)?,
                evaluations: evaluations as usize,
                failed_evaluations: failed as usize,
                wall_time: get(8)?,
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

    /// A convergence plot ([`crate::plot::convergence`]): the objective (linear) and the
    /// optimality and feasibility measures (log10) against the iteration, with ticked,
    /// labelled axes.
    pub fn svg(rows: &[Row], title: &str) -> Result<String, crate::plot::PlotError> {
        let it: Vec<f64> = rows.iter().map(|r| r.iteration as f64).collect();
        let f: Vec<f64> = rows.iter().map(|r| r.f).collect();
        let o: Vec<f64> = rows.iter().map(|r| r.optimality).collect();
        let v: Vec<f64> = rows.iter().map(|r| r.feasibility).collect();
        crate::plot::convergence(title, &it, &f, &o, &v)
    }
}
