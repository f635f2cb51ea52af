//! Error recovery: every syntax error of a file in one pass.
//!
//! pest stops at the first error. On an error, the declaration that holds it is located
//! (the longest run of declarations that parse, [`Rule::file_prefix`], ends where it
//! starts; inside a component, [`Rule::model_prefix`] finds the broken body item), the
//! error is recorded, the declaration is blanked out up to the next declaration
//! boundary, and the file is parsed again. Blanking replaces every byte but newlines by a
//! space, so offsets (and every span) stay those of the original text.
//!
//! A boundary is the start of a line whose first word is a declaration keyword: `use`,
//! `param`, `design`, `model`, `minimize`, `maximize`, `subject` or `report` anywhere
//! (none of them can appear inside braces, so they also end a body whose `}` is
//! missing), `let` or `output` outside braces; inside a component body, a body `let` or
//! `output` or the `}` that closes the body.
//!
//! The names that the blanked declarations would have defined are returned
//! ([`Parsed::broken`]) so that checking can carry on without reporting their uses as
//! unknown.

use super::{
    EelParser, PARSER_STACK, Rule, build, check_nesting, skip_comment_or_string, syntax_error,
};
use crate::ast::{FileAst, Ident, Span};
use crate::diag::Diagnostic;
use pest::Parser;

/// The most syntax errors reported for one file; parsing gives up after them.
pub const MAX_SYNTAX_ERRORS: usize = 100;

/// A file parsed with error recovery.
#[derive(Clone, Debug, Default)]
pub struct Parsed {
    /// The declarations that parsed (those holding a syntax error are left out).
    pub ast: FileAst,
    /// Every syntax error, in source order.
    pub errors: Vec<Diagnostic>,
    /// The names that the left-out declarations define (`x` of a broken `let x = ...`,
    /// `M` of a component whose header does not parse, a body `let` of a component),
    /// as far as they can be read, so that a checker can stay quiet about their uses.
    pub broken: Vec<Ident>,
    /// Whether parsing stopped before the end of the file (nesting deeper than
    /// [`super::MAX_NESTING`], more than [`MAX_SYNTAX_ERRORS`] errors): then `ast` and
    /// `broken` are incomplete and the file cannot be checked further.
    pub gave_up: bool,
}

impl Parsed {
    /// Whether the file has no syntax error.
    pub fn is_ok(&self) -> bool {
        self.errors.is_empty()
    }
}

/// Parses one file, recovering from syntax errors at declaration boundaries (see the
/// module documentation): the declarations that parse, and every syntax error. `file` is
/// its index in the source map (for spans). Never panics.
pub fn parse_recovering(file: usize, text: &str) -> Parsed {
    if let Err(d) = check_nesting(file, text) {
        return Parsed {
            errors: vec![*d],
            gave_up: true,
            ..Parsed::default()
        };
    }
    stacker::grow(PARSER_STACK, || recover(file, text))
}

