//! The Hock–Schittkowski set (`tests/optim/*.eel`, with `#! optimum f = ...` and
//! `#! optimum x = ...` directives) solved by both optimizers from the standard starting
//! points: relative 1e-6 in f and 1e-5 in x (absolute where the optimum is 0). The test
//! prints a table (problem, evaluations of each optimizer) and requires every problem
//! listed in `MUST_SOLVE` (all 21) to be solved by both: status `converged` at the optimum.

use eel::lang::problem::ModelNlp;
use eel::runtime::optim::{Options, Status, slsqp, sqp};
use std::path::Path;

/// Problems both optimizers must solve: all 21.
const MUST_SOLVE: &[&str] = &[
    "hs006", "hs007", "hs010", "hs011", "hs014", "hs015", "hs021", "hs028", "hs035", "hs039",
    "hs043", "hs048", "hs051", "hs065", "hs071", "hs076", "hs078", "hs079", "hs100", "hs106",
    "hs113",
];

struct Outcome {
    solved: bool,
    evaluations: usize,
    detail: String,
}

fn solve(path: &Path, use_sqp: bool) -> Outcome {
    let text = std::fs::read_to_string(path).unwrap();
    let f_star: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("#! optimum f = "))
        .expect("an optimum")
        .trim()
        .parse()
        .unwrap();
    let x_star: Option<Vec<f64>> = text
        .lines()
        .find_map(|l| l.strip_prefix("#! optimum x = "))
        .map(|v| v.split_whitespace().map(|t| t.parse().unwrap()).collect());
    let model = eel::compile_file(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut nlp = ModelNlp::new(&model);
    let x0 = nlp.start();
    let opts = Options::default();
    let r = if use_sqp {
        sqp::minimize(&mut nlp, &x0, &opts, &mut |_| {})
    } else {
        slsqp::minimize(&mut nlp, &x0, &opts, &mut |_| {})
    };
    let x = nlp.unflatten(&r.x);
    let xs: Vec<f64> = x.iter().flat_map(|t| t.data().to_vec()).collect();
    let f_ok = (r.f - f_star).abs() <= 1e-6 * f_star.abs().max(1.0);
    let x_ok = x_star.as_ref().is_none_or(|xs_star| {
        xs.iter()
            .zip(xs_star)
            .all(|(a, b)| (a - b).abs() <= 1e-5 * b.abs().max(1.0))
    });
    Outcome {
        solved: r.status == Status::Converged && f_ok && x_ok,
        evaluations: r.evaluations,
        detail: format!("{} f = {:.10} (f* = {f_star}), x = {xs:?}", r.status, r.f),
    }
}

#[test]
fn hock_schittkowski_by_both_optimizers() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/optim");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "eel"))
        .collect();
    files.sort();
    let mut failures = Vec::new();
    let (mut solved_sqp, mut solved_slsqp, mut evals_sqp, mut evals_slsqp) = (0, 0, 0, 0);
    println!("| problem | SQP evaluations | SLSQP evaluations |");
    println!("|---|---|---|");
    for f in &files {
        let name = f.file_stem().unwrap().to_string_lossy().to_string();
        let a = solve(f, true);
        let b = solve(f, false);
        println!(
            "| {name} | {} | {} |",
            if a.solved {
                a.evaluations.to_string()
            } else {
                format!("not solved ({})", a.evaluations)
            },
            if b.solved {
                b.evaluations.to_string()
            } else {
                format!("not solved ({})", b.evaluations)
            }
        );
        solved_sqp += usize::from(a.solved);
        solved_slsqp += usize::from(b.solved);
        if a.solved && b.solved {
            evals_sqp += a.evaluations;
            evals_slsqp += b.evaluations;
        }
        if MUST_SOLVE.contains(&name.as_str()) {
            if !a.solved {
                failures.push(format!("{name} (SQP): {}", a.detail));
            }
            if !b.solved {
                failures.push(format!("{name} (SLSQP): {}", b.detail));
            }
        }
    }
    println!(
        "\nsolved: SQP {solved_sqp}/{n}, SLSQP {solved_slsqp}/{n}; evaluations on the problems both solved: SQP {evals_sqp}, SLSQP {evals_slsqp}",
        n = files.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert_eq!((solved_sqp, solved_slsqp), (files.len(), files.len()));
}
