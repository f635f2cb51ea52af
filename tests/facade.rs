//! The library facade `eelc` is built on: `eel::optimize` (one start and Latin-hypercube
//! multi-starts, with an observer) and `eel::apply_set` (parameters and design starts).

use eel::optimize::{Counter, NoObserver, Observer, OptimizeError, Optimizer, Options};
use eel::runtime::optim::{Iterate, OptimResult, Status};
use eel::set::SetError;
use std::collections::BTreeMap;

fn root(path: &str) -> String {
    format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))
}

/// A small constrained problem: the closest point to (2, 1) in the unit disc's quarter
/// plus a parameter.
const SMALL: &str = "param r = 1\n\
                     design x = 0.5 in [0, 3]\n\
                     design y = 0.5 in [0, 3]\n\
                     minimize (x - 2)^2 + (y - 1)^2\n\
                     subject to x^2 + y^2 <= r^2\n";

/// Records, per start, what the optimizer reported.
#[derive(Default)]
struct PerStart {
    starts: BTreeMap<usize, Vec<f64>>,
    iterations: BTreeMap<usize, Vec<usize>>,
    finished: BTreeMap<usize, Status>,
}

impl Observer for PerStart {
    fn start(&mut self, start: usize, point: &[f64]) {
        assert!(self.starts.insert(start, point.to_vec()).is_none());
    }
    fn iterate(&mut self, start: usize, it: &Iterate) {
        assert!(self.starts.contains_key(&start), "iterate before start");
        assert!(!self.finished.contains_key(&start), "iterate after finish");
        self.iterations.entry(start).or_default().push(it.iteration);
    }
    fn finish(&mut self, start: usize, r: &OptimResult) {
        self.finished.insert(start, r.status);
    }
}

#[test]
fn a_single_start_reports_every_iterate_to_the_observer() {
    let model = eel::compile_str("small.eel", SMALL).unwrap();
    for optimizer in [Optimizer::Sqp, Optimizer::Slsqp] {
        let opts = Options {
            optimizer,
            ..Options::default()
        };
        let mut seen = PerStart::default();
        let outcome = eel::optimize(&model, &opts, &mut seen).unwrap();
        assert_eq!(outcome.starts.len(), 1);
        assert_eq!(outcome.best, Some(0), "{optimizer}");
        let s = &outcome.starts[0];
        assert_eq!(s.result.status, Status::Converged);
        // The optimum: (2, 1) / sqrt(5) on the circle.
        let (x, y) = (s.design[0].item().unwrap(), s.design[1].item().unwrap());
        let n = 5f64.sqrt();
        assert!(
            (x - 2.0 / n).abs() < 1e-6 && (y - 1.0 / n).abs() < 1e-6,
            "{x} {y}"
        );
        assert!((s.objective() - (n - 1.0).powi(2)).abs() < 1e-8);
        assert_eq!(s.start_point, vec![0.5, 0.5]);
        // Iteration 0 (the start) to the last, each once, in order.
        let its = &seen.iterations[&0];
        assert_eq!(its[0], 0);
        assert!(its.windows(2).all(|w| w[1] == w[0] + 1), "{its:?}");
        assert_eq!(*its.last().unwrap(), s.result.iterations, "{optimizer}");
        assert_eq!(seen.finished[&0], Status::Converged);
        assert_eq!(outcome.optimizer, optimizer);
    }
}

#[test]
fn multi_start_runs_latin_hypercube_starts_deterministically() {
    let model = eel::compile_file(root("tests/optim/hs071.eel")).unwrap();
    let opts = Options {
        starts: 4,
        ..Options::default()
    };
    let mut counter = Counter::default();
    let outcome = eel::optimize(&model, &opts, &mut counter).unwrap();
    assert_eq!(outcome.starts.len(), 4);
    assert_eq!((counter.started, counter.finished), (4, 4));
    let total: usize = outcome.starts.iter().map(|s| s.result.iterations + 1).sum();
    assert_eq!(
        counter.iterates, total,
        "one call per iterate, start included"
    );
    // Start 0 is the initial design; the others are the seeded Latin-hypercube points.
    assert_eq!(outcome.starts[0].start_point, vec![1.0, 5.0, 5.0, 1.0]);
    let probe = eel::lang::problem::ModelNlp::new(&model);
    let (lb, ub) = eel::runtime::optim::Nlp::bounds(&probe);
    let lhs = eel::optimize::latin_hypercube(&lb, &ub, 3, eel::optimize::DEFAULT_SEED);
    for (s, p) in outcome.starts[1..].iter().zip(&lhs) {
        assert_eq!(&s.start_point, p);
    }
    let best = outcome.best().unwrap();
    assert!((best.result.f - 17.014_017_3).abs() < 1e-6 * 17.0);
    assert!(
        outcome
            .starts
            .iter()
            .filter(|s| s.converged())
            .all(|s| s.result.f >= best.result.f)
    );
    // The same starts give the same results, whatever the thread scheduling.
    let again = eel::optimize(&model, &opts, &mut NoObserver).unwrap();
    for (a, b) in outcome.starts.iter().zip(&again.starts) {
        assert_eq!(a.result.x, b.result.x);
        assert_eq!(a.result.iterations, b.result.iterations);
    }
    // Another seed, other points.
    let other = Options { seed: 7, ..opts };
    let moved = eel::optimize(&model, &other, &mut NoObserver).unwrap();
    assert_eq!(moved.starts[0].start_point, outcome.starts[0].start_point);
    assert_ne!(moved.starts[1].start_point, outcome.starts[1].start_point);
}

