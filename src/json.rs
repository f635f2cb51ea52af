//! The JSON documents of `eelc run`, `grad`, `optimize`, `bench` and `ops --json`, as
//! typed serde structs (the schemas are in `docs/cli.md`). Build one from a model and
//! its results and print it with [`to_string_pretty`] (object keys in alphabetical
//! order, NaN and infinities as `null`).
//!
//! ```
//! let model = eel::compile_str("demo.eel", "design x = 1.5 [m] in [0, 3]\nminimize (x - 2 [m])^2").unwrap();
//! let mut ev = model.program.evaluator();
//! let e = model.evaluate(&mut ev, &model.initial_design()).unwrap();
//! let doc = eel::json::RunJson::new("demo.eel", &model, &model.initial_design(), &e);
//! let text = eel::json::to_string_pretty(&doc);
//! let v: serde_json::Value = serde_json::from_str(&text).unwrap();
//! assert_eq!(v["design"][0]["value"]["unit"], "m");
//! assert_eq!(v["objective"]["value"]["unit"], "m^2");
//! ```

use crate::Model;
use crate::optimize::{Outcome, StartOutcome};
use eel_lang::model::{Evaluation, Gradients, shown};
use eel_lang::units::{Dim, display_unit};
use eel_runtime::{Arity, Attr, CheckOptions, CheckReport, OpInfo, Tensor};
use serde::Serialize;

/// Pretty-printed JSON of `doc` with object keys in alphabetical order (as `eelc` prints).
pub fn to_string_pretty<T: Serialize>(doc: &T) -> String {
    // Through a `serde_json::Value`: its maps are ordered by key.
    serde_json::to_value(doc)
        .and_then(|v| serde_json::to_string_pretty(&v))
        .unwrap_or_default()
}

/// A tensor value: `{"shape", "unit", "value"}` (row-major elements).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TensorJson {
    /// Dimensions; `[]` for a scalar.
    pub shape: Vec<usize>,
    /// The unit (`"m^2"`, `"Pa"`); `"1"` if dimensionless.
    pub unit: String,
    /// All elements, row-major (a scalar is `[x]`).
    pub value: Vec<f64>,
}

impl TensorJson {
    /// A value in SI with the SI unit of `dim`.
    pub fn si(t: &Tensor, dim: Dim) -> Self {
        TensorJson {
            shape: t.dims().to_vec(),
            unit: if dim.is_dimensionless() {
                "1".to_string()
            } else {
                display_unit(dim)
            },
            value: t.data().to_vec(),
        }
    }

    /// A value in its display unit (`in [unit]`) when it has one, else SI.
    pub fn shown(t: &Tensor, dim: Dim, display: Option<&(String, f64)>) -> Self {
        let (v, unit) = shown(t, dim, display);
        TensorJson {
            shape: v.dims().to_vec(),
            unit,
            value: v.data().to_vec(),
        }
    }
}

/// `{"name", "value"}`: a design variable's value.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NamedJson {
    /// The design variable.
    pub name: String,
    /// Its value (SI).
    pub value: TensorJson,
}

/// `{"label", "value"}`: a report, or the objective of `optimize`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LabeledJson {
    /// The source text.
    pub label: String,
    /// The value.
    pub value: TensorJson,
}

/// The design variables' values (SI), in declaration order.
pub fn designs_json(model: &Model, design: &[Tensor]) -> Vec<NamedJson> {
    model
        .designs
        .iter()
        .zip(design)
        .map(|(d, x)| NamedJson {
            name: d.name.clone(),
            value: TensorJson::si(x, d.dim),
        })
        .collect()
}

/// `eelc run --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunJson {
    /// The FILE argument as given.
    pub model: String,
    /// The design evaluated.
    pub design: Vec<NamedJson>,
    /// The objective, if any.
    pub objective: Option<RunObjectiveJson>,
    /// Every constraint, in source order.
    pub constraints: Vec<RunConstraintJson>,
    /// Every report and top-level `output`, in source order.
    pub reports: Vec<LabeledJson>,
}

/// The objective of [`RunJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunObjectiveJson {
    /// The source text.
    pub label: String,
    /// `"minimize"` or `"maximize"`.
    pub sense: String,
    /// The value (in its display unit).
    pub value: TensorJson,
}

