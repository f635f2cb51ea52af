//! Rendering of diagnostics like rustc (file:line:column, the source line, the span
//! underlined, secondary labels and hints), with `codespan-reporting`, as plain text.

use codespan_reporting::diagnostic::{Diagnostic as CsDiagnostic, Label, Severity as CsSeverity};
use codespan_reporting::files::SimpleFiles;
use codespan_reporting::term::{self, Config};
use eel_lang::{Diagnostic, Severity, SourceMap};

/// Renders diagnostics to a string (with ANSI colours when `color`).
pub fn render(sources: &SourceMap, diags: &[Diagnostic]) -> String {
    let mut files = SimpleFiles::new();
    for i in 0..sources.len() {
        files.add(sources.name(i).to_string(), sources.text(i).to_string());
    }
    let clamp = |file: usize, start: usize, end: usize| {
        let len = sources.text(file).len();
        let s = start.min(len);
        (s, end.min(len).max(s))
    };
    let config = Config::default();
    let mut out = String::new();
    for d in diags {
        let sev = match d.severity {
            Severity::Error => CsSeverity::Error,
            Severity::Warning => CsSeverity::Warning,
        };
        let mut labels = Vec::new();
        if sources.len() > d.span.file {
            let (s, e) = clamp(d.span.file, d.span.start, d.span.end);
            labels.push(Label::primary(d.span.file, s..e).with_message(d.label.clone()));
        }
        for (span, msg) in &d.secondary {
            if sources.len() > span.file {
                let (s, e) = clamp(span.file, span.start, span.end);
                labels.push(Label::secondary(span.file, s..e).with_message(msg.clone()));
            }
        }
        let cd = CsDiagnostic::new(sev)
            .with_message(d.message.clone())
            .with_labels(labels)
            .with_notes(d.hints.iter().map(|h| format!("help: {h}")).collect());
        match term::emit_into_string(&config, &files, &cd) {
            Ok(text) => out.push_str(&text),
            Err(_) => out.push_str(&sources.render_plain(d)),
        }
    }
    out
}
