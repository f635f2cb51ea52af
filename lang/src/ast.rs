//! The syntax tree of a `.eel` file. Every node carries a [`Span`] (file and byte range),
//! so that every diagnostic and every runtime node can point back at the source.

/// A byte range in one source file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Span {
    /// Index of the file in the [`crate::SourceMap`].
    pub file: usize,
    /// First byte.
    pub start: usize,
    /// One past the last byte.
    pub end: usize,
}

impl Span {
    /// The smallest span covering both.
    pub fn to(self, other: Span) -> Span {
        Span {
            file: self.file,
            start: self.start.min(other.start),
            end: self.end.max(other.end),
        }
    }
}

/// A name with its span.
#[derive(Clone, Debug, PartialEq)]
pub struct Ident {
    /// The name.
    pub name: String,
    /// Where it is written.
    pub span: Span,
}

/// A unit annotation `[kg/m^3]`: its text and span (the text between the brackets).
#[derive(Clone, Debug, PartialEq)]
pub struct UnitLit {
    /// The unit text.
    pub text: String,
    /// Span of the text.
    pub span: Span,
}

/// Binary operators.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinOp {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
    /// `^`
    Pow,
}

/// A comparison in an expression.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CmpOp {
    /// `<`
    Lt,
    /// `<=`
    Le,
    /// `>`
    Gt,
    /// `>=`
    Ge,
    /// `==`
    Eq,
    /// `!=`
    Ne,
}

impl CmpOp {
    /// The operator as written.
    pub fn symbol(self) -> &'static str {
        match self {
            CmpOp::Lt => "<",
            CmpOp::Le => "<=",
            CmpOp::Gt => ">",
            CmpOp::Ge => ">=",
            CmpOp::Eq => "==",
            CmpOp::Ne => "!=",
        }
    }

    /// The runtime operator that computes it (`less`, ...).
    pub fn op_name(self) -> &'static str {
        match self {
            CmpOp::Lt => "less",
            CmpOp::Le => "less_equal",
            CmpOp::Gt => "greater",
            CmpOp::Ge => "greater_equal",
            CmpOp::Eq => "equal",
            CmpOp::Ne => "not_equal",
        }
    }
}

/// One index position: a single expression or a slice `start:stop:step`.
// Syntax-tree nodes are built once per file; their size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum IndexItem {
    /// `x[i]`
    At(Expr),
    /// `x[a:b:c]` (each part optional)
    Slice {
        /// Start.
        start: Option<Expr>,
        /// Stop.
        stop: Option<Expr>,
        /// Step.
        step: Option<Expr>,
        /// Span of the slice.
        span: Span,
    },
}

/// A call argument, positional or keyword.
#[derive(Clone, Debug, PartialEq)]
pub struct Arg {
    /// `Some(name)` for `name = value`.
    pub name: Option<Ident>,
    /// The value.
    pub value: Expr,
}

/// An expression.
#[derive(Debug, PartialEq)]
pub struct Expr {
    /// What it is.
    pub kind: ExprKind,
    /// Where it is.
    pub span: Span,
}

impl Clone for Expr {
    /// Clones the left spine of operator chains in a loop (a sum of a million terms is a
    /// spine a million nodes deep); the rest of the tree is nested no deeper than the
    /// parser allows.
    fn clone(&self) -> Self {
        let mut spine = Vec::new();
        let mut cur = self;
        while let ExprKind::Binary(op, a, b) = &cur.kind {
            spine.push((*op, b, cur.span));
            cur = a;
        }
        let mut acc = stacker::maybe_grow(
            crate::parse::STACK_RED_ZONE,
            crate::parse::STACK_SEGMENT,
            || Expr {
                kind: cur.kind.clone(),
                span: cur.span,
            },
        );
        for (op, b, span) in spine.into_iter().rev() {
            acc = Expr {
                kind: ExprKind::Binary(op, Box::new(acc), b.clone()),
                span,
            };
        }
        acc
    }
}

