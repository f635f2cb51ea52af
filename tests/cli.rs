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
