//! Lowering of implicit states (`solve ... such that { ... } using method(...)`) and
//! rolled loops (`scan k in range(n) with x = x0 { ... }`). Each body is lowered into its
//! own graph, one level deeper than the expression that contains it; a value of an outer
//! level used inside becomes an input of the body ("captured"), and a per-step input
//! `f[k]` becomes a row of `f` fed to the body at each step. The compiled body is then one
//! runtime operator (`Implicit` or `Scan`) in the enclosing graph.

use super::{Def, LetState, Lowerer, R, Reported, Scope, TVal, Val};
use crate::ast::*;
use crate::diag::Diagnostic;
use crate::units::Dim;
use eel_runtime::ops::implicit::{
    BracketOptions, FixedPointOptions, Implicit, Method, NewtonOptions,
};
use eel_runtime::ops::scan::{Accumulate, BodyInput, Scan};
use eel_runtime::registry::closest;
use eel_runtime::{Attr, Attrs, Graph, Operator, Shape, Tensor, Value};
use std::collections::{BTreeMap, HashSet};
use std::sync::Arc;

/// What one input of a body graph is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    /// A state of the solve or a carried state of the loop.
    State(usize),
    /// A per-step input (row `k` of an outer tensor).
    Step(usize),
    /// A captured outer value (a parameter of the body).
    Capture(usize),
}

/// One body being lowered.
pub(super) struct Frame {
    /// The graph of the enclosing level, set aside while this body is lowered.
    below: Graph,
    /// Captured outer values and the body inputs standing for them.
    captures: Vec<(TVal, Value)>,
    /// Per-step sources (outer tensors with the step count as leading dimension) and the
    /// body inputs standing for their rows.
    per_step: Vec<(TVal, Value)>,
    /// The role of each body input, in creation order.
    roles: Vec<Role>,
    /// For a loop: its step variable and step count.
    scan: Option<(String, usize)>,
}

/// Names of the options each method accepts.
const NEWTON_OPTS: &[&str] = &["tol", "rtol", "max_iter", "line_search", "max_seconds"];
const GS_OPTS: &[&str] = &["tol", "rtol", "max_iter", "relax", "max_seconds"];
const BRACKET_OPTS: &[&str] = &["lo", "hi", "xtol", "tol", "max_iter", "max_seconds"];
const METHODS: &[&str] = &["newton", "gauss_seidel", "bracket"];

