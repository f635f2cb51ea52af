//! Checking and lowering: resolves names, checks units and shapes, and builds the runtime
//! graph through the operator registry, collecting every error as a diagnostic. Every
//! graph node is labelled with its `file:line:column`, so runtime errors (a NaN, a
//! singular matrix) name the `.eel` line that produced them.
//!
//! Shapes are checked by the runtime itself as each node is added (the operator's error
//! names the operator and the shapes; this module attaches the span). Units are tracked
//! alongside every value: `+`, `-`, comparisons and `min`/`max` need equal dimensions,
//! `*` and `/` combine them, `^` needs a constant exponent, transcendental functions need
//! dimensionless arguments. Values are stored in SI.

use crate::ast::*;
use crate::diag::{Diagnostic, SourceMap};
use crate::model::{
    Constraint, Derivation, DerivedFrom, DesignVar, Model, Objective, ParamVar, Report,
};
use crate::units::{Dim, Unit};
use eel_runtime::registry::closest;
use eel_runtime::{
    Arity, Attr, AttrKind, Attrs, Graph, GraphError, Registry, Shape, Tensor, Value,
};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

mod calls;
mod decls;
mod exprs;
mod load;
mod loops;

/// A lowered tensor value.
#[derive(Clone, Debug)]
struct TVal {
    v: Value,
    dim: Dim,
    shape: Shape,
    /// The value, when known at compile time (literals and arithmetic on them).
    konst: Option<Tensor>,
    /// Depends on a design variable.
    design_dep: bool,
    /// Scale of the unit a literal was written in (for bounds and `--set`).
    written_scale: f64,
    /// Nesting depth of the graph the value lives in (0: the model; 1 and more: the
    /// sub-programs of `solve` and `scan` bodies).
    level: usize,
}

/// A lowered value of any kind.
#[derive(Clone, Debug)]
enum Val {
    T(TVal),
    /// A string and the file it is written in (a relative path resolves against that
    /// file's directory).
    Str(String, usize),
    Bool(bool),
    /// A component instance: its outputs by name.
    Instance(String, BTreeMap<String, TVal>),
    /// A stdlib module name (`use beam` then `beam.static(...)`).
    Module(String),
}

/// Proof that a failure has been reported: a lowering step returns `Err(Reported)` only
/// after pushing its diagnostic, so callers stop (or carry on with the next declaration)
/// without reporting it again. (rustc's `ErrorGuaranteed`, in small.)
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Reported;

type R<T> = Result<T, Reported>;

#[derive(Clone)]
enum Def {
    /// A declaration that failed to compile (already reported): uses fail silently.
    Failed,
    Input(TVal),
    /// A `const`: a compile-time constant, seen by components too.
    Const(TVal),
    Let(usize, Binding),
    Model(Arc<ModelDecl>),
    Module(String),
}

#[derive(Clone)]
enum LetState {
    InProgress,
    Done(Val),
    Failed,
}

/// One scope: the top level or a component body.
#[derive(Clone)]
struct Scope {
    defs: HashMap<String, Def>,
    /// The top level's components and modules, shared by every component scope (each
    /// instance used to copy them: 4,000 nested components took gigabytes).
    globals: Arc<HashMap<String, Def>>,
    order: Vec<String>,
    lets: HashMap<usize, LetState>,
    /// Names of the components being expanded (to report recursion).
    prefix: String,
}

impl Scope {
    /// The definition of `name`: the scope's own, else a top-level component or module.
    fn def(&self, name: &str) -> Option<&Def> {
        self.defs.get(name).or_else(|| self.globals.get(name))
    }
}

/// The first unit written on a literal in `e` (`kPa` in `13.5 [kPa]` or `2 * 3 [kPa]`).
/// Depth first, left to right, with an explicit stack (sums are long left spines).
fn written_unit(e: &Expr) -> Option<String> {
    let mut stack = vec![e];
    while let Some(e) = stack.pop() {
        match &e.kind {
            ExprKind::Number(_, Some(u)) | ExprKind::Array(_, Some(u)) => {
                return Some(u.text.trim().to_string());
            }
            ExprKind::Array(items, None) => stack.extend(items.iter().rev()),
            ExprKind::Neg(x) => stack.push(x),
            ExprKind::Binary(_, a, b) => {
                stack.push(b);
                stack.push(a);
            }
            ExprKind::If(_, a, b) => {
                stack.push(b);
                stack.push(a);
            }
            _ => {}
        }
    }
    None
}