#[test]
fn models_that_state_no_problem_are_refused() {
    let free = eel::compile_str("free.eel", "design x = 1\nminimize (x - 2)^2").unwrap();
    match eel::optimize(&free, &Options::default(), &mut NoObserver) {
        Err(OptimizeError::NotOptimizable {
            no_objective,
            missing_bounds,
        }) => {
            assert!(!no_objective);
            assert_eq!(missing_bounds.len(), 1);
            assert!(missing_bounds[0].message.contains("`x` has no bounds"));
        }
        other => panic!("{other:?}"),
    }
    let none = eel::compile_str("none.eel", "design x = 1 in [0, 2]\nreport x").unwrap();
    let err = eel::optimize(&none, &Options::default(), &mut NoObserver).unwrap_err();
    assert!(err.to_string().contains("no objective"), "{err}");
}

#[test]
fn apply_set_reads_parameters_and_design_starts_in_their_units() {
    let mut model = eel::compile_file(root("models/examples/tie_rod.eel")).unwrap();
    // A bare number is in the written unit: `load = 12 [kN]`, `d = 20 [mm]`.
    eel::apply_set(&mut model, "load=24").unwrap();
    assert_eq!(model.params[0].value.item(), Some(24_000.0));
    eel::apply_set(&mut model, "d=30").unwrap();
    let d = model.design_index("d").unwrap();
    assert!((model.designs[d].initial.item().unwrap() - 0.03).abs() < 1e-15);
    eel::apply_set(&mut model, "d = 2.5 [cm]").unwrap();
    assert!((model.designs[d].initial.item().unwrap() - 0.025).abs() < 1e-15);
    // The optimizer starts there.
    let mut seen = PerStart::default();
    let outcome = eel::optimize(&model, &Options::default(), &mut seen).unwrap();
    assert!((seen.starts[&0][0] - 0.025).abs() < 1e-15);
    assert_eq!(outcome.starts[0].start_point, seen.starts[&0]);

    // Out of bounds: named with the bounds, in the written unit; nothing changes.
    let err = eel::apply_set(&mut model, "d=60").unwrap_err();
    assert!(matches!(err, SetError::OutOfBounds { .. }), "{err:?}");
    assert_eq!(
        err.to_string(),
        "`--set d=60`: `d` = 60 [mm] is outside its bounds [2, 50] [mm]"
    );
    assert!((model.designs[d].initial.item().unwrap() - 0.025).abs() < 1e-15);
    // Wrong unit, unknown names (suggested from parameters and designs), bad syntax.
    let err = eel::apply_set(&mut model, "d=1 [kg]").unwrap_err();
    assert_eq!(
        err.to_string(),
        "`--set d=1 [kg]`: `d` is in [m], the value is in [kg]"
    );
    let err = eel::apply_set(&mut model, "dd=1").unwrap_err();
    assert!(
        matches!(&err, SetError::Unknown { suggestion: Some(s), .. } if s == "d"),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        "`--set dd=1`: the model has no parameter or design variable `dd` (did you mean `d`?)"
    );
    let err = eel::apply_set(&mut model, "lod=1").unwrap_err();
    assert!(err.to_string().ends_with("(did you mean `load`?)"), "{err}");
    let err = eel::apply_set(&mut model, "load").unwrap_err();
    assert_eq!(err.to_string(), "`--set load`: expected NAME=VALUE");
    let err = eel::apply_set(&mut model, "load=x").unwrap_err();
    assert!(matches!(err, SetError::BadValue { .. }), "{err:?}");
}

#[test]
fn apply_set_on_a_shaped_design_checks_shape_and_each_bound() {
    let mut model = eel::compile_file(root("models/examples/rosenbrock.eel")).unwrap();
    eel::apply_set(&mut model, "x=[0.1, 0, 0, 0]").unwrap();
    assert_eq!(model.designs[0].initial.data(), &[0.1, 0.0, 0.0, 0.0]);
    // One number fills the shape.
    eel::apply_set(&mut model, "x=2").unwrap();
    assert_eq!(model.designs[0].initial.data(), &[2.0; 4]);
    let err = eel::apply_set(&mut model, "x=[1, 1, 7, 1]").unwrap_err();
    assert_eq!(
        err.to_string(),
        "`--set x=[1, 1, 7, 1]`: `x[2]` = 7 is outside its bounds [-5, 5]"
    );
    assert_eq!(model.designs[0].initial.data(), &[2.0; 4], "unchanged");
    let err = eel::apply_set(&mut model, "x=[1, 1, 1]").unwrap_err();
    assert!(matches!(err, SetError::Shape { .. }), "{err:?}");
    assert_eq!(
        err.to_string(),
        "`--set x=[1, 1, 1]`: `x` has shape [4], got [3]"
    );
}
