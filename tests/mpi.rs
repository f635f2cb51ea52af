//! The `mpi` feature (built only with `--features mpi`; needs the system's MPI and
//! `mpirun`): `mpirun -n 2 eelc sweep` writes the same database rows as a single-process
//! sweep (every column but the wall time), and `mpirun -n 2 eelc optimize --starts 4`
//! prints the same JSON as a single process.
#![cfg(feature = "mpi")]

use std::path::Path;
use std::process::Command;

const MODEL: &str = "param a = 1 [m]
param b = 2
design x = 1.5 [m] in [0, 3]
design y = 0.5 in [-1, 1]
let d = x - a
minimize (d / 1 [m])^2 + b * y^2 + 0.1 * sin(5 * x / 1 [m])
subject to x / 1 [m] + y <= 4
report d
";

fn mpirun(n: &str) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "--allow-run-as-root", "-n", n])
        .arg(env!("CARGO_BIN_EXE_eelc"));
    c
}

/// Every column of every sweep point but the wall time, as text.
fn rows(db: &Path) -> Vec<String> {
    let h = eel::history::History::open(db).unwrap();
    let sweeps = h.sweeps().unwrap();
    assert_eq!(sweeps.len(), 1);
    h.sweep_rows(sweeps[0].id)
        .unwrap()
        .into_iter()
        .map(|mut r| {
            r.result.wall_time = 0.0;
            format!("{:?} {:?} {:?}", r.coords, r.settings, r.result)
        })
        .collect()
}

#[test]
fn an_mpi_sweep_writes_the_single_process_database() {
    let d = std::env::temp_dir().join(format!("eel-mpi-sweep-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let m = d.join("m.eel");
    std::fs::write(&m, MODEL).unwrap();
    let args = |db: &Path| {
        vec![
            "sweep".to_string(),
            m.display().to_string(),
            "--quiet".into(),
            "--over".into(),
            "a=0:3:4".into(),
            "--over".into(),
            "b=1,2".into(),
            "--optimize".into(),
            "--grad".into(),
            "--threads".into(),
            "1".into(),
            "--record".into(),
            db.display().to_string(),
        ]
    };
    let single = d.join("single.db");
    let out = Command::new(env!("CARGO_BIN_EXE_eelc"))
        .args(args(&single))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ranks = d.join("ranks.db");
    let out = mpirun("2").args(args(&ranks)).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (rows(&single), rows(&ranks));
    assert_eq!(a.len(), 8);
    assert_eq!(a, b);
    // Only rank 0 wrote: one sweep, and the output printed once.
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.matches("8 point(s), 0 failed").count(), 1, "{text}");

    // Failing points (x = 5 is outside x's bounds) are results like the others: every
    // rank goes on, and the rows still equal a single process's.
    let failing = |db: &Path| {
        let mut a = args(db);
        a.extend(["--over".to_string(), "x=1,5".to_string()]);
        a
    };
    let (s2, r2) = (d.join("single2.db"), d.join("ranks2.db"));
    let one = Command::new(env!("CARGO_BIN_EXE_eelc"))
        .args(failing(&s2))
        .output()
        .unwrap();
    let two = mpirun("2").args(failing(&r2)).output().unwrap();
    assert_eq!(one.status.code(), Some(1));
    assert_eq!(
        two.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&two.stderr)
    );
    let (a, b) = (rows(&s2), rows(&r2));
    assert_eq!(a.len(), 16);
    assert_eq!(
        a.iter()
            .filter(|r| r.contains("outside its bounds"))
            .count(),
        8
    );
    assert_eq!(a, b);
}

#[test]
fn mpi_starts_give_the_single_process_optimum() {
    let d = std::env::temp_dir().join(format!("eel-mpi-starts-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let m = d.join("m.eel");
    std::fs::write(&m, MODEL).unwrap();
    let args = [
        "optimize",
        m.to_str().unwrap(),
        "--starts",
        "4",
        "--json",
        "--threads",
        "1",
    ];
    let single = Command::new(env!("CARGO_BIN_EXE_eelc"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        single.status.success(),
        "{}",
        String::from_utf8_lossy(&single.stderr)
    );
    let ranks = mpirun("2").args(args).output().unwrap();
    assert!(
        ranks.status.success(),
        "{}",
        String::from_utf8_lossy(&ranks.stderr)
    );
    let a: serde_json::Value = serde_json::from_slice(&single.stdout).unwrap();
    let b: serde_json::Value = serde_json::from_slice(&ranks.stdout).unwrap();
    assert_eq!(a["starts"].as_array().unwrap().len(), 4);
    assert_eq!(a, b);
}