/// Builtin names visible in expressions (besides registry operators), for "did you mean".
const EXTRA_BUILTINS: &[&str] = &["pi", "load"];

/// State of one compilation.
pub(crate) struct Lowerer<'r> {
    pub(crate) sources: SourceMap,
    pub(crate) diags: Vec<Diagnostic>,
    registry: &'r Registry,
    g: Graph,
    designs: Vec<DesignVar>,
    params: Vec<ParamVar>,
    objective: Option<Objective>,
    constraints: Vec<Constraint>,
    reports: Vec<Report>,
    outputs: usize,
    modules: Vec<String>,
    expanding: Vec<String>,
    /// Sub-programs being lowered (`solve` and `scan` bodies), innermost last.
    frames: Vec<loops::Frame>,
    /// Next identifier of a `let` inside a body.
    next_let: usize,
    /// The directory of each source file (by file index), for relative paths.
    dirs: Vec<Option<PathBuf>>,
    /// The span of each node label (`file:line:col`) set on the graph.
    located: HashMap<String, Span>,
    /// Elements of every tensor created so far (checked against [`max_elements`]).
    elements: usize,
    /// The top level's components and modules, once the first component is expanded.
    globals: Option<Arc<HashMap<String, Def>>>,
    /// Names defined by declarations with a syntax error (left out of the syntax tree):
    /// their uses are not reported as unknown.
    /// What each top-level value is ("a design variable", ...), for the hints of
    /// unknown names in constants and component bodies.
    top_kinds: HashMap<String, &'static str>,
    broken: std::collections::HashSet<String>,
    /// Reading or parsing the files failed beyond recovery (a used file missing, nesting
    /// too deep): checking would only report the consequences.
    fatal: bool,
    /// Editor support ([`crate::ide`]): when set, the type of every declared name is
    /// recorded here, by the span of the name.
    pub(crate) recorder: Option<Recorder>,
}

/// Where [`Lowerer`] records the type of each declared name (the first instance of a
/// component body wins), for [`crate::ide`].
pub(crate) type Recorder = Arc<std::sync::Mutex<HashMap<Span, crate::ide::DeclType>>>;

/// The default of [`max_elements`]: 2^27 elements (1 GiB of `f64`) per tensor.
pub const DEFAULT_MAX_ELEMENTS: usize = 1 << 27;

/// The model's tensors together may hold this many times [`max_elements`].
pub const TOTAL_FACTOR: usize = 4;

static MAX_ELEMENTS: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(DEFAULT_MAX_ELEMENTS);

/// The largest number of elements one tensor of a model may have (a shape known at
/// compile time is checked before anything is allocated; all of a model's tensors
/// together may hold [`TOTAL_FACTOR`] times as many). Process-wide.
pub fn max_elements() -> usize {
    MAX_ELEMENTS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Sets [`max_elements`] for every later compilation in this process (`eelc
/// --max-elements`).
pub fn set_max_elements(n: usize) {
    MAX_ELEMENTS.store(n.max(1), std::sync::atomic::Ordering::Relaxed);
}

/// The largest `.eel` file read: 256 MiB.
pub const MAX_SOURCE_BYTES: u64 = 256 << 20;

/// Why a source file could not be read.
pub(crate) enum ReadError {
    /// Not there, not a regular file, too large, unreadable: the message.
    Io(String),
    /// Not UTF-8: the text (invalid sequences replaced) and the offending byte.
    Utf8 {
        /// The text with replacement characters.
        text: String,
        /// Byte offset of the first invalid sequence.
        at: usize,
    },
}

/// The text of the `.eel` file `path`: a regular file (not a device, FIFO or
/// directory) of at most [`MAX_SOURCE_BYTES`], UTF-8, a leading byte-order mark dropped.
pub(crate) fn read_source(path: &Path) -> Result<String, ReadError> {
    let bytes = read_bounded(path, MAX_SOURCE_BYTES).map_err(ReadError::Io)?;
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
    match std::str::from_utf8(bytes) {
        Ok(t) => Ok(t.to_string()),
        Err(e) => Err(ReadError::Utf8 {
            text: String::from_utf8_lossy(bytes).into_owned(),
            at: e.valid_up_to(),
        }),
    }
}

/// The bytes of the regular file `path` (not a device, FIFO or directory), at most
/// `limit` of them; the error says what was wrong (without the file name).
pub(crate) fn read_bounded(path: &Path, limit: u64) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if meta.is_dir() {
        return Err("it is a directory".into());
    }
    if !meta.is_file() {
        return Err("it is not a regular file (a device, FIFO or socket)".into());
    }
    if meta.len() > limit {
        return Err(format!(
            "it has {} bytes, over the limit of {limit}",
            meta.len()
        ));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(limit + 1).read_to_end(&mut bytes))
        .map_err(|e| e.to_string())?;
    if bytes.len() as u64 > limit {
        return Err(format!(
            "it grew past the limit of {limit} bytes while read"
        ));
    }
    Ok(bytes)
}

