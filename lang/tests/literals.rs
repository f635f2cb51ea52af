//! Array literals: the fast path for plain numbers (one token per element) gives the same
//! values as the general path, falls back for everything else, and stays linear in size
//! (a literal of a million numbers compiles; the timing is in docs/performance.md).

use eel_lang::compile_str;
use eel_runtime::{Registry, Tensor};

fn reports(text: &str) -> Vec<Tensor> {
    let m =
        compile_str("t.eel", text, None, &Registry::with_primitives()).unwrap_or_else(|(s, d)| {
            panic!(
                "{}",
                d.iter().map(|d| s.render_plain(d)).collect::<String>()
            )
        });
    let out = m
        .program
        .evaluator()
        .eval(&m.inputs(&m.initial_design()))
        .unwrap();
    m.reports.iter().map(|r| out[r.output].clone()).collect()
}

#[test]
fn plain_number_literals_equal_the_general_path() {
    // Left: the fast path. Right: forced through expressions (parentheses, unary minus).
    let r = reports(
        "report [1, -2, 3.5e-1, .25, 7., -0.0]\n\
         report [(1), -(2), (3.5e-1), (.25), (7.), -(0.0)]\n\
         report [1, 2, 3] [mm]\n\
         report [(1), 2, 3] [mm]\n\
         report [1 [mm], 2 [mm], 3 [mm]]\n\
         report [[1, 2], [3, -4]]\n\
         report [-1^2, 2*3, 2e0]\n",
    );
    assert_eq!(r[0].data(), r[1].data());
    assert_eq!(r[0].data(), &[1.0, -2.0, 0.35, 0.25, 7.0, -0.0]);
    assert_eq!(r[2].data(), r[3].data());
    assert_eq!(r[2].data(), r[4].data());
    assert!((r[2].data()[2] - 3e-3).abs() < 1e-18);
    assert_eq!(r[5].dims(), &[2, 2]);
    assert_eq!(r[5].data(), &[1.0, 2.0, 3.0, -4.0]);
    assert_eq!(r[6].data(), &[-1.0, 6.0, 2.0]);
}

#[test]
fn a_million_number_literal_compiles_and_holds_its_values() {
    let n = 1_000_000;
    let body: Vec<String> = (0..n)
        .map(|i| format!("{}", i as f64 * 0.5 - 1.0))
        .collect();
    let text = format!(
        "param a[{n}] = [{}]\nreport sum(a)\nreport a[{}]\n",
        body.join(", "),
        n - 1
    );
    let r = reports(&text);
    let want: f64 = (0..n).map(|i| i as f64 * 0.5 - 1.0).sum();
    assert_eq!(r[0].item().unwrap(), want);
    assert_eq!(r[1].item().unwrap(), (n - 1) as f64 * 0.5 - 1.0);
}

#[test]
fn an_error_inside_a_numeric_literal_is_located() {
    let Err(e) = compile_str(
        "t.eel",
        "report [1, 2, 3x]\n",
        None,
        &Registry::with_primitives(),
    ) else {
        panic!("a syntax error was expected");
    };
    let text: String = e.1.iter().map(|d| e.0.render_plain(d)).collect();
    assert!(text.contains("t.eel:1:"), "{text}");
}

#[test]
fn unary_plus_is_the_identity() {
    let r = reports(
        "param a = 2\n\
         report +a, -+a, 3 * +a, +a^2, [+1, -2] , +(a - 5)\n",
    );
    assert_eq!(r[0].item(), Some(2.0));
    assert_eq!(r[1].item(), Some(-2.0));
    assert_eq!(r[2].item(), Some(6.0));
    assert_eq!(r[3].item(), Some(4.0));
    assert_eq!(r[4].data(), &[1.0, -2.0]);
    assert_eq!(r[5].item(), Some(-3.0));
}
