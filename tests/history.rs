//! Recording and resuming: a run killed mid-way (SIGKILL) is resumed from its last
//! committed iterate and reaches the same optimum along the same iterates as an
//! uninterrupted run; every iterate is in the database; `eelc history` prints and
//! exports it.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn eelc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eelc"))
}

fn rows(db: &std::path::Path) -> Vec<(usize, f64)> {
    let h = eel::history::History::open(db).unwrap();
    let runs = h.runs().unwrap();
    let Some(r) = runs.last() else { return vec![] };
    h.iterates(r.id)
        .unwrap()
        .iter()
        .map(|r| (r.iteration, r.f))
        .collect()
}

#[test]
fn a_killed_run_resumes_to_the_same_optimum() {
    let model = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("eel-history-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let full = dir.join("full.db");
    let killed = dir.join("killed.db");

    // The reference: an uninterrupted recorded run.
    let out = eelc()
        .args([
            "optimize",
            &model,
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
    for ((i, f), (j, g)) in after.iter().zip(&reference) {
        assert_eq!(i, j);
        assert!((f - g).abs() <= 1e-12 * g.abs(), "iterate {i}: {f} vs {g}");
    }
    let h = eel::history::History::open(&killed).unwrap();
    assert_eq!(h.runs().unwrap().last().unwrap().status, "converged");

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
