//! `eelc fmt FILE...`: format `.eel` files in place (`eel::lang::parse::fmt`), or with
//! `--check` list the files that formatting would change.
//!
//! A file is rewritten atomically: the formatted text goes to a temporary file beside
//! it, which then replaces it by a rename (the original's permissions kept). If the file
//! changed on disk while it was being formatted, it is left alone, so nothing saved in
//! between is lost. A file that does not parse is reported and left as it is.

use eel::lang::SourceMap;
use eel::lang::parse::fmt::format;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Runs `eelc fmt`. Exit status: 0 when every file is formatted (or, with `--check`,
/// already was), 1 with `--check` when a file would change, 2 when a file cannot be read
/// or written, or (without `--check`) does not parse.
pub fn fmt(files: &[PathBuf], check: bool) -> ExitCode {
    let mut changed = 0usize;
    let mut failed = false;
    for file in files {
        let text = match std::fs::read(file) {
            Ok(b) => match String::from_utf8(b) {
                Ok(t) => t,
                Err(_) => {
                    eprintln!("error: {}: not UTF-8 text", file.display());
                    failed = true;
                    continue;
                }
            },
            Err(e) => {
                eprintln!("error: cannot read `{}`: {e}", file.display());
                failed = true;
                continue;
            }
        };
        let formatted = match format(&text) {
            Ok(f) => f,
            Err(d) => {
                let mut sources = SourceMap::new();
                sources.add(&file.display().to_string(), &text);
                eprint!("{}", eel::render::render(&sources, &[*d]));
                if check {
                    eprintln!("note: {} does not parse; not checked", file.display());
                } else {
                    eprintln!("error: {} does not parse; left as it is", file.display());
                    failed = true;
                }
                continue;
            }
        };
        if formatted == text {
            continue;
        }
        changed += 1;
        if check {
            println!("{}", file.display());
            continue;
        }
        if let Err(e) = replace(file, &text, &formatted) {
            eprintln!("error: cannot write `{}`: {e}", file.display());
            failed = true;
        }
    }
    if check && changed > 0 {
        eprintln!(
            "{changed} file{} would be reformatted (run `eelc fmt` on {})",
            if changed == 1 { "" } else { "s" },
            if changed == 1 { "it" } else { "them" }
        );
    }
    if failed {
        ExitCode::from(2)
    } else if check && changed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

/// Replaces `file`, whose content was `old`, by `new`: through a temporary file in the
/// same directory and a rename; refused if `file` no longer holds `old`.
fn replace(file: &Path, old: &str, new: &str) -> std::io::Result<()> {
    let dir = file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = file
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{name}.eelc-fmt-{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        f.write_all(new.as_bytes())?;
        f.sync_all()?;
        drop(f);
        if let Ok(meta) = std::fs::metadata(file) {
            std::fs::set_permissions(&tmp, meta.permissions())?;
        }
        if std::fs::read(file)? != old.as_bytes() {
            return Err(std::io::Error::other(
                "it changed while it was being formatted; left as it is",
            ));
        }
        std::fs::rename(&tmp, file)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
