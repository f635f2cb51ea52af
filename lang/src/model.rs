//! A compiled `.eel` model: the runtime program plus what the language knows about its
//! inputs and outputs — design variables (bounds, scaling, units), parameters (values that
//! `--set` overrides), the objective, constraints and reports — and helpers to evaluate
//! it and its derivatives with respect to the design variables.

use crate::ast::Span;
use crate::diag::{Diagnostic, SourceMap};
use crate::units::{Dim, display_unit};
use eel_runtime::{EvalError, Evaluator, Mode, Program, Shape, Tensor};
use std::sync::Arc;

/// A design variable (a program input).
#[derive(Clone, Debug)]
pub struct DesignVar {
    /// Name.
    pub name: String,
    /// Shape.
    pub shape: Shape,
    /// Initial value in SI units.
    pub initial: Tensor,
    /// Lower bound in SI units (same shape), if given.
    pub lower: Option<Tensor>,
    /// Upper bound in SI units, if given.
    pub upper: Option<Tensor>,
    /// Scaling factor for the optimizer (scaled = value * scale).
    pub scale: f64,
    /// Physical dimension.
    pub dim: Dim,
    /// The unit the initial value was written in (`kPa` for `13.5 [kPa]`) and its scale
    /// to SI, when it has one of the design's dimension: results print in it.
    pub written: Option<(String, f64)>,
    /// Declaration.
    pub span: Span,
}

impl DesignVar {
    /// A value of this design (SI) in its written unit, with the unit's text (`[kPa]`);
    /// the SI unit when none was written.
    pub fn display(&self, value: &Tensor) -> (Tensor, String) {
        match &self.written {
            Some((text, scale)) if *scale != 1.0 || !self.dim.is_dimensionless() => {
                let mut v = value.clone();
                v.data_mut().iter_mut().for_each(|x| *x /= scale);
                (v, format!(" [{text}]"))
            }
            _ if self.dim.is_dimensionless() => (value.clone(), String::new()),
            _ => (value.clone(), format!(" [{}]", display_unit(self.dim))),
        }
    }
}

/// A parameter (a program input with a fixed value, overridable from the command line).
#[derive(Clone, Debug)]
pub struct ParamVar {
    /// Name.
    pub name: String,
    /// Shape.
    pub shape: Shape,
    /// Value in SI units.
    pub value: Tensor,
    /// Physical dimension.
    pub dim: Dim,
    /// Scale of the unit the value was written in (a bare number given with `--set` is
    /// read in that unit).
    pub written_scale: f64,
    /// Declaration.
    pub span: Span,
    /// For a parameter whose value is an expression of earlier parameters (`param b =
    /// 2 * a`): how to recompute it when one of them is set ([`Model::set_param`]).
    pub derived: Option<Derivation>,
    /// Whether [`Model::set_param`] set this parameter (a derived one then keeps the value
    /// it was given).
    pub set: bool,
}

/// How a derived parameter's value follows the parameters it is an expression of: a
/// program of the model's inputs (designs at their initial values, which it does not
/// depend on, and parameters) computing the value.
#[derive(Clone, Debug)]
pub struct Derivation {
    /// The program (one output).
    pub program: Arc<Program>,
    /// The source of each program input.
    pub inputs: Vec<DerivedFrom>,
}

/// Where an input of a [`Derivation`] comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DerivedFrom {
    /// Parameter `i` of the model.
    Param(usize),
    /// Design variable `i` (its initial value).
    Design(usize),
}

/// The objective.
#[derive(Clone, Debug)]
pub struct Objective {
    /// Program output index.
    pub output: usize,
    /// Whether it is maximized.
    pub maximize: bool,
    /// Scaling factor.
    pub scale: f64,
    /// Dimension.
    pub dim: Dim,
    /// `in [unit]`: the unit (text, scale to SI) its value is printed in.
    pub display: Option<(String, f64)>,
    /// Source text.
    pub label: String,
    /// Where.
    pub span: Span,
}

