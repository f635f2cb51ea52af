//! Diagnostics: errors and warnings with a primary span, secondary labelled spans and
//! hints, collected into lists (never stopping at the first). Rendering with source lines
//! happens in the command line (`eelc`), not here.

use crate::ast::Span;

/// How serious a diagnostic is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Severity {
    /// The model cannot be compiled.
    Error,
    /// Suspicious but accepted.
    Warning,
}

/// One message about the source.
#[derive(Clone, Debug, PartialEq)]
pub struct Diagnostic {
    /// Error or warning.
    pub severity: Severity,
    /// The main message.
    pub message: String,
    /// The primary location.
    pub span: Span,
    /// A short label under the primary span.
    pub label: String,
    /// Other locations with their labels (e.g. the other operand of a unit mismatch).
    pub secondary: Vec<(Span, String)>,
    /// Suggestions ("did you mean `mass`?").
    pub hints: Vec<String>,
}

impl Diagnostic {
    /// An error at `span`.
    pub fn error(span: Span, message: impl Into<String>) -> Self {
        Diagnostic {
            severity: Severity::Error,
            message: message.into(),
            span,
            label: String::new(),
            secondary: Vec::new(),
            hints: Vec::new(),
        }
    }

    /// A warning at `span`.
    pub fn warning(span: Span, message: impl Into<String>) -> Self {
        Diagnostic {
            severity: Severity::Warning,
            ..Diagnostic::error(span, message)
        }
    }

    /// Sets the primary label.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }

    /// Adds a secondary label.
    pub fn with_secondary(mut self, span: Span, label: impl Into<String>) -> Self {
        self.secondary.push((span, label.into()));
        self
    }

    /// Adds a hint.
    pub fn with_hint(mut self, hint: impl Into<String>) -> Self {
        self.hints.push(hint.into());
        self
    }

    /// Whether this is an error.
    pub fn is_error(&self) -> bool {
        self.severity == Severity::Error
    }
}

/// Source files by index, for spans and rendering.
#[derive(Clone, Debug, Default)]
pub struct SourceMap {
    files: Vec<(String, String)>,
    /// Byte offset of the start of every line, per file (for fast line/column lookup).
    line_starts: Vec<Vec<usize>>,
    /// Per file, for every multi-byte character: its byte offset and the number of extra
    /// bytes (beyond one per character) up to and including it. A column is then a
    /// byte difference minus a difference of two binary-searched counts, so a lookup is
    /// O(log n) even on a megabyte-long line (the compiler locates every node it builds).
    multibyte: Vec<Vec<(usize, usize)>>,
}

impl SourceMap {
    /// An empty map.
    pub fn new() -> Self {
        SourceMap::default()
    }

    /// Adds a file (name, text) and returns its index.
    pub fn add(&mut self, name: &str, text: &str) -> usize {
        self.files.push((name.to_string(), text.to_string()));
        let mut starts = vec![0];
        starts.extend(text.match_indices('\n').map(|(i, _)| i + 1));
        self.line_starts.push(starts);
        let mut extra = 0;
        let multibyte = text
            .char_indices()
            .filter(|(_, c)| c.len_utf8() > 1)
            .map(|(i, c)| {
                extra += c.len_utf8() - 1;
                (i, extra)
            })
            .collect();
        self.multibyte.push(multibyte);
        self.files.len() - 1
    }

    /// Name of file `i`.
    pub fn name(&self, i: usize) -> &str {
        self.files.get(i).map_or("<unknown>", |f| f.0.as_str())
    }

    /// Text of file `i`.
    pub fn text(&self, i: usize) -> &str {
        self.files.get(i).map_or("", |f| f.1.as_str())
    }

    /// Number of files.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether no file was added.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// 1-based line and column (in characters) of a byte offset.
    pub fn line_col(&self, file: usize, offset: usize) -> (usize, usize) {
        let text = self.text(file);
        let offset = floor_char_boundary(text, offset.min(text.len()));
        let Some(starts) = self.line_starts.get(file) else {
            return (1, 1);
        };
        let line = starts.partition_point(|&s| s <= offset).max(1);
        let extra_before = |at: usize| -> usize {
            let mb = &self.multibyte[file];
            match mb.partition_point(|&(i, _)| i < at) {
                0 => 0,
                k => mb[k - 1].1,
            }
        };
        let start = starts[line - 1];
        let col = (offset - start) - (extra_before(offset) - extra_before(start)) + 1;
        (line, col)
    }

    /// `file:line:column` of a span's start.
    pub fn location(&self, span: Span) -> String {
        let (l, c) = self.line_col(span.file, span.start);
        format!("{}:{l}:{c}", self.name(span.file))
    }

    /// Plain-text rendering of one diagnostic (used in tests and when colour rendering is
    /// not wanted): `error: message\n  --> file:line:col\n   | source line\n   | ^^^^ label`.
    pub fn render_plain(&self, d: &Diagnostic) -> String {
        let kind = match d.severity {
            Severity::Error => "error",
            Severity::Warning => "warning",
        };
        let mut out = format!("{kind}: {}\n", d.message);
        let mut one = |span: Span, label: &str, primary: bool| {
            let (line, col) = self.line_col(span.file, span.start);
            let text = self.text(span.file);
            let src = text.lines().nth(line - 1).unwrap_or("");
            let width = {
                let end = span.end.min(text.len()).max(span.start);
                let seg =
                    &text[floor_char_boundary(text, span.start)..floor_char_boundary(text, end)];
                seg.split('\n')
                    .next()
                    .map_or(1, |s| s.chars().count())
                    .max(1)
            };
            let mark = if primary { '^' } else { '-' };
            out.push_str(&format!("  --> {}:{line}:{col}\n", self.name(span.file)));
            out.push_str(&format!("   | {src}\n"));
            out.push_str(&format!(
                "   | {}{} {label}\n",
                " ".repeat(col - 1),
                mark.to_string().repeat(width)
            ));
        };
        one(d.span, &d.label, true);
        for (s, l) in &d.secondary {
            one(*s, l, false);
        }
        for h in &d.hints {
            out.push_str(&format!("   = help: {h}\n"));
        }
        out
    }
}

fn floor_char_boundary(s: &str, mut i: usize) -> usize {
    i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_count_characters_not_bytes() {
        let text = "let µ = 1 # σ ≥ 0\nreport µ + ∂x # é\n\nabc";
        let mut m = SourceMap::new();
        let f = m.add("t.eel", text);
        for (offset, _) in text.char_indices().chain([(text.len(), ' ')]) {
            let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
            let want = (
                text[..offset].matches('\n').count() + 1,
                text[line_start..offset].chars().count() + 1,
            );
            assert_eq!(m.line_col(f, offset), want, "offset {offset}");
        }
    }
}