fn recover(file: usize, text: &str) -> Parsed {
    let mut out = Parsed::default();
    // The text with the broken declarations blanked (made on the first error).
    let mut work: Option<Vec<u8>> = None;
    // Where the text still to check starts: the declarations before it parse (so each
    // error costs a parse of the rest of the file, not of all of it).
    let mut resume = 0;
    loop {
        let cur: &str = match &work {
            // Blanking keeps UTF-8 valid: whole characters become spaces.
            Some(w) => std::str::from_utf8(w).unwrap_or(text),
            None => text,
        };
        let rest = cur.get(resume..).unwrap_or("");
        let err = match EelParser::parse(Rule::file, rest) {
            Ok(pairs) => {
                // The syntax tree comes from one parse of the whole (blanked) text.
                let pairs = if resume == 0 {
                    Ok(pairs)
                } else {
                    EelParser::parse(Rule::file, cur)
                };
                match pairs {
                    Ok(pairs) => {
                        match build(file, cur, pairs) {
                            Ok(ast) => out.ast = ast,
                            Err(d) => {
                                out.errors.push(*d);
                                out.gave_up = true;
                            }
                        }
                        return out;
                    }
                    // Not expected (the pieces parse): check the whole text again.
                    Err(_) => {
                        resume = 0;
                        continue;
                    }
                }
            }
            Err(e) => e,
        };
        let mut d = syntax_error(file, rest, &err);
        d.span.start += resume;
        d.span.end += resume;
        if out.errors.len() >= MAX_SYNTAX_ERRORS {
            out.errors.push(
                Diagnostic::error(
                    d.span,
                    format!("more than {MAX_SYNTAX_ERRORS} syntax errors"),
                )
                .with_label("parsing stopped here"),
            );
            out.gave_up = true;
            out.ast = FileAst::default();
            return out;
        }
        let chunk = locate(rest);
        out.errors.push(d);
        out.broken
            .extend(chunk.names.into_iter().map(|(name, start, end)| Ident {
                name,
                span: Span {
                    file,
                    start: start + resume,
                    end: end + resume,
                },
            }));
        let (start, end) = (chunk.start + resume, chunk.end + resume);
        resume += chunk.resume;
        let w = work.get_or_insert_with(|| text.as_bytes().to_vec());
        let len = w.len();
        if !blank(w, start, end) && !blank(w, start, len) {
            // Nothing left to blank: no progress is possible.
            out.gave_up = true;
            return out;
        }
    }
}

/// Replaces every byte of `w[start..end]` but newlines by a space; whether anything
/// changed.
fn blank(w: &mut [u8], start: usize, end: usize) -> bool {
    let end = end.min(w.len());
    let mut changed = false;
    for b in w.iter_mut().take(end).skip(start) {
        if !matches!(*b, b' ' | b'\n') {
            *b = b' ';
            changed = true;
        }
    }
    changed
}

/// A broken declaration: the byte range to blank and the names it defines (with their
/// ranges), as far as they can be read.
struct Chunk {
    start: usize,
    end: usize,
    names: Vec<(String, usize, usize)>,
    /// Where parsing resumes once the chunk is blanked: its end, or the start of the
    /// component whose body it is in.
    resume: usize,
}

/// Keywords that start a declaration and never appear inside braces.
const TOP_ONLY: &[&str] = &[
    "use", "const", "param", "design", "model", "minimize", "maximize", "subject", "report",
];
/// Keywords that start a declaration at the top level or in a component body.
const NESTED: &[&str] = &["let", "output"];
/// Every keyword (no name can be one).
const KEYWORDS: &[&str] = &[
    "use", "param", "design", "let", "model", "output", "minimize", "maximize", "subject", "to",
    "report", "in", "scale", "true", "false", "if", "then", "else", "const",
];

fn is_ident_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// The word (identifier characters) at `at`.
fn word_at(text: &str, at: usize) -> &str {
    let bytes = text.as_bytes();
    let mut end = at.min(bytes.len());
    while end < bytes.len() && is_ident_byte(bytes[end]) {
        end += 1;
    }
    &text[at.min(end)..end]
}

/// The offset of the first byte at or after `at` that is neither whitespace nor in a
/// comment.
fn skip_trivia(text: &str, mut at: usize) -> usize {
    let bytes = text.as_bytes();
    while at < bytes.len() {
        match bytes[at] {
            b'#' => {
                while at < bytes.len() && bytes[at] != b'\n' {
                    at += 1;
                }
            }
            c if c.is_ascii_whitespace() => at += 1,
            _ => break,
        }
    }
    at
}

/// Whether `at` is the first non-blank byte of its line.
fn first_on_line(text: &str, at: usize) -> bool {
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .rev()
        .take_while(|&&b| b != b'\n')
        .all(|b| b.is_ascii_whitespace())
}