/// A constraint `lower <= g <= upper` (elementwise over g's shape).
#[derive(Clone, Debug)]
pub struct Constraint {
    /// Program output index of g.
    pub output: usize,
    /// Lower bound (SI), if any.
    pub lower: Option<f64>,
    /// Upper bound (SI), if any.
    pub upper: Option<f64>,
    /// An equality (lower == upper).
    pub equality: bool,
    /// Scaling factor.
    pub scale: f64,
    /// Dimension of g.
    pub dim: Dim,
    /// Source text of the constraint.
    pub label: String,
    /// Where.
    pub span: Span,
}

/// A reported value.
#[derive(Clone, Debug)]
pub struct Report {
    /// Program output index.
    pub output: usize,
    /// Source text.
    pub label: String,
    /// Dimension.
    pub dim: Dim,
    /// `in [unit]`: the unit (text, scale to SI) its value is printed in.
    pub display: Option<(String, f64)>,
}

/// A value (SI) as printed: in its `in [unit]` display unit if it has one (the value
/// divided by the unit's scale, the unit's text), else in the SI unit of its dimension.
pub fn shown(value: &Tensor, dim: Dim, display: Option<&(String, f64)>) -> (Tensor, String) {
    match display {
        Some((text, scale)) => {
            let mut v = value.clone();
            v.data_mut().iter_mut().for_each(|x| *x /= scale);
            (v, text.clone())
        }
        None => (value.clone(), display_unit(dim)),
    }
}

/// A compiled model.
#[derive(Clone, Debug)]
pub struct Model {
    /// The compiled program. Inputs: design variables, then parameters, in declaration
    /// order. Outputs: objective (if any), constraints, reports.
    pub program: Arc<Program>,
    /// The source files (for locations and diagnostics).
    pub sources: SourceMap,
    /// Design variables.
    pub designs: Vec<DesignVar>,
    /// Parameters.
    pub params: Vec<ParamVar>,
    /// The objective, if declared.
    pub objective: Option<Objective>,
    /// Constraints.
    pub constraints: Vec<Constraint>,
    /// Reports.
    pub reports: Vec<Report>,
    /// Warnings found while compiling.
    pub warnings: Vec<Diagnostic>,
    /// Graph nodes before optimization (for statistics).
    pub graph_nodes: usize,
    /// The source span of each node label, for runtime errors ([`Model::diagnose`]).
    pub located: std::collections::HashMap<String, Span>,
}

/// One evaluation: every output of the program.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Objective value (SI), if declared.
    pub objective: Option<f64>,
    /// Constraint values g (SI), one tensor per constraint.
    pub constraints: Vec<Tensor>,
    /// Reported values (SI).
    pub reports: Vec<Tensor>,
}

/// Derivatives of objective and constraints with respect to every design variable.
#[derive(Clone, Debug)]
pub struct Gradients {
    /// Values at this point.
    pub values: Evaluation,
    /// `d objective / d design[i]` (shape of design i).
    pub objective: Option<Vec<Tensor>>,
    /// Jacobian rows: for constraint c, `d g_c / d design[i]` with shape `g ++ design`.
    pub constraints: Vec<Vec<Tensor>>,
}

/// Errors when setting values or evaluating a model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// No parameter of this name.
    #[error("no parameter `{0}`{1}")]
    UnknownParam(String, String),
    /// No design variable of this name.
    #[error("no design variable `{0}`")]
    UnknownDesign(String),
    /// A value of the wrong shape.
    #[error("`{name}` has shape {expected}, got {got}")]
    Shape {
        /// Name.
        name: String,
        /// Expected shape.
        expected: Shape,
        /// Given shape.
        got: Shape,
    },
    /// The runtime failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
}

impl Model {
    /// The position of the design variable called `name`.
    pub fn design_index(&self, name: &str) -> Option<usize> {
        self.designs.iter().position(|d| d.name == name)
    }

    /// The initial design (SI), one tensor per design variable.
    pub fn initial_design(&self) -> Vec<Tensor> {
        self.designs.iter().map(|d| d.initial.clone()).collect()
    }

