//! The data-driven language suite: every `.eel` file under `tests/lang/` carries its
//! expectations in `#!` directive comments, checked by this one harness:
//!
//! - `#! error LINE:COL: text` — compilation fails with an error at that position whose
//!   message contains `text`; every error must be expected, and every expectation met;
//! - `#! warning LINE:COL: text` — the same for warnings (on a model that compiles);
//! - `#! objective = v` — the objective at the initial design (relative tolerance 1e-12);
//! - `#! report N = v1 v2 ...` — report N, elementwise (relative tolerance 1e-12);
//! - `#! grad NAME = v1 v2 ...` — d objective / d NAME (relative tolerance 1e-10);
//! - `#! set NAME = v` — before the evaluation, `Model::set_param(NAME, v)` (SI; in the
//!   order written, so a parameter derived from others is checked as it follows them);
//! - `#! check` — all derivatives of objective and constraints against central finite
//!   differences (tolerance 1e-6) and reverse against forward mode (1e-12).

use eel::runtime::{CheckOptions, Mode};
use std::path::Path;

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1e-300) || (a - b).abs() <= 1e-300
}

fn nums(s: &str) -> Vec<f64> {
    s.split_whitespace()
        .map(|t| t.parse().expect("a number in a directive"))
        .collect()
}

fn run_case(path: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let mut errors = Vec::new();
    let mut warnings = Vec::new();
    let mut checks = Vec::new();
    for line in text.lines() {
        let Some(d) = line.trim().strip_prefix("#!") else {
            continue;
        };
        let d = d.trim();
        if let Some(rest) = d.strip_prefix("error ") {
            errors.push(rest.to_string());
        } else if let Some(rest) = d.strip_prefix("warning ") {
            warnings.push(rest.to_string());
        } else {
            checks.push(d.to_string());
        }
    }
    let parse_pos = |s: &str| -> (usize, usize, String) {
        let (pos, msg) = s.split_once(": ").expect("`LINE:COL: text`");
        let (l, c) = pos.split_once(':').expect("LINE:COL");
        (l.parse().unwrap(), c.parse().unwrap(), msg.to_string())
    };
    let matches = |diags: &[eel::Diagnostic],
                   sources: &eel::SourceMap,
                   expected: &[String],
                   kind: &str|
     -> Result<(), String> {
        let mut used = vec![false; diags.len()];
        for e in expected {
            let (l, c, msg) = parse_pos(e);
            let hit = diags.iter().enumerate().position(|(i, d)| {
                !used[i]
                    && sources.line_col(d.span.file, d.span.start) == (l, c)
                    && d.message.contains(&msg)
            });
            match hit {
                Some(i) => used[i] = true,
                None => {
                    return Err(format!(
                        "expected {kind} {l}:{c}: {msg}\ngot:\n{}",
                        diags
                            .iter()
                            .map(|d| sources.render_plain(d))
                            .collect::<String>()
                    ));
                }
            }
        }
        if let Some(i) = used.iter().position(|u| !u) {
            return Err(format!(
                "unexpected {kind}:\n{}",
                sources.render_plain(&diags[i])
            ));
        }
        Ok(())
    };
    let mut model = match eel::compile_file(path) {
        Err(e) => {
            let errs: Vec<eel::Diagnostic> = e
                .diagnostics
                .iter()
                .filter(|d| d.is_error())
                .cloned()
                .collect();
            if errors.is_empty() {
                return Err(format!("did not compile:\n{e}"));
            }
            return matches(&errs, &e.sources, &errors, "error");
        }
        Ok(m) => m,
    };
    if !errors.is_empty() {
        return Err("compiled, but errors were expected".into());
    }
    matches(&model.warnings, &model.sources, &warnings, "warning")?;
    for c in &checks {
        if let Some(rest) = c.strip_prefix("set ") {
            let (name, v) = rest.split_once(" = ").expect("set NAME = value");
            let v: f64 = v.trim().parse().map_err(|e| format!("set {name}: {e}"))?;
            model
                .set_param(name.trim(), eel::runtime::Tensor::scalar(v))
                .map_err(|e| e.to_string())?;
        }
    }
    let mut ev = model.program.evaluator();
    let design = model.initial_design();
    let values = model
        .evaluate(&mut ev, &design)
        .map_err(|e| e.to_string())?;
    for c in &checks {
        if let Some(v) = c.strip_prefix("objective = ") {
            let want: f64 = v.trim().parse().unwrap();
            let got = values.objective.ok_or("no objective")?;
            if !close(got, want, 1e-12) {
                return Err(format!("objective {got} != {want}"));
            }
        } else if let Some(rest) = c.strip_prefix("report ") {
            let (n, v) = rest.split_once(" = ").expect("report N = values");
            let n: usize = n.trim().parse().unwrap();
            let got = values.reports.get(n).ok_or(format!("no report {n}"))?;
            let want = nums(v);
            if got.numel() != want.len()
                || got
                    .data()
                    .iter()
                    .zip(&want)
                    .any(|(a, b)| !close(*a, *b, 1e-12))
            {
                return Err(format!("report {n}: {:?} != {want:?}", got.data()));
            }
        } else if let Some(rest) = c.strip_prefix("grad ") {
            let (name, v) = rest.split_once(" = ").expect("grad NAME = values");
            let i = model
                .design_index(name.trim())
                .ok_or(format!("no design `{name}`"))?;
            let g = model
                .gradients(&mut ev, &design, Mode::Auto)
                .map_err(|e| e.to_string())?;
            let got = &g.objective.ok_or("no objective")?[i];
            let want = nums(v);
            if got.numel() != want.len()
                || got
                    .data()
                    .iter()
                    .zip(&want)
                    .any(|(a, b)| !close(*a, *b, 1e-10))
            {
                return Err(format!("grad {name}: {:?} != {want:?}", got.data()));
            }
        } else if c.starts_with("set ") {
            // Applied before the evaluation (above).
        } else if c == "check" {
            let r = model
                .check_derivatives(&design, &CheckOptions::default())
                .map_err(|e| e.to_string())?
                .ok_or("nothing to differentiate")?;
            r.verify_both_modes(1e-6, 1e-12)?;
        } else {
            return Err(format!("unknown directive `#! {c}`"));
        }
    }
    Ok(())
}

#[test]
fn language_suite() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lang");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "eel"))
        .collect();
    files.sort();
    assert!(files.len() >= 10);
    let failures: Vec<String> = files
        .iter()
        .filter_map(|f| run_case(f).err().map(|e| format!("{}: {e}", f.display())))
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n\n{}",
        failures.len(),
        files.len(),
        failures.join("\n\n")
    );
}

#[test]
fn example_models_compile_and_pass_their_derivative_checks() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/examples");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "eel") {
            continue;
        }
        n += 1;
        let model = eel::compile_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let r = model
            .check_derivatives(&model.initial_design(), &CheckOptions::default())
            .unwrap()
            .expect("every example has something to differentiate");
        // Model level: 1e-6 against central differences, 1e-12 between the modes.
        r.verify_both_modes(1e-6, 1e-12)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    assert!(n >= 4);
}
