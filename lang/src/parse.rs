//! Parsing: the pest grammar (`eel.pest`) to the syntax tree ([`crate::ast`]), with syntax
//! errors turned into diagnostics that point at the offending position.

use crate::ast::*;
use crate::diag::Diagnostic;
use pest::Parser;
use pest::iterators::Pair;
use pest::pratt_parser::{Assoc, Op, PrattParser};
use std::sync::OnceLock;

mod grammar {
    //! The pest-generated parser (its `Rule` enum is internal).
    #![allow(missing_docs)]
    #[derive(pest_derive::Parser)]
    #[grammar = "eel.pest"]
    pub(super) struct EelParser;
}
use grammar::{EelParser, Rule};

mod recover;
pub use recover::{MAX_SYNTAX_ERRORS, Parsed, parse_recovering};
pub mod fmt;

fn pratt() -> &'static PrattParser<Rule> {
    static P: OnceLock<PrattParser<Rule>> = OnceLock::new();
    P.get_or_init(|| {
        PrattParser::new()
            .op(Op::infix(Rule::add, Assoc::Left) | Op::infix(Rule::sub, Assoc::Left))
            .op(Op::infix(Rule::mul, Assoc::Left) | Op::infix(Rule::div, Assoc::Left))
            .op(Op::prefix(Rule::neg) | Op::prefix(Rule::pos))
            .op(Op::infix(Rule::pow, Assoc::Right))
    })
}

fn rule_name(r: &Rule) -> String {
    match r {
        Rule::expr | Rule::postfixed => "an expression".into(),
        Rule::ident => "a name".into(),
        Rule::number | Rule::quantity => "a number".into(),
        Rule::int => "an integer".into(),
        Rule::string => "a string".into(),
        Rule::cmp => "`<=`, `>=` or `==`".into(),
        Rule::rel => "a comparison (`<`, `<=`, `>`, `>=`, `==`, `!=`)".into(),
        Rule::cond => "an expression".into(),
        Rule::if_expr => "an expression".into(),
        Rule::kw_if => "`if`".into(),
        Rule::kw_then => "`then`".into(),
        Rule::kw_else => "`else`".into(),
        Rule::EOI => "end of file".into(),
        Rule::dims => "dimensions like `[3]`".into(),
        Rule::bounds => "`in [lower, upper]`".into(),
        Rule::scale => "`scale`".into(),
        Rule::call => "`(`".into(),
        Rule::index => "`[`".into(),
        Rule::field => "`.`".into(),
        Rule::add | Rule::sub | Rule::mul | Rule::div | Rule::pow => "an operator".into(),
        Rule::use_decl
        | Rule::param_decl
        | Rule::const_decl
        | Rule::design_decl
        | Rule::let_decl
        | Rule::model_decl
        | Rule::objective
        | Rule::constraint
        | Rule::report_decl
        | Rule::output_decl => "a declaration (`param`, `design`, `let`, `model`, `minimize`, `subject to`, `report`, ...)".into(),
        Rule::kw_to => "`to`".into(),
        Rule::neg => "`-`".into(),
        Rule::pos => "`+`".into(),
        Rule::kw_use => "`use`".into(),
        Rule::kw_param => "`param`".into(),
        Rule::kw_const => "`const`".into(),
        Rule::kw_design => "`design`".into(),
        Rule::kw_let => "`let`".into(),
        Rule::kw_model => "`model`".into(),
        Rule::kw_output => "`output`".into(),
        Rule::kw_minimize => "`minimize`".into(),
        Rule::kw_maximize => "`maximize`".into(),
        Rule::kw_subject => "`subject to`".into(),
        Rule::kw_report => "`report`".into(),
        Rule::kw_in => "`in`".into(),
        Rule::kw_scale => "`scale`".into(),
        Rule::unit => "a unit like `[m/s]`".into(),
        Rule::display => "`in [unit]`".into(),
        Rule::report_item => "a value to report".into(),
        Rule::model_param => "a component input".into(),
        Rule::arg => "an argument".into(),
        Rule::kw_such | Rule::kw_that => "`such that`".into(),
        Rule::equation => "an equation `lhs == rhs`".into(),
        Rule::state_init => "a state `name = initial value`".into(),
        Rule::kw_with => "`with`".into(),
        Rule::kw_range => "`range(steps)`".into(),
        Rule::kw_using => "`using`".into(),
        Rule::using => "`using method(...)`".into(),
        Rule::next_decl | Rule::out_decl => {
            "a loop statement (`let`, `next`, `stack`, `sum` or `average`)".into()
        }
        Rule::solve_expr | Rule::scan_expr => "an expression".into(),
        r => format!("{r:?}"),
    }
}