impl Drop for Expr {
    /// Drops the tree with an explicit stack: a sum of a million terms is a left spine a
    /// million nodes deep, which the recursive drop glue would overflow the stack on.
    fn drop(&mut self) {
        let mut stack: Vec<Expr> = Vec::new();
        let take = |k: &mut ExprKind, stack: &mut Vec<Expr>| match std::mem::replace(
            k,
            ExprKind::Bool(false),
        ) {
            ExprKind::Binary(_, a, b) | ExprKind::Compare(_, a, b) => {
                stack.push(*a);
                stack.push(*b);
            }
            ExprKind::If(c, a, b) => stack.extend([*c, *a, *b]),
            ExprKind::Neg(x) | ExprKind::Field(x, _) => stack.push(*x),
            ExprKind::Call(f, args) => {
                stack.push(*f);
                stack.extend(args.into_iter().map(|a| a.value));
            }
            ExprKind::Index(x, items) => {
                stack.push(*x);
                for it in items {
                    match it {
                        IndexItem::At(e) => stack.push(e),
                        IndexItem::Slice {
                            start, stop, step, ..
                        } => stack.extend([start, stop, step].into_iter().flatten()),
                    }
                }
            }
            ExprKind::Array(v, _) => stack.extend(v),
            _ => {}
        };
        if !matches!(
            self.kind,
            ExprKind::Binary(..)
                | ExprKind::Compare(..)
                | ExprKind::If(..)
                | ExprKind::Neg(_)
                | ExprKind::Field(..)
                | ExprKind::Call(..)
                | ExprKind::Index(..)
                | ExprKind::Array(..)
        ) {
            return;
        }
        take(&mut self.kind, &mut stack);
        while let Some(mut e) = stack.pop() {
            take(&mut e.kind, &mut stack);
        }
    }
}

/// Expression forms.
#[derive(Clone, Debug, PartialEq)]
pub enum ExprKind {
    /// A number, with an optional unit.
    Number(f64, Option<UnitLit>),
    /// An array literal (nested for higher rank), with an optional unit.
    Array(Vec<Expr>, Option<UnitLit>),
    /// A string (configuration arguments only).
    Str(String),
    /// `true` / `false` (configuration arguments only).
    Bool(bool),
    /// A name.
    Name(Ident),
    /// `a.b`
    Field(Box<Expr>, Ident),
    /// `f(args)`
    Call(Box<Expr>, Vec<Arg>),
    /// `x[i, a:b]`
    Index(Box<Expr>, Vec<IndexItem>),
    /// `-x`
    Neg(Box<Expr>),
    /// `a op b`
    Binary(BinOp, Box<Expr>, Box<Expr>),
    /// `a < b` (and the other comparisons): 1 where it holds, 0 elsewhere.
    Compare(CmpOp, Box<Expr>, Box<Expr>),
    /// `if cond then a else b`: `a` where `cond` is nonzero, `b` elsewhere.
    If(Box<Expr>, Box<Expr>, Box<Expr>),
    /// `solve x = x0, ... such that { ... } using method(...)`
    Solve(Box<SolveExpr>),
    /// `scan k in range(n) with x = x0, ... { ... }`
    Scan(Box<ScanExpr>),
}

/// A state of a `solve` or a carried state of a `scan`, with its initial value.
#[derive(Clone, Debug, PartialEq)]
pub struct StateInit {
    /// Name.
    pub name: Ident,
    /// Declared dimensions (the initial value is broadcast to them).
    pub dims: Option<Vec<usize>>,
    /// Initial value (a guess for `solve`, the state at step 0 for `scan`).
    pub init: Expr,
}

/// `using method(options)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Using {
    /// Method name.
    pub method: Ident,
    /// Options.
    pub args: Vec<Arg>,
    /// Whole clause.
    pub span: Span,
}

/// An equation `lhs == rhs` of a `solve`.
#[derive(Clone, Debug, PartialEq)]
pub struct Equation {
    /// Left-hand side.
    pub lhs: Expr,
    /// Right-hand side.
    pub rhs: Expr,
    /// Whole equation.
    pub span: Span,
}

