//! `eelc sweep`: grids and lists over parameters and designs, Latin hypercubes; every
//! point recorded in SQLite; a sweep killed with SIGKILL continues with the points it
//! lacks and recomputes none it has; failed points are recorded with their error and the
//! sweep goes on; CSV, SVG line plots and heat maps (ticked, labelled axes), `--json`;
//! `eelc history --sweep` reads a sweep back. Also: `eelc history --svg` draws ticked,
//! labelled axes.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const MODEL: &str = "param a = 1 [m]
param b = 2
design x = 1.5 [m] in [0, 3]
design y = 0.5 in [-1, 1]
let d = x - a
minimize (d / 1 [m])^2 + b * y^2
subject to x / 1 [m] + y <= 4
report d
";

fn eelc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_eelc"))
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("eel-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("m.eel"), MODEL).unwrap();
    d
}

/// The texts of an SVG (titles, tick labels, legends).
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..];
            Some(body[..body.find("</text>")?].trim().to_string())
        })
        .collect()
}

fn has(svg: &str, text: &str) -> bool {
    texts(svg).iter().any(|t| t == text)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Every recorded point of the last sweep: (point, status, objective bits, wall time).
fn points(db: &Path) -> Vec<(usize, String, Option<u64>, f64)> {
    let Ok(h) = eel::history::History::open(db) else {
        return vec![];
    };
    let Ok(sw) = h.sweeps() else { return vec![] };
    let Some(last) = sw.last() else {
        return vec![];
    };
    h.sweep_rows(last.id)
        .unwrap_or_default()
        .into_iter()
        .map(|r| {
            (
                r.result.point,
                r.result.status,
                r.result.objective.map(f64::to_bits),
                r.result.wall_time,
            )
        })
        .collect()
}

#[test]
fn a_grid_sweep_records_every_point_and_exports_csv_and_a_line_plot() {
    let d = dir("grid");
    let (db, csv, svg) = (d.join("s.db"), d.join("s.csv"), d.join("s.svg"));
    let out = eelc()
        .args(["sweep", s(&d.join("m.eel")), "--over", "a=0:2:5", "--quiet"])
        .args(["--record", s(&db), "--csv", s(&csv), "--svg", s(&svg)])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("5 point(s), 0 failed; sweep 1 in"), "{text}");
    let p = points(&db);
    assert_eq!(p.len(), 5);
    // a = 0, 0.5, 1, 1.5, 2 [m]; x = 1.5, y = 0.5: (1.5 - a)^2 + 2 * 0.25.
    for (k, (_, status, f, _)) in p.iter().enumerate() {
        assert_eq!(status, "ok");
        let a = 0.5 * k as f64;
        let want = (1.5 - a) * (1.5 - a) + 0.5;
        assert!((f64::from_bits(f.unwrap()) - want).abs() < 1e-12);
    }
    let csv = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 6, "{csv}");
    assert!(lines[0].starts_with("point,a,status,objective"), "{csv}");
    assert!(lines[0].contains("report d") && lines[0].contains("design x"));
    assert!(lines[1].starts_with("0,0,ok,2.75,"), "{csv}");
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(svg.starts_with("<svg"), "{svg}");
    // Axis titles and tick labels.
    assert!(has(&svg, "a") && has(&svg, "objective"), "{svg}");
    assert!(has(&svg, "0.5") && has(&svg, "1.5"), "{svg}");

    // `eelc history --sweep` reads it back and exports the same CSV.
    let csv2 = d.join("again.csv");
    let out = eelc()
        .args(["history", s(&db), "--sweep", "--csv", s(&csv2)])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("sweep 1 of") && text.contains("5 of 5 point(s)"),
        "{text}"
    );
    assert_eq!(std::fs::read_to_string(&csv2).unwrap(), csv);
}