    /// Replaces a parameter's value (SI).
    pub fn set_param(&mut self, name: &str, value: Tensor) -> Result<(), ModelError> {
        let Some(p) = self.params.iter_mut().find(|p| p.name == name) else {
            let names: Vec<&str> = self.params.iter().map(|p| p.name.as_str()).collect();
            let hint = eel_runtime::registry::closest(name, names.into_iter())
                .map(|s| format!(" (did you mean `{s}`?)"))
                .unwrap_or_default();
            return Err(ModelError::UnknownParam(name.to_string(), hint));
        };
        let value = if value.shape() != &p.shape && value.numel() == 1 {
            Tensor::full(p.shape.clone(), value.data()[0])
        } else {
            value
        };
        if value.shape() != &p.shape {
            return Err(ModelError::Shape {
                name: name.to_string(),
                expected: p.shape.clone(),
                got: value.shape().clone(),
            });
        }
        p.value = value;
        p.set = true;
        self.rederive()
    }

    /// Recomputes the derived parameters that were not set themselves, in declaration
    /// order (so one derived from a derived one follows too).
    fn rederive(&mut self) -> Result<(), ModelError> {
        for k in 0..self.params.len() {
            let Some(d) = self.params[k]
                .derived
                .as_ref()
                .filter(|_| !self.params[k].set)
            else {
                continue;
            };
            let ins: Vec<&Tensor> = d
                .inputs
                .iter()
                .map(|s| match *s {
                    DerivedFrom::Param(j) => &self.params[j].value,
                    DerivedFrom::Design(j) => &self.designs[j].initial,
                })
                .collect();
            let out = d.program.evaluator().eval_refs(&ins)?;
            self.params[k].value = out.into_iter().next().unwrap_or_default();
        }
        Ok(())
    }

    /// Replaces a design variable's initial value (SI; the optimizers start there). A
    /// single number fills the design's shape. Bounds are not checked here (the
    /// optimizers clip a start into them; `eel::apply_set` refuses a value outside).
    pub fn set_design_start(&mut self, name: &str, value: Tensor) -> Result<(), ModelError> {
        let Some(d) = self.designs.iter_mut().find(|d| d.name == name) else {
            return Err(ModelError::UnknownDesign(name.to_string()));
        };
        let value = if value.shape() != &d.shape && value.numel() == 1 {
            Tensor::full(d.shape.clone(), value.data()[0])
        } else {
            value
        };
        if value.shape() != &d.shape {
            return Err(ModelError::Shape {
                name: name.to_string(),
                expected: d.shape.clone(),
                got: value.shape().clone(),
            });
        }
        d.initial = value;
        Ok(())
    }

    /// Program inputs for a design point: the design tensors followed by parameter values
    /// (copies; [`Model::input_refs`] borrows instead).
    pub fn inputs(&self, design: &[Tensor]) -> Vec<Tensor> {
        design
            .iter()
            .cloned()
            .chain(self.params.iter().map(|p| p.value.clone()))
            .collect()
    }

    /// [`Model::inputs`] by reference: the parameters are bound once, in the model, and
    /// borrowed by every evaluation (no copy of a parameter per call; the evaluator reads
    /// inputs in place and copies only what a derivative must keep).
    pub fn input_refs<'a>(&'a self, design: &'a [Tensor]) -> Vec<&'a Tensor> {
        design
            .iter()
            .chain(self.params.iter().map(|p| &p.value))
            .collect()
    }

    fn split(&self, out: Vec<Tensor>) -> Evaluation {
        let objective = self.objective.as_ref().and_then(|o| out[o.output].item());
        Evaluation {
            objective,
            constraints: self
                .constraints
                .iter()
                .map(|c| out[c.output].clone())
                .collect(),
            reports: self.reports.iter().map(|r| out[r.output].clone()).collect(),
        }
    }

    /// Evaluates at a design point.
    pub fn evaluate(
        &self,
        ev: &mut Evaluator,
        design: &[Tensor],
    ) -> Result<Evaluation, ModelError> {
        let out = ev.eval_refs(&self.input_refs(design))?;
        Ok(self.split(out))
    }

