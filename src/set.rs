//! `NAME=VALUE` settings (`eelc run --set load=24`): override a parameter, or the start
//! point of a design variable, on a compiled [`Model`].
//!
//! VALUE is an `.eel` expression known at compile time: a number, an array, with or
//! without a unit (`25 [kPa]`, `[0.1, 0, 0, 0]`). A bare number is read in the unit the
//! parameter or design was written in (`pressure = 13.5 [kPa]`: `--set pressure=25` is
//! 25 kPa); a number with a unit must have the quantity's dimension. A single number fills
//! a shaped quantity. A design's start must lie within its bounds.
//!
//! ```
//! let mut model = eel::compile_str(
//!     "demo.eel",
//!     "param p = 2 [kN]\ndesign x = 1 [m] in [0, 3]\nminimize (x / 1 [m] - p / 1 [kN])^2",
//! )
//! .unwrap();
//! eel::apply_set(&mut model, "p=3").unwrap(); // 3 kN
//! eel::apply_set(&mut model, "x=250 [cm]").unwrap();
//! assert_eq!(model.params[0].value.item(), Some(3000.0));
//! assert_eq!(model.designs[0].initial.item(), Some(2.5));
//! let err = eel::apply_set(&mut model, "x=5").unwrap_err();
//! assert_eq!(
//!     err.to_string(),
//!     "`--set x=5`: `x` = 5 [m] is outside its bounds [0, 3] [m]"
//! );
//! ```

use crate::Model;
use eel_lang::units::display_unit;
use eel_runtime::Tensor;

/// Why a `NAME=VALUE` setting was refused. Every message starts with `` `--set
/// NAME=VALUE`: `` (the setting as given).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SetError {
    /// No `=` in the setting.
    #[error("`--set {setting}`: expected NAME=VALUE")]
    Syntax {
        /// The setting as given.
        setting: String,
    },
    /// No parameter or design variable of that name.
    #[error("`--set {setting}`: the model has no parameter or design variable `{name}`{}",
        .suggestion.as_ref().map(|s| format!(" (did you mean `{s}`?)")).unwrap_or_default())]
    Unknown {
        /// The setting as given.
        setting: String,
        /// The name.
        name: String,
        /// The closest parameter or design name, if one is close.
        suggestion: Option<String>,
    },
    /// The value is not a compile-time expression (the first diagnostic's message).
    #[error("`--set {setting}`: {message}")]
    BadValue {
        /// The setting as given.
        setting: String,
        /// What is wrong with it.
        message: String,
    },
    /// The value has another dimension.
    #[error("`--set {setting}`: `{name}` is in [{expected}], the value is in [{got}]")]
    Unit {
        /// The setting as given.
        setting: String,
        /// The name.
        name: String,
        /// The quantity's unit.
        expected: String,
        /// The value's unit.
        got: String,
    },
    /// The value has another shape (and is not a single number).
    #[error("`--set {setting}`: `{name}` has shape {expected:?}, got {got:?}")]
    Shape {
        /// The setting as given.
        setting: String,
        /// The name.
        name: String,
        /// The quantity's shape (dimensions).
        expected: Vec<usize>,
        /// The value's shape.
        got: Vec<usize>,
    },
    /// A design's start outside its bounds (values in the design's written unit).
    #[error(
        "`--set {setting}`: {what} = {value}{unit} is outside its bounds [{lower}, {upper}]{unit}"
    )]
    OutOfBounds {
        /// The setting as given.
        setting: String,
        /// The design variable.
        name: String,
        /// `` `width[2]` `` for an element of a shaped design, else `` `width` ``.
        what: String,
        /// The offending value.
        value: f64,
        /// Its lower bound.
        lower: f64,
        /// Its upper bound.
        upper: f64,
        /// The unit of the three numbers, as ` [kPa]` (empty when dimensionless).
        unit: String,
    },
}