impl Lowerer<'_> {
    /// The current nesting level.
    fn level(&self) -> usize {
        self.frames.len()
    }

    /// The graph of level `l` (the current graph or one set aside).
    fn graph_at(&mut self, l: usize) -> &mut Graph {
        if l == self.frames.len() {
            &mut self.g
        } else {
            &mut self.frames[l].below
        }
    }

    /// The value `tv` as a value of the current graph: itself, a constant re-created here,
    /// or an input of this body standing for it.
    pub(super) fn lift(&mut self, tv: &TVal, span: Span) -> R<Value> {
        let cur = self.level();
        if tv.level == cur {
            return Ok(tv.v);
        }
        if tv.level > cur {
            self.err(Diagnostic::error(
                span,
                "a value of a `solve` or `scan` body is used outside it",
            ));
            return Err(Reported);
        }
        if let Some(k) = &tv.konst {
            return Ok(self.g.constant(k.clone()));
        }
        let f = self.frames.last_mut().expect("level > 0 has a frame");
        if let Some((_, v)) = f
            .captures
            .iter()
            .find(|(o, _)| o.level == tv.level && o.v == tv.v)
        {
            return Ok(*v);
        }
        let k = f.captures.len();
        match self.g.input(&format!("capture{k}"), tv.shape.clone()) {
            Ok(v) => {
                let f = self.frames.last_mut().expect("frame");
                f.captures.push((tv.clone(), v));
                f.roles.push(Role::Capture(k));
                Ok(v)
            }
            Err(e) => {
                self.graph_err(span, e);
                Err(Reported)
            }
        }
    }

    fn push_frame(&mut self, scan: Option<(String, usize)>) {
        let below = std::mem::take(&mut self.g);
        self.frames.push(Frame {
            below,
            captures: Vec::new(),
            per_step: Vec::new(),
            roles: Vec::new(),
            scan,
        });
    }

    /// Ends the current body: returns its graph and frame, restoring the enclosing graph.
    fn pop_frame(&mut self) -> (Graph, Frame) {
        let mut f = self.frames.pop().expect("a frame to pop");
        let body = std::mem::replace(&mut self.g, std::mem::take(&mut f.below));
        (body, f)
    }

    /// A body input for state `i`.
    fn state_input(&mut self, name: &str, i: usize, like: &TVal, span: Span) -> R<TVal> {
        match self.g.input(name, like.shape.clone()) {
            Ok(v) => {
                self.frames
                    .last_mut()
                    .expect("frame")
                    .roles
                    .push(Role::State(i));
                Ok(TVal {
                    v,
                    dim: like.dim,
                    shape: like.shape.clone(),
                    konst: None,
                    design_dep: false,
                    written_scale: like.written_scale,
                    level: self.level(),
                })
            }
            Err(e) => {
                self.graph_err(span, e);
                Err(Reported)
            }
        }
    }

    /// Initial values of states, broadcast to their declared dimensions.
    fn state_inits(&mut self, scope: &mut Scope, states: &[StateInit]) -> R<Vec<TVal>> {
        let mut out = Vec::new();
        let mut failed = false;
        let mut seen: HashSet<&str> = HashSet::new();
        for st in states {
            if !seen.insert(&st.name.name) {
                self.err(Diagnostic::error(
                    st.name.span,
                    format!("`{}` is declared twice", st.name.name),
                ));
                failed = true;
                continue;
            }
            let Ok(tv) = self.tensor(scope, &st.init) else {
                failed = true;
                continue;
            };
            let tv = match &st.dims {
                Some(d) if tv.shape != Shape::new(d) => {
                    if tv.shape.numel() != 1 {
                        self.err(
                            Diagnostic::error(
                                st.init.span,
                                format!(
                                    "`{}` is declared with shape {} but its initial value has shape {}",
                                    st.name.name,
                                    Shape::new(d),
                                    tv.shape
                                ),
                            )
                            .with_label("this value"),
                        );
                        failed = true;
                        continue;
                    }
                    let dim = tv.dim;
                    let attrs = Attrs::new()
                        .with("shape", Attr::Ints(d.iter().map(|&x| x as i64).collect()));
                    let Ok(s) = self.reshape_to_scalar(tv, st.init.span) else {
                        failed = true;
                        continue;
                    };
                    match self.node("broadcast_to", &attrs, &[&s], dim, st.init.span) {
                        Ok(t) => t,
                        Err(Reported) => {
                            failed = true;
                            continue;
                        }
                    }
                }
                _ => tv,
            };
            out.push(tv);
        }
        if failed { Err(Reported) } else { Ok(out) }
    }

    fn reshape_to_scalar(&mut self, tv: TVal, span: Span) -> R<TVal> {
        if tv.shape.rank() == 0 {
            return Ok(tv);
        }
        self.reshape_scalar(tv, span)
    }

    /// A scope for a body: the enclosing names, with the body's states and lets added.
    fn body_scope(
        &mut self,
        scope: &Scope,
        states: &[(String, TVal)],
        lets: &[Binding],
    ) -> R<Scope> {
        let mut inner = scope.clone();
        let mut failed = false;
        let mut own: HashSet<String> = states.iter().map(|(n, _)| n.clone()).collect();
        for (n, tv) in states {
            inner.defs.insert(n.clone(), Def::Input(tv.clone()));
        }
        for b in lets {
            if !own.insert(b.name.name.clone()) {
                self.err(Diagnostic::error(
                    b.name.span,
                    format!("`{}` is defined twice in this body", b.name.name),
                ));
                failed = true;
                continue;
            }
            let id = self.next_let;
            self.next_let += 1;
            inner
                .defs
                .insert(b.name.name.clone(), Def::Let(id, b.clone()));
            inner.lets.remove(&id);
        }
        // Lowered in order, at this level (so that `let fk = f[k]` is a per-step input of
        // this body even when it is used only inside a nested one).
        for b in lets {
            if let Some(Def::Let(id, _)) = inner.defs.get(&b.name.name).cloned()
                && !matches!(inner.lets.get(&id), Some(LetState::Done(_)))
                && self.name_value(&mut inner, &b.name).is_err()
            {
                failed = true;
            }
        }
        if failed { Err(Reported) } else { Ok(inner) }
    }

    /// Applies a runtime operator built here (not from the registry) to `ins`.
    fn apply_op(
        &mut self,
        op: Arc<dyn Operator>,
        ins: &[&TVal],
        dims: &[Dim],
        span: Span,
    ) -> R<Vec<TVal>> {
        self.locate(span);
        let vals: Vec<Value> = ins.iter().map(|t| self.lift(t, span)).collect::<R<_>>()?;
        let out = match self.g.apply(op, &vals) {
            Ok(o) => o,
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
            }
        };
        let mut r = Vec::new();
        for (v, d) in out.into_iter().zip(dims) {
            let shape = match self.g.shape(v) {
                Ok(s) => s.clone(),
                Err(e) => {
                    self.graph_err(span, e);
                    return Err(Reported);
                }
            };
            r.push(TVal {
                v,
                dim: *d,
                shape,
                konst: None,
                design_dep: ins.iter().any(|t| t.design_dep),
                written_scale: 1.0,
                level: self.level(),
            });
        }
        Ok(r)
    }

    /// Options of `using method(name = value, ...)` as numbers, checked against `known`.
    fn options(
        &mut self,
        scope: &mut Scope,
        u: &Using,
        known: &[&str],
    ) -> R<BTreeMap<String, (f64, Span)>> {
        let mut m = BTreeMap::new();
        let mut failed = false;
        for a in &u.args {
            let Some(name) = &a.name else {
                self.err(
                    Diagnostic::error(a.value.span, "options are written `name = value`")
                        .with_hint(format!("`{}` accepts: {}", u.method.name, known.join(", "))),
                );
                failed = true;
                continue;
            };
            if !known.contains(&name.name.as_str()) {
                let mut d = Diagnostic::error(
                    name.span,
                    format!("`{}` has no option `{}`", u.method.name, name.name),
                );
                d = match closest(&name.name, known.iter().copied()) {
                    Some(s) => d.with_hint(format!("did you mean `{s}`?")),
                    None => {
                        d.with_hint(format!("`{}` accepts: {}", u.method.name, known.join(", ")))
                    }
                };
                self.err(d);
                failed = true;
                continue;
            }
            let v = match &a.value.kind {
                ExprKind::Bool(b) => Ok(if *b { 1.0 } else { 0.0 }),
                _ => self.scalar_konst(scope, &a.value, &format!("option `{}`", name.name)),
            };
            match v {
                Ok(v) => {
                    m.insert(name.name.clone(), (v, a.value.span));
                }
                Err(Reported) => failed = true,
            }
        }
        if failed { Err(Reported) } else { Ok(m) }
    }

    fn count_opt(
        &mut self,
        opts: &BTreeMap<String, (f64, Span)>,
        name: &str,
        default: usize,
    ) -> R<usize> {
        match opts.get(name) {
            None => Ok(default),
            Some(&(v, _)) if v >= 1.0 && v.fract() == 0.0 && v < 1e9 => Ok(v as usize),
            Some(&(v, span)) => {
                self.err(Diagnostic::error(
                    span,
                    format!("`{name}` must be a positive integer, got {v}"),
                ));
                Err(Reported)
            }
        }
    }

    fn positive_opt(
        &mut self,
        opts: &BTreeMap<String, (f64, Span)>,
        name: &str,
        default: f64,
    ) -> R<f64> {
        match opts.get(name) {
            None => Ok(default),
            Some(&(v, _)) if v >= 0.0 && v.is_finite() => Ok(v),
            Some(&(v, span)) => {
                self.err(Diagnostic::error(
                    span,
                    format!("`{name}` must be a non-negative number, got {v}"),
                ));
                Err(Reported)
            }
        }
    }

    /// The `max_seconds` option: a positive number of seconds.
    fn seconds_opt(&mut self, opts: &BTreeMap<String, (f64, Span)>, default: f64) -> R<f64> {
        match opts.get("max_seconds") {
            None => Ok(default),
            Some(&(v, _)) if v > 0.0 => Ok(v),
            Some(&(v, span)) => {
                self.err(Diagnostic::error(
                    span,
                    format!("`max_seconds` must be a positive number of seconds, got {v}"),
                ));
                Err(Reported)
            }
        }
    }

    fn method(&mut self, scope: &mut Scope, u: Option<&Using>, n_states: usize) -> R<Method> {
        let Some(u) = u else {
            return Ok(Method::Newton(NewtonOptions::default()));
        };
        match u.method.name.as_str() {
            "newton" => {
                let o = self.options(scope, u, NEWTON_OPTS)?;
                let d = NewtonOptions::default();
                Ok(Method::Newton(NewtonOptions {
                    atol: self.positive_opt(&o, "tol", d.atol)?,
                    rtol: self.positive_opt(&o, "rtol", d.rtol)?,
                    max_iter: self.count_opt(&o, "max_iter", d.max_iter)?,
                    line_search: o.get("line_search").is_none_or(|v| v.0 != 0.0),
                    max_seconds: self.seconds_opt(&o, d.max_seconds)?,
                }))
            }
            "gauss_seidel" => {
                let o = self.options(scope, u, GS_OPTS)?;
                let d = FixedPointOptions::default();
                Ok(Method::GaussSeidel(FixedPointOptions {
                    atol: self.positive_opt(&o, "tol", d.atol)?,
                    rtol: self.positive_opt(&o, "rtol", d.rtol)?,
                    max_iter: self.count_opt(&o, "max_iter", d.max_iter)?,
                    relax: self.positive_opt(&o, "relax", d.relax)?,
                    max_seconds: self.seconds_opt(&o, d.max_seconds)?,
                }))
            }
            "bracket" => {
                let o = self.options(scope, u, BRACKET_OPTS)?;
                let d = BracketOptions::default();
                let (Some(lo), Some(hi)) = (o.get("lo"), o.get("hi")) else {
                    self.err(
                        Diagnostic::error(u.span, "`bracket` needs the ends of the bracket")
                            .with_hint("write `using bracket(lo = a, hi = b)`"),
                    );
                    return Err(Reported);
                };
                if n_states != 1 {
                    self.err(Diagnostic::error(
                        u.span,
                        "`bracket` solves for one scalar state",
                    ));
                    return Err(Reported);
                }
                Ok(Method::Bracket(BracketOptions {
                    lo: lo.0,
                    hi: hi.0,
                    xtol: self.positive_opt(&o, "xtol", d.xtol)?,
                    atol: self.positive_opt(&o, "tol", d.atol)?,
                    max_iter: self.count_opt(&o, "max_iter", d.max_iter)?,
                    max_seconds: self.seconds_opt(&o, d.max_seconds)?,
                }))
            }
            other => {
                let mut d =
                    Diagnostic::error(u.method.span, format!("unknown solve method `{other}`"));
                d = match closest(other, METHODS.iter().copied()) {
                    Some(s) => d.with_hint(format!("did you mean `{s}`?")),
                    None => d.with_hint(format!("the methods are {}", METHODS.join(", "))),
                };
                self.err(d);
                Err(Reported)
            }
        }
    }

    /// `solve x = x0, ... such that { lets; lhs == rhs; ... } using method(...)`.
    pub(super) fn solve_expr(&mut self, scope: &mut Scope, se: &SolveExpr, span: Span) -> R<Val> {
        let inits = self.state_inits(scope, &se.states)?;
        let n = se.states.len();
        if se.equations.len() != n {
            self.err(
                Diagnostic::error(
                    span,
                    format!(
                        "{} equation(s) for {n} unknown(s): a solve needs one equation per unknown",
                        se.equations.len()
                    ),
                )
                .with_hint("write one `lhs == rhs` per state"),
            );
            return Err(Reported);
        }
        let method = self.method(scope, se.using.as_ref(), n)?;
        // Pair equations with states: by name when every left-hand side is a distinct
        // state (needed by Gauss-Seidel), otherwise in order.
        let names: Vec<&str> = se.states.iter().map(|s| s.name.name.as_str()).collect();
        let by_name: Option<Vec<usize>> = {
            let mut idx = Vec::new();
            for eq in &se.equations {
                match &eq.lhs.kind {
                    ExprKind::Name(id) => match names.iter().position(|n| *n == id.name) {
                        Some(i) if !idx.contains(&i) => idx.push(i),
                        _ => break,
                    },
                    _ => break,
                }
            }
            (idx.len() == n).then_some(idx)
        };
        if matches!(method, Method::GaussSeidel(_)) && by_name.is_none() {
            self.err(
                Diagnostic::error(span, "Gauss-Seidel needs each equation in the form `state == expression`, one per state")
                    .with_hint("use `newton` for equations in other forms"),
            );
            return Err(Reported);
        }
        let order: Vec<usize> = by_name.clone().unwrap_or_else(|| (0..n).collect());
        self.push_frame(None);
        let r = self.solve_body(
            scope,
            se,
            &inits,
            &order,
            by_name.is_some() && matches!(method, Method::GaussSeidel(_)),
        );
        let (body, frame) = self.pop_frame();
        let updates = r?;
        let compile = |l: &mut Self, g: &Graph| match g.compile() {
            Ok(p) => Ok(p),
            Err(e) => {
                l.graph_err(span, e);
                Err(Reported)
            }
        };
        let res_prog = compile(self, &body)?;
        let upd_prog = match updates {
            Some(g) => Some(compile(self, &g)?),
            None => None,
        };
        let op = match Implicit::new("solve", res_prog, n, upd_prog, method) {
            Ok(op) => op,
            Err(e) => {
                self.err(Diagnostic::error(span, e.to_string()));
                return Err(Reported);
            }
        };
        let mut ins: Vec<&TVal> = inits.iter().collect();
        ins.extend(frame.captures.iter().map(|(t, _)| t));
        let dims: Vec<Dim> = inits.iter().map(|t| t.dim).collect();
        let outs = self.apply_op(Arc::new(op), &ins, &dims, span)?;
        if n == 1 {
            return Ok(Val::T(outs.into_iter().next().expect("one output")));
        }
        let fields = names.iter().map(|s| s.to_string()).zip(outs).collect();
        Ok(Val::Instance("solve".into(), fields))
    }

    /// Lowers the body of a solve into the current (fresh) graph: its outputs are the
    /// residuals in state order. With `gauss_seidel`, returns a copy of the graph (same
    /// inputs) whose outputs are the right-hand sides.
    fn solve_body(
        &mut self,
        scope: &Scope,
        se: &SolveExpr,
        inits: &[TVal],
        order: &[usize],
        gauss_seidel: bool,
    ) -> R<Option<Graph>> {
        let mut states = Vec::new();
        for (i, (st, init)) in se.states.iter().zip(inits).enumerate() {
            let tv = self.state_input(&st.name.name, i, init, st.name.span)?;
            states.push((st.name.name.clone(), tv));
        }
        let mut inner = self.body_scope(scope, &states, &se.lets)?;
        let n = states.len();
        let mut residuals: Vec<Option<TVal>> = vec![None; n];
        let mut rhs: Vec<Option<TVal>> = vec![None; n];
        let mut failed = false;
        for (eq, &i) in se.equations.iter().zip(order) {
            let a = self.tensor(&mut inner, &eq.lhs);
            let b = self.tensor(&mut inner, &eq.rhs);
            let r = self.binary(BinOp::Sub, &eq.lhs, a, &eq.rhs, b, eq.span);
            let Ok(r) = r else {
                failed = true;
                continue;
            };
            let st = &states[i].1;
            if r.shape != st.shape {
                self.err(
                    Diagnostic::error(
                        eq.span,
                        format!(
                            "this equation has shape {} but its unknown `{}` has shape {}",
                            r.shape, states[i].0, st.shape
                        ),
                    )
                    .with_label("the residual `lhs - rhs` must have the unknown's shape")
                    .with_secondary(se.states[i].name.span, "the unknown"),
                );
                failed = true;
                continue;
            }
            if gauss_seidel {
                match self.tensor(&mut inner, &eq.rhs) {
                    Ok(t) => rhs[i] = Some(t),
                    Err(Reported) => failed = true,
                }
            }
            residuals[i] = Some(r);
        }
        if failed {
            return Err(Reported);
        }
        let residuals: Vec<TVal> = residuals.into_iter().map(|r| r.expect("all set")).collect();
        let mut upd_graph = None;
        if gauss_seidel {
            let mut g = self.g.clone();
            for (i, t) in rhs.iter().enumerate() {
                let t = t.as_ref().expect("set");
                let v = self.lift(t, se.equations[0].span)?;
                if let Err(e) = g.output(&format!("g{i}"), v) {
                    self.graph_err(se.equations[0].span, e);
                    return Err(Reported);
                }
            }
            upd_graph = Some(g);
        }
        for (i, r) in residuals.iter().enumerate() {
            let v = self.lift(r, se.equations[0].span)?;
            if let Err(e) = self.g.output(&format!("r{i}"), v) {
                self.graph_err(se.equations[0].span, e);
                return Err(Reported);
            }
        }
        Ok(upd_graph)
    }

    /// `f[k, ...]` inside a loop whose step variable is `k`: row `k` of the outer tensor `f`
    /// as a per-step input. `None` when the index is not of that form.
    pub(super) fn step_index(
        &mut self,
        scope: &mut Scope,
        base: &Expr,
        items: &[IndexItem],
        span: Span,
    ) -> Option<R<TVal>> {
        let IndexItem::At(first) = items.first()? else {
            return None;
        };
        // Which loop's step variable does the first index mention?
        let mentions = |e: &Expr, var: &str| expr_mentions(e, var);
        let (d, var, steps) = self.frames.iter().enumerate().rev().find_map(|(d, f)| {
            f.scan
                .as_ref()
                .filter(|(v, _)| mentions(first, v))
                .map(|(v, n)| (d + 1, v.clone(), *n))
        })?;
        let is_var = matches!(&first.kind, ExprKind::Name(id) if id.name == var);
        if !is_var {
            let later = matches!(&first.kind, ExprKind::Binary(BinOp::Add, a, _) if matches!(&a.kind, ExprKind::Name(id) if id.name == var));
            let msg = if later {
                format!(
                    "the loop body reads a later step `{}` of `{}`",
                    self.text(first.span),
                    self.text(base.span)
                )
            } else {
                format!(
                    "the loop body reads step `{}` of `{}`",
                    self.text(first.span),
                    self.text(base.span)
                )
            };
            self.err(
                Diagnostic::error(first.span, msg)
                    .with_label(format!("a loop body reads only the current step `{var}`"))
                    .with_hint(
                        "carry earlier values in the loop state; later steps are not known yet",
                    ),
            );
            return Some(Err(Reported));
        }
        Some((|| {
            let src = self.tensor(scope, base)?;
            if src.level >= d {
                self.err(
                    Diagnostic::error(base.span, format!("`{}` is computed inside the loop, so it has no steps to index by `{var}`", self.text(base.span)))
                        .with_hint("per-step inputs are tensors defined outside the loop, with one row per step"),
                );
                return Err(Reported);
            }
            if src.shape.rank() == 0 || src.shape.dim(0) != steps {
                self.err(
                    Diagnostic::error(base.span, format!("a per-step input needs one row per step ({steps}), but `{}` has shape {}", self.text(base.span), src.shape))
                        .with_label("indexed by the step variable"),
                );
                return Err(Reported);
            }
            // The body input for row k, at the loop's level (reused if already made).
            let frame = &self.frames[d - 1];
            let existing = frame
                .per_step
                .iter()
                .find(|(t, _)| t.level == src.level && t.v == src.v && t.konst.is_none())
                .map(|(_, v)| *v);
            let row_shape = Shape::new(&src.shape.dims()[1..]);
            let v = match existing {
                Some(v) => v,
                None => {
                    let j = frame.per_step.len();
                    let v = match self
                        .graph_at(d)
                        .input(&format!("step{j}"), row_shape.clone())
                    {
                        Ok(v) => v,
                        Err(e) => {
                            self.graph_err(span, e);
                            return Err(Reported);
                        }
                    };
                    let f = &mut self.frames[d - 1];
                    f.per_step.push((src.clone(), v));
                    f.roles.push(Role::Step(j));
                    v
                }
            };
            let row = TVal {
                v,
                dim: src.dim,
                shape: row_shape,
                konst: None,
                design_dep: src.design_dep,
                written_scale: src.written_scale,
                level: d,
            };
            self.index(scope, row, &items[1..], span)
        })())
    }

    /// `scan k in range(n) with x = x0, ... { let ...; next x = ...; stack y = ... }`.
    pub(super) fn scan_expr(&mut self, scope: &mut Scope, se: &ScanExpr, span: Span) -> R<Val> {
        let steps = self.int_konst(scope, &se.steps, "the number of steps")?;
        if steps < 1 {
            self.err(Diagnostic::error(
                se.steps.span,
                format!("a loop needs at least one step, got {steps}"),
            ));
            return Err(Reported);
        }
        let steps = steps as usize;
        self.check_size(
            &Shape::new(&[steps]),
            se.steps.span,
            "the loop's step count",
        )?;
        let inits = self.state_inits(scope, &se.states)?;
        let every = match &se.using {
            None => None,
            Some(u) if u.method.name == "checkpoints" => {
                let o = self.options(scope, u, &["every"])?;
                Some(self.count_opt(&o, "every", 1)?)
            }
            Some(u) => {
                self.err(
                    Diagnostic::error(
                        u.method.span,
                        format!("unknown loop option `{}`", u.method.name),
                    )
                    .with_hint("write `using checkpoints(every = n)`"),
                );
                return Err(Reported);
            }
        };
        // The step index as a per-step input: 0, 1, ..., steps-1.
        let index = self.konst_value(
            Tensor::from_fn([steps], |t| t as f64),
            Dim::NONE,
            se.var.span,
            1.0,
        )?;
        self.push_frame(Some((se.var.name.clone(), steps)));
        let r = self.scan_body(scope, se, &inits, &index);
        let (body, frame) = self.pop_frame();
        let (names, dims, acc) = r?;
        let prog = match body.compile() {
            Ok(p) => p,
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
            }
        };
        let roles: Vec<BodyInput> = frame
            .roles
            .iter()
            .map(|r| match *r {
                Role::State(i) => BodyInput::Carry(i),
                Role::Step(j) => BodyInput::Step(j),
                Role::Capture(k) => BodyInput::Param(k),
            })
            .collect();
        let op = match Scan::new("scan", prog, roles, acc, steps, every) {
            Ok(op) => op,
            Err(e) => {
                self.err(Diagnostic::error(span, e.to_string()));
                return Err(Reported);
            }
        };
        let mut ins: Vec<&TVal> = inits.iter().collect();
        ins.extend(frame.per_step.iter().map(|(t, _)| t));
        ins.extend(frame.captures.iter().map(|(t, _)| t));
        let outs = self.apply_op(Arc::new(op), &ins, &dims, span)?;
        Ok(Val::Instance(
            "scan".into(),
            names.into_iter().zip(outs).collect(),
        ))
    }

    /// Lowers a loop body; returns the output names, units and accumulations.
    fn scan_body(
        &mut self,
        scope: &Scope,
        se: &ScanExpr,
        inits: &[TVal],
        index: &TVal,
    ) -> R<(Vec<String>, Vec<Dim>, Vec<Accumulate>)> {
        let mut states = Vec::new();
        for (i, (st, init)) in se.states.iter().zip(inits).enumerate() {
            if st.name.name == se.var.name {
                self.err(Diagnostic::error(
                    st.name.span,
                    format!("`{}` is the step variable of this loop", st.name.name),
                ));
                return Err(Reported);
            }
            let tv = self.state_input(&st.name.name, i, init, st.name.span)?;
            states.push((st.name.name.clone(), tv));
        }
        // The step variable itself.
        let kv = match self.g.input(&se.var.name, Shape::scalar()) {
            Ok(v) => v,
            Err(e) => {
                self.graph_err(se.var.span, e);
                return Err(Reported);
            }
        };
        {
            let f = self.frames.last_mut().expect("frame");
            let j = f.per_step.len();
            f.per_step.push((index.clone(), kv));
            f.roles.push(Role::Step(j));
        }
        let k = TVal {
            v: kv,
            dim: Dim::NONE,
            shape: Shape::scalar(),
            konst: None,
            design_dep: false,
            written_scale: 1.0,
            level: self.level(),
        };
        let mut with_k = states.clone();
        with_k.push((se.var.name.clone(), k));
        let mut inner = self.body_scope(scope, &with_k, &se.lets)?;
        let mut failed = false;
        // One `next` per carried state.
        let mut nexts: Vec<Option<TVal>> = vec![None; states.len()];
        for b in &se.nexts {
            let Some(i) = states.iter().position(|(n, _)| *n == b.name.name) else {
                let mut d = Diagnostic::error(
                    b.name.span,
                    format!("`{}` is not a state of this loop", b.name.name),
                )
                .with_label("`next` sets a carried state");
                if let Some(s) = closest(&b.name.name, states.iter().map(|(n, _)| n.as_str())) {
                    d = d.with_hint(format!("did you mean `{s}`?"));
                }
                self.err(d);
                failed = true;
                continue;
            };
            if nexts[i].is_some() {
                self.err(Diagnostic::error(
                    b.name.span,
                    format!("`next {}` is given twice", b.name.name),
                ));
                failed = true;
                continue;
            }
            let Ok(tv) = self.tensor(&mut inner, &b.value) else {
                failed = true;
                continue;
            };
            let st = &states[i].1;
            if tv.shape != st.shape {
                self.err(
                    Diagnostic::error(
                        b.value.span,
                        format!(
                            "the next value of `{}` has shape {} but the state has shape {}",
                            b.name.name, tv.shape, st.shape
                        ),
                    )
                    .with_secondary(se.states[i].name.span, "the state"),
                );
                failed = true;
                continue;
            }
            if tv.dim != st.dim {
                self.unit_mismatch(
                    b.value.span,
                    tv.dim,
                    se.states[i].init.span,
                    st.dim,
                    &format!(
                        "the next value of `{}` has a different unit from the state",
                        b.name.name
                    ),
                );
                failed = true;
                continue;
            }
            nexts[i] = Some(tv);
        }
        for (i, n) in nexts.iter().enumerate() {
            if n.is_none() && !failed {
                self.err(
                    Diagnostic::error(
                        se.states[i].name.span,
                        format!(
                            "the loop never sets the next value of `{}`",
                            se.states[i].name.name
                        ),
                    )
                    .with_hint(format!(
                        "add `next {} = ...` to the body",
                        se.states[i].name.name
                    )),
                );
                failed = true;
            }
        }
        let mut names: Vec<String> = states.iter().map(|(n, _)| n.clone()).collect();
        let mut dims: Vec<Dim> = states.iter().map(|(_, t)| t.dim).collect();
        let mut acc = Vec::new();
        let mut outs = Vec::new();
        for (kind, b) in &se.outs {
            if names.contains(&b.name.name) {
                self.err(Diagnostic::error(
                    b.name.span,
                    format!("`{}` is already an output of this loop", b.name.name),
                ));
                failed = true;
                continue;
            }
            match self.tensor(&mut inner, &b.value) {
                Ok(tv) => {
                    names.push(b.name.name.clone());
                    dims.push(tv.dim);
                    acc.push(match kind {
                        OutKind::Stack => Accumulate::Stack,
                        OutKind::Sum => Accumulate::Sum,
                        OutKind::Average => Accumulate::Mean,
                    });
                    outs.push((b.name.span, tv));
                }
                Err(Reported) => failed = true,
            }
        }
        if failed {
            return Err(Reported);
        }
        for (i, tv) in nexts.into_iter().enumerate() {
            let tv = tv.expect("checked");
            let v = self.lift(&tv, se.states[i].name.span)?;
            if let Err(e) = self.g.output(&format!("next{i}"), v) {
                self.graph_err(se.states[i].name.span, e);
                return Err(Reported);
            }
        }
        for (j, (sp, tv)) in outs.iter().enumerate() {
            let v = self.lift(tv, *sp)?;
            if let Err(e) = self.g.output(&format!("out{j}"), v) {
                self.graph_err(*sp, e);
                return Err(Reported);
            }
        }
        Ok((names, dims, acc))
    }
}