/// Locates the declaration that holds the first syntax error of `cur`.
fn locate(cur: &str) -> Chunk {
    // The items that parse, and where they stop.
    let (e, last) = match EelParser::parse(Rule::file_prefix, cur) {
        Ok(mut pairs) => match pairs.next() {
            Some(p) => {
                let end = p.as_span().end();
                let last = p
                    .into_inner()
                    .last()
                    .map(|q| (q.as_rule(), q.as_span().start()));
                (skip_trivia(cur, end), last)
            }
            None => (skip_trivia(cur, 0), None),
        },
        Err(_) => (skip_trivia(cur, 0), None),
    };
    let word = word_at(cur, e);
    if word == "model" && first_on_line(cur, e) {
        return locate_in_model(cur, e);
    }
    let start = match last {
        Some((rule, s)) if rule != Rule::model_decl && continues(cur, e) => s,
        _ => e,
    };
    let end = next_boundary(cur, e, false);
    Chunk {
        start,
        end,
        names: declared_name(cur, start, end).into_iter().collect(),
        resume: end,
    }
}

/// Whether the unparsable text at `at` continues the declaration before it (rather
/// than being a new one): it is on the same line, or it starts with an operator, a
/// bracket, a comma or `=`.
fn continues(cur: &str, at: usize) -> bool {
    if at >= cur.len() {
        return false;
    }
    !first_on_line(cur, at)
        || matches!(
            cur.as_bytes()[at],
            b'+' | b'-' | b'*' | b'/' | b'^' | b'(' | b'[' | b'.' | b',' | b'=' | b'<' | b'>'
        )
}

/// A component declaration at `m` that does not parse: its broken body item, or the
/// whole component if its header does not parse or its body is not closed.
fn locate_in_model(cur: &str, m: usize) -> Chunk {
    let model_name = || {
        let at = skip_trivia(cur, m + "model".len());
        let w = word_at(cur, at);
        (!w.is_empty() && !KEYWORDS.contains(&w) && !w.as_bytes()[0].is_ascii_digit())
            .then(|| (w.to_string(), at, at + w.len()))
    };
    // The whole component: its name, and those of the `let`s and `output`s in it (when
    // its `}` is missing, they may be meant as top-level declarations).
    let whole = || {
        let end = next_boundary(cur, m, true);
        let mut names: Vec<_> = model_name().into_iter().collect();
        let mut at = m;
        while let Some(nl) = cur[at..end].find('\n') {
            at += nl + 1;
            let first = skip_spaces(cur, at);
            if NESTED.contains(&word_at(cur, first)) {
                let line_end = cur[first..end].find('\n').map_or(end, |i| first + i);
                names.extend(declared_name(cur, first, line_end));
            }
        }
        Chunk {
            start: m,
            end,
            names,
            resume: end,
        }
    };
    let Ok(mut pairs) = EelParser::parse(Rule::model_prefix, &cur[m..]) else {
        return whole();
    };
    let Some(p) = pairs.next() else {
        return whole();
    };
    let at = skip_trivia(cur, m + p.as_span().end());
    let last = p
        .into_inner()
        .filter(|q| matches!(q.as_rule(), Rule::let_decl | Rule::output_decl))
        .last()
        .map(|q| m + q.as_span().start());
    let w = word_at(cur, at);
    if at >= cur.len() || (TOP_ONLY.contains(&w) && first_on_line(cur, at)) {
        // The body is not closed.
        return whole();
    }
    let new_item = NESTED.contains(&w) && first_on_line(cur, at);
    let start = match last {
        Some(s) if !new_item && continues(cur, at) => s,
        _ => at,
    };
    let end = body_boundary(cur, at);
    Chunk {
        start,
        end,
        names: declared_name(cur, start, end).into_iter().collect(),
        resume: m,
    }
}

