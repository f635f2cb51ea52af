//! Recording and resuming: a run killed mid-way (SIGKILL), with either optimizer, is
//! resumed from its last checkpoint and reaches the same optimum along the same iterates,
//! with the same evaluation count, as an uninterrupted run; every iterate is in the
//! database; `eelc history` prints and exports it. The history file: a run being
//! recorded is locked against a second process; resuming with another optimizer or other
//! `--set` values is refused with the difference named; foreign SQLite files and
//! corrupted files are refused untouched; read-only commands create nothing; timestamps
//! are RFC 3339; a 100-variable run stays under 3 MB.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn eelc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eelc"))
}

fn rows(db: &std::path::Path) -> Vec<(usize, f64, usize)> {
    let Ok(h) = eel::history::History::open(db) else {
        return vec![];
    };
    let Ok(runs) = h.runs() else { return vec![] };
    let Some(r) = runs.last() else { return vec![] };
    h.iterates(r.id)
        .unwrap_or_default()
        .iter()
        .map(|r| (r.iteration, r.f, r.evaluations))
        .collect()
}

#[test]
fn a_killed_sqp_run_resumes_to_the_same_optimum() {
    killed_run_resumes("sqp");
}

#[test]
fn a_killed_slsqp_run_resumes_to_the_same_optimum() {
    killed_run_resumes("slsqp");
}

