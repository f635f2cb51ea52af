//! Hard cases for both optimizers (`tests/optim_hard/*.eel`, `tests/optim_special/*.eel`):
//! each case states the status it must end with (`#! status = ...`) and, where it has
//! one, its optimum (`#! optimum f = ...`, `#! optimum x = ...`): relative 1e-6 in f and
//! 1e-5 in x (absolute where the optimum is 0). The cases: a badly scaled problem
//! (variables of order 1e-6 and 1e6) without `scale` and with it, redundant equalities,
//! an objective undefined in part of the box, an infeasible and an unbounded problem, 60-
//! and 100-variable constrained Rosenbrock problems, and a multi-modal function solved by
//! multi-start (`eelc optimize --starts 10`), where the best start must be the global
//! minimum and the starts must end in more than one minimum.

use eel::lang::problem::ModelNlp;
use eel::runtime::optim::{OptimResult, Options, slsqp, sqp};
use std::path::{Path, PathBuf};

struct Case {
    status: String,
    f: Option<f64>,
    x: Option<Vec<f64>>,
}

fn directives(path: &Path) -> Case {
    let text = std::fs::read_to_string(path).unwrap();
    let get = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .map(|v| v.trim().to_string())
    };
    Case {
        status: get("#! status = ").expect("a status directive"),
        f: get("#! optimum f = ").map(|v| v.parse().unwrap()),
        x: get("#! optimum x = ")
            .map(|v| v.split_whitespace().map(|t| t.parse().unwrap()).collect()),
    }
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1.0)
}

fn solve(path: &Path, use_sqp: bool, auto_scale: bool) -> (OptimResult, Vec<f64>, f64) {
    let model = eel::compile_file(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut nlp = ModelNlp::new(&model);
    let x0 = nlp.start();
    let opts = Options {
        auto_scale,
        ..Options::default()
    };
    let r = if use_sqp {
        sqp::minimize(&mut nlp, &x0, &opts, &mut |_| {})
    } else {
        slsqp::minimize(&mut nlp, &x0, &opts, &mut |_| {})
    };
    let xs: Vec<f64> = nlp
        .unflatten(&r.x)
        .iter()
        .flat_map(|t| t.data().to_vec())
        .collect();
    let mut ev = model.program.evaluator();
    let f = model
        .evaluate(&mut ev, &nlp.unflatten(&r.x))
        .ok()
        .and_then(|v| v.objective)
        .unwrap_or(f64::NAN);
    (r, xs, f)
}

fn files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut v: Vec<PathBuf> = ["tests/optim_hard", "tests/optim_special"]
        .iter()
        .flat_map(|d| std::fs::read_dir(root.join(d)).unwrap())
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "eel"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_hard_case_ends_with_its_status_and_optimum_for_both_optimizers() {
    let mut failures = Vec::new();
    println!("| case | SQP | SLSQP |\n|---|---|---|");
    for path in files() {
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if name == "multimodal" {
            continue; // multi-start, below
        }
        let case = directives(&path);
        let mut cells = Vec::new();
        for use_sqp in [true, false] {
            let (r, xs, f) = solve(&path, use_sqp, true);
            let which = if use_sqp { "SQP" } else { "SLSQP" };
            cells.push(format!(
                "{} ({} it, {} ev, f = {f:.8e})",
                r.status, r.iterations, r.evaluations
            ));
            let mut ok = r.status.to_string() == case.status;
            if let Some(fs) = case.f {
                ok &= close(f, fs, 1e-6);
            }
            if let Some(x) = &case.x {
                ok &= xs.len() == x.len() && xs.iter().zip(x).all(|(a, b)| close(*a, *b, 1e-5));
            }
            if case.status == "converged" {
                ok &= r.optimality <= 1e-8 && r.feasibility <= 1e-8;
            }
            if !ok {
                failures.push(format!(
                    "{name} ({which}): {} f = {f} x = {xs:?}, optimality {:e}, feasibility {:e}; expected {} f = {:?} x = {:?}",
                    r.status, r.optimality, r.feasibility, case.status, case.f, case.x
                ));
            }
        }
        println!("| {name} | {} | {} |", cells[0], cells[1]);
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_rosenbrock_problems_reach_the_same_optimum_with_both_optimizers() {
    // No published optimum: both optimizers must agree (relative 1e-8 in f).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/optim_hard");
    for name in ["rosenbrock60", "rosenbrock100"] {
        let path = root.join(format!("{name}.eel"));
        let (a, _, fa) = solve(&path, true, true);
        let (b, _, fb) = solve(&path, false, true);
        assert!(
            close(fa, fb, 1e-8),
            "{name}: SQP {} f = {fa}, SLSQP {} f = {fb}",
            a.status,
            b.status
        );
    }
}

#[test]
fn without_scale_written_auto_scaling_gives_the_answer_of_the_scaled_model() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/optim_hard");
    for use_sqp in [true, false] {
        let (a, xa, fa) = solve(&root.join("badly_scaled.eel"), use_sqp, true);
        let (b, xb, fb) = solve(&root.join("badly_scaled_written.eel"), use_sqp, false);
        assert_eq!(a.status, b.status);
        assert!(close(fa, fb, 1e-9), "{fa} vs {fb}");
        for (u, v) in xa.iter().zip(&xb) {
            assert!((u - v).abs() <= 1e-7 * v.abs(), "{xa:?} vs {xb:?}");
        }
    }
}

#[test]
fn multi_start_finds_the_global_minimum_of_a_multimodal_function() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/optim_hard/multimodal.eel");
    let case = directives(&path);
    for opt in ["sqp", "slsqp"] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_eelc"))
            .args([
                "optimize",
                path.to_str().unwrap(),
                "--optimizer",
                opt,
                "--starts",
                "10",
                "--json",
            ])
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "{opt}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let starts = v["starts"].as_array().unwrap();
        assert_eq!(starts.len(), 10);
        let best = v["best"].as_u64().unwrap() as usize;
        assert_eq!(starts[best]["status"], case.status.as_str());
        let f = v["best_objective"].as_f64().unwrap();
        assert!(close(f, case.f.unwrap(), 1e-6), "{opt}: best f = {f}");
        let mut minima: Vec<f64> = starts
            .iter()
            .map(|s| (s["objective"].as_f64().unwrap() * 1e6).round())
            .collect();
        minima.dedup();
        minima.sort_by(f64::total_cmp);
        minima.dedup();
        assert!(
            minima.len() > 1,
            "{opt}: every start found the same minimum"
        );
        for s in starts {
            assert!(s["start_point"].as_array().unwrap().len() == 2 && s["iterations"].is_u64());
        }
    }
}
