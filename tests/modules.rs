//! `use`: a standard-library module may be used by a file and by the files it uses (a
//! diamond is not "defined twice"), and a file used twice is read once.

use std::path::PathBuf;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("eel_modules_{name}_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_diamond_of_uses_compiles() {
    let d = dir("diamond");
    std::fs::write(d.join("shared.eel"), "use geometry\nlet half = 0.5\n").unwrap();
    std::fs::write(
        d.join("left.eel"),
        "use geometry\nuse \"shared.eel\"\nlet l = half + 1\n",
    )
    .unwrap();
    std::fs::write(
        d.join("right.eel"),
        "use geometry\nuse \"shared.eel\"\nlet r = half + 2\n",
    )
    .unwrap();
    std::fs::write(
        d.join("main.eel"),
        "use geometry\nuse geometry\nuse \"left.eel\"\nuse \"right.eel\"\nreport l + r\n",
    )
    .unwrap();
    let m = eel::compile_file(d.join("main.eel")).unwrap_or_else(|e| panic!("{e}"));
    let out = m
        .program
        .evaluator()
        .eval(&m.inputs(&m.initial_design()))
        .unwrap();
    assert_eq!(out[m.reports[0].output].item(), Some(4.0));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_name_defined_twice_is_still_an_error() {
    let d = dir("twice");
    std::fs::write(d.join("a.eel"), "let geometry = 1\n").unwrap();
    std::fs::write(
        d.join("main.eel"),
        "use geometry\nuse \"a.eel\"\nreport 1\n",
    )
    .unwrap();
    let e = match eel::compile_file(d.join("main.eel")) {
        Ok(_) => panic!("`geometry` is both a module and a let"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("`geometry` is defined twice"), "{e}");
    std::fs::remove_dir_all(&d).ok();
}
