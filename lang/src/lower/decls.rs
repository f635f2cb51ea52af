//! Lowering of the declarations and the problem statement: design variables (bounds,
//! scales, written units), parameters, the objective and constraints (units of both
//! sides, two-sided bounds, a bare zero against any unit), display units (`in [unit]`)
//! and the unit-mismatch diagnostic they share.
use super::*;

impl Lowerer<'_> {
    pub(super) fn konst_of(&mut self, tv: &TVal, span: Span, what: &str) -> R<Tensor> {
        match &tv.konst {
            Some(t) => Ok(t.clone()),
            None => {
                self.err(
                    Diagnostic::error(span, format!("{what} must be known at compile time"))
                        .with_label("this depends on a design variable or parameter"),
                );
                Err(Reported)
            }
        }
    }

    pub(super) fn scalar_konst(&mut self, scope: &mut Scope, e: &Expr, what: &str) -> R<f64> {
        let tv = self.tensor(scope, e)?;
        let t = self.konst_of(&tv, e.span, what)?;
        if !tv.dim.is_dimensionless() {
            self.err(
                Diagnostic::error(e.span, format!("{what} must be dimensionless")).with_label(
                    format!("this has unit {}", crate::units::display_unit(tv.dim)),
                ),
            );
            return Err(Reported);
        }
        match t.item() {
            Some(v) => Ok(v),
            None => {
                self.err(
                    Diagnostic::error(e.span, format!("{what} must be a scalar"))
                        .with_label(format!("this has shape {}", t.shape())),
                );
                Err(Reported)
            }
        }
    }

    /// A `scale` factor: a finite, nonzero constant scalar.
    pub(super) fn scale_konst(&mut self, scope: &mut Scope, e: &Expr) -> R<f64> {
        let v = self.scalar_konst(scope, e, "a scale factor")?;
        if v == 0.0 || !v.is_finite() {
            self.err(
                Diagnostic::error(
                    e.span,
                    format!("a scale factor must be finite and nonzero, got {v}"),
                )
                .with_label("this scale"),
            );
            return Err(Reported);
        }
        Ok(v)
    }

    pub(super) fn declared_shape(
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
                self.check_size(&s, span, &format!("`{name}`"))?;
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
                    Err(Reported)
                }
            }
        }
    }

    pub(super) fn input_value(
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
                Err(Reported)
            }
        }
    }

    pub(super) fn design(&mut self, scope: &mut Scope, d: &Design) -> R<TVal> {
        let b = &d.binding;
        let init = self.tensor(scope, &b.value)?;
        let (shape, initial) = self.declared_shape(&b.dims, &init, b.value.span, &b.name.name)?;
        if let Some(x) = initial.data().iter().find(|x| !x.is_finite()) {
            self.err(
                Diagnostic::error(
                    b.value.span,
                    format!("the initial value of `{}` is {x}", b.name.name),
                )
                .with_label("not a finite number"),
            );
            return Err(Reported);
        }
        let bound = |l: &mut Self, scope: &mut Scope, e: &Expr| -> R<Tensor> {
            let tv = l.tensor(scope, e)?;
            let t = l.konst_of(&tv, e.span, "a bound")?;
            if let Some(x) = t.data().iter().find(|x| !x.is_finite()) {
                l.err(
                    Diagnostic::error(e.span, format!("a bound is {x}"))
                        .with_label("not a finite number")
                        .with_hint("leave the bounds out for an unbounded design variable"),
                );
                return Err(Reported);
            }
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
                return Err(Reported);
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
                Err(Reported)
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
                    return Err(Reported);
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
            Some(e) => self.scale_konst(scope, e)?,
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

    /// A `const`: its value must be known at compile time.
    pub(super) fn constant(&mut self, scope: &mut Scope, b: &Binding) -> R<TVal> {
        let tv = self.tensor(scope, &b.value)?;
        self.konst_of(&tv, b.value.span, "a `const`")?;
        Ok(tv)
    }

    pub(super) fn param(&mut self, scope: &mut Scope, p: &Binding) -> R<TVal> {
        let mut init = self.tensor(scope, &p.value)?;
        let mut derived = None;
        if init.konst.is_none() {
            let name = &p.name.name;
            if init.design_dep || init.level > 0 {
                self.err(
                    Diagnostic::error(
                        p.value.span,
                        format!("the value of `{name}` cannot depend on a design variable"),
                    )
                    .with_label("this depends on a design variable")
                    .with_hint(format!(
                        "a parameter may be an expression of constants and earlier \
                         parameters; a value that follows the design is a `let` \
                         (`let {name} = ...`)"
                    )),
                );
                return Err(Reported);
            }
            // An expression of earlier parameters: evaluated now, and again whenever one
            // of them is set (`Model::set_param`).
            let (d, value) = self.derivation(&init, p.value.span)?;
            init.konst = Some(value);
            derived = Some(d);
        }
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
            written_scale: if derived.is_some() {
                1.0
            } else {
                init.written_scale
            },
            span: p.span,
            derived,
            set: false,
        });
        Ok(tv)
    }

    /// The derivation of a parameter whose value `init` is an expression of earlier
    /// parameters, and its value at their current values.
    fn derivation(&mut self, init: &TVal, span: Span) -> R<(Derivation, Tensor)> {
        let program = match self.g.program_of(init.v) {
            Ok(p) => p,
            Err(e) => {
                self.graph_err(span, e);
                return Err(Reported);
            }
        };
        let mut inputs = Vec::new();
        let mut values = Vec::new();
        for (name, _) in program.inputs() {
            if let Some(j) = self.params.iter().position(|q| q.name == name) {
                inputs.push(DerivedFrom::Param(j));
                values.push(self.params[j].value.clone());
            } else if let Some(j) = self.designs.iter().position(|d| d.name == name) {
                inputs.push(DerivedFrom::Design(j));
                values.push(self.designs[j].initial.clone());
            } else {
                self.err(Diagnostic::error(
                    span,
                    format!("this parameter's value reads `{name}`, which is not yet defined"),
                ));
                return Err(Reported);
            }
        }
        let value = match program.evaluator().eval(&values) {
            Ok(mut out) => out.remove(0),
            Err(e) => {
                self.err(
                    Diagnostic::error(span, format!("this parameter's value fails: {e}"))
                        .with_label("evaluated from the parameters it reads"),
                );
                return Err(Reported);
            }
        };
        Ok((Derivation { program, inputs }, value))
    }

    pub(super) fn objective_item(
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
                Err(Reported) => return,
            }
        };
        let scale = match scale {
            Some(s) => match self.scale_konst(scope, s) {
                Ok(v) => v,
                Err(Reported) => return,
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

    pub(super) fn reshape_scalar(&mut self, tv: TVal, span: Span) -> R<TVal> {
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
                Err(Reported)
            }
        }
    }

    pub(super) fn constraint_item(
        &mut self,
        scope: &mut Scope,
        exprs: &[Expr],
        cmps: &[Cmp],
        scale: Option<&Expr>,
        span: Span,
    ) {
        let scale = match scale {
            Some(s) => match self.scale_konst(scope, s) {
                Ok(v) => v,
                Err(Reported) => return,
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

    pub(super) fn scalar_of(&mut self, t: Tensor, span: Span) -> R<f64> {
        match t.item() {
            Some(v) => Ok(v),
            None => {
                self.err(Diagnostic::error(
                    span,
                    format!("expected a scalar, this has shape {}", t.shape()),
                ));
                Err(Reported)
            }
        }
    }

    /// The unit of an `in [unit]` display: its text and scale to SI, checked against the
    /// value's dimension.
    pub(super) fn display_unit(
        &mut self,
        shown: Option<&UnitLit>,
        dim: Dim,
    ) -> R<Option<(String, f64)>> {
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
            return Err(Reported);
        }
        Ok(Some((u.text.trim().to_string(), unit.scale)))
    }

    pub(super) fn unit_mismatch(&mut self, a: Span, da: Dim, b: Span, db: Dim, msg: &str) {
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
}
