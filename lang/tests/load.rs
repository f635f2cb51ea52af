//! `load(path)` (issue 21 item 5): compile-time constants from CSV, JSON and `.npy` files,
//! relative to the `.eel` file holding the call; every error located at the call and
//! naming the data file.

use eel_lang::{Model, compile_file};
use eel_runtime::Registry;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The size limit is process-wide: the test that lowers it runs alone.
static LIMIT: Mutex<()> = Mutex::new(());

/// A fresh directory for one test.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("eel-load-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn compile(path: &Path) -> Result<Model, Vec<String>> {
    compile_file(path, &Registry::with_primitives()).map_err(|(s, d)| {
        d.iter()
            .filter(|d| d.is_error())
            .map(|e| format!("{}: {}", s.location(e.span), e.message))
            .collect()
    })
}

/// Report `i` at the initial design.
fn report(m: &Model, i: usize) -> (Vec<usize>, Vec<f64>) {
    let out = m
        .program
        .evaluator()
        .eval(&m.inputs(&m.initial_design()))
        .unwrap();
    let t = &out[m.reports[i].output];
    (t.shape().dims().to_vec(), t.data().to_vec())
}

fn npy_f8(shape: &str, values: &[f64]) -> Vec<u8> {
    npy(false, shape, values)
}

fn npy(fortran: bool, shape: &str, values: &[f64]) -> Vec<u8> {
    let f = if fortran { "True" } else { "False" };
    let mut h = format!("{{'descr': '<f8', 'fortran_order': {f}, 'shape': {shape}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend((h.len() as u16).to_le_bytes());
    b.extend(h.as_bytes());
    b.extend(values.iter().flat_map(|v| v.to_le_bytes()));
    b
}

#[test]
fn each_format_with_shapes_and_units() {
    let _g = LIMIT.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("formats");
    std::fs::write(d.join("t.csv"), "a,b\n1,2\n3,4\n5,6\n").unwrap();
    std::fs::write(d.join("col.csv"), "1\n2\n3\n").unwrap();
    std::fs::write(d.join("v.json"), "[[1.5, 2], [3, 4]]").unwrap();
    std::fs::write(d.join("m.npy"), npy_f8("(3,)", &[0.25, 0.5, 1.0])).unwrap();
    let src = d.join("m.eel");
    std::fs::write(
        &src,
        "param t[3, 2] = load(\"t.csv\") * 1 [mm]\n\
         let c = load(\"col.csv\")\n\
         let v = load(\"v.json\") [0, 1]\n\
         let n = load(\"m.npy\")\n\
         report t, c, v, n\n",
    )
    .unwrap();
    let m = compile(&src).unwrap_or_else(|e| panic!("{e:#?}"));
    let (shape, vals) = report(&m, 0);
    assert_eq!(shape, vec![3, 2]);
    assert_eq!(vals, vec![0.001, 0.002, 0.003, 0.004, 0.005, 0.006]);
    assert_eq!(
        m.params[0].dim,
        eel_lang::units::Unit::parse("m").unwrap().dim
    );
    assert_eq!(report(&m, 1), (vec![3], vec![1.0, 2.0, 3.0]));
    assert_eq!(report(&m, 2), (vec![], vec![2.0]));
    assert_eq!(report(&m, 3), (vec![3], vec![0.25, 0.5, 1.0]));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn paths_are_relative_to_the_file_with_the_call() {
    let _g = LIMIT.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("relative");
    std::fs::create_dir_all(d.join("parts/data")).unwrap();
    std::fs::write(d.join("parts/data/k.json"), "[7, 8]").unwrap();
    std::fs::write(
        d.join("parts/spring.eel"),
        "let k = load(\"data/k.json\")\n",
    )
    .unwrap();
    let src = d.join("main.eel");
    std::fs::write(&src, "use \"parts/spring.eel\"\nreport k\n").unwrap();
    let m = compile(&src).unwrap_or_else(|e| panic!("{e:#?}"));
    assert_eq!(report(&m, 0), (vec![2], vec![7.0, 8.0]));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn errors_name_the_call_and_the_data_file() {
    let _g = LIMIT.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("errors");
    std::fs::write(d.join("bad.csv"), "1,2\n3,4x\n").unwrap();
    std::fs::write(d.join("ragged.json"), "[[1, 2],\n [3]]").unwrap();
    std::fs::write(d.join("f.npy"), npy(true, "(1,)", &[1.0])).unwrap();
    let src = d.join("m.eel");
    std::fs::write(
        &src,
        "let a = load(\"missing.csv\")\n\
         let b = load(\"bad.csv\")\n\
         let c =  load(\"ragged.json\")\n\
         let e = load(\"f.npy\")\n\
         let f = load(path = \"bad.csv\")\n\
         report a + b + c + e + f\n",
    )
    .unwrap();
    let e = compile(&src).unwrap_err();
    let shown = src.display().to_string();
    let data = d.display().to_string();
    assert_eq!(e.len(), 5, "{e:#?}");
    assert!(
        e[0].starts_with(&format!("{shown}:1:9: cannot load `{data}/missing.csv`")),
        "{e:#?}"
    );
    assert!(
        e[1].starts_with(&format!(
            "{shown}:2:9: cannot load `{data}/bad.csv`: line 2, field 2: `4x` is not a number"
        )),
        "{e:#?}"
    );
    assert!(
        e[2].starts_with(&format!("{shown}:3:10: cannot load `{data}/ragged.json`: line 2, column 2: an array of 1 elements")),
        "{e:#?}"
    );
    assert!(e[3].contains("Fortran"), "{e:#?}");
    assert!(e[4].contains("`load` has no argument `path`"), "{e:#?}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_size_limit_applies() {
    let _g = LIMIT.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("limit");
    std::fs::write(d.join("big.csv"), "1,2,3\n4,5,6\n").unwrap();
    std::fs::write(d.join("big.npy"), npy_f8("(6,)", &[1.0; 6])).unwrap();
    let src = d.join("m.eel");
    std::fs::write(
        &src,
        "let a = load(\"big.csv\")\nlet b = load(\"big.npy\")\nreport a, b\n",
    )
    .unwrap();
    let before = eel_lang::max_elements();
    eel_lang::set_max_elements(4);
    let e = compile(&src);
    eel_lang::set_max_elements(before);
    let e = e.unwrap_err();
    assert_eq!(e.len(), 2, "{e:#?}");
    assert!(e[0].contains("big.csv`: more than 4 values"), "{e:#?}");
    assert!(e[1].contains("big.npy`: the array has shape [6]"), "{e:#?}");
    assert!(compile(&src).is_ok());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_name_may_shadow_load() {
    let _g = LIMIT.lock().unwrap_or_else(|e| e.into_inner());
    let d = dir("shadow");
    let src = d.join("m.eel");
    std::fs::write(&src, "let load = 2\nlet x = load(\"a.csv\")\nreport load\n").unwrap();
    let e = compile(&src).unwrap_err();
    assert!(e[0].contains("`load` is a value, not a function"), "{e:#?}");
    std::fs::remove_dir_all(&d).unwrap();
}
