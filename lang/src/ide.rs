//! Editor support (the `eelc lsp` language server): one [`analyze`] pass per edit —
//! the diagnostics of `eelc check`, the syntax trees of the file and the files it uses,
//! every declaration with its span and doc comment, and the shape and unit of every
//! declared name as compiled — and the queries an editor makes of it at a byte offset:
//! [`Analysis::hover`], [`Analysis::definition`], [`Analysis::completions`].
//!
//! Positions here are byte offsets into a file of the analysis' [`SourceMap`];
//! [`LineIndex`] converts them to and from the LSP's lines and UTF-16 columns. Nothing
//! here panics on malformed input: a query at a position that names nothing answers
//! `None` (or no completions).
//!
//! Doc comments are the `#` lines directly above a declaration (no blank line between),
//! or, when there are none, a trailing `#` comment on the declaration's first line.

use crate::ast::*;
use crate::diag::{Diagnostic, Severity, SourceMap};
use crate::units::{Dim, Unit, display_unit};
use eel_runtime::{OpInfo, Registry, Shape};
use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// The shape and unit of a tensor value.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorType {
    /// Shape (`[]` for a scalar).
    pub shape: Shape,
    /// Physical dimension.
    pub dim: Dim,
}

impl TensorType {
    /// `shape [3] · unit m` (`scalar`, `dimensionless`).
    pub fn describe(&self) -> String {
        let shape = if self.shape.dims().is_empty() {
            "scalar".to_string()
        } else {
            format!("shape `{}`", self.shape)
        };
        let unit = if self.dim.is_dimensionless() {
            "dimensionless".to_string()
        } else {
            format!("unit `{}`", display_unit(self.dim))
        };
        format!("{shape} · {unit}")
    }
}

/// What a declared name holds, as compiled.
#[derive(Clone, Debug, PartialEq)]
pub enum DeclType {
    /// A number or tensor.
    Tensor(TensorType),
    /// A string (a configuration argument).
    Str(String),
    /// A boolean (a configuration argument).
    Bool(bool),
    /// A component instance: the component and its outputs.
    Instance {
        /// The component's name.
        component: String,
        /// Each output's name and type.
        outputs: Vec<(String, TensorType)>,
    },
    /// A standard-library module (`use beam`).
    Module(String),
}

impl DeclType {
    /// One line of Markdown.
    pub fn describe(&self) -> String {
        match self {
            DeclType::Tensor(t) => t.describe(),
            DeclType::Str(s) => format!("string `{s:?}`"),
            DeclType::Bool(b) => format!("boolean `{b}`"),
            DeclType::Instance { component, outputs } => {
                let outs: Vec<String> = outputs
                    .iter()
                    .map(|(n, t)| format!("`{n}`: {}", t.describe()))
                    .collect();
                format!(
                    "instance of `{component}`; outputs: {}",
                    if outs.is_empty() {
                        "none".to_string()
                    } else {
                        outs.join("; ")
                    }
                )
            }
            DeclType::Module(m) => format!("standard-library module `{m}`"),
        }
    }
}

/// The kind of a declaration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeclKind {
    /// `const`.
    Const,
    /// `param`.
    Param,
    /// `design`.
    Design,
    /// `let` (top level, component body or loop body).
    Let,
    /// `output` (top level or component body).
    Output,
    /// A component (`model Name(...) { ... }`).
    Component,
    /// An input of a component.
    Input,
    /// A state of a `solve` or `scan`.
    State,
    /// The step variable of a `scan`.
    StepVar,
    /// A per-step output of a `scan` (`stack y = ...`).
    StepOutput,
    /// `use module`.
    Module,
}

impl DeclKind {
    /// The keyword or a short description.
    pub fn word(self) -> &'static str {
        match self {
            DeclKind::Const => "const",
            DeclKind::Param => "param",
            DeclKind::Design => "design",
            DeclKind::Let => "let",
            DeclKind::Output => "output",
            DeclKind::Component => "model",
            DeclKind::Input => "input",
            DeclKind::State => "state",
            DeclKind::StepVar => "step",
            DeclKind::StepOutput => "per-step output",
            DeclKind::Module => "module",
        }
    }
}

/// A declared name.
#[derive(Clone, Debug, PartialEq)]
pub struct Decl {
    /// The name.
    pub name: String,
    /// What declares it.
    pub kind: DeclKind,
    /// Where the name is written (the go-to-definition target).
    pub name_span: Span,
    /// The whole declaration.
    pub span: Span,
    /// For a local name, the component or loop it is visible in; `None` at top level.
    pub scope: Option<Span>,
    /// The component a name of a component body or an input belongs to.
    pub component: Option<String>,
}

/// Byte offsets to LSP positions (0-based line, UTF-16 column) and back, for one text.
#[derive(Clone, Debug)]
pub struct LineIndex {
    starts: Vec<usize>,
}

impl LineIndex {
    /// Indexes the lines of `text`.
    pub fn new(text: &str) -> Self {
        let mut starts = vec![0];
        starts.extend(text.match_indices('\n').map(|(i, _)| i + 1));
        LineIndex { starts }
    }

    /// The 0-based line and UTF-16 column of a byte offset (clamped to the text).
    pub fn position(&self, text: &str, offset: usize) -> (u32, u32) {
        let offset = floor_boundary(text, offset);
        let line = self.starts.partition_point(|&s| s <= offset).max(1) - 1;
        let start = self.starts.get(line).copied().unwrap_or(0).min(offset);
        let col: usize = text[start..offset].chars().map(char::len_utf16).sum();
        (
            u32::try_from(line).unwrap_or(u32::MAX),
            u32::try_from(col).unwrap_or(u32::MAX),
        )
    }