/// Whether `e` mentions the name `var` (an explicit stack: sums are long left spines).
fn expr_mentions(e: &Expr, var: &str) -> bool {
    let mut stack = vec![e];
    while let Some(e) = stack.pop() {
        match &e.kind {
            ExprKind::Name(id) if id.name == var => return true,
            ExprKind::Name(_) | ExprKind::Number(..) | ExprKind::Str(_) | ExprKind::Bool(_) => {}
            ExprKind::Array(es, _) => stack.extend(es),
            ExprKind::Field(b, _) | ExprKind::Neg(b) => stack.push(b),
            ExprKind::Call(f, args) => {
                stack.push(f);
                stack.extend(args.iter().map(|a| &a.value));
            }
            ExprKind::Index(b, items) => {
                stack.push(b);
                for it in items {
                    match it {
                        IndexItem::At(x) => stack.push(x),
                        IndexItem::Slice {
                            start, stop, step, ..
                        } => stack.extend([start, stop, step].into_iter().flatten()),
                    }
                }
            }
            ExprKind::Binary(_, a, b) | ExprKind::Compare(_, a, b) => {
                stack.push(a);
                stack.push(b);
            }
            ExprKind::If(c, a, b) => stack.extend([&**c, &**a, &**b]),
            ExprKind::Solve(_) | ExprKind::Scan(_) => {}
        }
    }
    false
}