    /// Evaluates and differentiates objective and constraints with respect to all
    /// design variables (reverse or forward mode, whichever is cheaper).
    pub fn gradients(
        &self,
        ev: &mut Evaluator,
        design: &[Tensor],
        mode: Mode,
    ) -> Result<Gradients, ModelError> {
        let wrt: Vec<usize> = (0..self.designs.len()).collect();
        let of = self.problem_outputs();
        let inputs = self.input_refs(design);
        if of.is_empty() || wrt.is_empty() {
            let values = self.split(ev.eval_refs(&inputs)?);
            return Ok(Gradients {
                values,
                objective: self.objective.as_ref().map(|_| vec![]),
                constraints: vec![vec![]; self.constraints.len()],
            });
        }
        // The values come from the linearizing forward pass (one forward pass in all).
        let (out, jac) = ev.jacobian_values(&inputs, &wrt, &of, mode)?;
        let values = self.split(out);
        let mut blocks = jac.into_blocks().into_iter();
        let objective = self.objective.as_ref().map(|_| {
            let row = blocks.next().expect("the objective's row of blocks");
            row.into_iter()
                .zip(&self.designs)
                .map(|(b, d)| {
                    b.reshaped(d.shape.clone())
                        .expect("a scalar objective's gradient has the design's shape")
                })
                .collect()
        });
        let constraints = blocks.collect();
        Ok(Gradients {
            values,
            objective,
            constraints,
        })
    }

    /// Program outputs of the objective (if any) and the constraints, in that order.
    pub fn problem_outputs(&self) -> Vec<usize> {
        let mut of: Vec<usize> = self.objective.iter().map(|o| o.output).collect();
        of.extend(self.constraints.iter().map(|c| c.output));
        of
    }

    /// Checks the derivatives of objective and constraints with respect to every design
    /// variable at `design` (central differences, reverse against forward, dot-product
    /// test); `None` if there is nothing to differentiate.
    pub fn check_derivatives(
        &self,
        design: &[Tensor],
        opts: &eel_runtime::CheckOptions,
    ) -> Result<Option<eel_runtime::CheckReport>, EvalError> {
        let wrt: Vec<usize> = (0..self.designs.len()).collect();
        let of = self.problem_outputs();
        if wrt.is_empty() || of.is_empty() {
            return Ok(None);
        }
        eel_runtime::check_program(&self.program, &self.inputs(design), &wrt, &of, opts).map(Some)
    }

    /// Warnings for design variables without bounds (an optimizer needs them).
    pub fn missing_bounds(&self) -> Vec<Diagnostic> {
        self.designs
            .iter()
            .filter(|d| d.lower.is_none() || d.upper.is_none())
            .map(|d| {
                Diagnostic::error(
                    d.span,
                    format!("design variable `{}` has no bounds", d.name),
                )
                .with_label("declared here")
                .with_hint(format!(
                    "optimizers need bounds: `design {} = ... in [lower, upper]`",
                    d.name
                ))
            })
            .collect()
    }

    /// A runtime error (a failed solve, a bad mesh, a NaN with tracing) as a diagnostic
    /// at the call that raised it, when the error names a node of this model; `None`
    /// otherwise (render the error's text then).
    pub fn diagnose(&self, err: &EvalError) -> Option<Diagnostic> {
        let (loc, msg) = match err {
            EvalError::Op { source, location } => (location, source.to_string()),
            EvalError::NonFinite {
                op,
                location,
                output,
                index,
                value,
            } => (
                location,
                format!("{op} produced {value} in output {output} at element {index}"),
            ),
            _ => return None,
        };
        let span = *self.located.get(loc.0.as_ref()?)?;
        Some(
            Diagnostic::error(span, format!("evaluation failed: {msg}"))
                .with_label("this call failed"),
        )
    }

    /// The unit to print for a dimension.
    pub fn unit_text(dim: Dim) -> String {
        display_unit(dim)
    }
}
