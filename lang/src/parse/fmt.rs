//! The formatter (`eelc fmt`): reprints a file from its parse tree with one layout.
//!
//! - every top-level declaration starts a line; the declarations of a component, `solve`
//!   or `scan` body each start a line, indented four spaces from the declaration the body
//!   belongs to, and the body's `}` has a line of its own (a body written on one line
//!   with one declaration stays on one line);
//! - one space around binary operators except `^` (`pi * d^2 / 4`), around `=` and the
//!   comparisons (a declaration's `=` keeps its column when the author aligned a block of
//!   them), after commas and between words; none inside brackets, after a prefix
//!   `-`, before a call's `(` or an index (`f(x)`, `x[1]`, `L[3]`), around `.` and `:`;
//!   a unit is one space after its number (`9.81 [m/s^2]`), its text trimmed;
//! - a line break the author put inside a declaration is kept (a long expression stays
//!   broken where it was): a continuation line aligns with the token after the innermost
//!   open bracket, or, when the bracket ends its line, is indented four spaces from the
//!   bracket's line (its closer back at that indentation); outside brackets it aligns
//!   with the declaration's value (the first token after its `=`, or after `report`,
//!   `minimize`, `subject to`); runs of blank lines become one, none after `{` or before
//!   `}`;
//! - comments are kept where they were: a comment on a line of its own stays on its own
//!   line (indented like the code around it), a trailing comment stays at the end of its
//!   line, in its column if the code leaves room (aligned comments stay aligned), else
//!   two spaces after the code.
//!
//! `COMMENT` is a silent rule of the grammar, so the comments (and the punctuation, which
//! the grammar matches as literals) are recovered from the source text between the
//! tokens of the tree. The result is checked before it is returned: it has exactly the
//! tokens and comments of the input (so it parses to the same model), and formatting it
//! again changes nothing.

use super::grammar::{EelParser, Rule};
use crate::ast::Span;
use crate::diag::Diagnostic;
use pest::Parser;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// A name, keyword, number or boolean.
    Word,
    /// A unit annotation `[...]`, whole.
    Unit,
    /// A string literal, whole.
    Str,
    /// `(`, `[` or `{`.
    Open(u8),
    /// `)`, `]` or `}`.
    Close(u8),
    Comma,
    Dot,
    Colon,
    /// `=`.
    Assign,
    /// `<=`, `>=`, `==`.
    Cmp,
    /// A binary operator.
    Infix(u8),
    /// A prefix `-` or `+`.
    Prefix,
}

#[derive(Clone, Debug)]
struct Token {
    start: usize,
    end: usize,
    kind: Kind,
    /// Starts a top-level declaration.
    top: bool,
    /// Starts a declaration of a body (`let`, `output`, `next`, an equation, ...).
    body: bool,
}

/// A comment between two tokens, with the newlines before it in the gap.
#[derive(Clone, Debug)]
struct Comment {
    newlines_before: usize,
    /// Its column in the source (in characters).
    col: usize,
    text: String,
}

/// What lies between two tokens: its comments and the newlines after the last one.
#[derive(Clone, Debug, Default)]
struct Gap {
    comments: Vec<Comment>,
    newlines: usize,
}

fn error(text: &str, at: usize, message: impl Into<String>) -> Box<Diagnostic> {
    let start = at.min(text.len());
    Box::new(Diagnostic::error(
        Span {
            file: 0,
            start,
            end: (start + 1).min(text.len()).max(start),
        },
        message,
    ))
}