fn killed_run_resumes(optimizer: &str) {
    let model = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("eel-history-{optimizer}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let full = dir.join("full.db");
    let killed = dir.join("killed.db");

    // The reference: an uninterrupted recorded run.
    let out = eelc()
        .args([
            "optimize",
            &model,
            "--optimizer",
            optimizer,
            "--quiet",
            "--record",
            full.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reference = rows(&full);
    assert!(reference.len() >= 4, "{reference:?}");

    // A slowed-down run, killed once two iterates are committed.
    let mut child = eelc()
        .args([
            "optimize",
            &model,
            "--optimizer",
            optimizer,
            "--quiet",
            "--record",
            killed.to_str().unwrap(),
        ])
        .env("EEL_TEST_ITERATION_DELAY_MS", "300")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    loop {
        if killed.exists() && rows(&killed).len() >= 2 {
            break;
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the run never recorded two iterates"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = rows(&killed);
    assert!(
        before.len() >= 2 && before.len() < reference.len(),
        "{before:?}"
    );

    // Resume and finish.
    let out = eelc()
        .args([
            "optimize",
            &model,
            "--optimizer",
            optimizer,
            "--quiet",
            "--resume",
            killed.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after = rows(&killed);
    assert_eq!(after.len(), reference.len(), "{after:?} vs {reference:?}");
    for ((i, f, e), (j, g, k)) in after.iter().zip(&reference) {
        assert_eq!(i, j);
        assert!((f - g).abs() <= 1e-12 * g.abs(), "iterate {i}: {f} vs {g}");
        // Resuming adds no evaluation: the counts are those of the uninterrupted run.
        assert_eq!(e, k, "evaluations at iterate {i}");
    }
    let h = eel::history::History::open(&killed).unwrap();
    let run = h.runs().unwrap().pop().unwrap();
    assert_eq!(run.status, "converged");
    assert_eq!(run.optimizer, optimizer);
    // RFC 3339: 2026-12-17T13:45:00.123Z
    let t = run.started_at.as_bytes();
    assert!(
        t.len() == 24 && t[4] == b'-' && t[10] == b'T' && t[13] == b':' && t[23] == b'Z',
        "{}",
        run.started_at
    );

    // The history command.
    let csv = dir.join("h.csv");
    let svg = dir.join("h.svg");
    let out = eelc()
        .args([
            "history",
            killed.to_str().unwrap(),
            "--csv",
            csv.to_str().unwrap(),
            "--svg",
            svg.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("converged") && text.contains(&format!("{} iterate(s)", reference.len())),
        "{text}"
    );
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap().lines().count(),
        reference.len() + 1
    );
    assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));
    let out = eelc()
        .args([
            "optimize",
            &model,
            "--resume",
            dir.join("none.db").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn failed_evaluations_are_recorded() {
    let model = format!(
        "{}/tests/optim_special/partial_domain.eel",
        env!("CARGO_MANIFEST_DIR")
    );
    let dir = std::env::temp_dir().join(format!("eel-history-failed-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let db = dir.join("h.db");
    let out = eelc()
        .args([
            "optimize",
            &model,
            "--quiet",
            "--record",
            db.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let h = eel::history::History::open(&db).unwrap();
    let run = h.runs().unwrap().pop().unwrap();
    let last = h.iterates(run.id).unwrap().pop().unwrap();
    assert!(last.failed_evaluations > 0, "{last:?}");
    std::fs::remove_dir_all(&dir).ok();
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("eel-history-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run_eelc(args: &[&str]) -> (i32, String) {
    let out = eelc().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn a_run_being_recorded_is_locked() {
    let model = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let dir = tmp("lock");
    let db = dir.join("h.db");
    let mut child = eelc()
        .args([
            "optimize",
            &model,
            "--quiet",
            "--record",
            db.to_str().unwrap(),
        ])
        .env("EEL_TEST_ITERATION_DELAY_MS", "300")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while rows(&db).is_empty() {
        assert!(t.elapsed() < Duration::from_secs(30), "nothing recorded");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, out) = run_eelc(&[
        "optimize",
        &model,
        "--quiet",
        "--resume",
        db.to_str().unwrap(),
        "--run",
        "1",
    ]);
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("being recorded by another process"), "{out}");
    // Once the recording process is gone (killed), the run can be resumed.
    let (code, out) = run_eelc(&[
        "optimize",
        &model,
        "--quiet",
        "--resume",
        db.to_str().unwrap(),
        "--run",
        "1",
    ]);
    assert_eq!(code, 0, "{out}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn resume_is_refused_for_another_optimizer_or_other_set_values() {
    let dir = tmp("refuse");
    let model = dir.join("p.eel");
    std::fs::write(
        &model,
        "param p = 1\ndesign x = 0 in [-5, 5]\nminimize (x - p)^2\n",
    )
    .unwrap();
    let m = model.to_str().unwrap();
    let db = dir.join("h.db");
    let d = db.to_str().unwrap();
    let (code, out) = run_eelc(&["optimize", m, "--quiet", "--set", "p=2", "--record", d]);
    assert_eq!(code, 0, "{out}");
    let before = std::fs::read(&db).unwrap();
    let (code, out) = run_eelc(&["optimize", m, "--quiet", "--set", "p=3", "--resume", d]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("p=2") && out.contains("p=3"), "{out}");
    let (code, out) = run_eelc(&[
        "optimize",
        m,
        "--quiet",
        "--set",
        "p=2",
        "--optimizer",
        "slsqp",
        "--resume",
        d,
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("--optimizer sqp, not slsqp"), "{out}");
    let (code, out) = run_eelc(&[
        "optimize", m, "--quiet", "--set", "p=2", "--resume", d, "--run", "7",
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("no run 7"), "{out}");
    // A refused resume opened the file read-only: nothing changed.
    assert_eq!(std::fs::read(&db).unwrap(), before);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn foreign_corrupted_and_missing_files_are_refused_untouched() {
    let model = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let dir = tmp("foreign");
    // A foreign SQLite file: its tables are left alone.
    let foreign = dir.join("foreign.db");
    {
        let c = rusqlite::Connection::open(&foreign).unwrap();
        c.execute_batch("CREATE TABLE notes (t TEXT); INSERT INTO notes VALUES ('mine');")
            .unwrap();
    }
    let before = std::fs::read(&foreign).unwrap();
    for args in [
        vec![
            "optimize",
            &model,
            "--quiet",
            "--record",
            foreign.to_str().unwrap(),
        ],
        vec![
            "optimize",
            &model,
            "--quiet",
            "--resume",
            foreign.to_str().unwrap(),
        ],
        vec!["history", foreign.to_str().unwrap()],
    ] {
        let (code, out) = run_eelc(&args);
        assert_eq!(code, 2, "{args:?}: {out}");
        assert!(out.contains("not an eel history"), "{args:?}: {out}");
    }
    assert_eq!(std::fs::read(&foreign).unwrap(), before);
    let c = rusqlite::Connection::open(&foreign).unwrap();
    let tables: i64 = c
        .query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get(0))
        .unwrap();
    assert_eq!(tables, 1);
    // A corrupted file: "corrupted", not "no such run".
    let bad = dir.join("bad.db");
    std::fs::write(&bad, vec![0x5a_u8; 8192]).unwrap();
    for args in [
        vec!["history", bad.to_str().unwrap()],
        vec![
            "optimize",
            &model,
            "--quiet",
            "--resume",
            bad.to_str().unwrap(),
        ],
        vec![
            "optimize",
            &model,
            "--quiet",
            "--record",
            bad.to_str().unwrap(),
        ],
    ] {
        let (code, out) = run_eelc(&args);
        assert_eq!(code, 2, "{args:?}: {out}");
        assert!(out.contains("corrupted"), "{args:?}: {out}");
    }
    // A real history with a damaged page.
    let good = dir.join("good.db");
    let (code, out) = run_eelc(&[
        "optimize",
        &model,
        "--quiet",
        "--record",
        good.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    let mut bytes = std::fs::read(&good).unwrap();
    let len = bytes.len();
    for b in &mut bytes[len / 2..] {
        *b = 0xa5;
    }
    std::fs::write(&good, &bytes).unwrap();
    let (code, out) = run_eelc(&["history", good.to_str().unwrap()]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("corrupted"), "{out}");
    // Read-only commands create nothing: a missing file stays missing, an empty one empty.
    let missing = dir.join("missing.db");
    let (code, _) = run_eelc(&["history", missing.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(!missing.exists());
    let empty = dir.join("empty.db");
    std::fs::write(&empty, b"").unwrap();
    let (code, out) = run_eelc(&["history", empty.to_str().unwrap()]);
    assert_eq!(code, 2, "{out}");
    assert_eq!(std::fs::metadata(&empty).unwrap().len(), 0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_100_variable_run_records_compactly() {
    let model = format!(
        "{}/tests/optim_hard/rosenbrock100.eel",
        env!("CARGO_MANIFEST_DIR")
    );
    let dir = tmp("size");
    let db = dir.join("r.db");
    let (code, out) = run_eelc(&[
        "optimize",
        &model,
        "--quiet",
        "--record",
        db.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    let n = rows(&db).len();
    assert!(n > 100, "{n} iterates");
    // Checkpoint (one 100x100 matrix, 80 kB) and ~1 kB per iterate; limit 3 MB.
    let size = std::fs::metadata(&db).unwrap().len()
        + std::fs::metadata(dir.join("r.db-wal")).map_or(0, |m| m.len());
    assert!(size < 3_000_000, "{size} bytes for {n} iterates");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_json_and_the_database_report_the_same_final_figures() {
    let model = format!("{}/tests/optim/hs100.eel", env!("CARGO_MANIFEST_DIR"));
    let dir = tmp("agree");
    for optimizer in ["sqp", "slsqp"] {
        let db = dir.join(format!("{optimizer}.db"));
        let out = eelc()
            .args([
                "optimize",
                &model,
                "--optimizer",
                optimizer,
                "--quiet",
                "--json",
                "--record",
                db.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let h = eel::history::History::open(&db).unwrap();
        let run = h.runs().unwrap().pop().unwrap();
        let last = h.iterates(run.id).unwrap().pop().unwrap();
        assert_eq!(run.status, v["status"].as_str().unwrap());
        assert_eq!(last.iteration as u64, v["iterations"].as_u64().unwrap());
        assert_eq!(last.optimality, v["optimality"].as_f64().unwrap());
        assert_eq!(last.feasibility, v["feasibility"].as_f64().unwrap());
        // The converged point meets the tolerances it is judged on.
        assert!(
            last.optimality <= 1e-8 && last.feasibility <= 1e-8,
            "{last:?}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
