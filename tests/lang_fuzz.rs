//! The parser and checker never panic: seeded mutations of every test and example model
//! (deleted, inserted, swapped characters, truncations, spliced lines), amplified ones
//! (a piece repeated thousands of times, deep bracket nesting, long operator chains, huge
//! shapes) and random token soup are compiled; errors are expected, a panic fails the
//! test, and a stack overflow or an allocation failure would abort the whole test binary.

use eel::runtime::check::Rng;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

const ALPHABET: &[&str] = &[
    "(",
    ")",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    ".",
    "=",
    "==",
    "<=",
    ">=",
    "+",
    "-",
    "*",
    "/",
    "^",
    "#",
    "\"",
    "\n",
    " ",
    "0",
    "1.5",
    "1e400",
    "-",
    "x",
    "let",
    "param",
    "design",
    "model",
    "output",
    "use",
    "in",
    "scale",
    "minimize",
    "maximize",
    "subject to",
    "report",
    "sum",
    "matmul",
    "[m]",
    "[kPa]",
    "[",
    "pi",
    "é",
    "∑",
    "\t",
];

fn compiles_without_panic(name: &str, text: &str) {
    let r = catch_unwind(AssertUnwindSafe(|| {
        if let Ok(m) = eel::compile_str(name, text) {
            // Whatever compiles also evaluates and differentiates without panicking.
            let mut ev = m.program.evaluator();
            let _ = m.gradients(&mut ev, &m.initial_design(), eel::Mode::Auto);
        }
    }));
    assert!(r.is_ok(), "panic on input:\n-----\n{text}\n-----");
}

fn seeds() -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut v = Vec::new();
    for dir in ["tests/lang", "models/examples"] {
        for e in std::fs::read_dir(root.join(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "eel") {
                v.push(std::fs::read_to_string(p).unwrap());
            }
        }
    }
    v.sort();
    v
}

fn char_boundary(s: &str, mut i: usize) -> usize {
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

#[test]
fn mutated_models_never_panic() {
    let mut rng = Rng::new(2024);
    let seeds = seeds();
    let mut n = 0;
    for s in &seeds {
        for _ in 0..60 {
            let mut t = s.clone();
            for _ in 0..1 + (rng.next_u64() % 3) {
                if t.is_empty() {
                    break;
                }
                let i = char_boundary(&t, (rng.next_u64() as usize) % t.len());
                match rng.next_u64() % 5 {
                    0 => {
                        let j =
                            char_boundary(&t, (i + 1 + (rng.next_u64() as usize) % 8).min(t.len()));
                        t.replace_range(i..j, "");
                    }
                    1 => t.insert_str(i, ALPHABET[(rng.next_u64() as usize) % ALPHABET.len()]),
                    2 => t.truncate(i),
                    3 => {
                        let lines: Vec<&str> = s.lines().collect();
                        let l = lines[(rng.next_u64() as usize) % lines.len()];
                        t.insert_str(i, &format!("\n{l}\n"));
                    }
                    _ => {
                        let j = char_boundary(&t, (rng.next_u64() as usize) % t.len());
                        let (a, b) = (i.min(j), i.max(j));
                        let piece = t[a..b].to_string();
                        t.replace_range(a..b, "");
                        let k = char_boundary(&t, (rng.next_u64() as usize) % t.len().max(1))
                            .min(t.len());
                        t.insert_str(k, &piece);
                    }
                }
            }
            compiles_without_panic("mutant.eel", &t);
            n += 1;
        }
    }
    assert!(n >= 600, "{n} mutants");
}

/// Mutations that make a model large rather than wrong: each must end in a result or an
/// error, never a stack overflow, an allocation abort or a hang (issue 22).
#[test]
fn amplified_models_never_crash() {
    let mut rng = Rng::new(22);
    let seeds = seeds();
    let mut n = 0;
    for s in &seeds {
        for _ in 0..4 {
            let mut t = s.clone();
            if t.is_empty() {
                continue;
            }
            let i = char_boundary(&t, (rng.next_u64() as usize) % t.len());
            let j = char_boundary(&t, (i + 1 + (rng.next_u64() as usize) % 40).min(t.len()));
            let piece = t[i..j].to_string();
            match rng.next_u64() % 5 {
                // A piece of the model repeated in place.
                0 => t.insert_str(i, &piece.repeat(1 + (rng.next_u64() % 3000) as usize)),
                // Deep nesting of brackets around a piece.
                1 => {
                    let depth = 100 + (rng.next_u64() % 2000) as usize;
                    let (o, c) = [("(", ")"), ("[", "]"), ("abs(", ")"), ("{", "}")]
                        [(rng.next_u64() % 4) as usize];
                    t.replace_range(i..j, &format!("{}{piece}{}", o.repeat(depth), c.repeat(depth)));
                }
                // A long flat chain or a long right-associative one.
                2 => {
                    let op = ["+1", "*1", "-x", "^1", "/2"][(rng.next_u64() % 5) as usize];
                    t.insert_str(j, &op.repeat(1 + (rng.next_u64() % 50_000) as usize));
                }
                // Huge declared shapes and loop counts.
                3 => t.push_str(
                    [
                        "\nparam huge[100000, 100000] = 1\n",
                        "\nlet e = eye(100000)\n",
                        "\nparam x[1000000000] = 0\nreport x\n",
                        "\nlet s = scan i in range(4294967296) with x = 0 { next x = x + 1 }\nreport s.x\n",
                    ][(rng.next_u64() % 4) as usize],
                ),
                // Many chained lets.
                _ => {
                    let k = 1 + (rng.next_u64() % 5000) as usize;
                    t.push_str("\nlet chain0 = 1\n");
                    for m in 1..k {
                        t.push_str(&format!("let chain{m} = chain{} + 1\n", m - 1));
                    }
                }
            }
            compiles_without_panic("amplified.eel", &t);
            n += 1;
        }
    }
    assert!(n >= 40, "{n} amplified mutants");
}

#[test]
fn token_soup_never_panics() {
    let mut rng = Rng::new(7);
    for _ in 0..1500 {
        let len = 1 + rng.next_u64() % 40;
        let t: String = (0..len)
            .map(|_| ALPHABET[(rng.next_u64() as usize) % ALPHABET.len()])
            .collect::<Vec<_>>()
            .join(" ");
        compiles_without_panic("soup.eel", &t);
    }
    for t in [
        "",
        "#",
        "let",
        "let x =",
        "design x[0] = 1",
        "design x[99999999999999999999] = 1",
        "param a = [[1], [1, 2]]",
        "let a = [] ",
        "report 1 [",
        "report 1 [m",
        "use \"/nonexistent.eel\"",
        "let x = 1e999 - 1e999\nminimize x",
    ] {
        compiles_without_panic("edge.eel", t);
    }
}