/// The deepest nesting of brackets (`(`, `[`, `{`) and the longest run of right-associative
/// operators (`^`, prefix `-`) an expression may have. Deeper input is refused with a
/// diagnostic before it is parsed, so no recursive pass over the syntax tree can exhaust
/// the stack (long flat chains such as a sum of a million terms are not nested and are
/// not limited).
pub const MAX_NESTING: usize = 256;

/// Where a scan of the source for brackets or declaration boundaries continues when
/// byte `i` starts a comment (at the newline that ends it, which is still scanned) or a
/// string (past its closing quote, or past the newline that ends an unterminated one);
/// `None` for any other byte.
pub(crate) fn skip_comment_or_string(bytes: &[u8], mut i: usize) -> Option<usize> {
    match bytes[i] {
        b'#' => {
            while i < bytes.len() && bytes[i] != b'\n' {
                i += 1;
            }
            Some(i)
        }
        b'"' => {
            i += 1;
            while i < bytes.len() && bytes[i] != b'"' && bytes[i] != b'\n' {
                i += 1;
            }
            Some(i + 1)
        }
        _ => None,
    }
}

/// Refuses brackets nested deeper than [`MAX_NESTING`] (outside comments and strings):
/// the parser recurses once per level.
fn check_nesting(file: usize, text: &str) -> Result<(), Box<Diagnostic>> {
    let bytes = text.as_bytes();
    let mut depth = 0usize;
    let mut i = 0;
    while i < bytes.len() {
        if let Some(next) = skip_comment_or_string(bytes, i) {
            i = next;
            continue;
        }
        match bytes[i] {
            b'(' | b'[' | b'{' => {
                depth += 1;
                if depth > MAX_NESTING {
                    return Err(Box::new(
                        Diagnostic::error(
                            Span {
                                file,
                                start: i,
                                end: i + 1,
                            },
                            format!("expression nested deeper than {MAX_NESTING} levels"),
                        )
                        .with_label("too deep")
                        .with_hint("name intermediate values with `let`"),
                    ));
                }
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        i += 1;
    }
    Ok(())
}

/// Parses one file, stopping at its first syntax error (see [`parse_recovering`] for all
/// of them). `file` is its index in the source map (for spans).
pub fn parse(file: usize, text: &str) -> Result<FileAst, Box<Diagnostic>> {
    check_nesting(file, text)?;
    // The generated parser recurses once per nesting level: give it room whatever the
    // caller's stack (a test thread has 2 MiB). The segment is reserved, not committed.
    stacker::grow(PARSER_STACK, || parse_checked(file, text))
}

/// Stack for the parser and for building the syntax tree.
const PARSER_STACK: usize = 256 << 20;

/// When less stack than this is left, a recursive pass continues on a new segment ...
pub(crate) const STACK_RED_ZONE: usize = 128 << 10;
/// ... of this size.
pub(crate) const STACK_SEGMENT: usize = 16 << 20;

fn parse_checked(file: usize, text: &str) -> Result<FileAst, Box<Diagnostic>> {
    let pairs =
        EelParser::parse(Rule::file, text).map_err(|e| Box::new(syntax_error(file, text, &e)))?;
    build(file, text, pairs)
}

/// The diagnostic of a pest error: what was expected at the position, and what was found.
fn syntax_error(file: usize, text: &str, e: &pest::error::Error<Rule>) -> Diagnostic {
    let (start, end) = match e.location {
        pest::error::InputLocation::Pos(p) => (p, p + 1),
        pest::error::InputLocation::Span((a, b)) => (a, b.max(a + 1)),
    };
    let end = end.min(text.len()).max(start);
    let message = match &e.variant {
        pest::error::ErrorVariant::ParsingError {
            positives,
            negatives,
        } => {
            let mut names: Vec<String> = positives.iter().map(rule_name).collect();
            names.dedup();
            let mut m = if names.is_empty() {
                "unexpected input".to_string()
            } else {
                format!("expected {}", names.join(" or "))
            };
            if !negatives.is_empty() && positives.is_empty() {
                m = format!(
                    "unexpected {}",
                    negatives
                        .iter()
                        .map(rule_name)
                        .collect::<Vec<_>>()
                        .join(" or ")
                );
            }
            m
        }
        pest::error::ErrorVariant::CustomError { message } => message.clone(),
    };
    let found = text[start.min(text.len())..]
        .chars()
        .next()
        .map_or("end of file".to_string(), |c| format!("`{c}`"));
    Diagnostic::error(
        Span { file, start, end },
        format!("syntax error: {message}"),
    )
    .with_label(format!("found {found}"))
}

/// The syntax tree of a successful parse of the `file` rule.
fn build(
    file: usize,
    text: &str,
    mut pairs: pest::iterators::Pairs<Rule>,
) -> Result<FileAst, Box<Diagnostic>> {
    let Some(file_pair) = pairs.next() else {
        return Ok(FileAst::default());
    };
    let b = Builder {
        file,
        text,
        too_deep: std::cell::RefCell::new(None),
    };
    let mut items = Vec::new();
    for p in file_pair.into_inner() {
        if p.as_rule() == Rule::EOI {
            continue;
        }
        items.extend(b.item(p));
    }
    if let Some(d) = b.too_deep.into_inner() {
        return Err(d);
    }
    Ok(FileAst { items })
}

struct Builder<'t> {
    file: usize,
    text: &'t str,
    /// The first expression whose run of `^` and prefix `-` exceeds [`MAX_NESTING`].
    too_deep: std::cell::RefCell<Option<Box<Diagnostic>>>,
}

impl Builder<'_> {
    /// The offset just past the `)` that closes a parenthesized expression ending at `end`
    /// (skipping whitespace and comments in between).
    fn close_paren(&self, end: usize) -> usize {
        let bytes = self.text.as_bytes();
        let mut i = end.min(bytes.len());
        while i < bytes.len() {
            match bytes[i] {
                b')' => return i + 1,
                b'#' => {
                    while i < bytes.len() && bytes[i] != b'\n' {
                        i += 1;
                    }
                }
                c if c.is_ascii_whitespace() => i += 1,
                _ => return end,
            }
        }
        end
    }

    /// The pair's span without trailing whitespace or comments.
    fn span(&self, p: &Pair<Rule>) -> Span {
        let s = p.as_span();
        let text = p.as_str();
        let mut end = text.len();
        // Drop trailing blank lines and comments that implicit whitespace swallowed (a
        // `#` outside a string starts a comment; strings never span lines).
        loop {
            let t = text[..end].trim_end();
            end = t.len();
            let line_start = t.rfind('\n').map_or(0, |nl| nl + 1);
            let line = &t[line_start..];
            let mut in_str = false;
            let hash = line.char_indices().find(|&(_, ch)| {
                if ch == '"' {
                    in_str = !in_str;
                }
                ch == '#' && !in_str
            });
            match hash {
                Some((i, _)) => end = line_start + i,
                None => break,
            }
        }
        Span {
            file: self.file,
            start: s.start(),
            end: s.start() + end,
        }
    }

    fn ident(&self, p: Pair<Rule>) -> Ident {
        Ident {
            name: p.as_str().to_string(),
            span: self.span(&p),
        }
    }

    fn dims(&self, p: Pair<Rule>) -> Vec<usize> {
        p.into_inner()
            .map(|d| d.as_str().parse().unwrap_or(usize::MAX))
            .collect()
    }

    fn unit(&self, p: Pair<Rule>) -> UnitLit {
        let t = p.into_inner().next().expect("unit has text");
        UnitLit {
            text: t.as_str().to_string(),
            span: self.span(&t),
        }
    }

    /// Name, optional dims, value (for `param`, `let`, `output`, `design`).
    fn binding(&self, span: Span, inner: &mut pest::iterators::Pairs<Rule>) -> Binding {
        let name = self.ident(inner.next().expect("name"));
        let mut dims = None;
        let mut next = inner.next().expect("value");
        if next.as_rule() == Rule::dims {
            dims = Some(self.dims(next));
            next = inner.next().expect("value");
        }
        Binding {
            name,
            dims,
            value: self.expr(next),
            span,
        }
    }

    fn item(&self, p: Pair<Rule>) -> Vec<Item> {
        let span = self.span(&p);
        let rule = p.as_rule();
        let mut inner = p.into_inner();
        match rule {
            Rule::use_decl => inner
                .filter(|t| matches!(t.as_rule(), Rule::string | Rule::ident))
                .map(|t| {
                    let is_file = t.as_rule() == Rule::string;
                    let span = self.span(&t);
                    let target = if is_file {
                        t.into_inner()
                            .next()
                            .map_or(String::new(), |s| s.as_str().to_string())
                    } else {
                        t.as_str().to_string()
                    };
                    Item::Use {
                        target,
                        is_file,
                        span,
                    }
                })
                .collect(),
            Rule::param_decl => {
                inner.next(); // keyword
                vec![Item::Param(self.binding(span, &mut inner))]
            }
            Rule::const_decl => {
                inner.next(); // keyword
                vec![Item::Const(self.binding(span, &mut inner))]
            }
            Rule::let_decl => {
                inner.next();
                vec![Item::Let(self.binding(span, &mut inner))]
            }
            Rule::output_decl => {
                inner.next();
                vec![Item::Output(self.binding(span, &mut inner))]
            }
            Rule::design_decl => {
                inner.next();
                let binding = self.binding(span, &mut inner);
                let mut bounds = None;
                let mut scale = None;
                for rest in inner {
                    match rest.as_rule() {
                        Rule::bounds => {
                            let mut b = rest.into_inner().skip(1);
                            let lo = self.expr(b.next().expect("lower"));
                            let hi = self.expr(b.next().expect("upper"));
                            bounds = Some((lo, hi));
                        }
                        Rule::scale => scale = Some(self.scale(rest)),
                        _ => {}
                    }
                }
                vec![Item::Design(Design {
                    binding,
                    bounds,
                    scale,
                })]
            }
            Rule::model_decl => {
                inner.next();
                let name = self.ident(inner.next().expect("name"));
                let mut m = ModelDecl {
                    name,
                    params: Vec::new(),
                    lets: Vec::new(),
                    outputs: Vec::new(),
                    span,
                };
                for q in inner {
                    match q.as_rule() {
                        Rule::model_param => {
                            let mut it = q.into_inner();
                            let name = self.ident(it.next().expect("name"));
                            let mut mp = ModelParam {
                                name,
                                dims: None,
                                unit: None,
                                default: None,
                            };
                            for r in it {
                                match r.as_rule() {
                                    Rule::dims => mp.dims = Some(self.dims(r)),
                                    Rule::unit => mp.unit = Some(self.unit(r)),
                                    _ => mp.default = Some(self.expr(r)),
                                }
                            }
                            m.params.push(mp);
                        }
                        Rule::let_decl => {
                            let s = self.span(&q);
                            let mut it = q.into_inner();
                            it.next();
                            m.lets.push(self.binding(s, &mut it));
                        }
                        Rule::output_decl => {
                            let s = self.span(&q);
                            let mut it = q.into_inner();
                            it.next();
                            m.outputs.push(self.binding(s, &mut it));
                        }
                        _ => {}
                    }
                }
                vec![Item::Model(m)]
            }
            Rule::objective => {
                let kw = inner.next().expect("keyword");
                let maximize = kw.as_rule() == Rule::kw_maximize;
                let expr = self.expr(inner.next().expect("objective"));
                let (mut display, mut scale) = (None, None);
                for q in inner {
                    match q.as_rule() {
                        Rule::display => display = Some(self.display(q)),
                        _ => scale = Some(self.scale(q)),
                    }
                }
                vec![Item::Objective {
                    maximize,
                    expr,
                    display,
                    scale,
                    span,
                }]
            }
            Rule::constraint => {
                let mut exprs = Vec::new();
                let mut cmps = Vec::new();
                let mut scale = None;
                for q in inner {
                    match q.as_rule() {
                        Rule::kw_subject | Rule::kw_to => {}
                        Rule::cmp => cmps.push(match q.as_str() {
                            "<=" => Cmp::Le,
                            ">=" => Cmp::Ge,
                            _ => Cmp::Eq,
                        }),
                        Rule::scale => scale = Some(self.scale(q)),
                        _ => exprs.push(self.expr(q)),
                    }
                }
                vec![Item::Constraint {
                    exprs,
                    cmps,
                    scale,
                    span,
                }]
            }
            Rule::report_decl => vec![Item::Report(
                inner
                    .filter(|q| q.as_rule() == Rule::report_item)
                    .map(|q| {
                        let mut parts = q.into_inner();
                        let e = self.expr(parts.next().expect("report expression"));
                        (e, parts.next().map(|d| self.display(d)))
                    })
                    .collect(),
            )],
            _ => vec![],
        }
    }

    /// `in [unit]`.
    fn display(&self, p: Pair<Rule>) -> UnitLit {
        let u = p
            .into_inner()
            .find(|q| q.as_rule() == Rule::unit)
            .expect("display unit");
        self.unit(u)
    }

    fn scale(&self, p: Pair<Rule>) -> Expr {
        let e = p.into_inner().nth(1).expect("scale value");
        self.expr(e)
    }

    fn expr(&self, p: Pair<Rule>) -> Expr {
        debug_assert_eq!(p.as_rule(), Rule::expr);
        let file = self.file;
        // The Pratt parser recurses once per right-associative operator in a row
        // (`a ^ b ^ c`, `- - x`); left-associative chains are built in a loop.
        let (mut run, mut longest) = (0usize, 0usize);
        for q in p.clone().into_inner() {
            match q.as_rule() {
                Rule::pow | Rule::neg | Rule::pos => run += 1,
                Rule::postfixed => {}
                _ => run = 0,
            }
            if run > longest {
                longest = run;
                if longest > MAX_NESTING {
                    let s = q.as_span();
                    self.too_deep.borrow_mut().get_or_insert_with(|| {
                        Box::new(
                            Diagnostic::error(
                                Span {
                                    file,
                                    start: s.start(),
                                    end: s.end(),
                                },
                                format!(
                                    "expression nested deeper than {MAX_NESTING} levels \
                                     (a chain of `^` or prefix `-`)"
                                ),
                            )
                            .with_label("too deep")
                            .with_hint("name intermediate values with `let`"),
                        )
                    });
                    return Expr {
                        kind: ExprKind::Number(0.0, None),
                        span: self.span(&p),
                    };
                }
            }
        }
        stacker::maybe_grow(STACK_RED_ZONE, STACK_SEGMENT, || self.expr_checked(p))
    }

    fn expr_checked(&self, p: Pair<Rule>) -> Expr {
        let file = self.file;
        pratt()
            .map_primary(|q| self.postfixed(q))
            .map_prefix(|op, rhs| {
                let s = Span {
                    file,
                    start: op.as_span().start(),
                    end: rhs.span.end,
                };
                if op.as_rule() == Rule::pos {
                    // Unary `+` is the identity (its span covers the sign).
                    let mut e = rhs;
                    e.span = s;
                    return e;
                }
                Expr {
                    kind: ExprKind::Neg(Box::new(rhs)),
                    span: s,
                }
            })
            .map_infix(|lhs, op, rhs| {
                let bop = match op.as_rule() {
                    Rule::add => BinOp::Add,
                    Rule::sub => BinOp::Sub,
                    Rule::mul => BinOp::Mul,
                    Rule::div => BinOp::Div,
                    _ => BinOp::Pow,
                };
                let span = lhs.span.to(rhs.span);
                Expr {
                    kind: ExprKind::Binary(bop, Box::new(lhs), Box::new(rhs)),
                    span,
                }
            })
            .parse(p.into_inner())
    }

    /// An expression that may be a comparison (`cond`), or a plain `expr`.
    fn cond(&self, p: Pair<Rule>) -> Expr {
        if p.as_rule() == Rule::expr {
            return self.expr(p);
        }
        let span = self.span(&p);
        let mut it = p.into_inner();
        let lhs = self.expr(it.next().expect("left operand"));
        let Some(rel) = it.next() else {
            return lhs;
        };
        let op = match rel.as_str() {
            "<" => CmpOp::Lt,
            "<=" => CmpOp::Le,
            ">" => CmpOp::Gt,
            ">=" => CmpOp::Ge,
            "==" => CmpOp::Eq,
            _ => CmpOp::Ne,
        };
        let rhs = self.expr(it.next().expect("right operand"));
        Expr {
            kind: ExprKind::Compare(op, Box::new(lhs), Box::new(rhs)),
            span,
        }
    }

    fn state_init(&self, p: Pair<Rule>) -> StateInit {
        let mut it = p.into_inner();
        let name = self.ident(it.next().expect("state name"));
        let mut dims = None;
        let mut next = it.next().expect("initial value");
        if next.as_rule() == Rule::dims {
            dims = Some(self.dims(next));
            next = it.next().expect("initial value");
        }
        StateInit {
            name,
            dims,
            init: self.expr(next),
        }
    }

    fn using(&self, p: Pair<Rule>) -> Using {
        let span = self.span(&p);
        let mut it = p.into_inner();
        it.next(); // `using`
        let method = self.ident(it.next().expect("method"));
        let args = it.next().map(|c| self.args(c)).unwrap_or_default();
        Using { method, args, span }
    }

    fn args(&self, call: Pair<Rule>) -> Vec<Arg> {
        call.into_inner()
            .map(|a| {
                let mut it = a.into_inner();
                let first = it.next().expect("argument");
                match it.next() {
                    Some(v) => Arg {
                        name: Some(self.ident(first)),
                        value: self.expr(v),
                    },
                    None => Arg {
                        name: None,
                        value: self.cond(first),
                    },
                }
            })
            .collect()
    }

    fn postfixed(&self, p: Pair<Rule>) -> Expr {
        let whole = self.span(&p);
        let mut inner = p.into_inner();
        let first = inner.next().expect("primary");
        let parenthesized = matches!(first.as_rule(), Rule::expr | Rule::cond);
        let mut e = self.primary(first);
        if parenthesized {
            // `( expr )`: the expression's span covers its parentheses.
            e.span.start = whole.start;
            e.span.end = self.close_paren(e.span.end);
        }
        for post in inner {
            let span = e.span.to(self.span(&post));
            e = match post.as_rule() {
                Rule::call => {
                    let args = self.args(post);
                    Expr {
                        kind: ExprKind::Call(Box::new(e), args),
                        span,
                    }
                }
                Rule::index => {
                    let items = post
                        .into_inner()
                        .map(|it| match it.as_rule() {
                            Rule::slice => {
                                let sspan = self.span(&it);
                                let text = it.as_str();
                                // Which parts are present: split the children by the colons.
                                let mut parts: [Option<Expr>; 3] = [None, None, None];
                                let mut slot = 0;
                                let mut last_end = sspan.start;
                                for child in it.into_inner() {
                                    let cs = child.as_span().start();
                                    let between =
                                        &text[(last_end - sspan.start)..(cs - sspan.start)];
                                    slot += between.matches(':').count();
                                    last_end = child.as_span().end();
                                    let ex =
                                        self.expr(child.into_inner().next().expect("slice part"));
                                    if slot < 3 {
                                        parts[slot] = Some(ex);
                                    }
                                }
                                let [start, stop, step] = parts;
                                IndexItem::Slice {
                                    start,
                                    stop,
                                    step,
                                    span: sspan,
                                }
                            }
                            _ => IndexItem::At(self.expr(it)),
                        })
                        .collect();
                    Expr {
                        kind: ExprKind::Index(Box::new(e), items),
                        span,
                    }
                }
                _ => {
                    let id = self.ident(post.into_inner().next().expect("field name"));
                    Expr {
                        kind: ExprKind::Field(Box::new(e), id),
                        span,
                    }
                }
            };
        }
        e
    }

    fn primary(&self, p: Pair<Rule>) -> Expr {
        let span = self.span(&p);
        let kind = match p.as_rule() {
            Rule::quantity => {
                let mut it = p.into_inner();
                let n = it.next().expect("number");
                let v: f64 = n.as_str().parse().unwrap_or(f64::NAN);
                ExprKind::Number(v, it.next().map(|u| self.unit(u)))
            }
            Rule::num_array => {
                let mut elems = Vec::new();
                let mut unit = None;
                for q in p.into_inner() {
                    match q.as_rule() {
                        Rule::unit => unit = Some(self.unit(q)),
                        _ => elems.push(Expr {
                            kind: ExprKind::Number(q.as_str().parse().unwrap_or(f64::NAN), None),
                            span: self.span(&q),
                        }),
                    }
                }
                ExprKind::Array(elems, unit)
            }
            Rule::array_lit => {
                let mut elems = Vec::new();
                let mut unit = None;
                for q in p.into_inner() {
                    match q.as_rule() {
                        Rule::unit => unit = Some(self.unit(q)),
                        _ => elems.push(self.expr(q)),
                    }
                }
                ExprKind::Array(elems, unit)
            }
            Rule::string => ExprKind::Str(
                p.into_inner()
                    .next()
                    .map_or(String::new(), |s| s.as_str().to_string()),
            ),
            Rule::boolean => ExprKind::Bool(p.as_str() == "true"),
            Rule::ident => ExprKind::Name(self.ident(p)),
            Rule::expr => return self.expr(p),
            Rule::cond => return self.cond(p),
            Rule::if_expr => {
                let mut it = p.into_inner().filter(|q| {
                    !matches!(q.as_rule(), Rule::kw_if | Rule::kw_then | Rule::kw_else)
                });
                let c = self.cond(it.next().expect("condition"));
                let a = self.expr(it.next().expect("then branch"));
                let b = self.expr(it.next().expect("else branch"));
                ExprKind::If(Box::new(c), Box::new(a), Box::new(b))
            }
            Rule::solve_expr => {
                let mut e = SolveExpr {
                    states: Vec::new(),
                    lets: Vec::new(),
                    equations: Vec::new(),
                    using: None,
                };
                for q in p.into_inner() {
                    let qs = self.span(&q);
                    match q.as_rule() {
                        Rule::state_init => e.states.push(self.state_init(q)),
                        Rule::let_decl => {
                            let mut it = q.into_inner();
                            it.next();
                            e.lets.push(self.binding(qs, &mut it));
                        }
                        Rule::equation => {
                            let mut it = q.into_inner();
                            let lhs = self.expr(it.next().expect("lhs"));
                            let rhs = self.expr(it.next().expect("rhs"));
                            e.equations.push(Equation { lhs, rhs, span: qs });
                        }
                        Rule::using => e.using = Some(self.using(q)),
                        _ => {}
                    }
                }
                ExprKind::Solve(Box::new(e))
            }
            Rule::scan_expr => {
                let mut var = None;
                let mut steps = None;
                let mut e = ScanExpr {
                    var: Ident {
                        name: String::new(),
                        span,
                    },
                    steps: Expr {
                        kind: ExprKind::Number(f64::NAN, None),
                        span,
                    },
                    states: Vec::new(),
                    lets: Vec::new(),
                    nexts: Vec::new(),
                    outs: Vec::new(),
                    using: None,
                };
                for q in p.into_inner() {
                    let qs = self.span(&q);
                    match q.as_rule() {
                        Rule::ident if var.is_none() => var = Some(self.ident(q)),
                        Rule::expr if steps.is_none() => steps = Some(self.expr(q)),
                        Rule::state_init => e.states.push(self.state_init(q)),
                        Rule::let_decl | Rule::next_decl => {
                            let is_let = q.as_rule() == Rule::let_decl;
                            let mut it = q.into_inner();
                            it.next();
                            let b = self.binding(qs, &mut it);
                            if is_let {
                                e.lets.push(b);
                            } else {
                                e.nexts.push(b);
                            }
                        }
                        Rule::out_decl => {
                            let mut it = q.into_inner();
                            let kind = match it.next().expect("kind").as_str() {
                                "stack" => OutKind::Stack,
                                "sum" => OutKind::Sum,
                                _ => OutKind::Average,
                            };
                            e.outs.push((kind, self.binding(qs, &mut it)));
                        }
                        Rule::using => e.using = Some(self.using(q)),
                        _ => {}
                    }
                }
                if let Some(v) = var {
                    e.var = v;
                }
                if let Some(s) = steps {
                    e.steps = s;
                }
                ExprKind::Scan(Box::new(e))
            }
            _ => ExprKind::Number(f64::NAN, None),
        };
        Expr { kind, span }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(src: &str) -> Item {
        let f = parse(0, src).unwrap_or_else(|d| panic!("{src}: {}", d.message));
        f.items.into_iter().next().expect("an item")
    }

    #[test]
    fn declarations_parse() {
        let Item::Design(d) = one("design t[10] = 0.01 [m] in [0.001, 0.05] scale 100") else {
            panic!()
        };
        assert_eq!(d.binding.dims, Some(vec![10]));
        assert!(
            matches!(d.binding.value.kind, ExprKind::Number(v, Some(ref u)) if v == 0.01 && u.text == "m")
        );
        assert!(d.bounds.is_some() && d.scale.is_some());
        let Item::Constraint { exprs, cmps, .. } = one("subject to 0 <= g <= 1 [m]") else {
            panic!()
        };
        assert_eq!((exprs.len(), cmps), (3, vec![Cmp::Le, Cmp::Le]));
        assert!(matches!(one("use beam"), Item::Use { is_file: false, .. }));
        assert!(matches!(
            one("use \"parts.eel\""),
            Item::Use { is_file: true, .. }
        ));
        let Item::Model(m) = one("model Bar(L [m], n = 3) { let a = L * 2\n output y = a }") else {
            panic!()
        };
        assert_eq!((m.params.len(), m.lets.len(), m.outputs.len()), (2, 1, 1));
    }

    #[test]
    fn precedence_and_postfix() {
        let Item::Let(b) = one("let y = -x^2 + a.b(1, k = 2)[0, 1:3] * 3") else {
            panic!()
        };
        let ExprKind::Binary(BinOp::Add, l, r) = &b.value.kind else {
            panic!()
        };
        assert!(
            matches!(&l.kind, ExprKind::Neg(e) if matches!(e.kind, ExprKind::Binary(BinOp::Pow, _, _)))
        );
        let ExprKind::Binary(BinOp::Mul, idx, _) = &r.kind else {
            panic!()
        };
        let ExprKind::Index(call, items) = &idx.kind else {
            panic!()
        };
        assert!(matches!(
            items[1],
            IndexItem::Slice {
                start: Some(_),
                stop: Some(_),
                step: None,
                ..
            }
        ));
        let ExprKind::Call(_, args) = &call.kind else {
            panic!()
        };
        assert_eq!(args[1].name.as_ref().map(|n| n.name.as_str()), Some("k"));
        let Item::Let(b) = one("let z = x[::2, :-1]") else {
            panic!()
        };
        let ExprKind::Index(_, items) = &b.value.kind else {
            panic!()
        };
        assert!(matches!(
            items[0],
            IndexItem::Slice {
                start: None,
                stop: None,
                step: Some(_),
                ..
            }
        ));
        assert!(matches!(
            items[1],
            IndexItem::Slice {
                start: None,
                stop: Some(_),
                step: None,
                ..
            }
        ));
    }

    #[test]
    fn syntax_errors_point_at_the_problem() {
        let e = parse(0, "let x = 1 +\nlet y = 2").unwrap_err();
        assert!(
            e.message.starts_with("syntax error: expected"),
            "{}",
            e.message
        );
        assert_eq!(e.span.start, 12);
        let e = parse(0, "param = 3").unwrap_err();
        assert!(e.message.contains("a name"), "{}", e.message);
    }
}
