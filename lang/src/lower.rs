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
use crate::model::{Constraint, DesignVar, Model, Objective, ParamVar, Report};
use crate::units::{Dim, Unit};
use eel_runtime::registry::closest;
use eel_runtime::{
    Arity, Attr, AttrKind, Attrs, Graph, GraphError, Registry, Shape, Tensor, Value,
};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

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

type R<T> = Result<T, ()>;

#[derive(Clone)]
enum Def {
    /// A declaration that failed to compile (already reported): uses fail silently.
    Failed,
    Input(TVal),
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
    order: Vec<String>,
    lets: HashMap<usize, LetState>,
    /// Names of the components being expanded (to report recursion).
    prefix: String,
}

/// The first unit written on a literal in `e` (`kPa` in `13.5 [kPa]` or `2 * 3 [kPa]`).
fn written_unit(e: &Expr) -> Option<String> {
    match &e.kind {
        ExprKind::Number(_, Some(u)) | ExprKind::Array(_, Some(u)) => {
            Some(u.text.trim().to_string())
        }
        ExprKind::Array(items, None) => items.iter().find_map(written_unit),
        ExprKind::Neg(x) => written_unit(x),
        ExprKind::Binary(_, a, b) => written_unit(a).or_else(|| written_unit(b)),
        _ => None,
    }
}