/// A constraint of [`RunJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunConstraintJson {
    /// The source text.
    pub label: String,
    /// `g`.
    pub value: TensorJson,
    /// SI lower bound of `g`.
    pub lower: Option<f64>,
    /// SI upper bound of `g`.
    pub upper: Option<f64>,
    /// Whether every element is within the bounds (relative slack 1e-9).
    pub satisfied: bool,
}

impl RunJson {
    /// The document for `model` evaluated (`e`) at `design`; `name` is the FILE argument.
    pub fn new(name: &str, model: &Model, design: &[Tensor], e: &Evaluation) -> Self {
        RunJson {
            model: name.to_string(),
            design: designs_json(model, design),
            objective: model.objective.as_ref().map(|o| RunObjectiveJson {
                label: o.label.clone(),
                sense: if o.maximize { "maximize" } else { "minimize" }.to_string(),
                value: TensorJson::shown(
                    &Tensor::scalar(e.objective.unwrap_or(f64::NAN)),
                    o.dim,
                    o.display.as_ref(),
                ),
            }),
            constraints: model
                .constraints
                .iter()
                .zip(&e.constraints)
                .map(|(c, g)| RunConstraintJson {
                    label: c.label.clone(),
                    value: TensorJson::si(g, c.dim),
                    lower: c.lower,
                    upper: c.upper,
                    satisfied: g.data().iter().all(|&x| {
                        c.lower.is_none_or(|l| x >= l - 1e-9 * l.abs().max(1.0))
                            && c.upper.is_none_or(|u| x <= u + 1e-9 * u.abs().max(1.0))
                    }),
                })
                .collect(),
            reports: model
                .reports
                .iter()
                .zip(&e.reports)
                .map(|(r, t)| LabeledJson {
                    label: r.label.clone(),
                    value: TensorJson::shown(t, r.dim, r.display.as_ref()),
                })
                .collect(),
        }
    }
}

/// `eelc grad --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GradJson {
    /// The FILE argument as given.
    pub model: String,
    /// The objective and its gradient, if any.
    pub objective: Option<GradObjectiveJson>,
    /// Every constraint and its Jacobian, in source order.
    pub constraints: Vec<GradConstraintJson>,
    /// The derivative check (`--check`), if it ran.
    pub check: Option<CheckJson>,
}

/// The derivative with respect to one design variable.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DerivativeJson {
    /// The design variable's name.
    pub design: String,
    /// Shape: the design's (objective) or `g.shape ++ design.shape` (constraint).
    pub value: TensorJson,
}

/// The objective of [`GradJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GradObjectiveJson {
    /// The source text.
    pub label: String,
    /// The value (in its display unit).
    pub value: TensorJson,
    /// One entry per design variable.
    pub gradient: Vec<DerivativeJson>,
}

/// A constraint of [`GradJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GradConstraintJson {
    /// The source text.
    pub label: String,
    /// `g`.
    pub value: TensorJson,
    /// One block per design variable.
    pub jacobian: Vec<DerivativeJson>,
}

/// The `check` object of [`GradJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckJson {
    /// Worst relative error against central differences.
    pub fd_error: f64,
    /// The absolute step of the worst entry's differences.
    pub fd_step: Option<f64>,
    /// The error at the base step when the step study changed it.
    pub fd_error_base_step: Option<f64>,
    /// Reverse against forward mode (`null` without forward mode).
    pub fwd_rev_error: Option<f64>,
    /// The dot-product test (`null` without forward mode).
    pub dot_error: Option<f64>,
    /// `--tol`.
    pub tolerance: f64,
    /// The base relative step.
    pub step: f64,
    /// Whether the step study ran (no `--step`).
    pub step_study: bool,
}