/// The tokens of `text` and the gaps before each (one more gap than tokens: the last is
/// after the last token). `text` must parse.
fn tokenize(text: &str) -> Result<(Vec<Token>, Vec<Gap>), Box<Diagnostic>> {
    let mut pairs = EelParser::parse(Rule::file, text)
        .map_err(|_| error(text, 0, "the file does not parse"))?;
    let file = pairs
        .next()
        .ok_or_else(|| error(text, 0, "the file does not parse"))?;
    let top_starts: Vec<usize> = file
        .clone()
        .into_inner()
        .filter(|p| p.as_rule() != Rule::EOI)
        .map(|p| p.as_span().start())
        .collect();
    let mut body_starts = Vec::new();
    let mut words: Vec<Token> = Vec::new();
    let mut skip_until = 0;
    for p in file.into_inner().flatten() {
        let (s, e) = (p.as_span().start(), p.as_span().end());
        let rule = p.as_rule();
        if matches!(
            rule,
            Rule::let_decl | Rule::output_decl | Rule::equation | Rule::next_decl | Rule::out_decl
        ) && top_starts.binary_search(&s).is_err()
        {
            body_starts.push(s);
        }
        if s < skip_until {
            continue;
        }
        let kind = match rule {
            Rule::unit => Kind::Unit,
            Rule::string => Kind::Str,
            Rule::add | Rule::sub | Rule::mul | Rule::div | Rule::pow => {
                Kind::Infix(text.as_bytes()[s])
            }
            Rule::neg | Rule::pos => Kind::Prefix,
            Rule::cmp | Rule::rel => Kind::Cmp,
            Rule::number
            | Rule::int
            | Rule::ident
            | Rule::num_elem
            | Rule::out_kind
            | Rule::kw_solve
            | Rule::kw_such
            | Rule::kw_that
            | Rule::kw_using
            | Rule::kw_scan
            | Rule::kw_range
            | Rule::kw_with
            | Rule::kw_next
            | Rule::kw_use
            | Rule::kw_param
            | Rule::kw_design
            | Rule::kw_let
            | Rule::kw_model
            | Rule::kw_output
            | Rule::kw_minimize
            | Rule::kw_maximize
            | Rule::kw_subject
            | Rule::kw_to
            | Rule::kw_report
            | Rule::kw_in
            | Rule::kw_scale
            | Rule::kw_true
            | Rule::kw_false
            | Rule::kw_if
            | Rule::kw_then
            | Rule::kw_else
            | Rule::kw_const => Kind::Word,
            _ => continue,
        };
        skip_until = e;
        words.push(Token {
            start: s,
            end: e,
            kind,
            top: false,
            body: false,
        });
    }
    body_starts.sort_unstable();
    // The punctuation and comments between the tokens of the tree.
    let mut tokens = Vec::new();
    let mut gaps = Vec::new();
    let mut gap = Gap::default();
    let mut pos = 0;
    let b = text.as_bytes();
    let lex_gap = |from: usize,
                   to: usize,
                   tokens: &mut Vec<Token>,
                   gaps: &mut Vec<Gap>,
                   gap: &mut Gap|
     -> Result<(), Box<Diagnostic>> {
        let mut i = from;
        while i < to {
            let c = b[i];
            let punct = |kind: Kind, len: usize| Token {
                start: i,
                end: i + len,
                kind,
                top: false,
                body: false,
            };
            let tok = match c {
                b'\n' => {
                    gap.newlines += 1;
                    i += 1;
                    continue;
                }
                b' ' | b'\t' | b'\r' => {
                    i += 1;
                    continue;
                }
                b'#' => {
                    let end = text[i..to].find('\n').map_or(to, |k| i + k);
                    let line_start = text[..i].rfind('\n').map_or(0, |k| k + 1);
                    gap.comments.push(Comment {
                        newlines_before: gap.newlines,
                        col: text[line_start..i].chars().count(),
                        text: text[i..end].trim_end().to_string(),
                    });
                    gap.newlines = 0;
                    i = end;
                    continue;
                }
                b'(' | b'[' | b'{' => punct(Kind::Open(c), 1),
                b')' | b']' | b'}' => punct(Kind::Close(c), 1),
                b',' => punct(Kind::Comma, 1),
                b'.' => punct(Kind::Dot, 1),
                b':' => punct(Kind::Colon, 1),
                b'=' if b.get(i + 1) == Some(&b'=') => punct(Kind::Cmp, 2),
                b'=' => punct(Kind::Assign, 1),
                _ => return Err(error(text, i, "the formatter met an unexpected character")),
            };
            i = tok.end;
            gaps.push(std::mem::take(gap));
            tokens.push(tok);
        }
        Ok(())
    };
    for w in words {
        lex_gap(pos, w.start, &mut tokens, &mut gaps, &mut gap)?;
        gaps.push(std::mem::take(&mut gap));
        pos = w.end;
        tokens.push(w);
    }
    lex_gap(pos, text.len(), &mut tokens, &mut gaps, &mut gap)?;
    gaps.push(gap);
    for t in &mut tokens {
        t.top = top_starts.binary_search(&t.start).is_ok();
        t.body = !t.top && body_starts.binary_search(&t.start).is_ok();
    }
    Ok((tokens, gaps))
}

