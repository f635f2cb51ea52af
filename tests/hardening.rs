//! The command line on large, hostile or degenerate input (issue 22): each case ends with
//! a clear, located error or a success, never an abort, a panic or a hang. Inputs are
//! built so that the work is bounded (refusals happen before anything large is read or
//! allocated; the one solver case runs against its own small time budget).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `eelc` in `dir` with `args`: (exit code, stdout, stderr).
fn eelc_in(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_eelc"))
        .current_dir(dir)
        .args(args)
        .output()
        .expect("eelc runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A scratch directory for this test (removed first if left over).
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("eel-hardening-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `text` to `dir/name` and runs `eelc ARGS... FILE` there.
fn eelc_on(dir: &Path, name: &str, text: &[u8], args: &[&str]) -> (i32, String, String) {
    std::fs::write(dir.join(name), text).unwrap();
    let mut a: Vec<&str> = args.to_vec();
    a.push(name);
    eelc_in(dir, &a)
}

#[test]
fn oversized_shapes_are_errors_at_the_declaration() {
    let d = scratch("shapes");
    let (code, _, err) = eelc_on(
        &d,
        "big.eel",
        b"param x[1000000000] = 0\nreport x\n",
        &["check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("`x` has shape [1000000000]"), "{err}");
    assert!(err.contains("big.eel:1:23"), "{err}");
    let (code, _, err) = eelc_on(&d, "l.eel", b"param L[100000, 100000] = 2\n", &["check"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("over the limit of 134217728"), "{err}");
    // The limit is a setting.
    let (code, _, err) = eelc_on(
        &d,
        "small.eel",
        b"param x[100] = 0\nreport x\n",
        &["--max-elements", "10", "check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("over the limit of 10"), "{err}");
    let (code, _, err) = eelc_on(&d, "small.eel", b"param x[100] = 0\nreport x\n", &["check"]);
    assert_eq!(code, 0, "{err}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn devices_are_refused_as_sources_and_meshes() {
    let d = scratch("devices");
    let (code, _, err) = eelc_on(&d, "u.eel", b"use \"/dev/zero\"\n", &["check"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("cannot read `/dev/zero`: it is not a regular file"),
        "{err}"
    );
    let (code, _, err) = eelc_on(&d, "u.eel", b"use \".\"\n", &["check"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("it is a directory"), "{err}");
    let (code, _, err) = eelc_on(
        &d,
        "m.eel",
        b"use fem\nlet X = fem.nodes(mesh = \"/dev/zero\")\nreport X\n",
        &["check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("`/dev/zero`: it is not a regular file"),
        "{err}"
    );
    assert!(err.contains("m.eel:2:9"), "{err}");
    let (code, _, err) = eelc_in(&d, &["check", "/dev/zero"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("not a regular file"), "{err}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn invalid_utf8_is_located_and_a_bom_is_accepted() {
    let d = scratch("utf8");
    let (code, _, err) = eelc_on(&d, "bad.eel", b"let x = 1\nlet y = \xff\n", &["check"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("invalid UTF-8 at byte 18"), "{err}");
    assert!(err.contains("bad.eel:2:9"), "{err}");
    let (code, out, err) = eelc_on(&d, "bom.eel", b"\xEF\xBB\xBFreport 2\n", &["run"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("= 2"), "{out}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn nan_is_blamed_on_its_source() {
    let d = scratch("nan");
    let text = b"let n = -4\nlet y = sqrt(n)\nlet z = y + 1\nreport z\n";
    let (code, _, err) = eelc_on(&d, "nan.eel", text, &["run"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("warning: this constant expression evaluates to NaN"),
        "{err}"
    );
    assert!(err.contains("nan.eel:2:9"), "{err}");
    let (code, _, err) = eelc_on(&d, "nan.eel", text, &["run", "--trace-nan"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("nan.eel:2:9"), "{err}");
    assert!(err.contains("error: --trace-nan"), "{err}");
    for (text, what) in [
        (
            &b"design x = 1 in [0/0, 0/0]\nminimize x\n"[..],
            "a bound is NaN",
        ),
        (
            b"design x = 0/0 in [0, 2]\nminimize x\n",
            "the initial value of `x` is NaN",
        ),
        (
            b"design x = 1 in [0, 2] scale 0\nminimize x\n",
            "a scale factor must be finite and nonzero",
        ),
    ] {
        let (code, _, err) = eelc_on(&d, "b.eel", text, &["check"]);
        assert_eq!(code, 2, "{err}");
        assert!(err.contains(what), "{err}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn deep_and_long_expressions_end_in_a_result_or_a_located_error() {
    let d = scratch("deep");
    let text = format!("let x = {}1{}\n", "(".repeat(100_000), ")".repeat(100_000));
    let (code, _, err) = eelc_on(&d, "p.eel", text.as_bytes(), &["check"]);
    assert_eq!(code, 2, "{}", &err[..err.len().min(2000)]);
    assert!(err.contains("expression nested deeper than 256 levels"));
    assert!(err.contains("p.eel:1:265"));
    let text = format!("let x = 1{}\nreport x\n", "+1".repeat(99_999));
    let (code, out, err) = eelc_on(&d, "s.eel", text.as_bytes(), &["run"]);
    assert_eq!(code, 0, "{}", &err[..err.len().min(2000)]);
    assert!(out.contains("x = 1.0000000000e5"), "{out}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn fem_paths_resolve_against_the_model_file_from_any_working_directory() {
    let d = scratch("paths");
    let file = root().join("models/fem/calibration.eel");
    let (code, _, err) = eelc_in(&d, &["check", file.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// The actuator module at p = 1e8 Pa (far past what the silicone takes): the solve gives
/// up within its time budget (here 3 s; 60 s by default) with a located message and the
/// residual history, instead of running for many minutes.
#[test]
fn an_impossible_fem_solve_fails_within_its_budget() {
    let d = scratch("budget");
    let model = std::fs::read_to_string(root().join("models/fem/actuator_module.eel")).unwrap();
    let mesh = root().join("models/eel/data/actuator_module.msh");
    let model = model
        .replace(
            "\"../eel/data/actuator_module.msh\"",
            &format!("\"{}\"", mesh.display()),
        )
        .replace("steps = 2)", "steps = 2, max_seconds = 3)");
    assert!(model.contains("max_seconds = 3"));
    let (code, _, err) = eelc_on(&d, "act.eel", model.as_bytes(), &["run", "--set", "p=1e8"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("act.eel:20:"), "{err}");
    assert!(
        err.contains("max_seconds")
            || err.contains("did not converge")
            || err.contains("max_total"),
        "{err}"
    );
    assert!(err.contains("residual history"), "{err}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn collapsed_and_device_volumes_name_their_file() {
    use eel::stdlib::geometry::load_volume;
    let d = scratch("volume");
    let text =
        std::fs::read_to_string(root().join("models/eel/data/baseline_volume.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Flatten the body onto z = 0: a surface, not a volume.
    let cp = v["control_points"].as_array_mut().unwrap();
    for (i, x) in cp.iter_mut().enumerate() {
        if let Some(row) = x.as_array_mut() {
            row[2] = serde_json::json!(0.0);
        } else if i % 3 == 2 {
            *x = serde_json::json!(0.0);
        }
    }
    let flat = d.join("flat.json");
    std::fs::write(&flat, v.to_string()).unwrap();
    let e = load_volume(&flat).unwrap_err().to_string();
    assert!(e.contains(&format!("`{}`", flat.display())), "{e}");
    assert!(e.contains("collapsed"), "{e}");
    assert!(e.contains("along z"), "{e}");
    let e = load_volume(Path::new("/dev/zero")).unwrap_err().to_string();
    assert!(e.contains("`/dev/zero`: it is not a regular file"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// An implicit `solve` that cannot converge ends with its residual history: at its
/// iteration cap, and at its wall-clock budget (`max_seconds`) when the cap is far away
/// (a fixed-point iteration that oscillates between 0 and 1 for ever).
#[test]
fn implicit_solves_stop_at_their_caps_with_the_residual_history() {
    let d = scratch("implicit_budget");
    let cap = "design p = 1 in [0, 2]\n\
               let s = solve x = 0 such that { x == 1 - x + 0 * p } using gauss_seidel(max_iter = 20)\n\
               minimize s\n";
    let (code, _, err) = eelc_on(&d, "cap.eel", cap.as_bytes(), &["run"]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("cap.eel:2:"), "{err}");
    assert!(
        err.contains("gauss_seidel did not converge: after 20 iteration(s)")
            && err.contains("residual norm per iteration: (9 earlier omitted) 9: 1.000e0"),
        "{err}"
    );
    let budget = cap.replace("max_iter = 20", "max_iter = 100000000, max_seconds = 0.5");
    let t = std::time::Instant::now();
    let (code, _, err) = eelc_on(&d, "budget.eel", budget.as_bytes(), &["run"]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("past its budget of 0.5 s, max_seconds"),
        "{err}"
    );
    assert!(t.elapsed().as_secs_f64() < 30.0, "{:?}", t.elapsed());
    let bad = cap.replace("max_iter = 20", "max_seconds = 0");
    let (code, _, err) = eelc_on(&d, "bad.eel", bad.as_bytes(), &["check"]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("`max_seconds` must be a positive number of seconds"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
