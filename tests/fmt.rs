//! `eelc fmt` on every `.eel` file of the repository (`git ls-files '*.eel'`): formatting
//! is idempotent, and the formatted file compiles to the same model as the original (the
//! same graph and instruction counts, inputs and outputs) or fails with the same
//! messages. Then the command itself: `--check` lists a file that would change and
//! exits 1, a rewrite is in place and leaves a formatted file, a file that does not
//! parse is left alone.

use eel::lang::parse::fmt::format;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo_files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("git")
        .args(["ls-files", "*.eel"])
        .current_dir(root)
        .output()
        .expect("git runs");
    assert!(out.status.success(), "git ls-files failed");
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| root.join(l))
        .collect()
}

/// What a compilation amounts to, without source positions.
fn summary(r: &Result<eel::Model, eel::CompileError>) -> String {
    match r {
        Ok(m) => format!(
            "ok: {} designs {:?}, params {:?}, objective {}, {} constraints, reports {:?}, {} nodes, {} instructions, warnings {:?}",
            m.designs.len(),
            m.designs
                .iter()
                .map(|d| (&d.name, d.shape.clone(), d.initial.data().to_vec()))
                .collect::<Vec<_>>(),
            m.params
                .iter()
                .map(|p| (&p.name, p.value.data().to_vec()))
                .collect::<Vec<_>>(),
            m.objective.is_some(),
            m.constraints.len(),
            m.reports
                .iter()
                .map(|r| r.label.clone())
                .collect::<Vec<_>>(),
            m.graph_nodes,
            m.program.stats().instructions,
            m.warnings
                .iter()
                .map(|w| w.message.clone())
                .collect::<Vec<_>>(),
        ),
        Err(e) => format!(
            "error: {:?}",
            e.diagnostics
                .iter()
                .map(|d| d.message.clone())
                .collect::<Vec<_>>()
        ),
    }
}

#[test]
fn every_repository_file_formats_idempotently_to_the_same_model() {
    let files = repo_files();
    assert!(files.len() > 10, "found {} .eel files", files.len());
    let registry = eel::stdlib::registry();
    let mut formatted_count = 0;
    for path in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let once = match format(&text) {
            Ok(f) => f,
            Err(d) => {
                // Only the language suite's syntax-error cases do not parse.
                assert!(
                    d.message.starts_with("syntax error"),
                    "{}: {}",
                    path.display(),
                    d.message
                );
                continue;
            }
        };
        formatted_count += 1;
        let twice = format(&once).unwrap();
        assert_eq!(
            once,
            twice,
            "{}: formatting is not idempotent",
            path.display()
        );
        let name = path.display().to_string();
        let compile = |t: &str| {
            eel::lang::compile_str(&name, t, path.parent(), &registry).map_err(
                |(sources, diagnostics)| eel::CompileError {
                    sources,
                    diagnostics,
                },
            )
        };
        let (a, b) = (summary(&compile(&text)), summary(&compile(&once)));
        assert_eq!(
            a,
            b,
            "{}: the formatted file compiles differently",
            path.display()
        );
    }
    assert!(formatted_count + 3 >= files.len());
}

#[test]
fn the_command_checks_and_rewrites_in_place() {
    let dir = std::env::temp_dir().join(format!("eel-fmt-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let messy = dir.join("messy.eel");
    let clean = dir.join("clean.eel");
    let broken = dir.join("broken.eel");
    std::fs::write(&messy, "param  a=1 # one\nreport a*2\n").unwrap();
    std::fs::write(&clean, "param a = 1  # one\nreport a * 2\n").unwrap();
    std::fs::write(&broken, "let x = (\n").unwrap();
    let eelc = env!("CARGO_BIN_EXE_eelc");

    let out = Command::new(eelc)
        .args(["fmt", "--check"])
        .args([&messy, &clean, &broken])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let listed = String::from_utf8(out.stdout).unwrap();
    assert_eq!(listed.trim(), messy.display().to_string());

    let out = Command::new(eelc)
        .args(["fmt"])
        .args([&messy, &clean])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    assert_eq!(
        std::fs::read_to_string(&messy).unwrap(),
        "param a = 1  # one\nreport a * 2\n"
    );
    let out = Command::new(eelc)
        .args(["fmt", "--check"])
        .args([&messy, &clean])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");

    // A file that does not parse is an error and is not touched; no temporary file is
    // left behind.
    let out = Command::new(eelc)
        .args(["fmt"])
        .arg(&broken)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert_eq!(std::fs::read_to_string(&broken).unwrap(), "let x = (\n");
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left.len(), 3, "{left:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