#[test]
fn two_axes_make_a_heat_map_and_failed_points_are_recorded() {
    let d = dir("heat");
    let (db, svg) = (d.join("s.db"), d.join("h.svg"));
    // x = 5 is outside x's bounds: those points fail, the others are computed.
    let out = eelc()
        .args(["sweep", s(&d.join("m.eel")), "--quiet", "--json"])
        .args(["--over", "x=0.5,5,2.5", "--over", "b=1:3:3"])
        .args(["--record", s(&db), "--svg", s(&svg), "--plot", "d"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "failed points exit 1");
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["points"], 9);
    assert_eq!(doc["failed"], 3);
    assert_eq!(doc["coords"], serde_json::json!(["x", "b"]));
    let results = doc["results"].as_array().unwrap();
    assert_eq!(results.len(), 9);
    let bad = &results[3]; // x = 5, b = 1
    assert_eq!(bad["status"], "failed");
    assert!(
        bad["error"]
            .as_str()
            .unwrap()
            .contains("outside its bounds"),
        "{bad}"
    );
    assert_eq!(results[8]["set"], serde_json::json!(["x=2.5", "b=3"]));
    assert_eq!(results[8]["reports"]["d"], serde_json::json!([1.5]));
    let p = points(&db);
    assert_eq!(p.len(), 9);
    assert_eq!(p.iter().filter(|r| r.1 == "failed").count(), 3);
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(has(&svg, "x") && has(&svg, "b") && has(&svg, "d"), "{svg}");
    assert!(
        !texts(&svg).iter().any(|t| t.contains("e-17")),
        "a rounded zero tick"
    );
    assert!(
        svg.matches("<rect").count() >= 9 + 64,
        "cells and colour bar"
    );
}

#[test]
fn a_killed_sweep_resumes_without_recomputing_finished_points() {
    let d = dir("kill");
    let (full, killed) = (d.join("full.db"), d.join("killed.db"));
    let model = d.join("m.eel");
    let args = ["--over", "a=0:3:8", "--grad", "--threads", "1"];
    let out = eelc()
        .args(["sweep", s(&model), "--quiet", "--record", s(&full)])
        .args(args)
        .output()
        .unwrap();
    assert!(out.status.success());
    let reference = points(&full);
    assert_eq!(reference.len(), 8);

    let mut child = eelc()
        .args(["sweep", s(&model), "--quiet", "--record", s(&killed)])
        .args(args)
        .env("EEL_TEST_POINT_DELAY_MS", "400")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !(killed.exists() && points(&killed).len() >= 2) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the sweep never recorded two points"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = points(&killed);
    assert!(before.len() >= 2 && before.len() < 8, "{before:?}");

    let out = eelc()
        .args(["sweep", s(&model), "--verbose", "--record", s(&killed)])
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "resuming sweep 1: {} of 8 points recorded, computing {}",
            before.len(),
            8 - before.len()
        )),
        "{err}"
    );
    // Only the missing points were computed (one progress line each).
    assert_eq!(
        err.lines().filter(|l| l.starts_with("point ")).count(),
        8 - before.len(),
        "{err}"
    );
    let after = points(&killed);
    assert_eq!(after.len(), 8);
    // The points recorded before the kill are untouched (same wall time, bit for bit).
    for b in &before {
        let a = after.iter().find(|a| a.0 == b.0).unwrap();
        assert_eq!(a.3.to_bits(), b.3.to_bits(), "point {} recomputed", b.0);
    }
    // The same values as the uninterrupted sweep.
    let values = |v: &[(usize, String, Option<u64>, f64)]| -> Vec<(usize, String, Option<u64>)> {
        v.iter().map(|r| (r.0, r.1.clone(), r.2)).collect()
    };
    assert_eq!(values(&after), values(&reference));
    // The gradients were recorded.
    let h = eel::history::History::open(&killed).unwrap();
    let rows = h.sweep_rows(1).unwrap();
    assert!(
        rows.iter()
            .all(|r| r.result.gradient.as_ref().unwrap().len() == 2 + 2)
    );
    // A finished sweep run again computes nothing.
    let out = eelc()
        .args(["sweep", s(&model), "--verbose", "--record", s(&killed)])
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("8 of 8 points recorded, computing 0"), "{err}");
}