/// The diagnostic for invalid UTF-8 at byte `at` of file `file`.
pub(crate) fn utf8_diagnostic(file: usize, at: usize) -> Diagnostic {
    Diagnostic::error(
        Span {
            file,
            start: at,
            end: at + char::REPLACEMENT_CHARACTER.len_utf8(),
        },
        format!("invalid UTF-8 at byte {at}; .eel files must be UTF-8 text"),
    )
    .with_label("not UTF-8")
}

/// The files to compile (with `use "file.eel"` resolved relative to each file).
fn collect_files(
    l: &mut Lowerer,
    root: usize,
    dir: Option<PathBuf>,
    items: &mut Vec<Item>,
    seen: &mut Vec<PathBuf>,
    depth: usize,
) {
    let parsed = crate::parse::parse_recovering(root, l.sources.text(root));
    l.diags.extend(parsed.errors);
    l.broken.extend(parsed.broken.into_iter().map(|id| id.name));
    if parsed.gave_up {
        l.fatal = true;
        return;
    }
    let ast = parsed.ast;
    for it in ast.items {
        if let Item::Use {
            target,
            is_file: true,
            span,
        } = &it
        {
            let base = dir.clone().unwrap_or_default();
            let path = base.join(target);
            let canon = path.canonicalize().unwrap_or(path.clone());
            if seen.contains(&canon) {
                continue;
            }
            if depth > 32 {
                l.fatal = true;
                l.diags.push(Diagnostic::error(
                    *span,
                    "`use` nesting is deeper than 32 files",
                ));
                continue;
            }
            match read_source(&path) {
                Ok(text) => {
                    seen.push(canon);
                    let id = l.sources.add(&path.display().to_string(), &text);
                    let sub_dir = path.parent().map(Path::to_path_buf);
                    l.set_dir(id, sub_dir.clone());
                    let mut sub_items = Vec::new();
                    collect_files(l, id, sub_dir, &mut sub_items, seen, depth + 1);
                    // Only definitions are imported from used files: components, lets,
                    // params and designs (not their objectives or reports).
                    items.extend(sub_items.into_iter().filter(|i| {
                        matches!(
                            i,
                            Item::Model(_)
                                | Item::Let(_)
                                | Item::Const(_)
                                | Item::Param(_)
                                | Item::Design(_)
                                | Item::Use { .. }
                        )
                    }));
                }
                Err(ReadError::Io(e)) => {
                    l.fatal = true;
                    l.diags.push(
                        Diagnostic::error(*span, format!("cannot read `{}`: {e}", path.display()))
                            .with_label("used here"),
                    );
                }
                Err(ReadError::Utf8 { text, at }) => {
                    l.fatal = true;
                    let id = l.sources.add(&path.display().to_string(), &text);
                    l.diags
                        .push(utf8_diagnostic(id, at).with_secondary(*span, "used here"));
                }
            }
            continue;
        }
        items.push(it);
    }
}

impl<'r> Lowerer<'r> {
    pub(crate) fn new(registry: &'r Registry) -> Self {
        Lowerer {
            sources: SourceMap::new(),
            diags: Vec::new(),
            registry,
            g: Graph::new(),
            designs: Vec::new(),
            params: Vec::new(),
            objective: None,
            constraints: Vec::new(),
            reports: Vec::new(),
            outputs: 0,
            modules: Vec::new(),
            expanding: Vec::new(),
            frames: Vec::new(),
            next_let: 1 << 40,
            dirs: Vec::new(),
            located: HashMap::new(),
            elements: 0,
            globals: None,
            top_kinds: HashMap::new(),
            broken: std::collections::HashSet::new(),
            fatal: false,
            recorder: None,
        }
    }