/// An implicit state: `solve ... such that { equations } using method(...)`.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveExpr {
    /// The unknowns with their initial guesses.
    pub states: Vec<StateInit>,
    /// `let` bindings of the body.
    pub lets: Vec<Binding>,
    /// One equation per state.
    pub equations: Vec<Equation>,
    /// The method.
    pub using: Option<Using>,
}

/// How a per-step output of a `scan` is accumulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutKind {
    /// `stack`: every step, along a new leading dimension.
    Stack,
    /// `sum`: the sum over steps.
    Sum,
    /// `average`: the mean over steps.
    Average,
}

/// A rolled loop: `scan k in range(n) with x = x0 { let ...; next x = ...; stack y = ... }`.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanExpr {
    /// The step variable.
    pub var: Ident,
    /// The number of steps (a compile-time integer).
    pub steps: Expr,
    /// Carried states with their values at step 0.
    pub states: Vec<StateInit>,
    /// `let` bindings of the body.
    pub lets: Vec<Binding>,
    /// `next x = ...`: the state at the following step.
    pub nexts: Vec<Binding>,
    /// Per-step outputs.
    pub outs: Vec<(OutKind, Binding)>,
    /// Options (`using checkpoints(every = 100)`).
    pub using: Option<Using>,
}

/// Comparison of a constraint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cmp {
    /// `<=`
    Le,
    /// `>=`
    Ge,
    /// `==`
    Eq,
}

/// A `param` or `let` or `output` binding.
#[derive(Clone, Debug, PartialEq)]
pub struct Binding {
    /// Name.
    pub name: Ident,
    /// Declared dimensions `[n, m]`, if written.
    pub dims: Option<Vec<usize>>,
    /// The value.
    pub value: Expr,
    /// Whole declaration.
    pub span: Span,
}

/// A `design` declaration.
#[derive(Clone, Debug, PartialEq)]
pub struct Design {
    /// Name, dims and initial value.
    pub binding: Binding,
    /// `in [lower, upper]`.
    pub bounds: Option<(Expr, Expr)>,
    /// `scale s`.
    pub scale: Option<Expr>,
}

/// One input of a component.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelParam {
    /// Name.
    pub name: Ident,
    /// Declared dimensions.
    pub dims: Option<Vec<usize>>,
    /// Declared unit.
    pub unit: Option<UnitLit>,
    /// Default value.
    pub default: Option<Expr>,
}

/// A reusable component: `model Name(inputs) { let ...; output ... }`.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelDecl {
    /// Name.
    pub name: Ident,
    /// Inputs.
    pub params: Vec<ModelParam>,
    /// `let` bindings of the body.
    pub lets: Vec<Binding>,
    /// `output` bindings of the body.
    pub outputs: Vec<Binding>,
    /// Whole declaration.
    pub span: Span,
}

/// Top-level items.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    /// `use module` or `use "file.eel"`.
    Use {
        /// Module name or file path.
        target: String,
        /// Whether it is a file path (a string literal).
        is_file: bool,
        /// Span.
        span: Span,
    },
    /// `const`: a compile-time constant, visible in components too.
    Const(Binding),
    /// `param`.
    Param(Binding),
    /// `design`.
    Design(Design),
    /// `let`.
    Let(Binding),
    /// `output` at top level (a named result).
    Output(Binding),
    /// A component definition.
    Model(ModelDecl),
    /// `minimize` / `maximize`.
    Objective {
        /// True for maximize.
        maximize: bool,
        /// The objective.
        expr: Expr,
        /// `in [unit]`: the unit its value is printed in.
        display: Option<UnitLit>,
        /// `scale s`.
        scale: Option<Expr>,
        /// Span.
        span: Span,
    },
    /// `subject to a <= b`, `lo <= g <= hi`.
    Constraint {
        /// Operands.
        exprs: Vec<Expr>,
        /// Comparisons between consecutive operands.
        cmps: Vec<Cmp>,
        /// `scale s`.
        scale: Option<Expr>,
        /// Span.
        span: Span,
    },
    /// `report a, b in [unit]`: each value with the unit it is printed in, if given.
    Report(Vec<(Expr, Option<UnitLit>)>),
}

/// A parsed file.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FileAst {
    /// Items in source order.
    pub items: Vec<Item>,
}