#[test]
fn latin_hypercube_points_lie_within_the_bounds_and_optimize_converges() {
    let d = dir("lhs");
    let run = |seed: &str| {
        let out = eelc()
            .args(["sweep", s(&d.join("m.eel")), "--quiet", "--json"])
            .args(["--lhs", "4", "--seed", seed, "--optimize"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let doc = run("7");
    assert_eq!(doc["coords"], serde_json::json!(["x", "y"]));
    for r in doc["results"].as_array().unwrap() {
        let c = r["coords"].as_array().unwrap();
        let (x, y) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
        assert!((0.0..=3.0).contains(&x) && (-1.0..=1.0).contains(&y));
        assert_eq!(r["status"], "converged");
        assert!((r["design"]["x"][0].as_f64().unwrap() - 1.0).abs() < 1e-6);
    }
    assert_eq!(run("7")["results"], doc["results"], "seeded: reproducible");
    assert_ne!(
        run("8")["results"][0]["coords"],
        doc["results"][0]["coords"]
    );
}

#[test]
fn bad_studies_are_clear_errors() {
    let d = dir("bad");
    let m = d.join("m.eel");
    for (args, msg) in [
        (vec!["--over", "a=1:2"], "a range is START:STOP:COUNT"),
        (
            vec!["--over", "a=1:2:0"],
            "COUNT must be between 1 and 1000000",
        ),
        (vec!["--over", "a=1,x"], "`x` is not a number"),
        (
            vec!["--over", "q=1,2"],
            "no parameter or design variable `q`",
        ),
        (vec!["--over", "a"], "expected NAME=START:STOP:COUNT"),
        (vec![], "nothing to sweep"),
        (
            vec!["--over", "a=0:1:1001", "--over", "b=0:1:1001"],
            "at most 1000000",
        ),
    ] {
        let out = eelc()
            .args(["sweep", s(&m), "--quiet"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(msg), "{args:?}: {err}");
    }
    // A plot of an unknown quantity names the candidates.
    let out = eelc()
        .args(["sweep", s(&m), "--quiet", "--over", "a=0,1"])
        .args(["--svg", s(&d.join("p.svg")), "--plot", "zz"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no objective, report or constraint `zz`"),
        "{err}"
    );
}

#[test]
fn history_svg_has_ticked_labelled_axes() {
    let d = dir("hist");
    let (db, svg) = (d.join("h.db"), d.join("h.svg"));
    let out = eelc()
        .args([
            "optimize",
            s(&d.join("m.eel")),
            "--quiet",
            "--record",
            s(&db),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let out = eelc()
        .args(["history", s(&db), "--svg", s(&svg)])
        .output()
        .unwrap();
    assert!(out.status.success());
    let svg = std::fs::read_to_string(&svg).unwrap();
    for title in [
        "iteration",
        "objective (scaled)",
        "scaled measure (log)",
        "optimality",
        "feasibility",
    ] {
        assert!(has(&svg, title), "{title} missing");
    }
    // Tick labels: iteration numbers and powers of ten on the log axis.
    assert!(has(&svg, "0") && has(&svg, "1") && has(&svg, "2"), "{svg}");
    assert!(has(&svg, "1e-8") && has(&svg, "0.01"), "log ticks: {svg}");
}

#[test]
fn axes_parse_and_results_travel_bit_exact() {
    use eel::sweep::{Axis, PointResult, decode, encode};
    let a = Axis::parse("frequency=0.5:2:4").unwrap();
    assert_eq!(a.name, "frequency");
    assert_eq!(a.values, vec![0.5, 1.0, 1.5, 2.0]);
    assert_eq!(Axis::parse("p = 1e3, 2e3").unwrap().values, vec![1e3, 2e3]);
    assert_eq!(Axis::parse("p=3:3:1").unwrap().values, vec![3.0]);
    assert!(Axis::parse("p=1:2:1").is_err());
    assert!(Axis::parse("p=inf").is_err());
    let r = PointResult {
        point: 3,
        status: "failed".into(),
        error: Some("no".into()),
        objective: Some(f64::NAN),
        constraints: vec![f64::INFINITY, -0.0, 1.0 / 3.0],
        gradient: Some(vec![f64::MIN_POSITIVE]),
        ..PointResult::default()
    };
    let back = decode(&encode(&r)).unwrap();
    assert_eq!(
        back.objective.map(f64::to_bits),
        r.objective.map(f64::to_bits)
    );
    assert_eq!(
        back.constraints
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>(),
        r.constraints
            .iter()
            .map(|v| v.to_bits())
            .collect::<Vec<_>>()
    );
    assert_eq!(back.gradient, r.gradient);
    assert_eq!(back.error, r.error);
    assert!(decode(b"not a result").is_none());
}