    /// Records the type of the name declared at `span` (editor support; a no-op unless
    /// a [`Recorder`] is set). The first record of a span is kept.
    fn record(&self, span: Span, v: &Val) {
        let Some(r) = &self.recorder else { return };
        let t = |tv: &TVal| crate::ide::TensorType {
            shape: tv.shape.clone(),
            dim: tv.dim,
        };
        let ty = match v {
            Val::T(tv) => crate::ide::DeclType::Tensor(t(tv)),
            Val::Str(s, _) => crate::ide::DeclType::Str(s.clone()),
            Val::Bool(b) => crate::ide::DeclType::Bool(*b),
            Val::Instance(c, outs) => crate::ide::DeclType::Instance {
                component: c.clone(),
                outputs: outs.iter().map(|(n, tv)| (n.clone(), t(tv))).collect(),
            },
            Val::Module(m) => crate::ide::DeclType::Module(m.clone()),
        };
        if let Ok(mut map) = r.lock() {
            map.entry(span).or_insert(ty);
        }
    }

    /// Records the types of the declarations of `scope` that have been computed.
    fn record_scope(&self, scope: &Scope, spans: impl Iterator<Item = (Span, String)>) {
        if self.recorder.is_none() {
            return;
        }
        for (span, name) in spans {
            match scope.defs.get(&name) {
                Some(Def::Input(tv) | Def::Const(tv)) => self.record(span, &Val::T(tv.clone())),
                Some(Def::Module(m)) => self.record(span, &Val::Module(m.clone())),
                Some(Def::Let(k, b)) if b.name.span == span => {
                    if let Some(LetState::Done(v)) = scope.lets.get(k) {
                        self.record(span, v);
                    }
                }
                _ => {}
            }
        }
    }

    /// Refuses a tensor of `shape` (`what`, at `span`) before anything of its size is
    /// allocated: more than [`max_elements`] elements, alone or with every tensor of the
    /// model so far.
    fn check_size(&mut self, shape: &Shape, span: Span, what: &str) -> R<()> {
        let limit = max_elements();
        let n = shape.checked_numel();
        let total = n.and_then(|n| n.checked_add(self.elements));
        match (n, total) {
            (Some(n), Some(total)) if n <= limit && total <= limit.saturating_mul(TOTAL_FACTOR) => {
                self.elements = total;
                Ok(())
            }
            (Some(n), Some(_)) if n <= limit => {
                self.err(
                    Diagnostic::error(
                        span,
                        format!(
                            "{what} (shape {shape}) brings the model to more than {} elements in all",
                            limit.saturating_mul(TOTAL_FACTOR)
                        ),
                    )
                    .with_label("over the size limit")
                    .with_hint(format!("the limit is {TOTAL_FACTOR} x --max-elements ({limit})")),
                );
                Err(Reported)
            }
            _ => {
                let count = n.map_or("more than 2^64".to_string(), |n| n.to_string());
                self.err(
                    Diagnostic::error(
                        span,
                        format!(
                            "{what} has shape {shape}: {count} elements, over the limit of {limit}"
                        ),
                    )
                    .with_label("too large")
                    .with_hint("raise the limit with --max-elements if this is meant"),
                );
                Err(Reported)
            }
        }
    }

    fn set_dir(&mut self, file: usize, dir: Option<PathBuf>) {
        if self.dirs.len() <= file {
            self.dirs.resize(file + 1, None);
        }
        self.dirs[file] = dir;
    }

    /// A path written in `file`, resolved against that file's directory (absolute paths
    /// and files without a directory are left as they are).
    fn resolve(&self, path: &str, file: usize) -> String {
        match self.dirs.get(file) {
            Some(Some(d)) if !Path::new(path).is_absolute() && !d.as_os_str().is_empty() => {
                d.join(path).display().to_string()
            }
            _ => path.to_string(),
        }
    }

    fn err(&mut self, d: Diagnostic) {
        self.diags.push(d);
    }

    fn text(&self, span: Span) -> String {
        let t = self.sources.text(span.file);
        t.get(span.start..span.end)
            .unwrap_or("")
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
    }