impl GradJson {
    /// The document for the derivatives `g`, with the check `report` run with tolerance
    /// `tol` and relative step `step` (`None`: the step study).
    pub fn new(
        name: &str,
        model: &Model,
        g: &Gradients,
        report: Option<&CheckReport>,
        tol: f64,
        step: Option<f64>,
    ) -> Self {
        let block = |i: usize, t: &Tensor, dim: Dim| DerivativeJson {
            design: model.designs[i].name.clone(),
            value: TensorJson::si(t, dim.div(model.designs[i].dim)),
        };
        GradJson {
            model: name.to_string(),
            objective: model
                .objective
                .as_ref()
                .zip(g.objective.as_ref())
                .map(|(o, gr)| GradObjectiveJson {
                    label: o.label.clone(),
                    value: TensorJson::shown(
                        &Tensor::scalar(g.values.objective.unwrap_or(f64::NAN)),
                        o.dim,
                        o.display.as_ref(),
                    ),
                    gradient: gr
                        .iter()
                        .enumerate()
                        .map(|(i, t)| block(i, t, o.dim))
                        .collect(),
                }),
            constraints: model
                .constraints
                .iter()
                .zip(&g.constraints)
                .zip(&g.values.constraints)
                .map(|((c, rows), val)| GradConstraintJson {
                    label: c.label.clone(),
                    value: TensorJson::si(val, c.dim),
                    jacobian: rows
                        .iter()
                        .enumerate()
                        .map(|(i, t)| block(i, t, c.dim))
                        .collect(),
                })
                .collect(),
            check: report.map(|r| CheckJson {
                fd_error: r.fd_error,
                fd_step: r.fd_step,
                fd_error_base_step: r.fd_error_base,
                fwd_rev_error: r.fwd_rev_error,
                dot_error: r.dot_error,
                tolerance: tol,
                step: step.unwrap_or(CheckOptions::default().step),
                step_study: step.is_none(),
            }),
        }
    }
}

/// `eelc optimize --json` (one start).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OptimizeJson {
    /// The FILE argument as given.
    pub model: String,
    /// `"sqp"` or `"slsqp"`.
    pub optimizer: String,
    /// The status (`"converged"`, `"iteration limit"`, ...).
    pub status: String,
    /// Iterations.
    pub iterations: usize,
    /// Model evaluations.
    pub evaluations: usize,
    /// Failed evaluations.
    pub failed_evaluations: usize,
    /// The objective at the result (in its display unit).
    pub objective: Option<LabeledJson>,
    /// The design at the result (SI).
    pub design: Vec<NamedJson>,
    /// The constraints at the result; `null` when the model fails there.
    pub constraints: Option<Vec<OptimizeConstraintJson>>,
    /// Largest constraint or bound violation.
    pub feasibility: f64,
    /// KKT residual.
    pub optimality: f64,
}

/// A constraint of [`OptimizeJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OptimizeConstraintJson {
    /// The source text.
    pub label: String,
    /// `g`.
    pub value: TensorJson,
    /// SI lower bound of `g`.
    pub lower: Option<f64>,
    /// SI upper bound of `g`.
    pub upper: Option<f64>,
}

impl OptimizeJson {
    /// The document of start `s` of an optimization of `model` with `optimizer`.
    pub fn new(name: &str, model: &Model, optimizer: &str, s: &StartOutcome) -> Self {
        let r = &s.result;
        OptimizeJson {
            model: name.to_string(),
            optimizer: optimizer.to_string(),
            status: r.status.to_string(),
            iterations: r.iterations,
            evaluations: r.evaluations,
            failed_evaluations: r.failed_evaluations,
            objective: model.objective.as_ref().map(|o| LabeledJson {
                label: o.label.clone(),
                value: TensorJson::shown(&Tensor::scalar(s.objective()), o.dim, o.display.as_ref()),
            }),
            design: designs_json(model, &s.design),
            constraints: s.evaluation.as_ref().ok().map(|v| {
                model
                    .constraints
                    .iter()
                    .zip(&v.constraints)
                    .map(|(c, g)| OptimizeConstraintJson {
                        label: c.label.clone(),
                        value: TensorJson::si(g, c.dim),
                        lower: c.lower,
                        upper: c.upper,
                    })
                    .collect()
            }),
            feasibility: r.feasibility,
            optimality: r.optimality,
        }
    }
}

/// `eelc optimize --starts N --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MultiStartJson {
    /// The FILE argument as given.
    pub model: String,
    /// `"sqp"` or `"slsqp"`.
    pub optimizer: String,
    /// Every start, in order.
    pub starts: Vec<StartJson>,
    /// How many converged.
    pub converged: usize,
    /// The best converged start.
    pub best: Option<usize>,
    /// Its design (SI).
    pub best_design: Option<Vec<NamedJson>>,
    /// Its objective (model units).
    pub best_objective: Option<f64>,
}

/// One start of [`MultiStartJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StartJson {
    /// Its number.
    pub start: usize,
    /// The starting design numbers (SI, flattened).
    pub start_point: Vec<f64>,
    /// The status.
    pub status: String,
    /// The objective at its result (model units; `null` when the model fails there).
    pub objective: f64,
    /// The optimizer's scaled objective.
    pub f_scaled: f64,
    /// Iterations.
    pub iterations: usize,
    /// Model evaluations.
    pub evaluations: usize,
    /// KKT residual.
    pub optimality: f64,
    /// Largest violation.
    pub feasibility: f64,
    /// The final design numbers (SI, flattened).
    pub design: Vec<f64>,
}