/// The next declaration boundary after the line of `from` (the end of the text if none).
/// With `whole_model`, the end of the component declaration starting at `from`: just
/// after the `}` that closes its body, or the next line starting with a keyword that
/// cannot be inside braces.
fn next_boundary(cur: &str, from: usize, whole_model: bool) -> usize {
    let bytes = cur.as_bytes();
    let mut depth = 0i64;
    let mut opened = false;
    let mut i = from;
    while i < bytes.len() {
        if let Some(next) = skip_comment_or_string(bytes, i) {
            i = next;
            continue;
        }
        match bytes[i] {
            b'{' => {
                depth += 1;
                opened = true;
            }
            b'}' => {
                depth -= 1;
                if whole_model && opened && depth <= 0 {
                    return i + 1;
                }
            }
            b'\n' => {
                let at = skip_spaces(cur, i + 1);
                let w = word_at(cur, at);
                if TOP_ONLY.contains(&w) || (!whole_model && depth <= 0 && NESTED.contains(&w)) {
                    return i + 1;
                }
            }
            _ => {}
        }
        i += 1;
    }
    bytes.len()
}

/// The next boundary inside a component body after the line of `from`: a line starting
/// with `let` or `output` at the body's level, the `}` closing the body (exclusive), or a
/// line starting with a keyword that cannot be inside braces.
fn body_boundary(cur: &str, from: usize) -> usize {
    let bytes = cur.as_bytes();
    let mut depth = 0i64;
    let mut i = from;
    while i < bytes.len() {
        if let Some(next) = skip_comment_or_string(bytes, i) {
            i = next;
            continue;
        }
        match bytes[i] {
            b'{' => depth += 1,
            b'}' => {
                depth -= 1;
                if depth < 0 {
                    return i.max(from + 1);
                }
            }
            b'\n' => {
                let at = skip_spaces(cur, i + 1);
                let w = word_at(cur, at);
                if TOP_ONLY.contains(&w) || (depth <= 0 && NESTED.contains(&w)) {
                    return i + 1;
                }
            }
            _ => {}
        }
        i += 1;
    }
    bytes.len()
}

/// The offset of the first byte at or after `at` that is not a space or tab.
fn skip_spaces(cur: &str, mut at: usize) -> usize {
    let bytes = cur.as_bytes();
    while at < bytes.len() && matches!(bytes[at], b' ' | b'\t' | b'\r') {
        at += 1;
    }
    at
}

