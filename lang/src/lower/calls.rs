//! Lowering of calls: operator calls (positional inputs, keyword attributes, the
//! operator's declared units, record outputs) and component instantiation (inputs with
//! declared units and shapes, outputs as a record).
use super::*;

impl Lowerer<'_> {
    /// An attribute's value (numbers in SI) and the dimension it was written with, checked
    /// against the attribute's declared unit ([`eel_runtime::AttrUnit`]).
    pub(super) fn attr_with_unit(
        &mut self,
        scope: &mut Scope,
        e: &Expr,
        kind: AttrKind,
        name: &str,
        unit: eel_runtime::AttrUnit,
    ) -> R<(Attr, Dim)> {
        use eel_runtime::AttrUnit;
        match self.value(scope, e)? {
            Val::Str(s, file) if kind == AttrKind::Path => {
                Ok((Attr::Str(self.resolve(&s, file)), Dim::NONE))
            }
            Val::Str(s, _) => Ok((Attr::Str(s), Dim::NONE)),
            Val::Bool(b) => Ok((Attr::Bool(b), Dim::NONE)),
            Val::T(tv) => {
                let t = self.konst_of(&tv, e.span, &format!("the argument `{name}`"))?;
                let fits = match unit {
                    AttrUnit::None => tv.dim.is_dimensionless(),
                    AttrUnit::Is(d) => tv.dim.is_dimensionless() || tv.dim == d,
                    AttrUnit::Output => true,
                };
                if !fits {
                    let this = crate::units::display_unit(tv.dim);
                    let msg = match unit {
                        AttrUnit::Is(d) => format!(
                            "the configuration argument `{name}` is in [{}]",
                            crate::units::display_unit(d)
                        ),
                        _ => format!("the configuration argument `{name}` must be dimensionless"),
                    };
                    self.err(
                        Diagnostic::error(e.span, msg).with_label(format!("this is [{this}]")),
                    );
                    return Err(Reported);
                }
                let ints = || {
                    t.data()
                        .iter()
                        .all(|x| x.fract() == 0.0 && x.abs() < 9.0e15)
                };
                let attr = match kind {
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
                        return Err(Reported);
                    }
                };
                Ok((attr, tv.dim))
            }
            _ => {
                self.err(Diagnostic::error(
                    e.span,
                    format!("the argument `{name}` must be a value"),
                ));
                Err(Reported)
            }
        }
    }

    pub(super) fn call(&mut self, scope: &mut Scope, f: &Expr, args: &[Arg], span: Span) -> R<Val> {
        // What is called: a component, a module operator, or a builtin operator.
        let (name, fspan) = match &f.kind {
            ExprKind::Name(id) => {
                if let Some(Def::Model(m)) = scope.def(&id.name).cloned() {
                    return self.instantiate(scope, &m, args, span);
                }
                if scope.def(&id.name).is_some() {
                    self.err(Diagnostic::error(
                        id.span,
                        format!("`{}` is a value, not a function", id.name),
                    ));
                    return Err(Reported);
                }
                if id.name == "load" && self.registry.get("load").is_err() {
                    return self.load_call(scope, args, span);
                }
                (id.name.clone(), id.span)
            }
            ExprKind::Field(base, op) => match &base.kind {
                ExprKind::Name(m) if matches!(scope.def(&m.name), Some(Def::Module(_))) => {
                    (format!("{}.{}", m.name, op.name), f.span)
                }
                // A module whose `use` has a syntax error (already reported).
                ExprKind::Name(m)
                    if scope.def(&m.name).is_none() && self.broken.contains(&m.name) =>
                {
                    return Err(Reported);
                }
                _ => {
                    self.err(Diagnostic::error(
                        f.span,
                        "only operators and components can be called",
                    ));
                    return Err(Reported);
                }
            },
            _ => {
                self.err(Diagnostic::error(
                    f.span,
                    "only operators and components can be called",
                ));
                return Err(Reported);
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
                return Err(Reported);
            }
        };
        // Positional arguments fill tensor inputs first, then attributes in declared order.
        let n_inputs = info.inputs.max();
        let mut inputs: Vec<(TVal, Span)> = Vec::new();
        let mut attrs = Attrs::new();
        let mut positional_attr = 0;
        let mut failed = false;
        // Each attribute's name, declared unit, written dimension and span.
        let mut attr_dims: Vec<(&str, eel_runtime::AttrUnit, Dim, Span)> = Vec::new();
        // Tensor inputs given by name: (input position, value, name span).
        let mut named: Vec<(usize, (TVal, Span), Span)> = Vec::new();
        for a in args {
            // A name that is both an input and an attribute is the attribute (as before
            // inputs had names: `geometry.fit(points; points = ...)`).
            let input_named = a.name.as_ref().and_then(|id| {
                let attr = info.attrs.iter().any(|s| s.name == id.name);
                let k =
                    (0..n_inputs.unwrap_or(0)).position(|k| info.inputs.name(k) == Some(&id.name));
                k.filter(|_| !attr).map(|k| (k, id))
            });
            if let Some((k, id)) = input_named {
                if named.iter().any(|(j, _, _)| *j == k) {
                    self.err(Diagnostic::error(
                        id.span,
                        format!("input `{}` is given twice", id.name),
                    ));
                    failed = true;
                    continue;
                }
                match self.tensor(scope, &a.value) {
                    Ok(t) => named.push((k, (t, a.value.span), id.span)),
                    Err(Reported) => failed = true,
                }
                continue;
            }
            match &a.name {
                None => {
                    if n_inputs.is_none_or(|n| inputs.len() < n) {
                        match self.tensor(scope, &a.value) {
                            Ok(t) => inputs.push((t, a.value.span)),
                            Err(Reported) => failed = true,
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
                        let spec = spec.clone();
                        match self.attr_with_unit(scope, &a.value, spec.kind, spec.name, spec.unit)
                        {
                            Ok((v, d)) => {
                                attrs.set(spec.name, v);
                                attr_dims.push((spec.name, spec.unit, d, a.value.span));
                            }
                            Err(Reported) => failed = true,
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
                    let spec = spec.clone();
                    match self.attr_with_unit(scope, &a.value, spec.kind, spec.name, spec.unit) {
                        Ok((v, d)) => {
                            attrs.set(spec.name, v);
                            attr_dims.push((spec.name, spec.unit, d, a.value.span));
                        }
                        Err(Reported) => failed = true,
                    }
                }
            }
        }
        // Inputs by name go to their positions, after the positional ones and in order.
        named.sort_by_key(|(k, _, _)| *k);
        for (k, t, ns) in named {
            let n = info.inputs.name(k).unwrap_or("?");
            if k < inputs.len() {
                self.err(
                    Diagnostic::error(
                        ns,
                        format!("input `{n}` is given twice: by position and by name"),
                    )
                    .with_hint(signature(&info)),
                );
                failed = true;
            } else if k > inputs.len() {
                let missing = info.inputs.name(inputs.len()).unwrap_or("?");
                self.err(
                    Diagnostic::error(ns, format!("input `{missing}` is missing before `{n}`"))
                        .with_label(format!("`{n}` is input {} of `{name}`", k + 1))
                        .with_hint(signature(&info)),
                );
                failed = true;
            } else {
                inputs.push(t);
            }
        }
        if failed {
            return Err(Reported);
        }
        let min = info.inputs.min();
        if let Some(n) = n_inputs
            && (inputs.len() > n || inputs.len() < min)
        {
            let takes = if min == n {
                format!("{n}")
            } else {
                format!("{min} to {n}")
            };
            self.err(
                Diagnostic::error(
                    span,
                    format!("`{name}` takes {takes} input(s), {} given", inputs.len()),
                )
                .with_hint(signature(&info)),
            );
            return Err(Reported);
        }
        let refs: Vec<&TVal> = inputs.iter().map(|(t, _)| t).collect();
        let mut dims = self.call_units(&info, &inputs, &attrs, span)?;
        // Attributes whose unit the output takes (`full(value = 2 [m])`): they agree.
        let mut out_unit: Option<(&str, Dim, Span)> = None;
        for &(an, u, d, s) in &attr_dims {
            if u != eel_runtime::AttrUnit::Output || d.is_dimensionless() {
                continue;
            }
            match out_unit {
                Some((pn, pd, ps)) if pd != d => {
                    let what =
                        format!("the arguments `{pn}` and `{an}` of `{name}` need the same unit");
                    self.unit_mismatch(s, d, ps, pd, &what);
                    return Err(Reported);
                }
                _ => out_unit = Some((an, d, s)),
            }
        }
        if let (Some((_, d, _)), Some(first)) = (out_unit, dims.first_mut()) {
            *first = d;
        }
        if !info.outputs.is_empty() {
            return self.record_node(&name, &info.outputs, &dims, &attrs, &refs, span);
        }
        self.node(&name, &attrs, &refs, dims[0], span).map(Val::T)
    }

    /// The dimensions of a call's outputs by the operator's declared units
    /// ([`eel_runtime::Units`]); a call that breaks them is an error at the input.
    pub(super) fn call_units(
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
        let input_name = info
            .inputs
            .name(fault.input)
            .map(|n| format!("`{n}`"))
            .unwrap_or_else(|| format!("{}", fault.input + 1));
        let Some((t, s)) = inputs.get(fault.input) else {
            self.err(Diagnostic::error(
                span,
                format!("the units of `{name}` do not fit"),
            ));
            return Err(Reported);
        };
        let this = format!("this is [{}]", display_unit(t.dim));
        match fault.kind {
            FaultKind::Unlike(k) if k < inputs.len() => {
                let what = if matches!(info.units, eel_runtime::Units::Rule(_)) {
                    format!("the inputs of `{name}` need the same unit")
                } else {
                    format!(
                        "input {input_name} of `{name}` needs the unit of input {}",
                        info.inputs
                            .name(k)
                            .map_or(format!("{}", k + 1), |n| format!("`{n}`"))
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
        Err(Reported)
    }

    pub(super) fn instantiate(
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
            return Err(Reported);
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
                Err(Reported) => failed = true,
            }
        }
        if failed {
            return Err(Reported);
        }
        // Components see the top level's components, modules and constants, not its other
        // values.
        let globals = if outer.prefix.is_empty() {
            match &self.globals {
                Some(g) => g.clone(),
                None => {
                    let g: Arc<HashMap<String, Def>> = Arc::new(
                        outer
                            .defs
                            .iter()
                            .filter(|(_, d)| {
                                matches!(d, Def::Model(_) | Def::Module(_) | Def::Const(_))
                            })
                            .map(|(k, d)| (k.clone(), d.clone()))
                            .collect(),
                    );
                    self.globals = Some(g.clone());
                    g
                }
            }
        } else {
            outer.globals.clone()
        };
        let mut scope = Scope {
            defs: HashMap::new(),
            globals,
            order: Vec::new(),
            lets: HashMap::new(),
            prefix: format!("{}{name}.", outer.prefix),
        };
        for p in &m.params {
            let (mut tv, aspan) = match bound.remove(&p.name.name) {
                Some(x) => x,
                None => match &p.default {
                    Some(e) => {
                        let mut tmp = Scope {
                            defs: scope.defs.clone(),
                            globals: scope.globals.clone(),
                            order: vec![],
                            lets: HashMap::new(),
                            prefix: scope.prefix.clone(),
                        };
                        match self.tensor(&mut tmp, e) {
                            Ok(t) => (t, e.span),
                            Err(Reported) => return Err(Reported),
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
                        return Err(Reported);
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
                    return Err(Reported);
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
                return Err(Reported);
            }
            scope.order.push(p.name.name.clone());
            scope.defs.insert(p.name.name.clone(), Def::Input(tv));
        }
        for (k, b) in m.lets.iter().chain(&m.outputs).enumerate() {
            if scope.def(&b.name.name).is_some() {
                self.err(Diagnostic::error(
                    b.name.span,
                    format!("`{}` is defined twice in component `{name}`", b.name.name),
                ));
                return Err(Reported);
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
                Err(Reported) => ok = false,
            }
        }
        for b in &m.lets {
            let _ = self.name_value(&mut scope, &b.name);
        }
        self.record_scope(
            &scope,
            m.params
                .iter()
                .map(|p| &p.name)
                .chain(m.lets.iter().chain(&m.outputs).map(|b| &b.name))
                .map(|n| (n.span, n.name.clone())),
        );
        self.expanding.pop();
        if ok {
            Ok(Val::Instance(name, outs))
        } else {
            Err(Reported)
        }
    }
}

pub(super) fn signature(info: &eel_runtime::OpInfo) -> String {
    let ins = match &info.inputs {
        Arity::Variadic(_) => "x...".into(),
        a => a.text(),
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
