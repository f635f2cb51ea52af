//! Bad input gets an error, never a panic: every registered operator is built with
//! ordinary and hostile attribute values and applied to inputs of many shapes; whatever
//! builds is compiled, evaluated (with NaN tracing on and off) and differentiated in both
//! modes. Errors are fine; a panic fails the test.

use eel_runtime::check::Rng;
use eel_runtime::{Attr, AttrKind, Attrs, EvalOptions, Graph, Mode, Registry, Shape, Tensor};
use std::panic::{AssertUnwindSafe, catch_unwind};

fn candidates(kind: AttrKind) -> Vec<Attr> {
    match kind {
        AttrKind::Int => vec![
            Attr::Int(0),
            Attr::Int(1),
            Attr::Int(-1),
            Attr::Int(3),
            Attr::Int(-7),
            Attr::Int(i64::MAX),
            Attr::Int(i64::MIN),
        ],
        AttrKind::Float => vec![
            Attr::Float(0.0),
            Attr::Float(2.5),
            Attr::Float(-1.0),
            Attr::Float(f64::NAN),
            Attr::Float(f64::INFINITY),
        ],
        AttrKind::Bool => vec![Attr::Bool(true), Attr::Bool(false)],
        AttrKind::Str => vec![Attr::Str(String::new()), Attr::Str("x".into())],
        AttrKind::Ints => vec![
            Attr::Ints(vec![]),
            Attr::Ints(vec![0]),
            Attr::Ints(vec![-1]),
            Attr::Ints(vec![1, 0]),
            Attr::Ints(vec![2, 3]),
            Attr::Ints(vec![0, 0]),
            Attr::Ints(vec![5, -1]),
            Attr::Ints(vec![i64::MAX, 2]),
            Attr::Ints(vec![1, 0, 1]),
        ],
        AttrKind::Floats => vec![Attr::Floats(vec![]), Attr::Floats(vec![1.0, f64::NAN])],
        AttrKind::Path => vec![Attr::Str(String::new()), Attr::Str("/no/such/file".into())],
    }
}

fn shapes() -> Vec<Vec<usize>> {
    vec![
        vec![],
        vec![0],
        vec![1],
        vec![3],
        vec![2, 3],
        vec![3, 3],
        vec![3, 1],
        vec![2, 3, 4],
        vec![4, 3],
    ]
}

/// Builds, compiles, evaluates and differentiates one node; returns whether it built.
fn exercise(
    registry: &Registry,
    name: &str,
    attrs: &Attrs,
    input_shapes: &[Vec<usize>],
    rng: &mut Rng,
) -> bool {
    let mut g = Graph::new();
    let mut inputs = Vec::new();
    let mut vals = Vec::new();
    for (i, s) in input_shapes.iter().enumerate() {
        vals.push(g.input(&format!("x{i}"), Shape::new(s)).unwrap());
        inputs.push(rng.tensor(Shape::new(s), -2.0, 2.0));
    }
    let Ok(outs) = g.call(registry, name, attrs, &vals) else {
        return false;
    };
    for (j, v) in outs.iter().enumerate() {
        g.output(&format!("y{j}"), *v).unwrap();
    }
    let Ok(prog) = g.compile() else { return true };
    let wrt: Vec<usize> = (0..inputs.len()).collect();
    let of: Vec<usize> = (0..outs.len()).collect();
    let mut ev = prog.evaluator();
    let _ = ev.eval(&inputs);
    ev.options = EvalOptions {
        trace_nonfinite: true,
    };
    let _ = ev.eval(&inputs);
    if outs.iter().all(|v| g.shape(*v).unwrap().numel() <= 64)
        && inputs.iter().all(|t| t.numel() <= 64)
    {
        let _ = ev.jacobian(&inputs, &wrt, &of, Mode::Reverse);
        let _ = ev.jacobian(&inputs, &wrt, &of, Mode::Forward);
    }
    true
}

#[test]
fn no_operator_panics_on_any_attribute_or_shape() {
    let registry = Registry::with_primitives();
    let mut rng = Rng::new(99);
    let mut built = 0;
    let mut tried = 0;
    for info in registry.iter() {
        // Attribute sets: the defaults (or a first candidate for required ones), then each
        // attribute varied alone over its candidates.
        let base: Attrs = info.attrs.iter().fold(Attrs::new(), |a, s| {
            let v = s
                .default
                .clone()
                .unwrap_or_else(|| candidates(s.kind)[1].clone());
            a.with(s.name, v)
        });
        let mut sets = vec![base.clone(), Attrs::new()];
        for s in &info.attrs {
            for c in candidates(s.kind) {
                sets.push(base.clone().with(s.name, c));
            }
        }
        sets.push(base.clone().with("no_such_attribute", Attr::Int(1)));
        let arities: Vec<usize> = match &info.inputs {
            eel_runtime::Arity::Fixed(names) => {
                vec![names.len(), names.len() + 1, names.len().saturating_sub(1)]
            }
            eel_runtime::Arity::Variadic(_) => vec![0, 1, 2, 3],
            eel_runtime::Arity::Optional { names, required } => vec![
                *required,
                names.len(),
                names.len() + 1,
                required.saturating_sub(1),
            ],
        };
        for attrs in &sets {
            for &n in &arities {
                // A few shape combinations per arity.
                let all = shapes();
                for pick in 0..all.len() {
                    let input_shapes: Vec<Vec<usize>> = (0..n)
                        .map(|i| all[(pick + i * 3) % all.len()].clone())
                        .collect();
                    tried += 1;
                    let result = catch_unwind(AssertUnwindSafe(|| {
                        exercise(&registry, &info.name, attrs, &input_shapes, &mut rng)
                    }));
                    match result {
                        Ok(true) => built += 1,
                        Ok(false) => {}
                        Err(_) => panic!(
                            "{} panicked with attrs {attrs:?} and input shapes {input_shapes:?}",
                            info.name
                        ),
                    }
                }
            }
        }
    }
    eprintln!("{built} of {tried} cases built and ran");
    assert!(
        built > 500,
        "only {built} of {tried} cases built; the sweep is not exercising the operators"
    );
}

#[test]
fn huge_shapes_are_errors() {
    let mut g = Graph::new();
    assert!(g.input("x", [usize::MAX, 2]).is_err());
    let x = g.input("y", [3]).unwrap();
    let e = g.broadcast_to(x, &[usize::MAX, usize::MAX, 3]).unwrap_err();
    assert!(e.to_string().contains("broadcast_to"), "{e}");
    let _ = Tensor::zeros([0]);
}
