//! Path attributes (`AttrKind::Path`): a relative path resolves against the directory of
//! the `.eel` file in which the string is written, also through a `let` of a used file.

use eel_lang::compile_file;
use eel_runtime::{Arity, AttrKind, AttrSpec, OpError, OpInfo, Registry};

/// `demo.echo(file = ...)` fails with the path it was given, so the diagnostic shows it.
fn registry() -> Registry {
    let mut r = Registry::with_primitives();
    r.register(OpInfo::new(
        "demo.echo",
        "reports its path",
        Arity::Fixed(vec![]),
        vec![
            AttrSpec::required("file", AttrKind::Path),
            AttrSpec::optional(
                "label",
                AttrKind::Str,
                eel_runtime::Attr::Str(String::new()),
            ),
        ],
        |a| {
            Err(OpError::invalid(
                "demo.echo",
                format!(
                    "path <{}> label <{}>",
                    a.str("demo.echo", "file")?,
                    a.str("demo.echo", "label")?
                ),
            ))
        },
    ))
    .unwrap();
    r
}

#[test]
fn relative_paths_resolve_against_the_file_that_writes_them() {
    let dir = std::env::temp_dir().join(format!("eel-paths-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("lib")).unwrap();
    std::fs::write(dir.join("lib/parts.eel"), "let data = \"data/v.json\"\n").unwrap();
    std::fs::write(
        dir.join("model.eel"),
        "use demo\nuse \"lib/parts.eel\"\nreport demo.echo(data)\nreport demo.echo(\"here.json\", \"x.json\")\nreport demo.echo(\"/abs/v.json\")\n",
    )
    .unwrap();
    let (s, d) = compile_file(&dir.join("model.eel"), &registry()).unwrap_err();
    let text: String = d.iter().map(|d| s.render_plain(d)).collect();
    let lib = dir.join("lib").join("data/v.json").display().to_string();
    let here = dir.join("here.json").display().to_string();
    assert!(text.contains(&format!("path <{lib}>")), "{text}");
    // A plain string attribute is left alone.
    assert!(
        text.contains(&format!("path <{here}> label <x.json>")),
        "{text}"
    );
    assert!(text.contains("path </abs/v.json>"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}