    /// The byte offset of a 0-based line and UTF-16 column. A line past the end is the
    /// end of the text, a column past the end of its line the end of the line (before
    /// its newline), a column inside a surrogate pair the start of that character.
    pub fn offset(&self, text: &str, line: u32, col: u32) -> usize {
        let Some(&start) = self.starts.get(line as usize) else {
            return text.len();
        };
        let end = self
            .starts
            .get(line as usize + 1)
            .map_or(text.len(), |&s| s.saturating_sub(1));
        let line_text = text.get(start..end.max(start)).unwrap_or("");
        let line_text = line_text.strip_suffix('\r').unwrap_or(line_text);
        let mut units = 0usize;
        for (i, c) in line_text.char_indices() {
            if units + c.len_utf16() > col as usize {
                return start + i;
            }
            units += c.len_utf16();
        }
        start + line_text.len()
    }
}

fn floor_boundary(s: &str, i: usize) -> usize {
    let mut i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// Everything the editor queries are answered from: one compilation of a file.
#[derive(Clone, Debug)]
pub struct Analysis {
    /// The compiled file (index 0) and every file it uses.
    pub sources: SourceMap,
    /// The diagnostics `eelc check` prints: the errors and warnings of compiling, and on
    /// success a warning per design variable without bounds.
    pub diagnostics: Vec<Diagnostic>,
    /// Whether the model compiled.
    pub compiled: bool,
    /// The syntax tree of each file of `sources` (by index), `None` where it does not
    /// parse.
    pub asts: Vec<Option<FileAst>>,
    /// Every declaration of every file.
    pub decls: Vec<Decl>,
    /// The type of each declared name that was compiled, by its name's span.
    pub types: HashMap<Span, DeclType>,
    /// Comments and strings blanked out, per file (same byte offsets), for the lexical
    /// queries.
    code: Vec<String>,
}

/// Compiles `text` (named `name`, its `use`d files looked up relative to `dir`) as
/// [`crate::compile_str`] does, and indexes it for the editor queries.
pub fn analyze(name: &str, text: &str, dir: Option<&Path>, registry: &Registry) -> Analysis {
    let recorder: crate::lower::Recorder = Arc::new(Mutex::new(HashMap::new()));
    let result = crate::compile_recording(name, text, dir, registry, Some(recorder.clone()));
    let (sources, diagnostics, compiled) = match result {
        Ok(m) => {
            let mut d = m.warnings.clone();
            d.extend(m.missing_bounds().into_iter().map(|mut d| {
                d.severity = Severity::Warning;
                d
            }));
            (m.sources, d, true)
        }
        Err((s, d)) => (s, d, false),
    };
    let types = recorder.lock().map(|m| m.clone()).unwrap_or_default();
    let mut asts = Vec::new();
    let mut decls = Vec::new();
    let mut code = Vec::new();
    for f in 0..sources.len() {
        // The declarations that parse, so that hover, definition and completion work in
        // a file with syntax errors too.
        let ast = Some(crate::parse::parse_recovering(f, sources.text(f)).ast);
        if let Some(a) = &ast {
            collect_decls(a, &mut decls);
        }
        asts.push(ast);
        code.push(blank_comments(sources.text(f)));
    }
    Analysis {
        sources,
        diagnostics,
        compiled,
        asts,
        decls,
        types,
        code,
    }
}

/// `text` with comments and string contents replaced by spaces (byte for byte, so
/// offsets are kept). The quotes of strings are kept.
fn blank_comments(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut in_str = false;
    let mut in_comment = false;
    for c in text.chars() {
        if c == '\n' {
            in_str = false;
            in_comment = false;
            out.push('\n');
            continue;
        }
        if in_comment {
            out.extend(std::iter::repeat_n(' ', c.len_utf8()));
        } else if in_str {
            if c == '"' {
                in_str = false;
                out.push('"');
            } else {
                out.extend(std::iter::repeat_n(' ', c.len_utf8()));
            }
        } else if c == '"' {
            in_str = true;
            out.push('"');
        } else if c == '#' {
            in_comment = true;
            out.push(' ');
        } else {
            out.push(c);
        }
    }
    out
}

// ------------------------------------------------------------------ declarations

/// The sub-expressions of `e`, one level down (the bodies of `solve` and `scan`
/// included).
fn children(e: &Expr) -> Vec<&Expr> {
    let mut v = Vec::new();
    match &e.kind {
        ExprKind::Array(items, _) => v.extend(items),
        ExprKind::Field(x, _) | ExprKind::Neg(x) => v.push(&**x),
        ExprKind::Call(f, args) => {
            v.push(&**f);
            v.extend(args.iter().map(|a| &a.value));
        }
        ExprKind::Index(x, items) => {
            v.push(&**x);
            for it in items {
                match it {
                    IndexItem::At(e) => v.push(e),
                    IndexItem::Slice {
                        start, stop, step, ..
                    } => v.extend([start, stop, step].into_iter().flatten()),
                }
            }
        }
        ExprKind::Binary(_, a, b) | ExprKind::Compare(_, a, b) => {
            v.push(&**a);
            v.push(&**b);
        }
        ExprKind::If(c, a, b) => v.extend([&**c, &**a, &**b]),
        ExprKind::Solve(s) => {
            v.extend(s.states.iter().map(|st| &st.init));
            v.extend(s.lets.iter().map(|b| &b.value));
            for eq in &s.equations {
                v.push(&eq.lhs);
                v.push(&eq.rhs);
            }
            if let Some(u) = &s.using {
                v.extend(u.args.iter().map(|a| &a.value));
            }
        }
        ExprKind::Scan(s) => {
            v.push(&s.steps);
            v.extend(s.states.iter().map(|st| &st.init));
            v.extend(s.lets.iter().map(|b| &b.value));
            v.extend(s.nexts.iter().map(|b| &b.value));
            v.extend(s.outs.iter().map(|(_, b)| &b.value));
            if let Some(u) = &s.using {
                v.extend(u.args.iter().map(|a| &a.value));
            }
        }
        ExprKind::Number(..) | ExprKind::Str(_) | ExprKind::Bool(_) | ExprKind::Name(_) => {}
    }
    v
}

/// The expressions written directly in an item (not those nested in them).
fn item_exprs(it: &Item) -> Vec<&Expr> {
    match it {
        Item::Use { .. } => vec![],
        Item::Param(b) | Item::Let(b) | Item::Output(b) | Item::Const(b) => vec![&b.value],
        Item::Design(d) => {
            let mut v = vec![&d.binding.value];
            if let Some((lo, hi)) = &d.bounds {
                v.push(lo);
                v.push(hi);
            }
            v.extend(&d.scale);
            v
        }
        Item::Model(m) => {
            let mut v: Vec<&Expr> = m.params.iter().filter_map(|p| p.default.as_ref()).collect();
            v.extend(m.lets.iter().chain(&m.outputs).map(|b| &b.value));
            v
        }
        Item::Objective { expr, scale, .. } => {
            let mut v = vec![expr];
            v.extend(scale);
            v
        }
        Item::Constraint { exprs, scale, .. } => {
            let mut v: Vec<&Expr> = exprs.iter().collect();
            v.extend(scale);
            v
        }
        Item::Report(rs) => rs.iter().map(|(e, _)| e).collect(),
    }
}

/// Every expression of a file, in no particular order (an explicit stack: sums are long
/// left spines).
fn all_exprs(ast: &FileAst) -> Vec<&Expr> {
    let mut out = Vec::new();
    let mut stack: Vec<&Expr> = ast.items.iter().flat_map(item_exprs).collect();
    while let Some(e) = stack.pop() {
        stack.extend(children(e));
        out.push(e);
    }
    out
}

fn collect_decls(ast: &FileAst, out: &mut Vec<Decl>) {
    let top = |name: &Ident, kind: DeclKind, span: Span| Decl {
        name: name.name.clone(),
        kind,
        name_span: name.span,
        span,
        scope: None,
        component: None,
    };
    for it in &ast.items {
        match it {
            Item::Use {
                target,
                is_file: false,
                span,
            } => out.push(Decl {
                name: target.clone(),
                kind: DeclKind::Module,
                name_span: *span,
                span: *span,
                scope: None,
                component: None,
            }),
            Item::Param(b) => out.push(top(&b.name, DeclKind::Param, b.span)),
            Item::Const(b) => out.push(top(&b.name, DeclKind::Const, b.span)),
            Item::Design(d) => out.push(top(&d.binding.name, DeclKind::Design, d.binding.span)),
            Item::Let(b) => out.push(top(&b.name, DeclKind::Let, b.span)),
            Item::Output(b) => out.push(top(&b.name, DeclKind::Output, b.span)),
            Item::Model(m) => {
                out.push(top(&m.name, DeclKind::Component, m.span));
                let local = |name: &Ident, kind: DeclKind, span: Span| Decl {
                    scope: Some(m.span),
                    component: Some(m.name.name.clone()),
                    ..top(name, kind, span)
                };
                for p in &m.params {
                    let end = p
                        .default
                        .as_ref()
                        .map(|e| e.span.end)
                        .or(p.unit.as_ref().map(|u| u.span.end + 1))
                        .unwrap_or(p.name.span.end);
                    let span = Span {
                        end: end.max(p.name.span.end),
                        ..p.name.span
                    };
                    out.push(local(&p.name, DeclKind::Input, span));
                }
                for b in &m.lets {
                    out.push(local(&b.name, DeclKind::Let, b.span));
                }
                for b in &m.outputs {
                    out.push(local(&b.name, DeclKind::Output, b.span));
                }
            }
            _ => {}
        }
    }
    for e in all_exprs(ast) {
        let local = |name: &Ident, kind: DeclKind, span: Span| Decl {
            name: name.name.clone(),
            kind,
            name_span: name.span,
            span,
            scope: Some(e.span),
            component: None,
        };
        let state = |s: &StateInit| {
            local(
                &s.name,
                DeclKind::State,
                Span {
                    end: s.init.span.end,
                    ..s.name.span
                },
            )
        };
        match &e.kind {
            ExprKind::Solve(s) => {
                out.extend(s.states.iter().map(state));
                out.extend(s.lets.iter().map(|b| local(&b.name, DeclKind::Let, b.span)));
            }
            ExprKind::Scan(s) => {
                out.push(local(&s.var, DeclKind::StepVar, s.var.span));
                out.extend(s.states.iter().map(state));
                out.extend(s.lets.iter().map(|b| local(&b.name, DeclKind::Let, b.span)));
                out.extend(
                    s.outs
                        .iter()
                        .map(|(_, b)| local(&b.name, DeclKind::StepOutput, b.span)),
                );
            }
            _ => {}
        }
    }
}

/// The doc comment of a declaration starting at byte `start` of `text`: the `#` lines
/// directly above it (their text after `#`, one leading space dropped), or else a
/// trailing comment on its first line.
pub fn doc_comment(text: &str, start: usize) -> Option<String> {
    let start = floor_boundary(text, start);
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    // Only a declaration that starts its line has a comment block above it.
    let mut above = Vec::new();
    if text[line_start..start].trim().is_empty() {
        let mut end = line_start;
        while end > 0 {
            let prev_start = text[..end - 1].rfind('\n').map_or(0, |i| i + 1);
            let line = text[prev_start..end - 1].trim();
            match line.strip_prefix('#') {
                Some(c) => above.push(c.strip_prefix(' ').unwrap_or(c).trim_end().to_string()),
                None => break,
            }
            end = prev_start;
        }
    }
    if !above.is_empty() {
        above.reverse();
        return Some(above.join("\n"));
    }
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let blanked = blank_comments(&text[line_start..line_end]);
    let code_len = blanked.trim_end().len();
    let comment = text[line_start + code_len..line_end].trim();
    let c = comment.strip_prefix('#')?.trim();
    (!c.is_empty()).then(|| c.to_string())
}

// ------------------------------------------------------------------ queries

/// A completion candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct Completion {
    /// The text shown and inserted.
    pub label: String,
    /// What it is.
    pub kind: CompletionKind,
    /// One line: a signature, a type or a summary.
    pub detail: String,
}