/// The name a broken declaration `cur[start..end]` defines, with its byte range: the
/// name after `model` (or the module after `use`), else the last word before the first
/// `=` of the first line (`x` in `let x[3] = 1 +`, in `lett x = 2` and in `x = 2`); none
/// for the objective, constraints and reports.
fn declared_name(cur: &str, start: usize, end: usize) -> Option<(String, usize, usize)> {
    let end = end.min(cur.len());
    let text = cur.get(start..end)?;
    let line = text.split('\n').next().unwrap_or("");
    let lead = line.len() - line.trim_start().len();
    let first = word_at(line, lead);
    if matches!(first, "minimize" | "maximize" | "subject" | "report") {
        return None;
    }
    let (before, name_end) = if first == "model" || first == "use" {
        let at = lead + first.len();
        let rest = &line[at..];
        let skip = rest.len() - rest.trim_start().len();
        let w = word_at(line, at + skip);
        (&line[..at + skip + w.len()], at + skip + w.len())
    } else {
        let bytes = line.as_bytes();
        let eq = (0..bytes.len()).find(|&i| {
            bytes[i] == b'='
                && bytes.get(i + 1) != Some(&b'=')
                && (i == 0 || !matches!(bytes[i - 1], b'<' | b'>' | b'=' | b'!'))
        })?;
        let mut b = line[..eq].trim_end();
        if b.ends_with(']') {
            b = &b[..b.rfind('[')?];
            b = b.trim_end();
        }
        (b, b.len())
    };
    let wstart = before
        .bytes()
        .rposition(|c| !is_ident_byte(c))
        .map_or(0, |i| i + 1);
    let w = &before[wstart..];
    let ok = w
        .as_bytes()
        .first()
        .is_some_and(|c| c.is_ascii_alphabetic() || *c == b'_')
        && !KEYWORDS.contains(&w);
    ok.then(|| (w.to_string(), start + wstart, start + name_end))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn errors(src: &str) -> Vec<(usize, String)> {
        parse_recovering(0, src)
            .errors
            .into_iter()
            .map(|d| (d.span.start, d.message))
            .collect()
    }

    #[test]
    fn a_clean_file_has_no_errors() {
        let p = parse_recovering(0, "let a = 1\nreport a");
        assert!(p.is_ok() && !p.gave_up);
        assert_eq!(p.ast.items.len(), 2);
    }

    #[test]
    fn every_top_level_error_is_reported() {
        let src = "let a = 1 +\nlet b = 2\nparam = 3\nlet c = (1\nreport b";
        let p = parse_recovering(0, src);
        let at: Vec<usize> = p.errors.iter().map(|d| d.span.start).collect();
        assert_eq!(at, vec![12, 28, 43], "{:?}", p.errors);
        assert_eq!(p.ast.items.len(), 2, "{:?}", p.ast.items);
        let names: Vec<&str> = p.broken.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, vec!["a", "c"]);
        assert_eq!(&src[p.broken[0].span.start..p.broken[0].span.end], "a");
    }

    #[test]
    fn body_errors_keep_the_component() {
        let src = "model M(x) {\n  let a = x +\n  let b = * 2\n  output y = x\n}\nreport M(1).y";
        let p = parse_recovering(0, src);
        assert_eq!(p.errors.len(), 2, "{:?}", p.errors);
        assert_eq!(p.ast.items.len(), 2);
        let names: Vec<&str> = p.broken.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, vec!["a", "b"]);
    }

    #[test]
    fn errors_before_inside_and_after_a_component() {
        // Parsing resumes at the component after a body error, after the declaration
        // otherwise: every error is found once, at its place.
        let src = "let a = 1 +\nmodel M(x) {\n  let b = x *\n  output y = x\n}\nlet c = 2 +\nreport M(1).y";
        let p = parse_recovering(0, src);
        let at: Vec<usize> = p.errors.iter().map(|d| d.span.start).collect();
        assert_eq!(at, vec![12, 41, 68], "{:?}", p.errors);
        assert_eq!(p.ast.items.len(), 2);
        let names: Vec<&str> = p.broken.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, vec!["a", "b", "c"]);
    }

    #[test]
    fn a_missing_brace_drops_the_component_only() {
        let src = "model M(x) {\n  let a = x\nparam p = 2\nreport p";
        let p = parse_recovering(0, src);
        assert_eq!(p.errors.len(), 1, "{:?}", p.errors);
        assert_eq!(p.ast.items.len(), 2);
        assert_eq!(p.broken[0].name, "M");
    }

    #[test]
    fn garbage_and_odd_input_terminate() {
        for src in [
            "}",
            "}}}{{{",
            "let",
            "model",
            "model M(",
            "let x = \"abc",
            "report 1 2 3\nreport 4 5",
            "x = 3\ny = 4",
            "use beam,\nlet a = beam.x(1)",
            "é ü = 1\nlet ok = 2",
            "let a = 1\n)\nlet b = 2",
        ] {
            let p = parse_recovering(0, src);
            assert!(!p.errors.is_empty(), "{src}");
            for d in &p.errors {
                assert!(d.span.start <= src.len(), "{src}");
            }
        }
        // A line not starting with a keyword is no boundary.
        assert_eq!(errors("x = 3\ny = 4\nlet z = 1 +\nlet w = 2").len(), 2);
    }

    #[test]
    fn too_many_errors_give_up() {
        let src = "let = 1\n".repeat(MAX_SYNTAX_ERRORS + 5);
        let p = parse_recovering(0, &src);
        assert!(p.gave_up);
        assert_eq!(p.errors.len(), MAX_SYNTAX_ERRORS + 1);
    }
}