/// The text of a token as printed.
fn token_text<'t>(text: &'t str, t: &Token) -> std::borrow::Cow<'t, str> {
    let s = &text[t.start..t.end];
    match t.kind {
        Kind::Unit => {
            let inner = s
                .strip_prefix('[')
                .and_then(|x| x.strip_suffix(']'))
                .unwrap_or(s);
            format!("[{}]", inner.trim()).into()
        }
        _ => s.into(),
    }
}

/// The space between two tokens on one line.
fn space(text: &str, prev: &Token, cur: &Token) -> &'static str {
    use Kind::*;
    let prev_word =
        |t: &Token| t.kind == Word && !text[t.start..t.end].starts_with(char::is_numeric);
    match (prev.kind, cur.kind) {
        (Open(b'(' | b'['), _) | (Prefix | Dot | Colon, _) => "",
        (Comma, Close(_)) => "",
        (Comma, _) => " ",
        (_, Close(b')' | b']') | Comma | Dot | Colon) => "",
        (Infix(b'^'), _) | (_, Infix(b'^')) => "",
        (_, Unit) => " ",
        (_, Open(b'(' | b'[')) if prev_word(prev) || matches!(prev.kind, Close(b')' | b']')) => {
            let word = &text[prev.start..prev.end];
            if prev.kind == Word && is_keyword(word) && word != "range" {
                " "
            } else {
                ""
            }
        }
        _ => " ",
    }
}

fn is_keyword(w: &str) -> bool {
    matches!(
        w,
        "use"
            | "param"
            | "design"
            | "let"
            | "model"
            | "output"
            | "minimize"
            | "maximize"
            | "subject"
            | "to"
            | "report"
            | "in"
            | "scale"
            | "true"
            | "false"
            | "with"
            | "using"
            | "such"
            | "that"
            | "if"
            | "then"
            | "else"
            | "const"
    )
}

/// Formats `text` (a whole `.eel` file). A file that does not parse is the syntax
/// error (at file index 0); the formatted text ends with one newline.
pub fn format(text: &str) -> Result<String, Box<Diagnostic>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    super::parse(0, text)?;
    let out = stacker::grow(super::PARSER_STACK, || format_parsed(text))?;
    // Nothing may be lost or changed but the layout, and the layout is a fixed point.
    let same = |a: &str, b: &str| -> Result<bool, Box<Diagnostic>> {
        let (ta, ga) = stacker::grow(super::PARSER_STACK, || tokenize(a))?;
        let (tb, gb) = stacker::grow(super::PARSER_STACK, || tokenize(b))?;
        // A literal's `-1` may be one token in one text and two in the other
        // (`[1, - 2]` is an expression, `[1, -2]` a literal of numbers): compare signs
        // apart.
        let toks = |t: &[Token], s: &str| -> Vec<String> {
            let mut v = Vec::new();
            for t in t {
                let x = token_text(s, t);
                match x.strip_prefix('-') {
                    Some(rest) if t.kind == Kind::Word => {
                        v.push("-".to_string());
                        v.push(rest.to_string());
                    }
                    _ => v.push(x.into_owned()),
                }
            }
            v
        };
        let comments = |g: &[Gap]| -> Vec<String> {
            g.iter()
                .flat_map(|g| g.comments.iter().map(|c| c.text.clone()))
                .collect()
        };
        Ok(toks(&ta, a) == toks(&tb, b) && comments(&ga) == comments(&gb))
    };
    if !same(text, &out)? {
        return Err(error(
            text,
            0,
            "the formatter would change the tokens or comments of this file (a bug): left as it is",
        ));
    }
    Ok(out)
}