/// The kind of a [`Completion`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CompletionKind {
    /// A registry operator.
    Operator,
    /// A configuration attribute of an operator, or a component input, in a call
    /// (inserted as `name = `).
    Argument,
    /// A declared value.
    Value,
    /// A component.
    Component,
    /// A module.
    Module,
    /// An output of a component instance.
    Field,
    /// A keyword.
    Keyword,
}

/// What a name at a position refers to.
#[derive(Clone, Debug, PartialEq)]
pub enum Target<'a> {
    /// A declaration.
    Decl(&'a Decl),
    /// A registry operator (by its full name).
    Operator(String),
    /// A configuration attribute of an operator: the operator and the attribute.
    Attribute(String, String),
    /// A unit annotation: its parsed unit.
    Unit(Unit),
    /// The file of a `use "file.eel"`: its index in the source map.
    File(usize),
    /// The builtin `pi`.
    Pi,
}

const KEYWORDS: &[&str] = &[
    "use", "param", "design", "let", "model", "output", "minimize", "maximize", "subject", "to",
    "report", "in", "scale", "true", "false", "solve", "such", "that", "using", "scan", "range",
    "with", "next", "stack", "sum", "average", "if", "then", "else", "const",
];

fn is_ident_char(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// A name at a position: its byte range and the dotted names before it (`beam` for
/// `beam.static`); `after_call` when the dot follows `)` (`Spring(...).force`).
#[derive(Clone, Debug, PartialEq)]
struct Token {
    start: usize,
    end: usize,
    chain: Vec<String>,
    after_call: bool,
}

/// The start of the dotted chain ending just before `start` (which must follow a `.`).
fn chain_before(code: &[u8], mut start: usize) -> (Vec<String>, bool) {
    let mut chain = Vec::new();
    loop {
        let mut i = start;
        while i > 0 && code[i - 1] == b' ' {
            i -= 1;
        }
        if i == 0 || code[i - 1] != b'.' {
            break;
        }
        i -= 1;
        while i > 0 && code[i - 1] == b' ' {
            i -= 1;
        }
        if i > 0 && code[i - 1] == b')' {
            chain.reverse();
            return (chain, true);
        }
        let end = i;
        while i > 0 && is_ident_char(code[i - 1]) {
            i -= 1;
        }
        if i == end || code[i].is_ascii_digit() {
            break;
        }
        chain.push(String::from_utf8_lossy(&code[i..end]).into_owned());
        start = i;
    }
    chain.reverse();
    (chain, false)
}

/// The name under (or just before) `offset` of the blanked text `code`.
fn token_at(code: &str, offset: usize) -> Option<Token> {
    let b = code.as_bytes();
    let offset = offset.min(b.len());
    let on = |i: usize| i < b.len() && is_ident_char(b[i]);
    let at = if on(offset) {
        offset
    } else if offset > 0 && on(offset - 1) {
        offset - 1
    } else {
        return None;
    };
    let mut start = at;
    while start > 0 && is_ident_char(b[start - 1]) {
        start -= 1;
    }
    let mut end = at;
    while end < b.len() && is_ident_char(b[end]) {
        end += 1;
    }
    if b[start].is_ascii_digit() {
        return None;
    }
    // A number's exponent or a unit is no name (`1.5e3`): a digit before the dot.
    let (chain, after_call) = chain_before(b, start);
    if chain.is_empty() && !after_call && start >= 2 && b[start - 1] == b'.' {
        return None;
    }
    Some(Token {
        start,
        end,
        chain,
        after_call,
    })
}

/// The callee of the innermost call whose parentheses enclose `offset`, as a dotted
/// chain (`["beam", "static"]`), or `None` outside a call.
fn enclosing_call(code: &str, offset: usize) -> Option<Vec<String>> {
    let b = code.as_bytes();
    let mut depth = 0usize;
    let mut i = offset.min(b.len());
    // A call never spans a declaration boundary; look back a bounded distance.
    let stop = i.saturating_sub(1 << 16);
    while i > stop {
        i -= 1;
        match b[i] {
            b')' | b']' | b'}' => depth += 1,
            b'[' | b'{' if depth == 0 => return None,
            b'(' if depth == 0 => {
                let mut end = i;
                while end > 0 && b[end - 1] == b' ' {
                    end -= 1;
                }
                let mut s = end;
                while s > 0 && is_ident_char(b[s - 1]) {
                    s -= 1;
                }
                if s == end || b[s].is_ascii_digit() {
                    return None;
                }
                let (mut chain, _) = chain_before(b, s);
                chain.push(String::from_utf8_lossy(&b[s..end]).into_owned());
                return Some(chain);
            }
            b'(' | b'[' | b'{' => depth -= 1,
            _ => {}
        }
    }
    None
}

/// Whether the name ending at `end` is followed by `=` (not `==`): a keyword argument.
fn is_keyword_arg(code: &str, end: usize) -> bool {
    let rest = code[end.min(code.len())..].trim_start_matches([' ', '\t', '\r', '\n']);
    rest.starts_with('=') && !rest.starts_with("==")
}

impl Analysis {
    fn code(&self, file: usize) -> &str {
        self.code.get(file).map_or("", String::as_str)
    }

    /// The declaration `name` visible at `offset` of `file`: the innermost local one
    /// whose scope encloses it, else a top-level one (of `file` first, then of the
    /// files it uses).
    pub fn lookup(&self, file: usize, offset: usize, name: &str) -> Option<&Decl> {
        let local = self
            .decls
            .iter()
            .filter(|d| {
                d.name == name
                    && d.name_span.file == file
                    && d.scope
                        .is_some_and(|s| s.start <= offset && offset <= s.end)
            })
            .min_by_key(|d| d.scope.map_or(usize::MAX, |s| s.end - s.start));
        local.or_else(|| {
            let top = |d: &&Decl| d.name == name && d.scope.is_none();
            self.decls
                .iter()
                .filter(top)
                .find(|d| d.name_span.file == file)
                .or_else(|| self.decls.iter().find(top))
        })
    }

    /// The component a name holds when its `let` is an instantiation (`let s =
    /// Spring(...)`): from the compiled types, else from the syntax.
    fn instance_of(&self, d: &Decl) -> Option<String> {
        if let Some(DeclType::Instance { component, .. }) = self.types.get(&d.name_span) {
            return Some(component.clone());
        }
        let ast = self.asts.get(d.name_span.file)?.as_ref()?;
        let value = ast.items.iter().find_map(|it| match it {
            Item::Let(b) | Item::Output(b) if b.name.span == d.name_span => Some(&b.value),
            Item::Model(m) => m
                .lets
                .iter()
                .chain(&m.outputs)
                .find(|b| b.name.span == d.name_span)
                .map(|b| &b.value),
            _ => None,
        })?;
        match &value.kind {
            ExprKind::Call(f, _) => match &f.kind {
                ExprKind::Name(n) => Some(n.name.clone()),
                _ => None,
            },
            _ => None,
        }
    }

    fn component(&self, name: &str) -> Option<&Decl> {
        self.decls
            .iter()
            .find(|d| d.kind == DeclKind::Component && d.name == name)
    }

    fn component_member(&self, component: &str, name: &str, kinds: &[DeclKind]) -> Option<&Decl> {
        self.decls.iter().find(|d| {
            d.component.as_deref() == Some(component) && d.name == name && kinds.contains(&d.kind)
        })
    }

    /// The span of a unit annotation of `file` enclosing `offset`, with its text.
    fn unit_at(&self, file: usize, offset: usize) -> Option<&UnitLit> {
        let ast = self.asts.get(file)?.as_ref()?;
        let inside = |u: &&UnitLit| u.span.start <= offset && offset <= u.span.end;
        for it in &ast.items {
            let found = match it {
                Item::Model(m) => m.params.iter().filter_map(|p| p.unit.as_ref()).find(inside),
                Item::Objective { display, .. } => display.as_ref().filter(inside),
                Item::Report(rs) => rs.iter().filter_map(|(_, u)| u.as_ref()).find(inside),
                _ => None,
            };
            if found.is_some() {
                return found;
            }
        }
        all_exprs(ast).into_iter().find_map(|e| match &e.kind {
            ExprKind::Number(_, Some(u)) | ExprKind::Array(_, Some(u)) => Some(u).filter(inside),
            _ => None,
        })
    }

    /// What the name at `offset` of `file` refers to, with the byte range of the name.
    pub fn target_at(
        &self,
        file: usize,
        offset: usize,
        registry: &Registry,
    ) -> Option<(Target<'_>, usize, usize)> {
        let ast = self.asts.get(file)?.as_ref()?;
        for it in &ast.items {
            if let Item::Use {
                target,
                is_file: true,
                span,
            } = it
                && span.start <= offset
                && offset < span.end
            {
                let wanted = Path::new(target);
                let found = (1..self.sources.len()).find(|&i| {
                    let n = self.sources.name(i);
                    Path::new(n).ends_with(wanted) || n.ends_with(target.as_str())
                });
                return found.map(|i| (Target::File(i), span.start, span.end));
            }
        }
        if let Some(u) = self.unit_at(file, offset) {
            let unit = Unit::parse(&u.text).ok()?;
            return Some((Target::Unit(unit), u.span.start, u.span.end));
        }
        let code = self.code(file);
        let tok = token_at(code, offset)?;
        let name = &code[tok.start..tok.end];
        let (s, e) = (tok.start, tok.end);
        // A keyword argument: an operator's attribute or a component's input.
        if tok.chain.is_empty() && is_keyword_arg(code, tok.end) {
            if let Some(callee) = enclosing_call(code, tok.start) {
                let full = callee.join(".");
                if callee.len() == 1
                    && self.component(&full).is_some()
                    && let Some(d) = self.component_member(&full, name, &[DeclKind::Input])
                {
                    return Some((Target::Decl(d), s, e));
                }
                if let Ok(op) = registry.get(&full)
                    && op.attrs.iter().any(|a| a.name == name)
                {
                    return Some((Target::Attribute(full, name.to_string()), s, e));
                }
            }
            // A declaration's own name (`let x = ...`) falls through.
        }
        if tok.after_call {
            return None;
        }
        if let Some(head) = tok.chain.first() {
            let full = format!("{}.{}", tok.chain.join("."), name);
            let head_decl = self.lookup(file, offset, head);
            if let Some(d) = head_decl
                && d.kind != DeclKind::Module
            {
                // `instance.output`
                if tok.chain.len() == 1
                    && let Some(c) = self.instance_of(d)
                {
                    return self
                        .component_member(&c, name, &[DeclKind::Output])
                        .map(|m| (Target::Decl(m), s, e));
                }
                return None;
            }
            return registry
                .get(&full)
                .ok()
                .map(|_| (Target::Operator(full), s, e));
        }
        if KEYWORDS.contains(&name) && self.lookup(file, offset, name).is_none() {
            return None;
        }
        if let Some(d) = self.lookup(file, offset, name) {
            return Some((Target::Decl(d), s, e));
        }
        if registry.get(name).is_ok() {
            return Some((Target::Operator(name.to_string()), s, e));
        }
        (name == "pi").then_some((Target::Pi, s, e))
    }

    /// Where the name at `offset` of `file` is declared: the span of the declaring name
    /// (of a used file, for a name it declares), or the start of a used file.
    pub fn definition(&self, file: usize, offset: usize, registry: &Registry) -> Option<Span> {
        match self.target_at(file, offset, registry)?.0 {
            Target::Decl(d) => Some(d.name_span),
            Target::File(f) => Some(Span {
                file: f,
                start: 0,
                end: 0,
            }),
            _ => None,
        }
    }

    /// Markdown describing the name at `offset` of `file` (its declaration, shape, unit
    /// and doc comment; an operator's signature and summary; a unit's SI value), with
    /// the byte range it applies to.
    pub fn hover(
        &self,
        file: usize,
        offset: usize,
        registry: &Registry,
    ) -> Option<(String, usize, usize)> {
        let (t, s, e) = self.target_at(file, offset, registry)?;
        let text = match t {
            Target::Decl(d) => self.describe_decl(d),
            Target::Operator(name) => describe_op(registry.get(&name).ok()?),
            Target::Attribute(op, attr) => {
                let info = registry.get(&op).ok()?;
                let a = info.attrs.iter().find(|a| a.name == attr)?;
                let default = match &a.default {
                    Some(d) => format!(", default `{d}`"),
                    None => ", required".to_string(),
                };
                format!(
                    "attribute `{attr}` of `{op}`: {}{default}\n\n{}",
                    a.kind, info.summary
                )
            }
            Target::Unit(u) => {
                let si = if u.dim.is_dimensionless() {
                    "dimensionless".to_string()
                } else {
                    format!("`{}`", display_unit(u.dim))
                };
                let offset = if u.offset != 0.0 {
                    format!(" + {}", u.offset)
                } else {
                    String::new()
                };
                format!("unit `{}` = {} × {si}{offset}", u.text, u.scale)
            }
            Target::File(f) => format!("file `{}`", self.sources.name(f)),
            Target::Pi => "builtin `pi` = 3.141592653589793".to_string(),
        };
        Some((text, s, e))
    }

    fn describe_decl(&self, d: &Decl) -> String {
        let text = self.sources.text(d.span.file);
        let first = text
            .get(d.span.start..d.span.end)
            .unwrap_or("")
            .lines()
            .next()
            .unwrap_or("")
            .trim_end();
        let shown: String = if first.chars().count() > 160 {
            first.chars().take(160).chain("…".chars()).collect()
        } else {
            first.to_string()
        };
        let head = match (d.kind, &d.component) {
            (DeclKind::Input, Some(c)) => format!("input of component `{c}`"),
            (DeclKind::Let | DeclKind::Output, Some(c)) => {
                format!("{} of component `{c}`", d.kind.word())
            }
            (DeclKind::Component, _) => format!("component `{}`", d.name),
            (k, _) => format!("{} `{}`", k.word(), d.name),
        };
        let mut out = format!("```eel\n{shown}\n```\n{head}");
        match self.types.get(&d.name_span) {
            Some(t) => {
                out.push_str(" — ");
                out.push_str(&t.describe());
                if d.component.is_some() {
                    out.push_str(" (in the first instance)");
                }
            }
            None if d.kind == DeclKind::Component => {
                let outs: Vec<String> = self
                    .decls
                    .iter()
                    .filter(|o| {
                        o.kind == DeclKind::Output && o.component.as_deref() == Some(&d.name)
                    })
                    .map(|o| format!("`{}`", o.name))
                    .collect();
                if !outs.is_empty() {
                    out.push_str(&format!(" — outputs {}", outs.join(", ")));
                }
            }
            None => {}
        }
        if d.span.file != 0 {
            out.push_str(&format!("\n\nfrom `{}`", self.sources.name(d.span.file)));
        }
        if let Some(doc) = doc_comment(text, d.span.start) {
            out.push_str("\n\n");
            out.push_str(&doc);
        }
        out
    }

    /// Completions at `offset` of `file`: after `module.` that module's operators, after
    /// `instance.` the component's outputs; otherwise inside a call the callee's
    /// attributes or inputs (as `name = `), and everywhere the names visible there, the
    /// registry's operators, `pi` and the keywords.
    pub fn completions(&self, file: usize, offset: usize, registry: &Registry) -> Vec<Completion> {
        let code = self.code(file);
        let offset = floor_boundary(code, offset);
        let b = code.as_bytes();
        let mut start = offset;
        while start > 0 && is_ident_char(b[start - 1]) {
            start -= 1;
        }
        if start < offset && b[start].is_ascii_digit() {
            return vec![];
        }
        let (chain, after_call) = chain_before(b, start);
        let mut out = Vec::new();
        if after_call {
            return out;
        }
        if let Some(head) = chain.first() {
            match self.lookup(file, offset, head) {
                Some(d) if d.kind != DeclKind::Module => {
                    if let Some(c) = self.instance_of(d) {
                        for o in self.decls.iter().filter(|o| {
                            o.kind == DeclKind::Output && o.component.as_deref() == Some(&c)
                        }) {
                            out.push(Completion {
                                label: o.name.clone(),
                                kind: CompletionKind::Field,
                                detail: format!("output of `{c}`"),
                            });
                        }
                    }
                }
                _ => {
                    let prefix = format!("{}.", chain.join("."));
                    for op in registry.iter() {
                        if let Some(rest) = op.name.strip_prefix(&prefix) {
                            out.push(Completion {
                                label: rest.to_string(),
                                kind: CompletionKind::Operator,
                                detail: signature(op),
                            });
                        }
                    }
                }
            }
            return out;
        }
        if let Some(callee) = enclosing_call(code, start) {
            let full = callee.join(".");
            if callee.len() == 1 && self.component(&full).is_some() {
                for d in self
                    .decls
                    .iter()
                    .filter(|d| d.kind == DeclKind::Input && d.component.as_deref() == Some(&full))
                {
                    out.push(Completion {
                        label: d.name.clone(),
                        kind: CompletionKind::Argument,
                        detail: format!("input of `{full}`"),
                    });
                }
            } else if let Ok(op) = registry.get(&full) {
                for a in &op.attrs {
                    out.push(Completion {
                        label: a.name.to_string(),
                        kind: CompletionKind::Argument,
                        detail: match &a.default {
                            Some(d) => format!("{} = {d}", a.kind),
                            None => format!("{} (required)", a.kind),
                        },
                    });
                }
            }
        }
        let mut seen = std::collections::HashSet::new();
        let mut visible: Vec<&Decl> = self
            .decls
            .iter()
            .filter(|d| match d.scope {
                Some(s) => d.name_span.file == file && s.start <= offset && offset <= s.end,
                None => true,
            })
            .collect();
        // Local names first, so they shadow.
        visible.sort_by_key(|d| d.scope.is_none());
        for d in visible {
            if !seen.insert(d.name.clone()) {
                continue;
            }
            let kind = match d.kind {
                DeclKind::Component => CompletionKind::Component,
                DeclKind::Module => CompletionKind::Module,
                _ => CompletionKind::Value,
            };
            let detail = match self.types.get(&d.name_span) {
                Some(t) => format!("{} {}: {}", d.kind.word(), d.name, t.describe()),
                None => format!("{} {}", d.kind.word(), d.name),
            };
            out.push(Completion {
                label: d.name.clone(),
                kind,
                detail: detail.replace('`', ""),
            });
        }
        for op in registry.iter() {
            if seen.insert(op.name.clone()) {
                out.push(Completion {
                    label: op.name.clone(),
                    kind: CompletionKind::Operator,
                    detail: signature(op),
                });
            }
        }
        if seen.insert("pi".into()) {
            out.push(Completion {
                label: "pi".into(),
                kind: CompletionKind::Value,
                detail: "builtin π".into(),
            });
        }
        for k in KEYWORDS {
            out.push(Completion {
                label: (*k).to_string(),
                kind: CompletionKind::Keyword,
                detail: "keyword".into(),
            });
        }
        out
    }
}

/// `name(inputs; attribute = default, ...)`.
pub fn signature(op: &OpInfo) -> String {
    let ins = op.inputs.text();
    let attrs: Vec<String> = op
        .attrs
        .iter()
        .map(|a| {
            let kind = match a.unit {
                eel_runtime::AttrUnit::None => a.kind.to_string(),
                eel_runtime::AttrUnit::Is(d) => {
                    format!("{} [{}]", a.kind, display_unit(d))
                }
                eel_runtime::AttrUnit::Output => format!("{} [any unit]", a.kind),
            };
            match &a.default {
                Some(d) => format!("{}: {kind} = {d}", a.name),
                None => format!("{}: {kind} (required)", a.name),
            }
        })
        .collect();
    if attrs.is_empty() {
        format!("{}({ins})", op.name)
    } else {
        format!("{}({ins}; {})", op.name, attrs.join(", "))
    }
}

/// Markdown for an operator: its signature, summary and named outputs.
pub fn describe_op(op: &OpInfo) -> String {
    let mut s = format!("```eel\n{}\n```\n{}", signature(op), op.summary);
    if !op.outputs.is_empty() {
        s.push_str(&format!(
            "\n\noutputs: {}",
            op.outputs
                .iter()
                .map(|o| format!("`{o}`"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn registry() -> Registry {
        Registry::with_primitives()
    }

    fn at(text: &str, needle: &str, nth: usize) -> usize {
        text.match_indices(needle).nth(nth).map(|(i, _)| i).unwrap()
    }

    const MODEL: &str = "\
# The applied load.
# In kN.
param load = 12 [kN]
param L[3] = 2 [m]   # three lengths
design d = 20 [mm] in [2, 50]
let A = pi * d^2 / 4
let s = Spring(k = 2 [N/m], x = 1 [m])
model Spring(k [N/m], x [m] = 0.5 [m]) {
    let f0 = k * x
    output force = f0
}
minimize sum(L) * A * 1 [kg/m^3]
subject to load / A <= 150 [MPa]
report s.force, sin(1), x
";

    #[test]
    fn line_index_round_trips_utf16() {
        let text = "let µ = 1\n# 𝄞 x\r\nlet b = 2";
        let ix = LineIndex::new(text);
        for (i, _) in text.char_indices().chain([(text.len(), ' ')]) {
            let (l, c) = ix.position(text, i);
            // A `\r` before a newline is the end of its line.
            if text[i..].starts_with('\n') && text[..i].ends_with('\r') {
                continue;
            }
            assert_eq!(ix.offset(text, l, c), i, "offset {i} -> {l}:{c}");
        }
        assert_eq!(ix.position(text, at(text, "x", 0)), (1, 5));
        assert_eq!(ix.offset(text, 1, 3), at(text, "𝄞", 0));
        assert_eq!(ix.offset(text, 0, 99), 10);
        assert_eq!(ix.offset(text, 9, 0), text.len());
        assert_eq!(ix.position(text, 10_000), (2, 9));
    }

    #[test]
    fn doc_comments_above_or_trailing() {
        assert_eq!(
            doc_comment(MODEL, at(MODEL, "param load", 0)).as_deref(),
            Some("The applied load.\nIn kN.")
        );
        assert_eq!(
            doc_comment(MODEL, at(MODEL, "param L", 0)).as_deref(),
            Some("three lengths")
        );
        assert_eq!(doc_comment(MODEL, at(MODEL, "design", 0)), None);
        assert_eq!(
            doc_comment("let s = \"a#b\" # c\n", 0).as_deref(),
            Some("c")
        );
    }

    #[test]
    fn hover_shows_shape_unit_and_doc() {
        let r = registry();
        let a = analyze("m.eel", MODEL, None, &r);
        assert!(!a.compiled, "`x` is unknown at the top level");
        assert!(
            a.diagnostics
                .iter()
                .any(|d| d.message.contains("unknown name `x`"))
        );
        let (h, s, e) = a.hover(0, at(MODEL, "load /", 0) + 1, &r).unwrap();
        assert!(h.contains("param `load`"), "{h}");
        assert!(h.contains("scalar · unit `N`"), "{h}");
        assert!(h.contains("The applied load."), "{h}");
        assert_eq!(&MODEL[s..e], "load");
        let (h, ..) = a.hover(0, at(MODEL, "sum(L)", 0) + 4, &r).unwrap();
        assert!(h.contains("shape `[3]` · unit `m`"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "A = ", 0), &r).unwrap();
        assert!(h.contains("let `A`") && h.contains("unit `m^2`"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "sin", 0), &r).unwrap();
        assert!(h.contains("sin(x)"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "force", 1) + 2, &r).unwrap();
        assert!(h.contains("output of component `Spring`"), "{h}");
        assert!(h.contains("unit `kg/s^2`") || h.contains("unit `N`"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "s = Spring", 0), &r).unwrap();
        assert!(h.contains("instance of `Spring`"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "kN", 1) + 1, &r).unwrap();
        assert!(h.contains("1000"), "{h}");
        let (h, ..) = a.hover(0, at(MODEL, "pi", 0), &r).unwrap();
        assert!(h.contains("3.14159"), "{h}");
        // Keywords, numbers and comments name nothing.
        assert_eq!(a.hover(0, at(MODEL, "minimize", 0), &r), None);
        assert_eq!(a.hover(0, at(MODEL, "150", 0), &r), None);
        assert_eq!(a.hover(0, at(MODEL, "applied", 0), &r), None);
    }

    #[test]
    fn definitions_of_names_inputs_and_outputs() {
        let r = registry();
        let a = analyze("m.eel", MODEL, None, &r);
        let def = |needle: &str, nth: usize, k: usize| {
            a.definition(0, at(MODEL, needle, nth) + k, &r)
                .map(|s| &MODEL[s.start..s.end])
        };
        let span = a.definition(0, at(MODEL, "load /", 0), &r).unwrap();
        assert_eq!(span.start, at(MODEL, "load", 1));
        assert_eq!(def("d^2", 0, 0), Some("d"));
        // A component input used in its body, and given by keyword in a call.
        let k_body = a.definition(0, at(MODEL, "k * x", 0), &r).unwrap();
        assert_eq!(k_body.start, at(MODEL, "k [N/m]", 0));
        let k_arg = a.definition(0, at(MODEL, "k = 2", 0), &r).unwrap();
        assert_eq!(k_arg, k_body);
        assert_eq!(def("Spring(k", 0, 1), Some("Spring"));
        let force = a.definition(0, at(MODEL, "force", 1), &r).unwrap();
        assert_eq!(force.start, at(MODEL, "force", 0));
        assert_eq!(def("f0\n", 0, 0), Some("f0"));
        // Operators and builtins have no definition in a file.
        assert_eq!(def("sin", 0, 0), None);
        assert_eq!(def("pi", 0, 0), None);
        // Out-of-range offsets are no error.
        assert_eq!(a.definition(0, 1 << 40, &r), None);
        assert_eq!(a.definition(7, 0, &r), None);
    }

    #[test]
    fn loop_locals_shadow_top_level_names() {
        let r = registry();
        let text = "let x = 2\nlet y = scan k in range(3) with x = 0 { next x = x + k sum t = x }\nreport y.t, x\n";
        let a = analyze("l.eel", text, None, &r);
        let inner = a.definition(0, at(text, "x + k", 0), &r).unwrap();
        assert_eq!(inner.start, at(text, "x = 0", 0));
        let k = a.definition(0, at(text, "k sum", 0), &r).unwrap();
        assert_eq!(k.start, at(text, "k in", 0));
        let outer = a.definition(0, at(text, "x\n", 0), &r).unwrap();
        assert_eq!(outer.start, at(text, "x = 2", 0));
    }

    #[test]
    fn definitions_across_used_files() {
        let dir = std::env::temp_dir().join(format!("eel-ide-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("lib.eel"), "# Gravity.\nparam g = 9.81 [m/s^2]\n").unwrap();
        let text = "use \"lib.eel\"\nreport 2 * g\n";
        let r = registry();
        let a = analyze("main.eel", text, Some(&dir), &r);
        assert!(a.compiled, "{:?}", a.diagnostics);
        let span = a.definition(0, at(text, "g\n", 0), &r).unwrap();
        assert_eq!(span.file, 1);
        assert_eq!(&a.sources.text(1)[span.start..span.end], "g");
        let (h, ..) = a.hover(0, at(text, "g\n", 0), &r).unwrap();
        assert!(h.contains("Gravity.") && h.contains("m/s^2"), "{h}");
        let file = a.definition(0, at(text, "lib", 0), &r).unwrap();
        assert_eq!((file.file, file.start), (1, 0));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn completions_by_context() {
        let r = registry();
        let a = analyze("m.eel", MODEL, None, &r);
        let labels = |offset: usize| -> Vec<String> {
            a.completions(0, offset, &r)
                .into_iter()
                .map(|c| c.label)
                .collect()
        };
        let all = labels(at(MODEL, "sum(L)", 0) + 1);
        for want in ["sum", "load", "Spring", "pi", "sin", "minimize"] {
            assert!(all.iter().any(|l| l == want), "{want} missing");
        }
        // `f0` is local to the component.
        assert!(!all.iter().any(|l| l == "f0"));
        assert!(labels(at(MODEL, "k * x", 0)).iter().any(|l| l == "f0"));
        // After `instance.` the component's outputs.
        assert_eq!(
            labels(at(MODEL, "s.force", 0) + 2),
            vec!["force".to_string()]
        );
        // Inside a component call, its inputs.
        assert!(labels(at(MODEL, "x = 1 [m]", 0)).iter().any(|l| l == "x"));
        // Inside an operator call, its attributes.
        let t = "report sum([1, 2], )\n";
        let b = analyze("t.eel", t, None, &r);
        let c = b.completions(0, at(t, ")", 0), &r);
        assert!(
            c.iter()
                .any(|c| c.kind == CompletionKind::Argument && c.label == "keepdims"),
            "{c:?}"
        );
    }

    #[test]
    fn broken_files_answer_without_panicking() {
        let r = registry();
        for text in [
            "",
            "let",
            "let x = (",
            "param p = 1 [",
            "report a.",
            "model M( {",
            "\u{feff}é.x = ",
            "#",
            "\"",
        ] {
            let a = analyze("b.eel", text, None, &r);
            for i in 0..=text.len() + 2 {
                let _ = a.hover(0, i, &r);
                let _ = a.definition(0, i, &r);
                let _ = a.completions(0, i, &r);
            }
        }
    }
}