    fn locate(&mut self, span: Span) {
        let loc = self.sources.location(span);
        self.located.entry(loc.clone()).or_insert(span);
        self.g.set_location(Some(loc));
    }

    fn graph_err(&mut self, span: Span, e: GraphError) {
        let msg = match e {
            GraphError::Op { source, .. } => source.to_string(),
            other => other.to_string(),
        };
        self.err(Diagnostic::error(span, msg).with_label("in this expression"));
    }

    /// Compiles the root file (already in the source map as file 0).
    pub(crate) fn compile(
        mut self,
        dir: Option<PathBuf>,
    ) -> Result<Model, (SourceMap, Vec<Diagnostic>)> {
        let mut items = Vec::new();
        let mut seen = Vec::new();
        if let Ok(root) = Path::new(self.sources.name(0)).canonicalize() {
            seen.push(root);
        }
        self.set_dir(0, dir.clone());
        collect_files(&mut self, 0, dir, &mut items, &mut seen, 0);
        // Past syntax errors, the declarations that parsed are checked too (uses of the
        // broken ones are not reported); other failures stop here.
        if self.fatal {
            return Err((self.sources, self.diags));
        }
        let mut scope = Scope {
            defs: HashMap::new(),
            globals: Arc::default(),
            order: Vec::new(),
            lets: HashMap::new(),
            prefix: String::new(),
        };
        // Pass 1: declarations. Design variables become the first program inputs, then
        // parameters, each in declaration order.
        let mut first_def: HashMap<String, Span> = HashMap::new();
        let mut define = |l: &mut Self, scope: &mut Scope, name: &Ident, def: Def| {
            if let Some(prev) = first_def.get(&name.name) {
                l.err(
                    Diagnostic::error(name.span, format!("`{}` is defined twice", name.name))
                        .with_label("second definition")
                        .with_secondary(*prev, "first defined here"),
                );
                return;
            }
            first_def.insert(name.name.clone(), name.span);
            scope.order.push(name.name.clone());
            scope.defs.insert(name.name.clone(), def);
        };
        for it in &items {
            if let Item::Use {
                target,
                is_file: false,
                span,
            } = it
            {
                let known = self
                    .registry
                    .iter()
                    .any(|o| o.name.starts_with(&format!("{target}.")));
                if !known {
                    let mut mods: Vec<&str> = self
                        .registry
                        .iter()
                        .filter_map(|o| o.name.split_once('.').map(|(m, _)| m))
                        .collect();
                    mods.sort_unstable();
                    mods.dedup();
                    let hint = match closest(target, mods.iter().copied()) {
                        Some(m) => format!("did you mean `{m}`?"),
                        None if mods.is_empty() => {
                            "no standard-library module is registered; the runtime primitives need no `use`".to_string()
                        }
                        None => format!(
                            "the modules are {}; the runtime primitives need no `use`",
                            mods.join(", ")
                        ),
                    };
                    self.err(
                        Diagnostic::error(*span, format!("unknown module `{target}`"))
                            .with_label("not a standard-library module")
                            .with_hint(hint),
                    );
                    continue;
                }
                // `use beam` is idempotent: a file and the files it uses (a diamond of
                // `use`s) may all say it.
                if self.modules.contains(target) {
                    continue;
                }
                self.modules.push(target.clone());
                let id = Ident {
                    name: target.clone(),
                    span: *span,
                };
                define(&mut self, &mut scope, &id, Def::Module(target.clone()));
            }
        }
        for it in &items {
            let (name, kind) = match it {
                Item::Const(b) => (&b.name.name, "a `const`"),
                Item::Param(b) => (&b.name.name, "a parameter"),
                Item::Design(d) => (&d.binding.name.name, "a design variable"),
                Item::Let(b) => (&b.name.name, "a `let`"),
                Item::Output(b) => (&b.name.name, "an `output`"),
                _ => continue,
            };
            self.top_kinds.entry(name.clone()).or_insert(kind);
        }
        // Constants first, in declaration order: each may use the ones before it, and
        // parameters, designs and components may use them all.
        for it in &items {
            if let Item::Const(b) = it {
                let def = match self.constant(&mut scope, b) {
                    Ok(tv) => Def::Const(tv),
                    Err(Reported) => Def::Failed,
                };
                define(&mut self, &mut scope, &b.name, def);
            }
        }
        for it in &items {
            if let Item::Design(d) = it {
                let def = match self.design(&mut scope, d) {
                    Ok(tv) => Def::Input(tv),
                    Err(Reported) => Def::Failed,
                };
                define(&mut self, &mut scope, &d.binding.name, def);
            }
        }
        for it in &items {
            if let Item::Param(p) = it {
                let def = match self.param(&mut scope, p) {
                    Ok(tv) => Def::Input(tv),
                    Err(Reported) => Def::Failed,
                };
                define(&mut self, &mut scope, &p.name, def);
            }
        }
        let mut let_id = 0;
        for it in &items {
            match it {
                Item::Let(b) | Item::Output(b) => {
                    define(&mut self, &mut scope, &b.name, Def::Let(let_id, b.clone()));
                    let_id += 1;
                }
                Item::Model(m) => define(
                    &mut self,
                    &mut scope,
                    &m.name,
                    Def::Model(Arc::new(m.clone())),
                ),
                _ => {}
            }
        }
        // Every component is declared now: what an earlier expansion saw is outdated.
        self.globals = None;
        // Every let, in declaration order: each usually refers to earlier ones, which are
        // then already lowered, so resolution stays shallow even for long chains (and
        // lets nobody uses are still checked).
        for name in scope.order.clone() {
            if let Some(Def::Let(..)) = scope.defs.get(&name) {
                let id = Ident {
                    name: name.clone(),
                    span: Span::default(),
                };
                let _ = self.name_value(&mut scope, &id);
            }
        }
        self.record_scope(
            &scope,
            items.iter().filter_map(|it| match it {
                Item::Design(d) => Some((d.binding.name.span, d.binding.name.name.clone())),
                Item::Param(b) | Item::Let(b) | Item::Output(b) | Item::Const(b) => {
                    Some((b.name.span, b.name.name.clone()))
                }
                _ => None,
            }),
        );
        // Pass 2: the problem statement, in order.
        for it in &items {
            match it {
                Item::Objective {
                    maximize,
                    expr,
                    display,
                    scale,
                    span,
                } => self.objective_item(
                    &mut scope,
                    *maximize,
                    expr,
                    display.as_ref(),
                    scale.as_ref(),
                    *span,
                ),
                Item::Constraint {
                    exprs,
                    cmps,
                    scale,
                    span,
                } => self.constraint_item(&mut scope, exprs, cmps, scale.as_ref(), *span),
                Item::Report(es) => {
                    for (e, shown) in es {
                        if let Ok(tv) = self.tensor(&mut scope, e) {
                            let Ok(display) = self.display_unit(shown.as_ref(), tv.dim) else {
                                continue;
                            };
                            let label = self.text(e.span);
                            if self.output(
                                &format!("report {}: {label}", self.reports.len()),
                                &tv,
                                e.span,
                            ) {
                                self.reports.push(Report {
                                    output: self.outputs - 1,
                                    label,
                                    dim: tv.dim,
                                    display,
                                });
                            }
                        }
                    }
                }
                Item::Output(b) => {
                    let value = self.name_value(&mut scope, &b.name);
                    if let Ok(v) = &value
                        && !matches!(v, Val::T(_))
                    {
                        self.err(
                            Diagnostic::error(
                                b.value.span,
                                format!("output `{}` must be a tensor value", b.name.name),
                            )
                            .with_label("not a number or tensor")
                            .with_hint("report one of its fields, e.g. `output m = inst.mass`"),
                        );
                    }
                    if let Ok(Val::T(tv)) = value {
                        let label = b.name.name.clone();
                        if self.output(
                            &format!("report {}: {label}", self.reports.len()),
                            &tv,
                            b.span,
                        ) {
                            self.reports.push(Report {
                                output: self.outputs - 1,
                                label,
                                dim: tv.dim,
                                display: None,
                            });
                        }
                    }
                }
                _ => {}
            }
        }
        if self.diags.iter().any(|d| d.is_error()) {
            return Err((self.sources, self.diags));
        }
        let graph_nodes = self.g.node_count();
        let program = match self.g.compile() {
            Ok(p) => p,
            Err(e) => {
                let d = Diagnostic::error(Span::default(), e.to_string());
                self.diags.push(d);
                return Err((self.sources, self.diags));
            }
        };
        Ok(Model {
            program,
            sources: self.sources,
            designs: self.designs,
            params: self.params,
            objective: self.objective,
            constraints: self.constraints,
            reports: self.reports,
            warnings: self.diags,
            graph_nodes,
            located: self.located,
        })
    }

