//! The `eelc` binary: operator listing, JSON output, exit codes for bad input.

use std::process::Command;

fn eelc(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_eelc"))
        .args(args)
        .output()
        .expect("eelc runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn lists_and_describes_operators() {
    let (code, out, _) = eelc(&["ops"]);
    assert_eq!(code, 0);
    for name in [
        "matmul(a, b)",
        "solve(A, b)",
        "sum(x) [axes: list of integers = [], keepdims: boolean = false]",
        "concat(x... (at least 1)) [axis: integer = 0]",
    ] {
        assert!(out.contains(name), "missing {name} in\n{out}");
    }
    let (code, out, _) = eelc(&["ops", "linspace", "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).expect("valid JSON");
    assert_eq!(v[0]["name"], "linspace");
    assert_eq!(v[0]["attributes"][2]["name"], "num");
    assert_eq!(v[0]["attributes"][2]["default"], "50");
}

#[test]
fn unknown_operators_exit_with_2_and_a_suggestion() {
    let (code, _, err) = eelc(&["ops", "matmull"]);
    assert_eq!(code, 2);
    assert_eq!(
        err.trim(),
        "error: unknown operator `matmull` (did you mean `matmul`?)"
    );
    let (code, _, _) = eelc(&["no-such-command"]);
    assert_eq!(code, 2, "clap reports usage errors with exit code 2");
}

fn model(name: &str) -> String {
    format!("{}/models/examples/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn check_run_and_grad_on_an_example() {
    let (code, out, _) = eelc(&["check", &model("tie_rod.eel")]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains(
            "ok — 1 design variable(s), 5 parameter(s), an objective, 2 constraint(s), 4 report(s)"
        ),
        "{out}"
    );

    let (code, out, _) = eelc(&["run", &model("tie_rod.eel")]);
    assert_eq!(code, 0);
    assert!(out.contains("mass = 1.2723450247e0 [kg]"), "{out}");
    assert!(out.contains("stress = 3.8197186342e7 [Pa]"), "{out}");

    // A bare number is read in the unit the parameter was written in (kN here).
    let (code, out, _) = eelc(&["run", &model("tie_rod.eel"), "--set", "load=24", "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let stress = &v["reports"][2]["value"];
    assert_eq!(stress["unit"], "Pa");
    assert_eq!(stress["shape"], serde_json::json!([]));
    let s = stress["value"][0].as_f64().unwrap();
    assert!((s - 2.0 * 3.8197186342e7).abs() < 1e-3 * s, "{s}");
    let (code, _, err) = eelc(&["run", &model("tie_rod.eel"), "--set", "load=3 [m]"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("`load` is in [N], the value is in [m]"),
        "{err}"
    );
    let (code, _, err) = eelc(&["run", &model("tie_rod.eel"), "--set", "lod=3"]);
    assert_eq!(code, 2);
    assert!(err.contains("did you mean `load`?"), "{err}");

    let (code, out, _) = eelc(&["grad", &model("rosenbrock.eel"), "--check"]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("d/dx = [4] -2.156000e2 7.920000e2 -6.556000e2 -8.800000e1"),
        "{out}"
    );
    assert!(out.contains("check: worst relative error"), "{out}");
    let (code, out, _) = eelc(&["grad", &model("paraboloid.eel"), "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["objective"]["gradient"][0]["design"], "x");
    assert_eq!(
        v["objective"]["gradient"][0]["value"]["value"][0].as_f64(),
        Some(-4.0)
    );
    assert_eq!(v["objective"]["gradient"][0]["value"]["unit"], "1");
    let (code, out, _) = eelc(&["grad", &model("tie_rod.eel"), "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["objective"]["value"]["unit"], "kg");
    assert_eq!(v["objective"]["gradient"][0]["value"]["unit"], "kg/m");
    assert_eq!(v["constraints"][0]["value"]["unit"], "Pa");
    assert_eq!(
        v["constraints"][0]["jacobian"][0]["value"]["unit"],
        "kg/(m^2*s^2)"
    );
}

#[test]
fn bad_models_exit_with_2_and_rustc_style_diagnostics() {
    let dir = std::env::temp_dir().join(format!("eelc-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("bad.eel");
    std::fs::write(
        &f,
        "param L = 2 [m]\nparam t = 3 [s]\nlet x = L + t\nreport x\n",
    )
    .unwrap();
    let (code, _, err) = eelc(&["check", f.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(
        err.contains("error: unit mismatch: cannot add quantities of different units"),
        "{err}"
    );
    assert!(err.contains("bad.eel:3:9"), "{err}");
    assert!(
        err.contains("this is [m]") && err.contains("this is [s]"),
        "{err}"
    );
    let (code, _, err) = eelc(&["check", dir.join("missing.eel").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("cannot read"), "{err}");
    // A NaN at run time names the .eel line with --trace-nan, and exits with 1.
    std::fs::write(&f, "param a = -1\nlet b = sqrt(a)\nreport b\n").unwrap();
    let (code, _, err) = eelc(&["run", f.to_str().unwrap(), "--trace-nan"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("sqrt produced NaN") && err.contains("bad.eel:2:9"),
        "{err}"
    );
    // Inside a loop body: the step and the body's line.
    std::fs::write(
        &f,
        "param p = 1\nlet s = scan k in range(5) with x = 1 {\n    next x = x + sqrt(p - k)\n}\nreport s.x\n",
    )
    .unwrap();
    let (code, _, err) = eelc(&["run", f.to_str().unwrap(), "--trace-nan"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("loop body failed at step 2: sqrt produced NaN")
            && err.contains("bad.eel:3:18"),
        "{err}"
    );
    // A solve that cannot converge names its method, iterations and residual.
    std::fs::write(
        &f,
        "param p = 0\nlet x = solve x = 0.5 such that {\n    x^2 + 1 == p\n}\nreport x\n",
    )
    .unwrap();
    let (code, _, err) = eelc(&["run", f.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(
        err.contains("solve: newton did not converge") && err.contains("bad.eel:2:9"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn grad_check_passes_on_every_example_model() {
    let dir = format!("{}/models/examples", env!("CARGO_MANIFEST_DIR"));
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "eel") {
            continue;
        }
        let (code, out, err) = eelc(&["grad", p.to_str().unwrap(), "--check", "--tol", "1e-6"]);
        assert_eq!(code, 0, "{}: {out}{err}", p.display());
        assert!(out.contains("check: worst relative error"), "{out}");
        n += 1;
    }
    assert!(n >= 4);
}

#[test]
fn grad_step_and_bench() {
    let tie = model("tie_rod.eel");
    // --step reaches the check (reported in the JSON) and must be positive.
    let (code, out, err) = eelc(&["grad", &tie, "--check", "--step", "1e-5", "--json"]);
    assert_eq!(code, 0, "{out}{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["check"]["step"], 1e-5);
    assert!(v["check"]["fd_error"].as_f64().unwrap() <= 1e-5, "{out}");
    let (code, _, err) = eelc(&["grad", &tie, "--check", "--step", "0"]);
    assert_eq!(code, 2);
    assert!(err.contains("`--step` must be a positive number"), "{err}");
    // bench: timings of the evaluation and the gradient and their ratio.
    let (code, out, err) = eelc(&["bench", &tie, "--repeat", "2", "--json"]);
    assert_eq!(code, 0, "{out}{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["repeat"], 2);
    assert!(v["warmups"].as_u64().unwrap() >= 1, "{out}");
    assert_eq!(v["evaluations"].as_array().unwrap().len(), 2);
    let (e, g) = (
        v["evaluation_seconds"].as_f64().unwrap(),
        v["gradient_seconds"].as_f64().unwrap(),
    );
    assert!(e > 0.0 && g > 0.0);
    assert!((v["ratio"].as_f64().unwrap() - g / e).abs() <= 1e-12 * (g / e));
    let (code, out, _) = eelc(&["bench", &tie, "--repeat", "1", "--warmup", "0"]);
    assert_eq!(code, 0);
    assert!(out.contains("gradient / evaluation = "), "{out}");
    assert!(out.contains("1 repetitions after 1 untimed"), "{out}");
    let (code, _, err) = eelc(&["bench", &tie, "--warmup", "inf"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("`--warmup` must be a number of seconds >= 0"),
        "{err}"
    );
}

/// `--function-precision` (the least noise floor of SQP's line search) is accepted and a
/// coarse one still reaches HS071's optimum; a malformed value is refused.
#[test]
fn optimize_takes_a_function_precision() {
    let hs071 = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let (code, out, _) = eelc(&[
        "optimize",
        &hs071,
        "--function-precision",
        "1e-10",
        "--json",
    ]);
    assert_eq!(code, 0, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "converged");
    let f = v["objective"]["value"]["value"][0].as_f64().unwrap();
    assert!((f - 17.014_017_3).abs() < 1e-6 * 17.0, "{f}");
    let (code, _, err) = eelc(&["optimize", &hs071, "--function-precision", "tiny"]);
    assert_ne!(code, 0);
    assert!(err.contains("--function-precision"), "{err}");
}

#[test]
fn optimize_solves_a_model_and_refuses_unbounded_designs() {
    let hs071 = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    for opt in ["sqp", "slsqp"] {
        let (code, out, _) = eelc(&["optimize", &hs071, "--optimizer", opt, "--quiet", "--json"]);
        assert_eq!(code, 0, "{opt}: {out}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["status"], "converged");
        let f = v["objective"]["value"]["value"][0].as_f64().unwrap();
        assert!((f - 17.014_017_3).abs() < 1e-6 * 17.0, "{opt}: {f}");
    }
    let (code, out, err) = eelc(&["optimize", &model("tie_rod.eel")]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.starts_with("status: converged"), "{out}");
    assert!(
        err.is_empty(),
        "no progress when stderr is not a terminal: {err}"
    );
    let (code, _, err) = eelc(&["optimize", &model("tie_rod.eel"), "--verbose"]);
    assert_eq!(code, 0);
    assert!(
        err.contains("iter    0"),
        "one line per iteration with --verbose: {err}"
    );
    let dir = std::env::temp_dir().join(format!("eelc-opt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("free.eel");
    std::fs::write(&f, "design x = 1\nminimize (x - 2)^2\n").unwrap();
    let (code, _, err) = eelc(&["optimize", f.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("design variable `x` has no bounds"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn multi_start_reports_the_best_of_seeded_starts() {
    let hs071 = format!("{}/tests/optim/hs071.eel", env!("CARGO_MANIFEST_DIR"));
    let (code, out, err) = eelc(&["optimize", &hs071, "--starts", "4", "--json"]);
    assert_eq!(code, 0, "{out}{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["starts"].as_array().unwrap().len(), 4);
    let best = v["best"].as_u64().unwrap() as usize;
    let f = v["starts"][best]["f_scaled"].as_f64().unwrap();
    assert!((f - 17.014_017_3).abs() < 1e-6 * 17.0, "{f}");
    // Deterministic: the same starts give the same table.
    let (_, again, _) = eelc(&["optimize", &hs071, "--starts", "4", "--json"]);
    assert_eq!(out, again);
}

#[test]
fn infeasible_problems_and_partial_domains_give_statuses() {
    let dir = format!("{}/tests/optim_special", env!("CARGO_MANIFEST_DIR"));
    let (code, out, _) = eelc(&[
        "optimize",
        &format!("{dir}/infeasible.eel"),
        "--quiet",
        "--json",
    ]);
    assert_eq!(code, 1);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "infeasible");
    let (code, out, _) = eelc(&[
        "optimize",
        &format!("{dir}/partial_domain.eel"),
        "--quiet",
        "--json",
    ]);
    assert_eq!(code, 0, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "converged");
    assert!(v["failed_evaluations"].as_u64().unwrap() > 0, "{out}");
    let x = v["design"][0]["value"]["value"][0].as_f64().unwrap();
    // d/dx [(x - 3)^2 + (2 - x)^(-1/2)] = 0
    let g = 2.0 * (x - 3.0) + 0.5 * (2.0 - x).powf(-1.5);
    assert!(g.abs() < 1e-6, "x = {x}, gradient {g}");
}

#[test]
fn a_failed_solve_is_a_diagnostic_at_its_call() {
    let dir = std::env::temp_dir().join(format!("eelc-fail-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("unsupported.eel");
    std::fs::write(
        &file,
        "use beam\n\
         design a = 1 in [0, 2]\n\
         let nodes = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]\n\
         let loads = a * [[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]]\n\
         let u = beam.static(nodes, [1, 1, 1, 1, 1, 1], loads)\n\
         minimize sum(u)\n",
    )
    .unwrap();
    for cmd in ["run", "grad"] {
        let (code, _, err) = eelc(&[cmd, file.to_str().unwrap()]);
        assert_eq!(code, 1, "{cmd}: {err}");
        assert!(err.contains("not positive definite"), "{cmd}: {err}");
        // The failing call, underlined at its line and column.
        assert!(err.contains("unsupported.eel:5:9"), "{cmd}: {err}");
        assert!(err.contains("this call failed"), "{cmd}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn statuses_scaling_and_multi_start_honesty() {
    let root = env!("CARGO_MANIFEST_DIR");
    let scaled = format!("{root}/tests/optim_hard/badly_scaled.eel");
    // --verbose names the automatic scaling before the first iteration line.
    let (code, _, err) = eelc(&["optimize", &scaled, "--verbose"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.starts_with("automatic scaling: variables") && err.contains("2 of 2 scaled"),
        "{err}"
    );
    let (_, _, err) = eelc(&["optimize", &scaled, "--verbose", "--auto-scale", "off"]);
    assert!(err.starts_with("automatic scaling: off"), "{err}");
    // The text result carries the figures the status is judged on.
    let (_, out, _) = eelc(&["optimize", &scaled, "--quiet"]);
    assert!(
        out.contains("optimality") && out.contains("feasibility"),
        "{out}"
    );
    // An unbounded problem: no start converges, so none is best and the exit code is 1.
    let unbounded = format!("{root}/tests/optim_hard/unbounded.eel");
    let (code, out, _) = eelc(&["optimize", &unbounded, "--starts", "3", "--json"]);
    assert_eq!(code, 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["best"].is_null() && v["best_design"].is_null(), "{out}");
    assert_eq!(v["converged"], 0);
    for s in v["starts"].as_array().unwrap() {
        assert_ne!(s["status"], "converged", "{s}");
        assert!(
            s["start_point"].is_array() && s["feasibility"].is_number(),
            "{s}"
        );
    }
    let (code, out, _) = eelc(&["optimize", &unbounded, "--quiet", "--json"]);
    assert_eq!(code, 1);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "unbounded");
    // --starts 0 is an error.
    let (code, _, err) = eelc(&["optimize", &scaled, "--starts", "0"]);
    assert_eq!(code, 2, "{err}");
}

#[test]
fn set_moves_a_design_start_for_run_grad_bench_and_optimize() {
    let tie_rod = model("tie_rod.eel");
    // `d = 20 [mm]`: a bare number is in mm.
    let (code, out, err) = eelc(&["run", &tie_rod, "--set", "d=30", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let d = v["design"][0]["value"]["value"][0].as_f64().unwrap();
    assert!((d - 0.03).abs() < 1e-15, "{d}");
    // mass = rho * pi d^2 / 4 * L
    let mass = v["reports"][1]["value"]["value"][0].as_f64().unwrap();
    let expected = 2700.0 * std::f64::consts::PI * 0.03 * 0.03 / 4.0 * 1.5;
    assert!((mass - expected).abs() < 1e-12 * expected, "{mass}");
    let (code, out, _) = eelc(&["run", &tie_rod, "--set", "d=3 [cm]"]);
    assert_eq!(code, 0);
    assert!(out.contains("mass = 2.8627763056e0 [kg]"), "{out}");

    let rosenbrock = model("rosenbrock.eel");
    let (code, out, _) = eelc(&["grad", &rosenbrock, "--set", "x=[1, 1, 1, 1]"]);
    assert_eq!(code, 0);
    assert!(
        out.contains("d/dx = [4] 0.000000e0 0.000000e0 0.000000e0 0.000000e0"),
        "the gradient vanishes at the minimum: {out}"
    );
    let (code, out, _) = eelc(&["bench", &rosenbrock, "--set", "x=1", "--repeat", "1"]);
    assert_eq!(code, 0, "{out}");

    // The optimizer starts there: the first start of a multi-start is the set design.
    let (code, out, err) = eelc(&[
        "optimize",
        &rosenbrock,
        "--set",
        "x=[0.1,0,0,0]",
        "--starts",
        "2",
        "--json",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(
        v["starts"][0]["start_point"],
        serde_json::json!([0.1, 0.0, 0.0, 0.0])
    );
    let (code, out, _) = eelc(&["optimize", &tie_rod, "--set", "d=10", "--quiet"]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("status: converged"), "{out}");

    // Outside the bounds, the wrong shape, unknown names: exit 2 with one line.
    let (code, _, err) = eelc(&["run", &tie_rod, "--set", "d=60"]);
    assert_eq!(code, 2);
    assert_eq!(
        err.trim(),
        "error: `--set d=60`: `d` = 60 [mm] is outside its bounds [2, 50] [mm]"
    );
    let (code, _, err) = eelc(&["optimize", &rosenbrock, "--set", "x=[1, 1, 7, 1]"]);
    assert_eq!(code, 2);
    assert_eq!(
        err.trim(),
        "error: `--set x=[1, 1, 7, 1]`: `x[2]` = 7 is outside its bounds [-5, 5]"
    );
    let (code, _, err) = eelc(&["grad", &rosenbrock, "--set", "x=[1, 1]"]);
    assert_eq!(code, 2);
    assert!(err.contains("`x` has shape [4], got [2]"), "{err}");
    let (code, _, err) = eelc(&["run", &tie_rod, "--set", "dd=1"]);
    assert_eq!(code, 2);
    assert_eq!(
        err.trim(),
        "error: `--set dd=1`: the model has no parameter or design variable `dd` (did you mean `d`?)"
    );
}

fn lang_case(name: &str) -> String {
    format!("{}/tests/lang/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn check_lists_every_syntax_error_of_a_file() {
    // Issue 21 item 1: three syntax errors (and a name error found past them) in one run.
    let file = lang_case("syntax_recovery.eel");
    let (code, out, err) = eelc(&["check", &file]);
    assert_eq!(code, 2, "{out}{err}");
    let all = format!("{out}{err}");
    for at in [":6:1", ":7:21", ":12:1", ":10:43"] {
        assert!(
            all.contains(&format!("syntax_recovery.eel{at}")),
            "{at} missing in\n{all}"
        );
    }
    assert_eq!(all.matches("error: syntax error").count(), 3, "{all}");
    assert!(all.contains("could not be compiled (4 errors)"), "{all}");
}

#[test]
fn run_a_model_with_loaded_data() {
    // Issue 21 item 5: CSV, JSON and .npy data next to the model.
    let (code, out, err) = eelc(&["run", &lang_case("load_data.eel")]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("-9.41"), "{out}");
    let (code, out, err) = eelc(&["run", &lang_case("load_errors.eel")]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        format!("{out}{err}").contains("data/ragged.csv`: line 3 has 1 values"),
        "{out}{err}"
    );
}
