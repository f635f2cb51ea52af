//! Lowering of expressions: values and constants, units of literals, array literals,
//! names and fields, graph nodes (with constant folding and record outputs), unary and
//! binary arithmetic with its unit algebra, and indexing.
use super::*;

impl Lowerer<'_> {
    // ------------------------------------------------------------- expressions

    pub(super) fn tensor(&mut self, scope: &mut Scope, e: &Expr) -> R<TVal> {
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
                Err(Reported)
            }
            Val::Instance(name, _) => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("this is a record of outputs of `{name}`; use one of them (`.name`)"),
                ));
                Err(Reported)
            }
            Val::Module(m) => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("`{m}` is a module; call one of its operators (`{m}.name(...)`)"),
                ));
                Err(Reported)
            }
        }
    }

    pub(super) fn konst_value(
        &mut self,
        t: Tensor,
        dim: Dim,
        _span: Span,
        written_scale: f64,
    ) -> R<TVal> {
        // A constant cannot fail: it needs no location (setting one per literal was a
        // large part of the time of a sum of a million numbers).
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

    pub(super) fn parse_unit(&mut self, u: &UnitLit) -> R<Unit> {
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
                Err(Reported)
            }
        }
    }

    /// Numbers of a (nested) array literal, in row-major order, with the shape.
    pub(super) fn array_numbers(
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
                // Plain numbers need no graph node (literals of 1e6 numbers stay linear).
                ExprKind::Number(v, None) => (vec![*v], Vec::new(), Dim::NONE),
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
                    return Err(Reported);
                }
                _ => {}
            }
            match dim {
                None => dim = Some((d, el.span)),
                Some((d0, s0)) if d0 != d => {
                    self.unit_mismatch(el.span, d, s0, d0, "array elements need the same unit");
                    return Err(Reported);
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
            return Err(Reported);
        }
        Ok((data, shape, dim.map_or(Dim::NONE, |d| d.0)))
    }

    /// Whether an array literal is made of numbers only (plain or with units, nested):
    /// it becomes a constant without a graph node per element. Any other array is built
    /// by [`Self::array_computed`].
    fn array_is_literal(elems: &[Expr]) -> bool {
        elems.iter().all(|el| match &el.kind {
            ExprKind::Number(..) | ExprKind::Array(_, Some(_)) => true,
            ExprKind::Array(sub, None) => Self::array_is_literal(sub),
            ExprKind::Neg(x) => matches!(x.kind, ExprKind::Number(..)),
            _ => false,
        })
    }

    /// An array literal with computed elements: its elements (of one shape and one
    /// unit) stacked along a new leading axis (`stack`, whose derivative is exact; an
    /// array whose elements all turn out constant folds to a constant).
    fn array_computed(&mut self, scope: &mut Scope, elems: &[Expr], span: Span) -> R<TVal> {
        let mut vals: Vec<TVal> = Vec::with_capacity(elems.len());
        for el in elems {
            let tv = match &el.kind {
                ExprKind::Array(sub, None) if !Self::array_is_literal(sub) => {
                    self.array_computed(scope, sub, el.span)?
                }
                _ => self.tensor(scope, el)?,
            };
            if let Some(first) = vals.first() {
                if first.shape != tv.shape {
                    self.err(
                        Diagnostic::error(
                            el.span,
                            format!(
                                "array elements differ in shape: {} vs {}",
                                first.shape, tv.shape
                            ),
                        )
                        .with_label("this element"),
                    );
                    return Err(Reported);
                }
                if first.dim != tv.dim {
                    self.unit_mismatch(
                        el.span,
                        tv.dim,
                        elems[0].span,
                        first.dim,
                        "array elements need the same unit",
                    );
                    return Err(Reported);
                }
            }
            vals.push(tv);
        }
        let dim = vals.first().map_or(Dim::NONE, |v| v.dim);
        let refs: Vec<&TVal> = vals.iter().collect();
        let attrs = Attrs::new().with("axis", Attr::Int(0));
        self.node("stack", &attrs, &refs, dim, span)
    }

    pub(super) fn value(&mut self, scope: &mut Scope, e: &Expr) -> R<Val> {
        // Nesting is bounded by the parser; the segment covers what it allows.
        stacker::maybe_grow(
            crate::parse::STACK_RED_ZONE,
            crate::parse::STACK_SEGMENT,
            || self.value_here(scope, e),
        )
    }

    fn value_here(&mut self, scope: &mut Scope, e: &Expr) -> R<Val> {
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
            ExprKind::Array(elems, None) if !Self::array_is_literal(elems) && !elems.is_empty() => {
                self.array_computed(scope, elems, e.span).map(Val::T)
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
                        return Err(Reported);
                    }
                    data.iter_mut().for_each(|x| *x = *x * u.scale + u.offset);
                    dim = u.dim;
                    ws = u.scale;
                }
                let t = match Tensor::new(shape, data) {
                    Ok(t) => t,
                    Err(err) => {
                        self.err(Diagnostic::error(e.span, err.to_string()));
                        return Err(Reported);
                    }
                };
                self.konst_value(t, dim, e.span, ws).map(Val::T)
            }
            ExprKind::Str(s) => Ok(Val::Str(s.clone(), e.span.file)),
            ExprKind::Bool(b) => Ok(Val::Bool(*b)),
            ExprKind::Name(id) => self.name_value(scope, id),
            ExprKind::Field(base, field) => {
                if let ExprKind::Name(id) = &base.kind
                    && let Some(Def::Module(m)) = scope.def(&id.name)
                {
                    let m = m.clone();
                    self.err(Diagnostic::error(
                        e.span,
                        format!("`{m}.{}` is an operator; call it with `(...)`", field.name),
                    ));
                    return Err(Reported);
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
                            Err(Reported)
                        }
                    },
                    _ => {
                        self.err(Diagnostic::error(
                            field.span,
                            format!("this value has no field `{}`", field.name),
                        ));
                        Err(Reported)
                    }
                }
            }
            ExprKind::Neg(x) => {
                let tv = self.tensor(scope, x)?;
                self.unary_node("neg", tv, e.span).map(Val::T)
            }
            ExprKind::Binary(..) => self.binary_chain(scope, e).map(Val::T),
            ExprKind::Compare(op, ea, eb) => {
                let (a, b) = (self.tensor(scope, ea), self.tensor(scope, eb));
                let (a, b) = (a?, b?);
                if a.dim != b.dim {
                    let msg = format!(
                        "cannot compare (`{}`) quantities of different units",
                        op.symbol()
                    );
                    self.unit_mismatch(ea.span, a.dim, eb.span, b.dim, &msg);
                    return Err(Reported);
                }
                self.node(op.op_name(), &Attrs::new(), &[&a, &b], Dim::NONE, e.span)
                    .map(Val::T)
            }
            ExprKind::If(ec, ea, eb) => {
                let c = self.tensor(scope, ec);
                let (a, b) = (self.tensor(scope, ea), self.tensor(scope, eb));
                let (c, a, b) = (c?, a?, b?);
                if !c.dim.is_dimensionless() {
                    self.err(
                        Diagnostic::error(ec.span, "the condition of `if` must be dimensionless")
                            .with_label(format!("this is [{}]", crate::units::display_unit(c.dim)))
                            .with_hint("compare it: `if x > 0 [m] then ...`"),
                    );
                    return Err(Reported);
                }
                if a.dim != b.dim {
                    self.unit_mismatch(
                        ea.span,
                        a.dim,
                        eb.span,
                        b.dim,
                        "the branches of `if` have different units",
                    );
                    return Err(Reported);
                }
                let dim = a.dim;
                self.node("where", &Attrs::new(), &[&c, &a, &b], dim, e.span)
                    .map(Val::T)
            }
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

    pub(super) fn fold(
        &mut self,
        op: &Arc<dyn eel_runtime::Operator>,
        ins: &[&TVal],
    ) -> Option<Tensor> {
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
    pub(super) fn node(
        &mut self,
        name: &str,
        attrs: &Attrs,
        ins: &[&TVal],
        dim: Dim,
        span: Span,
    ) -> R<TVal> {
        let op = match self.registry.build(name, attrs) {
            Ok(op) => op,
            Err(e) => {
                self.err(Diagnostic::error(span, e.to_string()).with_label("in this call"));
                return Err(Reported);
            }
        };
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
        // Constant operands: the result is folded into one constant, no node is added
        // (a sum of a million numbers is a million folds, not a million graph nodes).
        if !ins.is_empty()
            && let Some(ks) = ins
                .iter()
                .map(|t| t.konst.as_ref())
                .collect::<Option<Vec<_>>>()
        {
            let shapes: Vec<&Shape> = ks.iter().map(|t| t.shape()).collect();
            if let Ok(out) = op.output_shapes(&shapes)
                && out.len() == 1
            {
                self.check_size(&out[0], span, &format!("the result of `{name}`"))?;
                if let Some(k) = self.fold(&op, ins) {
                    self.warn_nonfinite(&k, ins, name, span);
                    let mut tv = self.konst_value(k, dim, span, written_scale)?;
                    tv.design_dep = ins.iter().any(|t| t.design_dep);
                    return Ok(tv);
                }
            }
        }
        self.locate(span);
        let vals: Vec<Value> = ins.iter().map(|t| self.lift(t, span)).collect::<R<_>>()?;
        let out = match self.g.apply(op.clone(), &vals) {
            Ok(o) => o,
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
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
            return Err(Reported);
        }
        let shape = match self.g.shape(out[0]) {
            Ok(s) => s.clone(),
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
            }
        };
        self.check_size(&shape, span, &format!("the result of `{name}`"))?;
        let konst = self.fold(&op, ins);
        if let Some(k) = &konst {
            self.warn_nonfinite(k, ins, name, span);
        }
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

    /// Warns at `span` when `name` of finite constants folded to NaN or infinity (the
    /// value's source: later uses only pass it on).
    fn warn_nonfinite(&mut self, k: &Tensor, ins: &[&TVal], name: &str, span: Span) {
        let finite = |t: &Tensor| t.data().iter().all(|v| v.is_finite());
        if let Some(x) = k.data().iter().find(|x| !x.is_finite())
            && ins.iter().all(|t| t.konst.as_ref().is_some_and(finite))
        {
            self.diags.push(
                Diagnostic::warning(
                    span,
                    format!(
                        "{} {x} (`{name}` of finite constants)",
                        crate::NONFINITE_CONSTANT
                    ),
                )
                .with_label(format!("{x} here")),
            );
        }
    }

    /// A node of a multi-output operator: its outputs as a record with the registered
    /// names (`sol.displacement`). Outputs are SI values without a declared unit.
    pub(super) fn record_node(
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
                return Err(Reported);
            }
        };
        let vals: Vec<Value> = ins.iter().map(|t| self.lift(t, span)).collect::<R<_>>()?;
        let out = match self.g.apply(op, &vals) {
            Ok(o) => o,
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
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
            return Err(Reported);
        }
        let mut fields = BTreeMap::new();
        for (i, (v, n)) in out.into_iter().zip(names).enumerate() {
            let shape = match self.g.shape(v) {
                Ok(s) => s.clone(),
                Err(e) => {
                    self.graph_err(span, e);
                    return Err(Reported);
                }
            };
            self.check_size(&shape, span, &format!("output `{n}` of `{name}`"))?;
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

    pub(super) fn unary_node(&mut self, name: &str, tv: TVal, span: Span) -> R<TVal> {
        let d = tv.dim;
        self.node(name, &Attrs::new(), &[&tv], d, span)
    }

    pub(super) fn binary_node(&mut self, name: &str, a: TVal, b: TVal, span: Span) -> R<TVal> {
        let dim = match name {
            "mul" => a.dim.mul(b.dim),
            "div" => a.dim.div(b.dim),
            _ => a.dim,
        };
        self.node(name, &Attrs::new(), &[&a, &b], dim, span)
    }

    /// A chain of binary operators: the left spine (`((a + b) + c) + ...`, as long as the
    /// expression is) is walked in a loop, each right operand lowered on its own, so a sum
    /// of a million terms does not recurse a million times.
    fn binary_chain(&mut self, scope: &mut Scope, e: &Expr) -> R<TVal> {
        let mut spine = Vec::new();
        let mut cur = e;
        while let ExprKind::Binary(op, a, b) = &cur.kind {
            spine.push((*op, &**a, &**b, cur.span));
            cur = a;
        }
        let mut acc = self.tensor(scope, cur);
        for (op, ea, eb, span) in spine.into_iter().rev() {
            let b = self.tensor(scope, eb);
            acc = self.binary(op, ea, acc, eb, b, span);
        }
        acc
    }

    /// `a op b` of lowered operands (`ea`, `eb` are their expressions, for messages).
    pub(super) fn binary(
        &mut self,
        op: BinOp,
        ea: &Expr,
        a: R<TVal>,
        eb: &Expr,
        b: R<TVal>,
        span: Span,
    ) -> R<TVal> {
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
                    return Err(Reported);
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
                    return Err(Reported);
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
                            return Err(Reported);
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
                            return Err(Reported);
                        }
                    }
                };
                // A constant exponent lowers to cheaper primitives with the same values
                // and derivatives: x^1 = x, x^2 = square, x^0.5 = sqrt, x^3 = square * x,
                // x^4 = square(square), x^-1 = 1 / x, x^-2 = 1 / square (`pow` computes
                // powf forward and powf and ln backward).
                let c = b
                    .konst
                    .as_ref()
                    .filter(|t| t.shape().is_scalar())
                    .and_then(|t| t.item());
                let none = Attrs::new();
                let mut r = match c {
                    Some(1.0) => a.clone(),
                    Some(2.0) => self.node("square", &none, &[&a], dim, span)?,
                    Some(0.5) => self.node("sqrt", &none, &[&a], dim, span)?,
                    Some(3.0) => {
                        let sq = self.node("square", &none, &[&a], dim, span)?;
                        self.node("mul", &none, &[&sq, &a], dim, span)?
                    }
                    Some(4.0) => {
                        let sq = self.node("square", &none, &[&a], dim, span)?;
                        self.node("square", &none, &[&sq], dim, span)?
                    }
                    Some(c) if c == -1.0 || c == -2.0 => {
                        let one = self.konst_value(Tensor::scalar(1.0), Dim::NONE, span, 1.0)?;
                        let den = if c == -1.0 {
                            a.clone()
                        } else {
                            self.node("square", &none, &[&a], dim.powi(-1), span)?
                        };
                        self.node("div", &none, &[&one, &den], dim, span)?
                    }
                    _ => self.node("pow", &none, &[&a, &b], dim, span)?,
                };
                r.dim = dim;
                Ok(r)
            }
        }
    }

    pub(super) fn int_konst(&mut self, scope: &mut Scope, e: &Expr, what: &str) -> R<i64> {
        let v = self.scalar_konst(scope, e, what)?;
        if v.fract() != 0.0 || !v.is_finite() || v.abs() > 9.0e15 {
            self.err(Diagnostic::error(
                e.span,
                format!("{what} must be an integer, got {v}"),
            ));
            return Err(Reported);
        }
        Ok(v as i64)
    }

    pub(super) fn index(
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
            return Err(Reported);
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
}
