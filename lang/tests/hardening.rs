//! Large but plausible inputs end in a result or a located error, never in a stack
//! overflow, an allocation abort or a hang (issue 22): long flat operator chains compile,
//! deep nesting is refused at the span that goes too deep, sizes known at compile time
//! are checked before anything is allocated, and non-finite constants, bounds and scales
//! are caught at their source. Each input is built so that the work is bounded: the
//! chains are linear, the refusals happen before parsing or allocation.

use eel_lang::{Diagnostic, Model, SourceMap, compile_str};
use eel_runtime::Registry;

fn compile(text: &str) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
    compile_str("t.eel", text, None, &Registry::with_primitives())
}

fn ok(text: &str) -> Model {
    compile(text).unwrap_or_else(|(s, d)| {
        panic!(
            "{}",
            d.iter().map(|d| s.render_plain(d)).collect::<String>()
        )
    })
}

/// The first error as `t.eel:LINE:COL: error: message`.
fn first_error(text: &str) -> String {
    match compile(text) {
        Ok(_) => panic!("compiled, expected an error"),
        Err((s, d)) => {
            let e = d.iter().find(|d| d.is_error()).expect("an error");
            let (l, c) = s.line_col(e.span.file, e.span.start);
            format!("t.eel:{l}:{c}: error: {}", e.message)
        }
    }
}

fn report0(m: &Model) -> Vec<f64> {
    let out = m
        .program
        .evaluator()
        .eval(&m.inputs(&m.initial_design()))
        .unwrap();
    out[m.reports[0].output].data().to_vec()
}

#[test]
fn a_sum_of_a_million_terms_compiles() {
    let n = 1_000_000;
    let text = format!("let x = 1{}\nreport x\n", "+1".repeat(n - 1));
    let m = ok(&text);
    assert_eq!(report0(&m), [n as f64]);
}

#[test]
fn a_flat_chain_through_a_design_variable_is_a_graph_not_a_recursion() {
    // Not folded: every term is a node of the graph.
    let n = 100_000;
    let text = format!("design a = 1\nlet x = a{}\nreport x\n", "*1-a+a".repeat(n));
    let m = ok(&text);
    assert_eq!(report0(&m), [1.0]);
}

#[test]
fn many_chained_lets_compile() {
    let n = 62_500;
    let mut text = String::from("let x0 = 1\n");
    for i in 1..n {
        text.push_str(&format!("let x{i} = x{} + 1\n", i - 1));
    }
    text.push_str(&format!("report x{}\n", n - 1));
    assert_eq!(report0(&ok(&text)), [n as f64]);
    // The same chain written backwards: every use is a forward reference.
    let mut text = format!("report x0\nlet x{} = 1\n", n - 1);
    for i in (0..n - 1).rev() {
        text.push_str(&format!("let x{i} = x{} + 1\n", i + 1));
    }
    assert_eq!(report0(&ok(&text)), [n as f64]);
}

#[test]
fn deep_brackets_are_refused_where_they_go_too_deep() {
    let limit = eel_lang::parse::MAX_NESTING;
    for (open, close) in [("(", ")"), ("[", "]"), ("abs(", ")")] {
        let depth = 100_000;
        let text = format!("let x = {}1{}\n", open.repeat(depth), close.repeat(depth));
        let e = first_error(&text);
        let col = 9 + limit * open.len() + (open.len() - 1);
        assert!(
            e.contains(&format!(
                "t.eel:1:{col}: error: expression nested deeper than {limit}"
            )),
            "{open}: {e}"
        );
    }
    // Just within the limit, it compiles.
    let d = limit - 1;
    let text = format!("let x = {}1{}\nreport x\n", "(".repeat(d), ")".repeat(d));
    assert_eq!(report0(&ok(&text)), [1.0]);
    let text = format!("let x = {}1{}\nreport x\n", "abs(".repeat(d), ")".repeat(d));
    assert_eq!(report0(&ok(&text)), [1.0]);
}

#[test]
fn long_right_associative_chains_are_refused() {
    let text = format!("let x = 1{}\n", "^1".repeat(87_500));
    let e = first_error(&text);
    assert!(e.contains("expression nested deeper than"), "{e}");
    assert!(e.contains("t.eel:1:"), "{e}");
    let text = format!("let x = {}1\n", "-".repeat(100_000));
    let e = first_error(&text);
    assert!(e.contains("expression nested deeper than"), "{e}");
    // Within the limit: 2^1^1^... = 2, - - 1 = 1.
    assert_eq!(
        report0(&ok(&format!("report 2{}\n", "^1".repeat(200)))),
        [2.0]
    );
    assert_eq!(
        report0(&ok(&format!("report {}1\n", "-".repeat(200)))),
        [1.0]
    );
}

