//! Multi-output operators from a registry module: `use demo`, `demo.split(x)`, and the
//! record fields `r.double`, `r.shifted`; values and derivatives checked.

use eel_lang::compile_str;
use eel_runtime::ops::call::Call;
use eel_runtime::{Arity, CheckOptions, Graph, Mode, OpInfo, Operator, Registry, check_program};
use std::sync::Arc;

fn registry() -> Registry {
    let mut inner = Graph::new();
    let x = inner.input("x", [3]).unwrap();
    let d = inner.scale(x, 2.0).unwrap();
    let one = inner.scalar(1.0);
    let s = inner.add(x, one).unwrap();
    let s2 = inner.square(s).unwrap();
    inner.output("double", d).unwrap();
    inner.output("shifted", s2).unwrap();
    let prog = inner.compile().unwrap();
    let mut r = Registry::with_primitives();
    r.register(
        OpInfo::new(
            "demo.split",
            "(2x, (x + 1)^2)",
            Arity::Fixed(vec!["x"]),
            vec![],
            move |_| Ok(Arc::new(Call::new("demo.split", prog.clone())) as Arc<dyn Operator>),
        )
        .with_outputs(&["double", "shifted"]),
    )
    .unwrap();
    r
}

#[test]
fn records_of_a_module_operator() {
    let src = "use demo\ndesign x[3] = [1, 2, 3] in [-5, 5]\nlet r = demo.split(x)\nminimize sum(r.double) + sum(r.shifted)\nreport r.double\n";
    let reg = registry();
    let m = compile_str("rec.eel", src, None, &reg).unwrap_or_else(|(s, d)| {
        panic!(
            "{}",
            d.iter().map(|d| s.render_plain(d)).collect::<String>()
        )
    });
    let mut ev = m.program.evaluator();
    let g = m
        .gradients(&mut ev, &m.initial_design(), Mode::Auto)
        .unwrap();
    // sum(2x) + sum((x+1)^2) = 12 + (4 + 9 + 16)
    assert_eq!(g.values.objective, Some(41.0));
    assert_eq!(g.values.reports[0].data(), &[2.0, 4.0, 6.0]);
    // d/dx = 2 + 2 (x + 1)
    assert_eq!(g.objective.unwrap()[0].data(), &[6.0, 8.0, 10.0]);
    let r = check_program(
        &m.program,
        &m.inputs(&m.initial_design()),
        &[0],
        &[m.objective.as_ref().unwrap().output],
        &CheckOptions::default(),
    )
    .unwrap();
    r.verify_both_modes(1e-6, 1e-12).unwrap();
}

#[test]
fn unknown_fields_and_modules_are_diagnosed() {
    let reg = registry();
    let (s, d) = compile_str(
        "rec.eel",
        "use demo\nlet r = demo.split([1, 2, 3])\nreport r.doubel\n",
        None,
        &reg,
    )
    .unwrap_err();
    let text: String = d.iter().map(|d| s.render_plain(d)).collect();
    assert!(
        text.contains("`demo.split` has no output `doubel`")
            && text.contains("did you mean `double`?"),
        "{text}"
    );
    let (s, d) = compile_str("rec.eel", "use physics\n", None, &reg).unwrap_err();
    let text: String = d.iter().map(|d| s.render_plain(d)).collect();
    assert!(text.contains("unknown module `physics`"), "{text}");
    let (s, d) = compile_str(
        "rec.eel",
        "use demo\nlet r = demo.splt([1, 2, 3])\nreport r\n",
        None,
        &reg,
    )
    .unwrap_err();
    let text: String = d.iter().map(|d| s.render_plain(d)).collect();
    assert!(
        text.contains("unknown function `demo.splt`")
            && text.contains("did you mean `demo.split`?"),
        "{text}"
    );
}