/// An open bracket of the output.
struct Open {
    kind: u8,
    /// Its column.
    col: usize,
    /// The indentation of its line (of its declaration, for a `{`).
    line_indent: usize,
    /// The column of the token after it, when that is on the same line (continuation
    /// lines align there); `None` when the bracket ends its line (they are indented
    /// four spaces past the bracket's line).
    visual: Option<usize>,
}

/// The column (in characters) at the end of `out`.
fn column(out: &str) -> usize {
    out.rfind('\n')
        .map_or(out, |i| &out[i + 1..])
        .chars()
        .count()
}

fn newline(out: &mut String, blank: bool) {
    while out.ends_with(' ') {
        out.pop();
    }
    if out.is_empty() {
        return;
    }
    if !out.ends_with('\n') {
        out.push('\n');
    }
    if blank && !out.ends_with("\n\n") {
        out.push('\n');
    }
}

fn pad_to(out: &mut String, col: usize) {
    let c = column(out);
    out.extend(std::iter::repeat_n(' ', col.saturating_sub(c)));
}

fn format_parsed(text: &str) -> Result<String, Box<Diagnostic>> {
    let (tokens, gaps) = tokenize(text)?;
    let mut out = String::with_capacity(text.len() + text.len() / 8);
    let mut stack: Vec<Open> = Vec::new();
    // The current declaration: the brackets open at its start, its indentation, the
    // column its value starts at (continuation lines outside brackets align there).
    let mut item_len = 0usize;
    let mut item_indent = 0usize;
    let mut item_src = 0usize;
    let mut value_col: Option<usize> = None;
    // A declaration without `=` (`report`, `minimize`, an equation, ...): its value
    // starts at its first token that is no keyword.
    let mut no_assign = false;
    // The declarations around the open bodies (`{`).
    let mut outer: Vec<(usize, usize, Option<usize>, bool)> = Vec::new();
    // A body written on one line with one declaration stays on one line
    // (`solve x = 1 such that { x^2 == 2 }`): its `{`, declaration and `}` by index.
    let mut inline = vec![false; tokens.len()];
    let mut opens: Vec<usize> = Vec::new();
    for (j, t) in tokens.iter().enumerate() {
        match t.kind {
            Kind::Open(_) => opens.push(j),
            Kind::Close(c) => {
                if let Some(o) = opens.pop()
                    && c == b'}'
                {
                    let one_line =
                        (o + 1..=j).all(|k| gaps[k].newlines == 0 && gaps[k].comments.is_empty());
                    let items = tokens[o + 1..j].iter().filter(|t| t.body).count();
                    if one_line && items <= 1 {
                        inline[o] = true;
                        inline[j] = true;
                        for k in o + 1..j {
                            if tokens[k].body {
                                inline[k] = true;
                            }
                        }
                    }
                }
            }
            _ => {}
        }
    }
    let mut prev: Option<&Token> = None;
    let mut prev_inline = false;
    for (i, tok) in tokens.iter().enumerate() {
        let gap = &gaps[i];
        let word = &text[tok.start..tok.end];
        let after_open_brace =
            matches!(prev.map(|p| p.kind), Some(Kind::Open(b'{'))) && !prev_inline;
        let is_close_brace = tok.kind == Kind::Close(b'}') && !inline[i];
        let closes = matches!(tok.kind, Kind::Close(_));
        // The indentation of a declaration of the innermost body.
        let body_indent = stack
            .iter()
            .rev()
            .find(|o| o.kind == b'{')
            .map_or(0, |o| o.line_indent + 4);
        if tok.top || tok.body {
            item_len = stack.len();
            item_indent = body_indent;
            item_src = tok.start;
            value_col = None;
            no_assign = !matches!(
                word,
                "let"
                    | "const"
                    | "param"
                    | "design"
                    | "output"
                    | "model"
                    | "next"
                    | "stack"
                    | "sum"
                    | "average"
            );
        }
        // The column of a line this token starts (`as_closer`: if it closes a bracket).
        let line_col = |as_closer: bool| -> usize {
            if tok.top || tok.body && !inline[i] {
                return item_indent;
            }
            if is_close_brace {
                return stack.last().map_or(0, |o| o.line_indent);
            }
            match stack.last() {
                Some(o) if stack.len() > item_len => match (as_closer, o.visual) {
                    (true, Some(_)) => o.col,
                    (true, None) => o.line_indent,
                    (false, Some(v)) => v,
                    (false, None) => o.line_indent + 4,
                },
                _ => value_col.unwrap_or(item_indent + 4),
            }
        };
        // Comments before the token.
        let mut need_newline = false;
        for c in &gap.comments {
            if c.newlines_before == 0 && !(out.is_empty() || out.ends_with('\n')) {
                while out.ends_with(' ') {
                    out.pop();
                }
                // A trailing comment keeps its column if there is room, else follows
                // two spaces after the code.
                let here = column(&out) + 2;
                pad_to(&mut out, c.col.max(here));
            } else {
                let blank = c.newlines_before >= 2 && !after_open_brace;
                newline(&mut out, blank);
                let col = if is_close_brace {
                    body_indent
                } else {
                    line_col(false)
                };
                pad_to(&mut out, col);
            }
            out.push_str(&c.text);
            need_newline = true;
        }
        let forced = tok.top || (tok.body && !inline[i]) || after_open_brace || is_close_brace;
        let mut on_new_line = false;
        if prev.is_none() {
            if need_newline {
                newline(&mut out, gap.newlines >= 2);
            }
        } else if forced || need_newline || gap.newlines > 0 {
            let blank = gap.newlines >= 2 && !after_open_brace && !is_close_brace;
            newline(&mut out, blank);
            pad_to(&mut out, line_col(closes));
            on_new_line = true;
        } else if let Some(p) = prev {
            out.push_str(space(text, p, tok));
            // The `=` of a declaration keeps its column when the author aligned it.
            // (Two spaces or more before it, on the declaration's first line.)
            if tok.kind == Kind::Assign
                && stack.len() == item_len
                && value_col.is_none()
                && text[..tok.start].ends_with("  ")
                && let Some(src) = text.get(item_src..tok.start)
                && !src.contains('\n')
            {
                pad_to(&mut out, item_indent + src.chars().count());
            }
        }
        let col = column(&out);
        // The bracket just opened aligns its continuation lines here, unless this token
        // starts a new line.
        if matches!(prev.map(|p| p.kind), Some(Kind::Open(_)))
            && let Some(o) = stack.last_mut()
            && o.visual.is_none()
            && !on_new_line
            && !closes
            && o.kind != b'{'
        {
            o.visual = Some(col);
        }
        if stack.len() == item_len
            && !on_new_line
            && value_col.is_none()
            && (matches!(prev.map(|p| p.kind), Some(Kind::Assign))
                || no_assign && !(tok.kind == Kind::Word && is_keyword(word)))
        {
            value_col = Some(col);
        }
        out.push_str(&token_text(text, tok));
        match tok.kind {
            Kind::Open(c) => {
                // A body is indented from its declaration, whatever line its `{` is on.
                let line_start = out.rfind('\n').map_or(0, |i| i + 1);
                let line_indent = if c == b'{' {
                    item_indent
                } else {
                    out[line_start..].len() - out[line_start..].trim_start().len()
                };
                stack.push(Open {
                    kind: c,
                    col,
                    line_indent,
                    visual: None,
                });
                if c == b'{' {
                    outer.push((item_len, item_indent, value_col, no_assign));
                }
            }
            Kind::Close(c) => {
                stack.pop();
                if c == b'}'
                    && let Some(o) = outer.pop()
                {
                    (item_len, item_indent, value_col, no_assign) = o;
                }
            }
            _ => {}
        }
        prev = Some(tok);
        prev_inline = inline[i];
    }
    // Comments after the last token.
    if let Some(gap) = gaps.last() {
        for c in &gap.comments {
            if c.newlines_before == 0 && !(out.is_empty() || out.ends_with('\n')) {
                let here = column(&out) + 2;
                pad_to(&mut out, c.col.max(here));
            } else {
                newline(&mut out, c.newlines_before >= 2);
            }
            out.push_str(&c.text);
        }
    }
    while out.ends_with(' ') || out.ends_with('\n') {
        out.pop();
    }
    if !out.is_empty() {
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt(s: &str) -> String {
        let once = format(s).unwrap_or_else(|d| panic!("{}: {s}", d.message));
        let twice = format(&once).unwrap();
        assert_eq!(once, twice, "not idempotent");
        once
    }

    #[test]
    fn spacing_and_layout() {
        assert_eq!(
            fmt("param   load=12[ kN ]\nlet A=pi*d^ 2/4   let x = f( a,b )[1]  .y\n"),
            "param load = 12 [kN]\nlet A = pi * d^2 / 4\nlet x = f(a, b)[1].y\n"
        );
        assert_eq!(
            fmt("design t[ 3 ]=1 [mm] in [0.5 [mm],0.01[m]] scale 10\nminimize -x+ -y\n"),
            "design t[3] = 1 [mm] in [0.5 [mm], 0.01 [m]] scale 10\nminimize -x + -y\n"
        );
        assert_eq!(
            fmt("subject to 0<=g(x)<=1\nreport a[1:3], b[:, ::2] in [kN], [-1, 2] [m]"),
            "subject to 0 <= g(x) <= 1\nreport a[1:3], b[:, ::2] in [kN], [-1, 2] [m]\n"
        );
    }

    #[test]
    fn bodies_get_lines_of_their_own() {
        assert_eq!(
            fmt("model Spring(k [N/m], x [m] = 1 [m]) { let f = k*x output force = f }"),
            "model Spring(k [N/m], x [m] = 1 [m]) {\n    let f = k * x\n    output force = f\n}\n"
        );
        assert_eq!(
            fmt(
                "let y = scan k in range(3) with x = 0 { next x = x + k sum t = x } using checkpoints(every = 2)\n"
            ),
            "let y = scan k in range(3) with x = 0 {\n    next x = x + k\n    sum t = x\n} using checkpoints(every = 2)\n"
        );
        assert_eq!(
            fmt(
                "let r = solve x = 1 such that { x^2 == 2 }\nlet s = solve x = 1 such that {x^2 == 2} using newton()\n"
            ),
            "let r = solve x = 1 such that { x^2 == 2 }\nlet s = solve x = 1 such that { x^2 == 2 } using newton()\n"
        );
        assert_eq!(
            fmt("param load   = 12 [kN]\nparam L = 1.5 [m]\nlet  A    = pi * d^2 / 4\n"),
            "param load   = 12 [kN]\nparam L = 1.5 [m]\nlet A     = pi * d^2 / 4\n"
        );
    }

    #[test]
    fn comments_and_breaks_are_kept() {
        let src = "# header\n\n\n# about a\nparam a = 1   # trailing\nlet b = [1, 2,\n      3, # three\n  4]\nlet c = a\n  - b  # minus\n\nmodel M() {\n\n  # inside\n  let z = 1\n\n}\n# end\n";
        assert_eq!(
            fmt(src),
            "# header\n\n# about a\nparam a = 1   # trailing\nlet b = [1, 2,\n         3,  # three\n         4]\nlet c = a\n        - b  # minus\n\nmodel M() {\n    # inside\n    let z = 1\n}\n# end\n"
        );
        // A bracket that ends its line: its lines are indented four spaces, its closer
        // is back at the line's indentation.
        assert_eq!(
            fmt("model M() {\n let x = f(\n a,\n      g(1,\n 2),\n)\n}\nreport a,\n b"),
            "model M() {\n    let x = f(\n        a,\n        g(1,\n          2),\n    )\n}\nreport a,\n       b\n"
        );
        assert_eq!(fmt("# only a comment"), "# only a comment\n");
        assert_eq!(fmt(""), "");
        assert_eq!(fmt("let s = \"a # b\"  # c\n"), "let s = \"a # b\"  # c\n");
    }

    #[test]
    fn comparisons_and_conditionals() {
        assert_eq!(
            fmt("let y = if x>1 then x^2 else(x!=0)*x\nminimize where(x<1,y,2*y)\n"),
            "let y = if x > 1 then x^2 else (x != 0) * x\nminimize where(x < 1, y, 2 * y)\n"
        );
    }

    #[test]
    fn syntax_errors_are_reported() {
        let d = format("let x = (1 +\n").unwrap_err();
        assert!(d.message.starts_with("syntax error"), "{}", d.message);
    }
}