#[test]
fn huge_shapes_are_errors_at_their_declaration() {
    let e = first_error("param L[100000, 100000] = 2\n");
    assert!(
        e.contains("t.eel:1:27: error: `L` has shape [100000, 100000]: 10000000000 elements, over the limit of"),
        "{e}"
    );
    let e = first_error("param x[1000000000] = 0\nreport x\n");
    assert!(e.contains("`x` has shape [1000000000]"), "{e}");
    let e = first_error("let I = eye(100000)\nreport I\n");
    assert!(e.contains("t.eel:1:9: error: the result of `eye`"), "{e}");
    let e = first_error(
        "let s = scan i in range(4294967296) with x = 0 { next x = x + 1 }\nreport s.x\n",
    );
    assert!(e.contains("the loop's step count"), "{e}");
    let e = first_error("param x[99999999999999999999] = 0\n");
    assert!(e.contains("`x`"), "{e}");
    // Many tensors each within the limit but together over it.
    let big = eel_lang::max_elements() / 2 + 1;
    let mut text = String::new();
    for i in 0..2 * eel_lang::TOTAL_FACTOR {
        text.push_str(&format!("param p{i}[{big}] = 0\n"));
    }
    let e = first_error(&text);
    assert!(e.contains("elements in all"), "{e}");
}

#[test]
fn non_finite_constants_warn_at_the_producing_expression() {
    let m = ok("let n = -4\nlet y = sqrt(n)\nlet z = y + 1\nreport z\n");
    let w = m
        .warnings
        .iter()
        .map(|d| {
            let (l, c) = m.sources.line_col(d.span.file, d.span.start);
            format!("t.eel:{l}:{c}: warning: {}\n", d.message)
        })
        .collect::<String>();
    assert!(
        w.contains("t.eel:2:9: warning: this constant expression evaluates to NaN"),
        "{w}"
    );
    // Only the producer, not the `+ 1` that passes the NaN on.
    assert_eq!(m.warnings.len(), 1, "{w}");
    assert!(m.warnings.iter().all(eel_lang::is_nonfinite_constant));
    let m = ok("report 1 / 0\n");
    assert!(m.warnings.iter().any(eel_lang::is_nonfinite_constant));
}

#[test]
fn non_finite_bounds_initial_values_and_scales_are_errors() {
    let e = first_error("design x = 1 in [0/0, 0/0]\nminimize x\n");
    assert!(e.contains("t.eel:1:18: error: a bound is NaN"), "{e}");
    let e = first_error("design x = 0/0 in [0, 2]\nminimize x\n");
    assert!(
        e.contains("t.eel:1:12: error: the initial value of `x` is NaN"),
        "{e}"
    );
    let e = first_error("design x = 1 in [0, 1/0]\nminimize x\n");
    assert!(e.contains("a bound is inf"), "{e}");
    let e = first_error("design x = 1 in [0, 2] scale 0\nminimize x\n");
    assert!(
        e.contains("t.eel:1:30: error: a scale factor must be finite and nonzero, got 0"),
        "{e}"
    );
    let e = first_error("design x = 1\nminimize x scale 0/0\n");
    assert!(
        e.contains("a scale factor must be finite and nonzero"),
        "{e}"
    );
    let e = first_error("design x = 1\nminimize x\nsubject to x <= 3 scale 0\n");
    assert!(
        e.contains("a scale factor must be finite and nonzero"),
        "{e}"
    );
}

#[test]
fn a_byte_order_mark_is_accepted() {
    let m = ok("\u{feff}report 2\n");
    assert_eq!(report0(&m), [2.0]);
}

#[test]
fn four_thousand_nested_components_compile() {
    // Each component instantiates the previous one: scopes share the top level's
    // components instead of copying them (quadratic memory before: 2,000 took 1.9 GiB).
    let n = 4000;
    let mut text = String::from("model C0(x) {\n output y = x + 1\n}\n");
    for i in 1..n {
        text.push_str(&format!(
            "model C{i}(x) {{\n let c = C{}(x = x)\n output y = c.y + 1\n}}\n",
            i - 1
        ));
    }
    text.push_str(&format!(
        "design d = 0\nlet top = C{}(x = d)\nminimize top.y\nreport top.y\n",
        n - 1
    ));
    assert_eq!(report0(&ok(&text)), [n as f64]);
}
