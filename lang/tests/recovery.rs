//! Error recovery (issue 21 item 1): every syntax error of a file is reported in one
//! compilation, each at its own line and column, and checking carries on past them
//! without reporting the uses of the broken declarations.

use eel_lang::{Diagnostic, SourceMap, compile_str};
use eel_runtime::Registry;

/// Every error of compiling `text`, as `LINE:COL: message`.
fn errors(text: &str) -> Vec<String> {
    errors_in(text, None)
}

fn errors_in(text: &str, dir: Option<&std::path::Path>) -> Vec<String> {
    match compile_str("t.eel", text, dir, &Registry::with_primitives()) {
        Ok(_) => Vec::new(),
        Err((s, d)) => render(&s, &d),
    }
}

fn render(s: &SourceMap, d: &[Diagnostic]) -> Vec<String> {
    d.iter()
        .filter(|d| d.is_error())
        .map(|e| {
            let (l, c) = s.line_col(e.span.file, e.span.start);
            format!("{}:{l}:{c}: {}", s.name(e.span.file), e.message)
        })
        .collect()
}

#[test]
fn three_syntax_errors_three_diagnostics() {
    let src = "\
param mass = 3 [kg]
let a = mass *
let b = 2 [m]
design = 4
let c = (b + 1 [m]
report b
";
    let e = errors(src);
    assert_eq!(e.len(), 3, "{e:#?}");
    assert!(
        e[0].starts_with("t.eel:3:1: syntax error: expected"),
        "{e:#?}"
    );
    assert!(
        e[1].starts_with("t.eel:4:8: syntax error: expected a name"),
        "{e:#?}"
    );
    assert!(
        e[2].starts_with("t.eel:6:1: syntax error: expected"),
        "{e:#?}"
    );
}

#[test]
fn checking_continues_past_syntax_errors() {
    // The unknown name and the unit mismatch are found although the file has syntax
    // errors; the uses of `a` (broken) are not reported.
    let src = "\
let a = 2 +
let b = a * 3
let c = mas
let d = 1 [m] + 1 [s]
report b, a
";
    let e = errors(src);
    assert_eq!(e.len(), 3, "{e:#?}");
    assert!(e[0].starts_with("t.eel:2:1: syntax error"), "{e:#?}");
    assert!(e[1].starts_with("t.eel:3:9: unknown name `mas`"), "{e:#?}");
    assert!(e[2].starts_with("t.eel:4:9: unit mismatch"), "{e:#?}");
}

#[test]
fn no_cascade_from_broken_declarations() {
    // A broken component header, a broken design variable, a broken parameter, a broken
    // `use`: their names are used below and nothing but the syntax errors is reported.
    let src = "\
model Box(w [m], ) h [m]) {
  output area = w * h
}
design x = 1 [m] in [0, 2 [m]
param p[2] = [1, 2
use beam,
let area = Box(w = x, h = x).area * p[0]
let y = beam.anything(1)
minimize area
report y
";
    let e = errors(src);
    assert_eq!(e.len(), 4, "{e:#?}");
    for (i, line) in [1, 5, 6, 7].iter().enumerate() {
        assert!(
            e[i].starts_with(&format!("t.eel:{line}:")) && e[i].contains("syntax error"),
            "{e:#?}"
        );
    }
}

#[test]
fn errors_inside_a_component_body() {
    let src = "\
model Bar(L [m], A [m^2]) {
  let V = L * A *
  let m = 2700 [kg/m^3] * V
  let bad = (L
  output mass = m
  output len = L
}
let b = Bar(L = 2 [m], A = 1 [cm^2])
report b.len, b.mass
";
    let e = errors(src);
    assert_eq!(e.len(), 2, "{e:#?}");
    assert!(e[0].starts_with("t.eel:3:3: syntax error"), "{e:#?}");
    assert!(e[1].starts_with("t.eel:5:3: syntax error"), "{e:#?}");
}

#[test]
fn a_missing_closing_brace() {
    let src = "\
model Bar(L [m]) {
  output len = L
let b = Bar(L = 2 [m]).len
param q = 3 +
report b
";
    // `let b` reads as a body item of the unclosed component: the error is at `param`,
    // and `b` (a name in the dropped component) is not reported as unknown.
    let e = errors(src);
    assert_eq!(e.len(), 2, "{e:#?}");
    assert!(e[0].starts_with("t.eel:4:1: syntax error"), "{e:#?}");
    assert!(e[1].starts_with("t.eel:5:1: syntax error"), "{e:#?}");
}

#[test]
fn solve_bodies_and_braces_in_broken_declarations() {
    // The broken `let` holds a `solve` body with `let`s inside braces: they are no
    // boundary; the next top-level declaration is.
    let src = "\
let x = solve y = 1 such that {
  let z = y * 2
  z == 4 +
}
let w = 2 *
report 1
";
    let e = errors(src);
    assert_eq!(e.len(), 2, "{e:#?}");
    assert!(e[0].starts_with("t.eel:4:1: syntax error"), "{e:#?}");
    assert!(e[1].starts_with("t.eel:6:1: syntax error"), "{e:#?}");
}

#[test]
fn errors_in_every_used_file() {
    let dir = std::env::temp_dir().join(format!("eel-recovery-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("parts.eel"), "let k = 2 *\nlet j = 3\nparam = 1\n").unwrap();
    let e = errors_in(
        "use \"parts.eel\"\nlet a = k + j\nlet b = 1 +\nreport a\n",
        Some(&dir),
    );
    std::fs::remove_dir_all(&dir).unwrap();
    // The root file's errors first, then those of the files it uses.
    assert_eq!(e.len(), 3, "{e:#?}");
    assert!(e[0].starts_with("t.eel:4:1: syntax error"), "{e:#?}");
    assert!(e[1].contains("parts.eel:2:1: syntax error"), "{e:#?}");
    assert!(e[2].contains("parts.eel:3:7: syntax error"), "{e:#?}");
}

#[test]
fn recovered_files_still_compile_nothing() {
    // A file whose only errors are syntax errors does not compile.
    assert_eq!(errors("let a = 1\nreport a\n"), Vec::<String>::new());
    assert_eq!(errors("let a = 1 +\nreport 2\n").len(), 1);
}

#[test]
fn too_deep_nesting_still_stops() {
    let src = format!(
        "let a = {}1{}\nlet b = +\n",
        "(".repeat(300),
        ")".repeat(300)
    );
    let e = errors(&src);
    assert_eq!(e.len(), 1, "{e:#?}");
    assert!(e[0].contains("nested deeper"), "{e:#?}");
}