/// Applies one `NAME=VALUE` setting to `model`: a parameter's value, or a design
/// variable's start point (its `initial`, where every optimizer starts; within its
/// bounds). Unknown names get a suggestion from the parameters and designs.
pub fn apply_set(model: &mut Model, setting: &str) -> Result<(), SetError> {
    let s = setting;
    let Some((name, value)) = s.split_once('=') else {
        return Err(SetError::Syntax {
            setting: s.to_string(),
        });
    };
    let (name, value) = (name.trim(), value.trim());
    // The quantity: its dimension and the scale a bare number is read in.
    let (dim, written, is_design) = if let Some(p) = model.params.iter().find(|p| p.name == name) {
        (p.dim, p.written_scale, false)
    } else if let Some(d) = model.designs.iter().find(|d| d.name == name) {
        (d.dim, d.written.as_ref().map_or(1.0, |w| w.1), true)
    } else {
        let names = model
            .params
            .iter()
            .map(|p| p.name.as_str())
            .chain(model.designs.iter().map(|d| d.name.as_str()));
        return Err(SetError::Unknown {
            setting: s.to_string(),
            name: name.to_string(),
            suggestion: eel_runtime::registry::closest(name, names).map(String::from),
        });
    };
    let bad = |message: String| SetError::BadValue {
        setting: s.to_string(),
        message,
    };
    let tiny = crate::compile_str("--set", &format!("report {value}")).map_err(|e| {
        bad(e
            .diagnostics
            .first()
            .map_or(String::new(), |d| d.message.clone()))
    })?;
    let r = &tiny.reports[0];
    let out = tiny
        .program
        .evaluator()
        .eval(&[])
        .map_err(|e| bad(e.to_string()))?;
    let mut v = out[r.output].clone();
    if r.dim.is_dimensionless() && !dim.is_dimensionless() {
        v.scale(written);
    } else if r.dim != dim {
        return Err(SetError::Unit {
            setting: s.to_string(),
            name: name.to_string(),
            expected: display_unit(dim),
            got: display_unit(r.dim),
        });
    }
    let shape_error = |e: eel_lang::ModelError| match e {
        eel_lang::ModelError::Shape { expected, got, .. } => SetError::Shape {
            setting: s.to_string(),
            name: name.to_string(),
            expected: expected.dims().to_vec(),
            got: got.dims().to_vec(),
        },
        e => bad(e.to_string()),
    };
    if !is_design {
        return model.set_param(name, v).map_err(shape_error);
    }
    let index = model.design_index(name).expect("found above");
    let old = model.designs[index].initial.clone();
    model.set_design_start(name, v).map_err(shape_error)?;
    let d = &model.designs[index];
    if let Some(err) = out_of_bounds(s, d) {
        model.designs[index].initial = old;
        return Err(err);
    }
    Ok(())
}

/// The first element of a design's start outside its bounds, as an error.
fn out_of_bounds(setting: &str, d: &eel_lang::model::DesignVar) -> Option<SetError> {
    let (lower, upper) = (d.lower.as_ref(), d.upper.as_ref());
    let x = d.initial.data();
    let k = (0..x.len()).find(|&k| {
        lower.is_some_and(|l| x[k] < l.data()[k]) || upper.is_some_and(|u| x[k] > u.data()[k])
    })?;
    let shown = |t: Option<&Tensor>, missing: f64| -> f64 {
        t.map_or(missing, |t| {
            let one = Tensor::scalar(t.data()[k]);
            d.display(&one).0.data()[0]
        })
    };
    let (value, unit) = d.display(&Tensor::scalar(x[k]));
    let what = if d.shape.is_scalar() {
        format!("`{}`", d.name)
    } else {
        // The element's index, row-major.
        let dims = d.shape.dims();
        let mut index = vec![0; dims.len()];
        let mut rest = k;
        for (i, &n) in dims.iter().enumerate().rev() {
            index[i] = rest % n.max(1);
            rest /= n.max(1);
        }
        let index: Vec<String> = index.iter().map(usize::to_string).collect();
        format!("`{}[{}]`", d.name, index.join(", "))
    };
    Some(SetError::OutOfBounds {
        setting: setting.to_string(),
        name: d.name.clone(),
        what,
        value: value.data()[0],
        lower: shown(lower, f64::NEG_INFINITY),
        upper: shown(upper, f64::INFINITY),
        unit,
    })
}