    fn output(&mut self, name: &str, tv: &TVal, span: Span) -> bool {
        let Ok(v) = self.lift(tv, span) else {
            return false;
        };
        match self.g.output(name, v) {
            Ok(()) => {
                self.outputs += 1;
                true
            }
            Err(e) => {
                self.graph_err(span, e);
                false
            }
        }
    }

    // ------------------------------------------------------------------ names

    fn all_names(&self, scope: &Scope) -> Vec<String> {
        let mut v: Vec<String> = scope.order.clone();
        v.extend(self.registry.iter().map(|o| o.name.clone()));
        v.extend(EXTRA_BUILTINS.iter().map(|s| s.to_string()));
        v
    }

    fn unknown(&mut self, scope: &Scope, id: &Ident, what: &str) {
        if self.broken.contains(&id.name) {
            // Its declaration has a syntax error, already reported.
            return;
        }
        let names = self.all_names(scope);
        let mut d = Diagnostic::error(id.span, format!("unknown {what} `{}`", id.name))
            .with_label("not defined");
        if let Some(kind) = self.top_kinds.get(&id.name) {
            d = d.with_hint(if scope.prefix.is_empty() {
                format!(
                    "`{}` is {kind} of the top level: a `const` may use only the constants \
                     declared before it",
                    id.name
                )
            } else {
                format!(
                    "`{}` is {kind} of the top level: a component sees the top level's \
                     components, modules and constants only (pass it as an input)",
                    id.name
                )
            });
        } else if let Some(s) = closest(&id.name, names.iter().map(|s| s.as_str())) {
            d = d.with_hint(format!("did you mean `{s}`?"));
        }
        self.err(d);
    }