impl MultiStartJson {
    /// The document of a multi-start optimization `o` of `model`.
    pub fn new(name: &str, model: &Model, o: &Outcome) -> Self {
        MultiStartJson {
            model: name.to_string(),
            optimizer: o.optimizer.name().to_string(),
            starts: o
                .starts
                .iter()
                .map(|s| StartJson {
                    start: s.start,
                    start_point: s.start_point.clone(),
                    status: s.result.status.to_string(),
                    objective: s.objective(),
                    f_scaled: s.result.f,
                    iterations: s.result.iterations,
                    evaluations: s.result.evaluations,
                    optimality: s.result.optimality,
                    feasibility: s.result.feasibility,
                    design: s.design_flat(),
                })
                .collect(),
            converged: o.converged(),
            best: o.best,
            best_design: o.best().map(|b| designs_json(model, &b.design)),
            best_objective: o.best().map(StartOutcome::objective),
        }
    }
}

/// `eelc bench --json` (seconds).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchJson {
    /// The FILE argument as given.
    pub model: String,
    /// rayon's thread count.
    pub threads: usize,
    /// Timed repetitions.
    pub repeat: usize,
    /// Untimed warm-up evaluation-and-gradient pairs before them.
    pub warmups: usize,
    /// Compile time.
    pub compile_seconds: f64,
    /// Median evaluation time.
    pub evaluation_seconds: f64,
    /// Median gradient time.
    pub gradient_seconds: f64,
    /// `gradient_seconds / evaluation_seconds`.
    pub ratio: f64,
    /// Every timed evaluation.
    pub evaluations: Vec<f64>,
    /// Every timed gradient.
    pub gradients: Vec<f64>,
}

/// An operator of `eelc ops --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OpJson {
    /// Registry name.
    pub name: String,
    /// One line.
    pub summary: String,
    /// The tensor inputs.
    pub inputs: OpInputsJson,
    /// The attributes, in declared order.
    pub attributes: Vec<AttrJson>,
}

/// The inputs of [`OpJson`]: `{"names": [...]}`, `{"variadic": true, "min": N}` or
/// `{"names": [...], "required": N}`.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum OpInputsJson {
    /// A fixed list.
    Fixed {
        /// The input names.
        names: Vec<String>,
    },
    /// A variadic list.
    Variadic {
        /// Always true.
        variadic: bool,
        /// At least this many.
        min: usize,
    },
    /// A list whose trailing inputs may be left out.
    Optional {
        /// The input names.
        names: Vec<String>,
        /// How many of them must be given.
        required: usize,
    },
}

/// An attribute of [`OpJson`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AttrJson {
    /// Name.
    pub name: String,
    /// Kind (`integer`, `list of numbers`, ...).
    pub kind: String,
    /// The default written as text; `null` for a required attribute.
    pub default: Option<String>,
}

impl OpJson {
    /// The document of one registered operator.
    pub fn new(op: &OpInfo) -> Self {
        OpJson {
            name: op.name.clone(),
            summary: op.summary.clone(),
            inputs: match &op.inputs {
                Arity::Fixed(names) => OpInputsJson::Fixed {
                    names: names.iter().map(|n| n.to_string()).collect(),
                },
                Arity::Variadic(min) => OpInputsJson::Variadic {
                    variadic: true,
                    min: *min,
                },
                Arity::Optional { names, required } => OpInputsJson::Optional {
                    names: names.iter().map(|n| n.to_string()).collect(),
                    required: *required,
                },
            },
            attributes: op
                .attrs
                .iter()
                .map(|a| AttrJson {
                    name: a.name.to_string(),
                    kind: a.kind.to_string(),
                    default: a.default.as_ref().map(attr_text),
                })
                .collect(),
        }
    }
}

/// An attribute value written as `.eel` text (`0`, `10.0`, `1e-6`, `false`, `[]`).
pub fn attr_text(a: &Attr) -> String {
    match a {
        Attr::Int(i) => i.to_string(),
        Attr::Float(x) => format!("{x:?}"),
        Attr::Bool(b) => b.to_string(),
        Attr::Str(s) => format!("{s:?}"),
        Attr::Ints(v) => format!("{v:?}"),
        Attr::Floats(v) => format!("{v:?}"),
    }
}