/// Builtin names visible in expressions (besides registry operators), for "did you mean".
const EXTRA_BUILTINS: &[&str] = &["pi"];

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
    let ast = match crate::parse::parse(root, l.sources.text(root)) {
        Ok(a) => a,
        Err(d) => {
            l.diags.push(*d);
            return;
        }
    };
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
                l.diags.push(Diagnostic::error(
                    *span,
                    "`use` nesting is deeper than 32 files",
                ));
                continue;
            }
            match std::fs::read_to_string(&path) {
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
                                | Item::Param(_)
                                | Item::Design(_)
                                | Item::Use { .. }
                        )
                    }));
                }
                Err(e) => l.diags.push(
                    Diagnostic::error(*span, format!("cannot read `{}`: {e}", path.display()))
                        .with_label("used here"),
                ),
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
        if self.diags.iter().any(|d| d.is_error()) {
            return Err((self.sources, self.diags));
        }
        let mut scope = Scope {
            defs: HashMap::new(),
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
                self.modules.push(target.clone());
                let id = Ident {
                    name: target.clone(),
                    span: *span,
                };
                define(&mut self, &mut scope, &id, Def::Module(target.clone()));
            }
        }
        for it in &items {
            if let Item::Design(d) = it {
                let def = match self.design(&mut scope, d) {
                    Ok(tv) => Def::Input(tv),
                    Err(()) => Def::Failed,
                };
                define(&mut self, &mut scope, &d.binding.name, def);
            }
        }
        for it in &items {
            if let Item::Param(p) = it {
                let def = match self.param(&mut scope, p) {
                    Ok(tv) => Def::Input(tv),
                    Err(()) => Def::Failed,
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

    fn konst_of(&mut self, tv: &TVal, span: Span, what: &str) -> R<Tensor> {
        match &tv.konst {
            Some(t) => Ok(t.clone()),
            None => {
                self.err(
                    Diagnostic::error(span, format!("{what} must be known at compile time"))
                        .with_label("this depends on a design variable or parameter"),
                );
                Err(())
            }
        }
    }

    fn scalar_konst(&mut self, scope: &mut Scope, e: &Expr, what: &str) -> R<f64> {
        let tv = self.tensor(scope, e)?;
        let t = self.konst_of(&tv, e.span, what)?;
        if !tv.dim.is_dimensionless() {
            self.err(
                Diagnostic::error(e.span, format!("{what} must be dimensionless")).with_label(
                    format!("this has unit {}", crate::units::display_unit(tv.dim)),
                ),
            );
            return Err(());
        }
        match t.item() {
            Some(v) => Ok(v),
            None => {
                self.err(
                    Diagnostic::error(e.span, format!("{what} must be a scalar"))
                        .with_label(format!("this has shape {}", t.shape())),
                );
                Err(())
            }
        }
    }

    fn declared_shape(
        &mut self,
        dims: &Option<Vec<usize>>,
        tv: &TVal,
        span: Span,
        name: &str,
    ) -> R<(Shape, Tensor)> {
        let t = self.konst_of(tv, span, &format!("the value of `{name}`"))?;
        match dims {
            None => Ok((t.shape().clone(), t)),
            Some(d) => {
                let s = Shape::new(d);
                if s.checked_numel().is_none() {
                    self.err(Diagnostic::error(span, format!("`{name}` is declared with shape {s}, which has more elements than memory can hold")));
                    return Err(());
                }
                if t.shape() == &s {
                    Ok((s, t))
                } else if t.numel() == 1 {
                    Ok((s.clone(), Tensor::full(s, t.data()[0])))
                } else {
                    self.err(
                        Diagnostic::error(
                            span,
                            format!(
                                "`{name}` is declared with shape {s} but its value has shape {}",
                                t.shape()
                            ),
                        )
                        .with_label("this value"),
                    );
                    Err(())
                }
            }
        }
    }

    fn input_value(
        &mut self,
        name: &str,
        shape: &Shape,
        dim: Dim,
        design: bool,
        span: Span,
        written_scale: f64,
    ) -> R<TVal> {
        self.locate(span);
        match self.g.input(name, shape.clone()) {
            Ok(v) => Ok(TVal {
                v,
                dim,
                shape: shape.clone(),
                konst: None,
                design_dep: design,
                written_scale,
                level: self.frames.len(),
            }),
            Err(e) => {
                self.graph_err(span, e);
                Err(())
            }
        }
    }

    fn design(&mut self, scope: &mut Scope, d: &Design) -> R<TVal> {
        let b = &d.binding;
        let init = self.tensor(scope, &b.value)?;
        let (shape, initial) = self.declared_shape(&b.dims, &init, b.value.span, &b.name.name)?;
        let bound = |l: &mut Self, scope: &mut Scope, e: &Expr| -> R<Tensor> {
            let tv = l.tensor(scope, e)?;
            let t = l.konst_of(&tv, e.span, "a bound")?;
            // A bare number is read in the unit the initial value was written in.
            let t = if tv.dim.is_dimensionless() && !init.dim.is_dimensionless() {
                let mut t = t;
                t.scale(init.written_scale);
                t
            } else if tv.dim != init.dim {
                l.unit_mismatch(
                    e.span,
                    tv.dim,
                    b.value.span,
                    init.dim,
                    "a bound must have the unit of the design variable",
                );
                return Err(());
            } else {
                t
            };
            if t.numel() == 1 {
                Ok(Tensor::full(shape.clone(), t.data()[0]))
            } else if t.shape() == &shape {
                Ok(t)
            } else {
                l.err(Diagnostic::error(
                    e.span,
                    format!(
                        "a bound of shape {} does not fit design shape {shape}",
                        t.shape()
                    ),
                ));
                Err(())
            }
        };
        let (lower, upper) = match &d.bounds {
            Some((lo, hi)) => {
                let l = bound(self, scope, lo);
                let u = bound(self, scope, hi);
                let (l, u) = (l?, u?);
                if l.data().iter().zip(u.data()).any(|(a, b)| a > b) {
                    self.err(Diagnostic::error(
                        lo.span.to(hi.span),
                        "the lower bound exceeds the upper bound",
                    ));
                    return Err(());
                }
                if initial
                    .data()
                    .iter()
                    .zip(l.data().iter().zip(u.data()))
                    .any(|(x, (a, b))| x < a || x > b)
                {
                    self.diags.push(
                        Diagnostic::warning(
                            b.value.span,
                            format!(
                                "the initial value of `{}` lies outside its bounds",
                                b.name.name
                            ),
                        )
                        .with_label("initial value"),
                    );
                }
                (Some(l), Some(u))
            }
            None => (None, None),
        };
        let scale = match &d.scale {
            Some(e) => self.scalar_konst(scope, e, "a scale factor")?,
            None => 1.0,
        };
        let tv = self.input_value(
            &b.name.name,
            &shape,
            init.dim,
            true,
            b.name.span,
            init.written_scale,
        )?;
        self.designs.push(DesignVar {
            name: b.name.name.clone(),
            shape,
            initial,
            lower,
            upper,
            scale,
            dim: init.dim,
            written: written_unit(&b.value).and_then(|u| {
                let unit = Unit::parse(&u).ok()?;
                (unit.dim == init.dim && unit.offset == 0.0).then_some((u, unit.scale))
            }),
            span: b.span,
        });
        Ok(tv)
    }

    fn param(&mut self, scope: &mut Scope, p: &Binding) -> R<TVal> {
        let init = self.tensor(scope, &p.value)?;
        let (shape, value) = self.declared_shape(&p.dims, &init, p.value.span, &p.name.name)?;
        let tv = self.input_value(
            &p.name.name,
            &shape,
            init.dim,
            false,
            p.name.span,
            init.written_scale,
        )?;
        self.params.push(ParamVar {
            name: p.name.name.clone(),
            shape,
            value,
            dim: init.dim,
            written_scale: init.written_scale,
            span: p.span,
        });
        Ok(tv)
    }

    fn objective_item(
        &mut self,
        scope: &mut Scope,
        maximize: bool,
        e: &Expr,
        shown: Option<&UnitLit>,
        scale: Option<&Expr>,
        span: Span,
    ) {
        if let Some(prev) = &self.objective {
            let prev = prev.span;
            self.err(
                Diagnostic::error(span, "a model has one objective")
                    .with_label("second objective")
                    .with_secondary(prev, "first objective"),
            );
            return;
        }
        let Ok(tv) = self.tensor(scope, e) else {
            return;
        };
        if !tv.shape.is_scalar() && tv.shape.numel() != 1 {
            self.err(Diagnostic::error(
                e.span,
                format!(
                    "the objective must be a scalar, this has shape {}",
                    tv.shape
                ),
            ));
            return;
        }
        let tv = if tv.shape.is_scalar() {
            tv
        } else {
            match self.reshape_scalar(tv, e.span) {
                Ok(t) => t,
                Err(()) => return,
            }
        };
        let scale = match scale {
            Some(s) => match self.scalar_konst(scope, s, "a scale factor") {
                Ok(v) => v,
                Err(()) => return,
            },
            None => 1.0,
        };
        if self.output("objective", &tv, e.span) {
            let Ok(display) = self.display_unit(shown, tv.dim) else {
                return;
            };
            self.objective = Some(Objective {
                output: self.outputs - 1,
                maximize,
                scale,
                dim: tv.dim,
                display,
                label: self.text(e.span),
                span,
            });
        }
    }

    fn reshape_scalar(&mut self, tv: TVal, span: Span) -> R<TVal> {
        self.locate(span);
        let v = self.lift(&tv, span)?;
        match self.g.reshape(v, &[]) {
            Ok(v) => Ok(TVal {
                v,
                shape: Shape::scalar(),
                ..tv
            }),
            Err(e) => {
                self.graph_err(span, e);
                Err(())
            }
        }
    }

    fn constraint_item(
        &mut self,
        scope: &mut Scope,
        exprs: &[Expr],
        cmps: &[Cmp],
        scale: Option<&Expr>,
        span: Span,
    ) {
        let scale = match scale {
            Some(s) => match self.scalar_konst(scope, s, "a scale factor") {
                Ok(v) => v,
                Err(()) => return,
            },
            None => 1.0,
        };
        let label = match (exprs.first(), exprs.last()) {
            (Some(a), Some(b)) => self.text(a.span.to(b.span)),
            _ => String::new(),
        };
        let vals: Vec<R<TVal>> = exprs.iter().map(|e| self.tensor(scope, e)).collect();
        let Ok(mut vals) = vals.into_iter().collect::<R<Vec<TVal>>>() else {
            return;
        };
        // A bare constant zero compares with a quantity of any unit (zero is zero in every
        // unit without an offset): `subject to force >= 0`.
        if let [a, b] = vals.as_mut_slice() {
            let zero = |t: &TVal| {
                t.dim.is_dimensionless()
                    && t.konst
                        .as_ref()
                        .is_some_and(|k| k.data().iter().all(|&v| v == 0.0))
            };
            if zero(b) {
                b.dim = a.dim;
            } else if zero(a) {
                a.dim = b.dim;
            }
        }
        let (g, lower, upper, equality) = match (vals.as_slice(), cmps) {
            ([a, b], [c]) => {
                if a.dim != b.dim {
                    self.unit_mismatch(
                        exprs[0].span,
                        a.dim,
                        exprs[1].span,
                        b.dim,
                        "both sides of a constraint need the same unit",
                    );
                    return;
                }
                let Ok(d) = self.binary_node("sub", a.clone(), b.clone(), span) else {
                    return;
                };
                match c {
                    Cmp::Le => (d, None, Some(0.0), false),
                    Cmp::Ge => (d, Some(0.0), None, false),
                    Cmp::Eq => (d, Some(0.0), Some(0.0), true),
                }
            }
            ([lo, g, hi], [c1, c2]) if c1 == c2 && *c1 != Cmp::Eq => {
                for (x, e) in [(lo, &exprs[0]), (hi, &exprs[2])] {
                    if x.dim != g.dim {
                        self.unit_mismatch(
                            e.span,
                            x.dim,
                            exprs[1].span,
                            g.dim,
                            "bounds need the unit of the constrained value",
                        );
                        return;
                    }
                }
                let (Ok(l), Ok(h)) = (
                    self.konst_of(lo, exprs[0].span, "the bound of a two-sided constraint")
                        .and_then(|t| self.scalar_of(t, exprs[0].span)),
                    self.konst_of(hi, exprs[2].span, "the bound of a two-sided constraint")
                        .and_then(|t| self.scalar_of(t, exprs[2].span)),
                ) else {
                    return;
                };
                let (l, h) = if *c1 == Cmp::Le { (l, h) } else { (h, l) };
                (g.clone(), Some(l), Some(h), false)
            }
            _ => {
                self.err(
                    Diagnostic::error(
                        span,
                        "a constraint is `a <= b`, `a >= b`, `a == b`, or `lo <= g <= hi`",
                    )
                    .with_label("this comparison chain"),
                );
                return;
            }
        };
        if !g.design_dep {
            self.diags.push(
                Diagnostic::warning(
                    span,
                    "this constraint does not depend on any design variable",
                )
                .with_label("constant constraint"),
            );
        }
        if self.output(&format!("constraint {}", self.constraints.len()), &g, span) {
            self.constraints.push(Constraint {
                output: self.outputs - 1,
                lower,
                upper,
                equality,
                scale,
                dim: g.dim,
                label,
                span,
            });
        }
    }

    fn scalar_of(&mut self, t: Tensor, span: Span) -> R<f64> {
        match t.item() {
            Some(v) => Ok(v),
            None => {
                self.err(Diagnostic::error(
                    span,
                    format!("expected a scalar, this has shape {}", t.shape()),
                ));
                Err(())
            }
        }
    }

    /// The unit of an `in [unit]` display: its text and scale to SI, checked against the
    /// value's dimension.
    fn display_unit(&mut self, shown: Option<&UnitLit>, dim: Dim) -> R<Option<(String, f64)>> {
        let Some(u) = shown else {
            return Ok(None);
        };
        let unit = self.parse_unit(u)?;
        if unit.dim != dim || unit.offset != 0.0 {
            use crate::units::display_unit;
            self.err(
                Diagnostic::error(
                    u.span,
                    format!(
                        "unit mismatch: the value is [{}], it cannot be shown in [{}]",
                        display_unit(dim),
                        u.text.trim()
                    ),
                )
                .with_label(format!("this is [{}]", display_unit(unit.dim))),
            );
            return Err(());
        }
        Ok(Some((u.text.trim().to_string(), unit.scale)))
    }

    fn unit_mismatch(&mut self, a: Span, da: Dim, b: Span, db: Dim, msg: &str) {
        use crate::units::display_unit;
        self.err(
            Diagnostic::error(a.to(b), format!("unit mismatch: {msg}"))
                .with_label("")
                .with_secondary(a, format!("this is [{}]", display_unit(da)))
                .with_secondary(b, format!("this is [{}]", display_unit(db))),
        );
        if let Some(d) = self.diags.last_mut() {
            d.span = a;
            d.label = format!("this is [{}]", display_unit(da));
            d.secondary = vec![(b, format!("this is [{}]", display_unit(db)))];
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
        let names = self.all_names(scope);
        let mut d = Diagnostic::error(id.span, format!("unknown {what} `{}`", id.name))
            .with_label("not defined");
        if let Some(s) = closest(&id.name, names.iter().map(|s| s.as_str())) {
            d = d.with_hint(format!("did you mean `{s}`?"));
        }
        self.err(d);
    }

    fn name_value(&mut self, scope: &mut Scope, id: &Ident) -> R<Val> {
        match scope.defs.get(&id.name).cloned() {
            Some(Def::Failed) => Err(()),
            Some(Def::Input(tv)) => Ok(Val::T(tv)),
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
                Err(())
            }
            Some(Def::Let(k, b)) => match scope.lets.get(&k) {
                Some(LetState::Done(v)) => Ok(v.clone()),
                Some(LetState::Failed) => Err(()),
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
                    Err(())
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
                            Err(())
                        }
                        _ => Ok(v),
                    });
                    scope.lets.insert(
                        k,
                        match &r {
                            Ok(v) => LetState::Done(v.clone()),
                            Err(()) => LetState::Failed,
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
                Err(())
            }
        }
    }

    // ------------------------------------------------------------- expressions

    fn tensor(&mut self, scope: &mut Scope, e: &Expr) -> R<TVal> {
        match self.value(scope, e)? {
            Val::T(t) => Ok(t),
            Val::Str(..) | Val::Bool(_) => {
                self.err(
                    Diagnostic::error(
                        e.span,
                        "strings and booleans are only allowed as configuration arguments",
                    )
                    .with_label("not a number"),
                );
                Err(())
            }
            Val::Instance(name, _) => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("this is a record of outputs of `{name}`; use one of them (`.name`)"),
                ));
                Err(())
            }
            Val::Module(m) => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("`{m}` is a module; call one of its operators (`{m}.name(...)`)"),
                ));
                Err(())
            }
        }
    }

    fn konst_value(&mut self, t: Tensor, dim: Dim, span: Span, written_scale: f64) -> R<TVal> {
        self.locate(span);
        let shape = t.shape().clone();
        let v = self.g.constant(t.clone());
        Ok(TVal {
            v,
            dim,
            shape,
            konst: Some(t),
            design_dep: false,
            written_scale,
            level: self.frames.len(),
        })
    }

    fn parse_unit(&mut self, u: &UnitLit) -> R<Unit> {
        match Unit::parse(&u.text) {
            Ok(unit) => Ok(unit),
            Err(e) => {
                let span = Span {
                    file: u.span.file,
                    start: u.span.start + e.start.min(u.text.len()),
                    end: u.span.start + e.end.min(u.text.len()).max(e.start.min(u.text.len())),
                };
                let mut d = Diagnostic::error(span, format!("bad unit: {}", e.message))
                    .with_label("in this unit");
                if let Some(h) = e.hint {
                    d = d.with_hint(h);
                }
                self.err(d);
                Err(())
            }
        }
    }

    /// Numbers of a (nested) array literal, in row-major order, with the shape.
    fn array_numbers(
        &mut self,
        scope: &mut Scope,
        elems: &[Expr],
        span: Span,
    ) -> R<(Vec<f64>, Vec<usize>, Dim)> {
        let mut data = Vec::new();
        let mut inner: Option<Vec<usize>> = None;
        let mut dim: Option<(Dim, Span)> = None;
        for el in elems {
            let (vals, shape, d) = match &el.kind {
                ExprKind::Array(sub, None) => self.array_numbers(scope, sub, el.span)?,
                _ => {
                    let tv = self.tensor(scope, el)?;
                    let t = self.konst_of(&tv, el.span, "an array element")?;
                    (t.data().to_vec(), t.dims().to_vec(), tv.dim)
                }
            };
            match &inner {
                None => inner = Some(shape),
                Some(s) if *s != shape => {
                    self.err(
                        Diagnostic::error(
                            el.span,
                            format!(
                                "array elements differ in shape: {} vs {}",
                                Shape::new(s),
                                Shape::new(&shape)
                            ),
                        )
                        .with_label("this element"),
                    );
                    return Err(());
                }
                _ => {}
            }
            match dim {
                None => dim = Some((d, el.span)),
                Some((d0, s0)) if d0 != d => {
                    self.unit_mismatch(el.span, d, s0, d0, "array elements need the same unit");
                    return Err(());
                }
                _ => {}
            }
            data.extend(vals);
        }
        let mut shape = vec![elems.len()];
        shape.extend(inner.unwrap_or_default());
        if elems.is_empty() {
            self.err(Diagnostic::error(
                span,
                "an empty array has no shape to infer",
            ));
            return Err(());
        }
        Ok((data, shape, dim.map_or(Dim::NONE, |d| d.0)))
    }

    fn value(&mut self, scope: &mut Scope, e: &Expr) -> R<Val> {
        match &e.kind {
            ExprKind::Number(v, unit) => {
                let (dim, scale, offset) = match unit {
                    Some(u) => {
                        let u = self.parse_unit(u)?;
                        (u.dim, u.scale, u.offset)
                    }
                    None => (Dim::NONE, 1.0, 0.0),
                };
                self.konst_value(Tensor::scalar(v * scale + offset), dim, e.span, scale)
                    .map(Val::T)
            }
            ExprKind::Array(elems, unit) => {
                let (mut data, shape, mut dim) = self.array_numbers(scope, elems, e.span)?;
                let mut ws = 1.0;
                if let Some(u) = unit {
                    let u = self.parse_unit(u)?;
                    if !dim.is_dimensionless() {
                        self.err(Diagnostic::error(
                            e.span,
                            "an array with a unit after it must hold plain numbers",
                        ));
                        return Err(());
                    }
                    data.iter_mut().for_each(|x| *x = *x * u.scale + u.offset);
                    dim = u.dim;
                    ws = u.scale;
                }
                let t = Tensor::new(shape, data).map_err(|_| ())?;
                self.konst_value(t, dim, e.span, ws).map(Val::T)
            }
            ExprKind::Str(s) => Ok(Val::Str(s.clone(), e.span.file)),
            ExprKind::Bool(b) => Ok(Val::Bool(*b)),
            ExprKind::Name(id) => self.name_value(scope, id),
            ExprKind::Field(base, field) => {
                if let ExprKind::Name(id) = &base.kind
                    && let Some(Def::Module(m)) = scope.defs.get(&id.name)
                {
                    let m = m.clone();
                    self.err(Diagnostic::error(
                        e.span,
                        format!("`{m}.{}` is an operator; call it with `(...)`", field.name),
                    ));
                    return Err(());
                }
                match self.value(scope, base)? {
                    Val::Instance(name, outs) => match outs.get(&field.name) {
                        Some(tv) => Ok(Val::T(tv.clone())),
                        None => {
                            let mut d = Diagnostic::error(
                                field.span,
                                format!("`{name}` has no output `{}`", field.name),
                            )
                            .with_label("unknown output");
                            if let Some(s) = closest(&field.name, outs.keys().map(|k| k.as_str())) {
                                d = d.with_hint(format!("did you mean `{s}`?"));
                            }
                            self.err(d);
                            Err(())
                        }
                    },
                    _ => {
                        self.err(Diagnostic::error(
                            field.span,
                            format!("this value has no field `{}`", field.name),
                        ));
                        Err(())
                    }
                }
            }
            ExprKind::Neg(x) => {
                let tv = self.tensor(scope, x)?;
                self.unary_node("neg", tv, e.span).map(Val::T)
            }
            ExprKind::Binary(op, a, b) => self.binary(scope, *op, a, b, e.span).map(Val::T),
            ExprKind::Index(base, items) => {
                if let Some(r) = self.step_index(scope, base, items, e.span) {
                    return r.map(Val::T);
                }
                let tv = self.tensor(scope, base)?;
                self.index(scope, tv, items, e.span).map(Val::T)
            }
            ExprKind::Call(f, args) => self.call(scope, f, args, e.span),
            ExprKind::Solve(se) => self.solve_expr(scope, se, e.span),
            ExprKind::Scan(se) => self.scan_expr(scope, se, e.span),
        }
    }

    fn fold(&mut self, op: &Arc<dyn eel_runtime::Operator>, ins: &[&TVal]) -> Option<Tensor> {
        let ks: Option<Vec<&Tensor>> = ins.iter().map(|t| t.konst.as_ref()).collect();
        let ks = ks?;
        let shapes: Vec<&Shape> = ks.iter().map(|t| t.shape()).collect();
        let out = op.output_shapes(&shapes).ok()?;
        let mut outs: Vec<Tensor> = out.into_iter().map(Tensor::zeros).collect();
        op.forward(&ks, &mut outs, false).ok()?;
        (outs.len() == 1).then(|| outs.remove(0))
    }

    /// Adds a node of registry operator `name` with `attrs`; folds it when all inputs are
    /// compile-time constants (so configuration arguments may be computed).
    fn node(&mut self, name: &str, attrs: &Attrs, ins: &[&TVal], dim: Dim, span: Span) -> R<TVal> {
        self.locate(span);
        let op = match self.registry.build(name, attrs) {
            Ok(op) => op,
            Err(e) => {
                self.err(Diagnostic::error(span, e.to_string()).with_label("in this call"));
                return Err(());
            }
        };
        let vals: Vec<Value> = ins.iter().map(|t| self.lift(t, span)).collect::<R<_>>()?;
        let out = match self.g.apply(op.clone(), &vals) {
            Ok(o) => o,
            Err(e) => {
                self.graph_err(span, e);
                return Err(());
            }
        };
        if out.len() != 1 {
            self.err(Diagnostic::error(
                span,
                format!(
                    "`{name}` has {} outputs, but no output names are registered for it",
                    out.len()
                ),
            ));
            return Err(());
        }
        let shape = self.g.shape(out[0]).map_err(|_| ())?.clone();
        let konst = self.fold(&op, ins);
        // The unit a value was written in carries through `-x`, `2 * x`, `x / 2` and sums
        // of values written alike: the value's one dimensional operand decides.
        let dimensional: Vec<&&TVal> = ins.iter().filter(|t| !t.dim.is_dimensionless()).collect();
        let written_scale = match dimensional.as_slice() {
            [one] if one.dim == dim => one.written_scale,
            [a, b] if a.dim == dim && b.dim == dim && a.written_scale == b.written_scale => {
                a.written_scale
            }
            _ => 1.0,
        };
        Ok(TVal {
            v: out[0],
            dim,
            shape,
            konst,
            design_dep: ins.iter().any(|t| t.design_dep),
            written_scale,
            level: self.frames.len(),
        })
    }

    /// A node of a multi-output operator: its outputs as a record with the registered
    /// names (`sol.displacement`). Outputs are SI values without a declared unit.
    fn record_node(
        &mut self,
        name: &str,
        names: &[&'static str],
        dims: &[Dim],
        attrs: &Attrs,
        ins: &[&TVal],
        span: Span,
    ) -> R<Val> {
        self.locate(span);
        let op = match self.registry.build(name, attrs) {
            Ok(op) => op,
            Err(e) => {
                self.err(Diagnostic::error(span, e.to_string()).with_label("in this call"));
                return Err(());
            }
        };
        let vals: Vec<Value> = ins.iter().map(|t| self.lift(t, span)).collect::<R<_>>()?;
        let out = match self.g.apply(op, &vals) {
            Ok(o) => o,
            Err(e) => {
                self.graph_err(span, e);
                return Err(());
            }
        };
        if out.len() != names.len() {
            self.err(Diagnostic::error(
                span,
                format!(
                    "`{name}` produced {} outputs but registers {} output names",
                    out.len(),
                    names.len()
                ),
            ));
            return Err(());
        }
        let mut fields = BTreeMap::new();
        for (i, (v, n)) in out.into_iter().zip(names).enumerate() {
            let shape = self.g.shape(v).map_err(|_| ())?.clone();
            fields.insert(
                n.to_string(),
                TVal {
                    v,
                    dim: dims.get(i).copied().unwrap_or(Dim::NONE),
                    shape,
                    konst: None,
                    design_dep: ins.iter().any(|t| t.design_dep),
                    written_scale: 1.0,
                    level: self.frames.len(),
                },
            );
        }
        Ok(Val::Instance(name.to_string(), fields))
    }

    fn unary_node(&mut self, name: &str, tv: TVal, span: Span) -> R<TVal> {
        let d = tv.dim;
        self.node(name, &Attrs::new(), &[&tv], d, span)
    }

    fn binary_node(&mut self, name: &str, a: TVal, b: TVal, span: Span) -> R<TVal> {
        let dim = match name {
            "mul" => a.dim.mul(b.dim),
            "div" => a.dim.div(b.dim),
            _ => a.dim,
        };
        self.node(name, &Attrs::new(), &[&a, &b], dim, span)
    }

    fn binary(
        &mut self,
        scope: &mut Scope,
        op: BinOp,
        ea: &Expr,
        eb: &Expr,
        span: Span,
    ) -> R<TVal> {
        let a = self.tensor(scope, ea);
        let b = self.tensor(scope, eb);
        let (a, b) = (a?, b?);
        match op {
            BinOp::Add | BinOp::Sub => {
                if a.dim != b.dim {
                    let what = if op == BinOp::Add {
                        "cannot add"
                    } else {
                        "cannot subtract"
                    };
                    self.unit_mismatch(
                        ea.span,
                        a.dim,
                        eb.span,
                        b.dim,
                        &format!("{what} quantities of different units"),
                    );
                    return Err(());
                }
                self.binary_node(if op == BinOp::Add { "add" } else { "sub" }, a, b, span)
            }
            BinOp::Mul => self.binary_node("mul", a, b, span),
            BinOp::Div => self.binary_node("div", a, b, span),
            BinOp::Pow => {
                if !b.dim.is_dimensionless() {
                    self.err(
                        Diagnostic::error(eb.span, "an exponent must be dimensionless")
                            .with_label(format!("this is [{}]", crate::units::display_unit(b.dim))),
                    );
                    return Err(());
                }
                let dim = if a.dim.is_dimensionless() {
                    Dim::NONE
                } else {
                    let p = match b.konst.as_ref().and_then(|t| t.item()) {
                        Some(p) => p,
                        None => {
                            self.err(
                                Diagnostic::error(eb.span, "the exponent of a quantity with a unit must be a constant scalar").with_label("not known at compile time")
                                    .with_secondary(ea.span, format!("this is [{}]", crate::units::display_unit(a.dim))),
                            );
                            return Err(());
                        }
                    };
                    let twice = (p * 2.0).round();
                    let d = if (p * 2.0 - twice).abs() < 1e-12 {
                        a.dim.pow_rational(twice as i32, 2)
                    } else {
                        None
                    };
                    match d {
                        Some(d) => d,
                        None => {
                            self.err(Diagnostic::error(
                                eb.span,
                                format!(
                                    "cannot raise [{}] to the power {p}",
                                    crate::units::display_unit(a.dim)
                                ),
                            ));
                            return Err(());
                        }
                    }
                };
                let mut r = self.node("pow", &Attrs::new(), &[&a, &b], dim, span)?;
                r.dim = dim;
                Ok(r)
            }
        }
    }

    fn int_konst(&mut self, scope: &mut Scope, e: &Expr, what: &str) -> R<i64> {
        let v = self.scalar_konst(scope, e, what)?;
        if v.fract() != 0.0 || !v.is_finite() || v.abs() > 9.0e15 {
            self.err(Diagnostic::error(
                e.span,
                format!("{what} must be an integer, got {v}"),
            ));
            return Err(());
        }
        Ok(v as i64)
    }

    fn index(
        &mut self,
        scope: &mut Scope,
        mut tv: TVal,
        items: &[IndexItem],
        span: Span,
    ) -> R<TVal> {
        if items.len() > tv.shape.rank() {
            self.err(Diagnostic::error(
                span,
                format!(
                    "{} indices for a value of rank {} (shape {})",
                    items.len(),
                    tv.shape.rank(),
                    tv.shape
                ),
            ));
            return Err(());
        }
        let mut axis = 0i64;
        for it in items {
            let dim = tv.dim;
            match it {
                IndexItem::At(e) => {
                    let i = self.int_konst(scope, e, "an index")?;
                    let attrs = Attrs::new()
                        .with("axis", Attr::Int(axis))
                        .with("index", Attr::Int(i));
                    tv = self.node("index", &attrs, &[&tv], dim, span)?;
                }
                IndexItem::Slice {
                    start, stop, step, ..
                } => {
                    let mut attrs = Attrs::new().with("axis", Attr::Int(axis));
                    for (name, part) in [("start", start), ("stop", stop), ("step", step)] {
                        if let Some(p) = part {
                            let v = self.int_konst(scope, p, "a slice bound")?;
                            attrs.set(name, Attr::Int(v));
                        }
                    }
                    let step_neg = step
                        .as_ref()
                        .is_some_and(|_| matches!(attrs.get("step"), Some(Attr::Int(s)) if *s < 0));
                    if step_neg {
                        // Python defaults for a negative step: from the end down to the start.
                        if start.is_none() {
                            attrs.set("start", Attr::Int(-1));
                        }
                        if stop.is_none() {
                            attrs.set("stop", Attr::Int(i64::MIN));
                        }
                    }
                    tv = self.node("slice", &attrs, &[&tv], dim, span)?;
                    axis += 1;
                }
            }
        }
        Ok(tv)
    }

    fn attr_of(&mut self, scope: &mut Scope, e: &Expr, kind: AttrKind, name: &str) -> R<Attr> {
        match self.value(scope, e)? {
            Val::Str(s, file) if kind == AttrKind::Path => Ok(Attr::Str(self.resolve(&s, file))),
            Val::Str(s, _) => Ok(Attr::Str(s)),
            Val::Bool(b) => Ok(Attr::Bool(b)),
            Val::T(tv) => {
                let t = self.konst_of(&tv, e.span, &format!("the argument `{name}`"))?;
                if !tv.dim.is_dimensionless() {
                    self.err(Diagnostic::error(
                        e.span,
                        format!("the configuration argument `{name}` must be dimensionless"),
                    ));
                    return Err(());
                }
                let ints = || {
                    t.data()
                        .iter()
                        .all(|x| x.fract() == 0.0 && x.abs() < 9.0e15)
                };
                Ok(match kind {
                    AttrKind::Int | AttrKind::Ints if ints() => {
                        let v: Vec<i64> = t.data().iter().map(|&x| x as i64).collect();
                        if kind == AttrKind::Int && t.shape().is_scalar() {
                            Attr::Int(v[0])
                        } else {
                            Attr::Ints(v)
                        }
                    }
                    AttrKind::Float if t.numel() == 1 => Attr::Float(t.data()[0]),
                    AttrKind::Floats => Attr::Floats(t.data().to_vec()),
                    _ => {
                        self.err(Diagnostic::error(
                            e.span,
                            format!("the argument `{name}` must be {}", kind.with_article()),
                        ));
                        return Err(());
                    }
                })
            }
            _ => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("the argument `{name}` must be a value"),
                ));
                Err(())
            }
        }
    }

    fn call(&mut self, scope: &mut Scope, f: &Expr, args: &[Arg], span: Span) -> R<Val> {
        // What is called: a component, a module operator, or a builtin operator.
        let (name, fspan) = match &f.kind {
            ExprKind::Name(id) => {
                if let Some(Def::Model(m)) = scope.defs.get(&id.name).cloned() {
                    return self.instantiate(scope, &m, args, span);
                }
                if scope.defs.contains_key(&id.name) {
                    self.err(Diagnostic::error(
                        id.span,
                        format!("`{}` is a value, not a function", id.name),
                    ));
                    return Err(());
                }
                (id.name.clone(), id.span)
            }
            ExprKind::Field(base, op) => match &base.kind {
                ExprKind::Name(m) if matches!(scope.defs.get(&m.name), Some(Def::Module(_))) => {
                    (format!("{}.{}", m.name, op.name), f.span)
                }
                _ => {
                    self.err(Diagnostic::error(
                        f.span,
                        "only operators and components can be called",
                    ));
                    return Err(());
                }
            },
            _ => {
                self.err(Diagnostic::error(
                    f.span,
                    "only operators and components can be called",
                ));
                return Err(());
            }
        };
        let info = match self.registry.get(&name) {
            Ok(i) => i.clone(),
            Err(_) => {
                let id = Ident {
                    name: name.clone(),
                    span: fspan,
                };
                self.unknown(scope, &id, "function");
                return Err(());
            }
        };
        // Positional arguments fill tensor inputs first, then attributes in declared order.
        let n_inputs = match &info.inputs {
            Arity::Fixed(names) => Some(names.len()),
            Arity::Variadic(_) => None,
        };
        let mut inputs: Vec<(TVal, Span)> = Vec::new();
        let mut attrs = Attrs::new();
        let mut positional_attr = 0;
        let mut failed = false;
        for a in args {
            match &a.name {
                None => {
                    if n_inputs.is_none_or(|n| inputs.len() < n) {
                        match self.tensor(scope, &a.value) {
                            Ok(t) => inputs.push((t, a.value.span)),
                            Err(()) => failed = true,
                        }
                    } else {
                        let Some(spec) = info.attrs.get(positional_attr) else {
                            self.err(
                                Diagnostic::error(
                                    a.value.span,
                                    format!("too many arguments for `{name}`"),
                                )
                                .with_hint(signature(&info)),
                            );
                            failed = true;
                            continue;
                        };
                        positional_attr += 1;
                        match self.attr_of(scope, &a.value, spec.kind, spec.name) {
                            Ok(v) => attrs.set(spec.name, v),
                            Err(()) => failed = true,
                        }
                    }
                }
                Some(id) => {
                    let Some(spec) = info.attrs.iter().find(|s| s.name == id.name) else {
                        let mut d = Diagnostic::error(
                            id.span,
                            format!("`{name}` has no argument `{}`", id.name),
                        )
                        .with_label("unknown argument");
                        if let Some(s) = closest(&id.name, info.attrs.iter().map(|s| s.name)) {
                            d = d.with_hint(format!("did you mean `{s}`?"));
                        }
                        self.err(d.with_hint(signature(&info)));
                        failed = true;
                        continue;
                    };
                    if attrs.get(spec.name).is_some() {
                        self.err(Diagnostic::error(
                            id.span,
                            format!("argument `{}` is given twice", id.name),
                        ));
                        failed = true;
                        continue;
                    }
                    match self.attr_of(scope, &a.value, spec.kind, spec.name) {
                        Ok(v) => attrs.set(spec.name, v),
                        Err(()) => failed = true,
                    }
                }
            }
        }
        if failed {
            return Err(());
        }
        if let Some(n) = n_inputs
            && inputs.len() != n
        {
            self.err(
                Diagnostic::error(
                    span,
                    format!("`{name}` takes {n} input(s), {} given", inputs.len()),
                )
                .with_hint(signature(&info)),
            );
            return Err(());
        }
        let refs: Vec<&TVal> = inputs.iter().map(|(t, _)| t).collect();
        let dims = self.call_units(&info, &inputs, &attrs, span)?;
        if !info.outputs.is_empty() {
            return self.record_node(&name, &info.outputs, &dims, &attrs, &refs, span);
        }
        self.node(&name, &attrs, &refs, dims[0], span).map(Val::T)
    }

    /// The dimensions of a call's outputs by the operator's declared units
    /// ([`eel_runtime::Units`]); a call that breaks them is an error at the input.
    fn call_units(
        &mut self,
        info: &eel_runtime::OpInfo,
        inputs: &[(TVal, Span)],
        attrs: &Attrs,
        span: Span,
    ) -> R<Vec<Dim>> {
        use crate::units::display_unit;
        use eel_runtime::FaultKind;
        let name = info.name.as_str();
        let dims: Vec<Dim> = inputs.iter().map(|(t, _)| t.dim).collect();
        let n_out = info.outputs.len().max(1);
        let fault = match info.units.resolve(&dims, attrs, n_out) {
            Ok(d) => return Ok(d),
            Err(f) => f,
        };
        let input_name = match &info.inputs {
            Arity::Fixed(names) => names.get(fault.input).map(|n| format!("`{n}`")),
            Arity::Variadic(_) => None,
        }
        .unwrap_or_else(|| format!("{}", fault.input + 1));
        let Some((t, s)) = inputs.get(fault.input) else {
            self.err(Diagnostic::error(
                span,
                format!("the units of `{name}` do not fit"),
            ));
            return Err(());
        };
        let this = format!("this is [{}]", display_unit(t.dim));
        match fault.kind {
            FaultKind::Unlike(k) if k < inputs.len() => {
                let what = if matches!(info.units, eel_runtime::Units::Rule(_)) {
                    format!("the inputs of `{name}` need the same unit")
                } else {
                    format!(
                        "input {input_name} of `{name}` needs the unit of input {}",
                        match &info.inputs {
                            Arity::Fixed(names) =>
                                names.get(k).map_or(format!("{}", k + 1), |n| format!("`{n}`")),
                            Arity::Variadic(_) => format!("{}", k + 1),
                        }
                    )
                };
                self.unit_mismatch(*s, t.dim, inputs[k].1, inputs[k].0.dim, &what);
            }
            FaultKind::Expected(want) => self.err(
                Diagnostic::error(
                    *s,
                    format!(
                        "unit mismatch: input {input_name} of `{name}` must be [{}]",
                        display_unit(want)
                    ),
                )
                .with_label(this)
                .with_secondary(span, format!("`{name}` expects [{}] here", display_unit(want)))
                .with_hint(format!(
                    "write the value with a unit of [{}] (`{}` takes SI numbers)",
                    display_unit(want),
                    name
                )),
            ),
            FaultKind::Dimensionless => self.err(
                Diagnostic::error(*s, format!("`{name}` needs a dimensionless argument"))
                    .with_label(this),
            ),
            FaultKind::NoSqrt => self.err(Diagnostic::error(
                span,
                "cannot take the square root of this unit",
            )),
            FaultKind::Prod => self.err(Diagnostic::error(span, "`prod` of a quantity with a unit is not supported (its unit would depend on the element count)")),
            _ => self.err(
                Diagnostic::error(*s, format!("the units of `{name}` do not fit"))
                    .with_label(this),
            ),
        }
        Err(())
    }

    fn instantiate(
        &mut self,
        outer: &mut Scope,
        m: &Arc<ModelDecl>,
        args: &[Arg],
        span: Span,
    ) -> R<Val> {
        let name = m.name.name.clone();
        if self.expanding.contains(&name) {
            self.err(
                Diagnostic::error(span, format!("component `{name}` instantiates itself"))
                    .with_secondary(m.name.span, "defined here"),
            );
            return Err(());
        }
        let mut bound: HashMap<String, (TVal, Span)> = HashMap::new();
        let mut failed = false;
        let mut keyword_seen = false;
        for (i, a) in args.iter().enumerate() {
            if a.name.is_some() {
                keyword_seen = true;
            } else if keyword_seen {
                self.err(
                    Diagnostic::error(
                        a.value.span,
                        "a positional input cannot follow a keyword input",
                    )
                    .with_label("positional input"),
                );
                failed = true;
                continue;
            }
            let pname = match &a.name {
                Some(id) => {
                    if !m.params.iter().any(|p| p.name.name == id.name) {
                        let mut d = Diagnostic::error(
                            id.span,
                            format!("component `{name}` has no input `{}`", id.name),
                        );
                        if let Some(s) =
                            closest(&id.name, m.params.iter().map(|p| p.name.name.as_str()))
                        {
                            d = d.with_hint(format!("did you mean `{s}`?"));
                        }
                        self.err(d);
                        failed = true;
                        continue;
                    }
                    id.name.clone()
                }
                None => match m.params.get(i) {
                    Some(p) => p.name.name.clone(),
                    None => {
                        self.err(Diagnostic::error(
                            a.value.span,
                            format!("too many inputs for component `{name}`"),
                        ));
                        failed = true;
                        continue;
                    }
                },
            };
            if bound.contains_key(&pname) {
                self.err(Diagnostic::error(
                    a.value.span,
                    format!("input `{pname}` of `{name}` is given twice"),
                ));
                failed = true;
                continue;
            }
            match self.tensor(outer, &a.value) {
                Ok(t) => {
                    bound.insert(pname, (t, a.value.span));
                }
                Err(()) => failed = true,
            }
        }
        if failed {
            return Err(());
        }
        let mut scope = Scope {
            defs: HashMap::new(),
            order: Vec::new(),
            lets: HashMap::new(),
            prefix: format!("{}{name}.", outer.prefix),
        };
        // Components see other components and modules of the top level, not its values.
        for (k, d) in &outer.defs {
            if matches!(d, Def::Model(_) | Def::Module(_)) {
                scope.defs.insert(k.clone(), d.clone());
            }
        }
        for p in &m.params {
            let (mut tv, aspan) = match bound.remove(&p.name.name) {
                Some(x) => x,
                None => match &p.default {
                    Some(e) => {
                        let mut tmp = Scope {
                            defs: scope.defs.clone(),
                            order: vec![],
                            lets: HashMap::new(),
                            prefix: scope.prefix.clone(),
                        };
                        match self.tensor(&mut tmp, e) {
                            Ok(t) => (t, e.span),
                            Err(()) => return Err(()),
                        }
                    }
                    None => {
                        self.err(
                            Diagnostic::error(
                                span,
                                format!("component `{name}` needs input `{}`", p.name.name),
                            )
                            .with_secondary(p.name.span, "declared here"),
                        );
                        return Err(());
                    }
                },
            };
            if let Some(u) = &p.unit {
                let unit = self.parse_unit(u)?;
                // A plain number is read as SI: it takes the declared unit's dimension.
                if tv.dim.is_dimensionless() {
                    tv.dim = unit.dim;
                }
                if unit.dim != tv.dim {
                    self.unit_mismatch(
                        aspan,
                        tv.dim,
                        u.span,
                        unit.dim,
                        &format!("input `{}` of `{name}` has the wrong unit", p.name.name),
                    );
                    return Err(());
                }
            }
            if let Some(d) = &p.dims
                && tv.shape != Shape::new(d)
            {
                self.err(
                    Diagnostic::error(
                        aspan,
                        format!(
                            "input `{}` of `{name}` must have shape {}, got {}",
                            p.name.name,
                            Shape::new(d),
                            tv.shape
                        ),
                    )
                    .with_secondary(p.name.span, "declared here"),
                );
                return Err(());
            }
            scope.order.push(p.name.name.clone());
            scope.defs.insert(p.name.name.clone(), Def::Input(tv));
        }
        for (k, b) in m.lets.iter().chain(&m.outputs).enumerate() {
            if scope.defs.contains_key(&b.name.name) {
                self.err(Diagnostic::error(
                    b.name.span,
                    format!("`{}` is defined twice in component `{name}`", b.name.name),
                ));
                return Err(());
            }
            scope.order.push(b.name.name.clone());
            scope
                .defs
                .insert(b.name.name.clone(), Def::Let(k, b.clone()));
        }
        self.expanding.push(name.clone());
        let mut outs = BTreeMap::new();
        let mut ok = true;
        for b in &m.outputs {
            match self.name_value(&mut scope, &b.name) {
                Ok(Val::T(tv)) => {
                    outs.insert(b.name.name.clone(), tv);
                }
                Ok(_) => {
                    self.err(Diagnostic::error(
                        b.value.span,
                        "a component output must be a tensor",
                    ));
                    ok = false;
                }
                Err(()) => ok = false,
            }
        }
        for b in &m.lets {
            let _ = self.name_value(&mut scope, &b.name);
        }
        self.expanding.pop();
        if ok {
            Ok(Val::Instance(name, outs))
        } else {
            Err(())
        }
    }
}

fn signature(info: &eel_runtime::OpInfo) -> String {
    let ins = match &info.inputs {
        Arity::Fixed(n) => n.join(", "),
        Arity::Variadic(_) => "x...".into(),
    };
    let attrs: Vec<String> = info
        .attrs
        .iter()
        .map(|a| match &a.default {
            Some(d) => format!("{} = {d}", a.name),
            None => a.name.to_string(),
        })
        .collect();
    if attrs.is_empty() {
        format!("signature: {}({ins})", info.name)
    } else {
        format!("signature: {}({ins}; {})", info.name, attrs.join(", "))
    }
}
