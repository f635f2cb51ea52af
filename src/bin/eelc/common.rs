//! What the subcommands share: loading a model (compile, print its diagnostics and
//! warnings, apply `--set`), printing a failed evaluation at its call, and the text
//! formats of tensors and units.

use eel::lang::units::{Dim, display_unit};
use eel::{Model, Tensor, render};
use std::path::Path;

/// `println!` that ignores a closed stdout (`eelc run --json m.eel | head`).
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}
pub(crate) use out;

/// Compiles a file, printing diagnostics, and applies the `--set` settings; `None` means
/// bad input (exit 2).
pub fn load(file: &Path, sets: &[String]) -> Option<Model> {
    let mut model = match eel::compile_file(file) {
        Ok(m) => m,
        Err(e) => {
            eprint!("{}", render::render(&e.sources, &e.diagnostics));
            let n = e.diagnostics.iter().filter(|d| d.is_error()).count();
            eprintln!(
                "error: {} could not be compiled ({n} error{})",
                file.display(),
                if n == 1 { "" } else { "s" }
            );
            return None;
        }
    };
    if !model.warnings.is_empty() {
        eprint!("{}", render::render(&model.sources, &model.warnings));
    }
    for s in sets {
        if let Err(e) = eel::apply_set(&mut model, s) {
            eprintln!("error: {e}");
            return None;
        }
    }
    Some(model)
}

/// Prints a failed evaluation: as a source diagnostic at the failing call when the error
/// names one, else as text.
pub fn eval_failed(model: &Model, err: &(dyn std::error::Error + 'static)) {
    let eval = err
        .downcast_ref::<eel::lang::ModelError>()
        .and_then(|m| match m {
            eel::lang::ModelError::Eval(e) => Some(e),
            _ => None,
        })
        .or_else(|| err.downcast_ref::<eel::runtime::EvalError>());
    match eval.and_then(|e| model.diagnose(e)) {
        Some(d) => eprint!("{}", render::render(&model.sources, &[d])),
        None => eprintln!("error: evaluation failed: {err}"),
    }
}

/// ` [unit]` of a dimension; empty when dimensionless.
pub fn unit(d: Dim) -> String {
    if d.is_dimensionless() {
        String::new()
    } else {
        format!(" [{}]", display_unit(d))
    }
}

/// A tensor as text: a scalar with 10 digits, up to 12 elements with 6, else a summary.
pub fn fmt_tensor(t: &Tensor) -> String {
    match t.item() {
        Some(v) if t.shape().is_scalar() => format!("{v:.10e}"),
        _ if t.numel() <= 12 => format!(
            "{} {}",
            t.shape(),
            t.data()
                .iter()
                .map(|v| format!("{v:.6e}"))
                .collect::<Vec<_>>()
                .join(" ")
        ),
        _ => format!(
            "{} ({} values, max |x| {:.6e})",
            t.shape(),
            t.numel(),
            t.max_abs()
        ),
    }
}

/// A value in its display unit (`in [unit]`) or SI, as text: `1.2e0 [J/m]`.
pub fn shown_text(t: &Tensor, d: Dim, display: Option<&(String, f64)>) -> String {
    let (v, u) = eel::lang::model::shown(t, d, display);
    if u == "1" {
        fmt_tensor(&v)
    } else {
        format!("{} [{u}]", fmt_tensor(&v))
    }
}

/// The design variables as `name = value [unit]` (in their written units), one per
/// design.
pub fn design_lines(model: &Model, design: &[Tensor]) -> Vec<String> {
    model
        .designs
        .iter()
        .zip(design)
        .map(|(d, x)| {
            let (v, u) = d.display(x);
            format!("{} = {}{u}", d.name, fmt_tensor(&v))
        })
        .collect()
}