    fn name_value(&mut self, scope: &mut Scope, id: &Ident) -> R<Val> {
        match scope.def(&id.name).cloned() {
            Some(Def::Failed) => Err(Reported),
            Some(Def::Input(tv) | Def::Const(tv)) => Ok(Val::T(tv)),
            Some(Def::Module(m)) => Ok(Val::Module(m)),
            Some(Def::Model(m)) => {
                self.err(Diagnostic::error(
                    id.span,
                    format!(
                        "`{}` is a component; instantiate it with `{}(...)`",
                        id.name, id.name
                    ),
                ));
                let _ = m;
                Err(Reported)
            }
            Some(Def::Let(k, b)) => match scope.lets.get(&k) {
                Some(LetState::Done(v)) => Ok(v.clone()),
                Some(LetState::Failed) => Err(Reported),
                Some(LetState::InProgress) => {
                    self.err(
                        Diagnostic::error(
                            id.span,
                            format!("`{}` is defined in terms of itself", id.name),
                        )
                        .with_label("used here")
                        .with_secondary(
                            b.name.span,
                            "in this definition (a cycle of `let` definitions)",
                        ),
                    );
                    Err(Reported)
                }
                None => {
                    scope.lets.insert(k, LetState::InProgress);
                    let r = self.value(scope, &b.value);
                    let r = r.and_then(|v| match (&v, &b.dims) {
                        (Val::T(tv), Some(d)) if tv.shape != Shape::new(d) => {
                            self.err(Diagnostic::error(
                                b.value.span,
                                format!(
                                    "`{}` is declared with shape {} but its value has shape {}",
                                    b.name.name,
                                    Shape::new(d),
                                    tv.shape
                                ),
                            ));
                            Err(Reported)
                        }
                        _ => Ok(v),
                    });
                    scope.lets.insert(
                        k,
                        match &r {
                            Ok(v) => LetState::Done(v.clone()),
                            Err(Reported) => LetState::Failed,
                        },
                    );
                    r
                }
            },
            None if id.name == "pi" => self
                .konst_value(
                    Tensor::scalar(std::f64::consts::PI),
                    Dim::NONE,
                    id.span,
                    1.0,
                )
                .map(Val::T),
            None => {
                if id.span != Span::default() {
                    self.unknown(scope, id, "name");
                }
                Err(Reported)
            }
        }
    }
}
