//! The primitive operators, one family per file, each with its equations in its docs and
//! its derivative checks next to it. [`register_primitives`] puts them all in a registry.

pub mod binary;
pub(crate) mod broadcast;
pub mod call;
pub mod concat;
pub mod conditional;
pub mod cross;
pub mod cumsum;
pub mod fill;
pub mod fused;
pub mod gather;
pub mod implicit;
pub mod matmul;
pub mod reduce;
pub mod reshape;
pub mod scan;
pub mod select;
pub mod slice;
pub mod solve;
pub mod transpose;
pub mod unary;

use crate::registry::Registry;
use crate::units::{UnitRule, Units};

impl Registry {
    /// A registry holding the runtime's primitive operators (defined here, beside them,
    /// so the registry itself depends on no operator).
    pub fn with_primitives() -> Self {
        let mut r = Registry::new();
        register_primitives(&mut r);
        r
    }
}

/// Registers every primitive operator.
pub fn register_primitives(r: &mut Registry) {
    binary::register(r);
    concat::register(r);
    conditional::register(r);
    cross::register(r);
    cumsum::register(r);
    fill::register(r);
    gather::register(r);
    matmul::register(r);
    reduce::register(r);
    reshape::register(r);
    select::register(r);
    slice::register(r);
    solve::register(r);
    transpose::register(r);
    unary::register(r);
    for info in r.iter_mut() {
        if let Some(rule) = unit_rule(&info.name) {
            info.units = Units::Rule(rule);
        }
    }
}

/// The unit rule of each primitive (docs/language.md, "Units": the table of rules).
fn unit_rule(name: &str) -> Option<UnitRule> {
    use UnitRule::*;
    Some(match name {
        "sin" | "cos" | "tan" | "asin" | "acos" | "atan" | "sinh" | "cosh" | "tanh" | "exp"
        | "log" => Dimensionless,
        "add" | "sub" | "min" | "max" | "smooth_min" | "smooth_max" | "concat" | "stack"
        | "select" => Same,
        "neg" | "abs" | "smooth_abs" | "sum" | "mean" | "norm" | "max_reduce" | "min_reduce"
        | "smooth_max_reduce" | "smooth_min_reduce" | "cumsum" | "transpose" | "reshape"
        | "broadcast_to" | "slice" | "index" | "gather" | "scatter" | "scale" => Keep,
        "atan2" => SameToNone,
        "mul" | "matmul" | "dot" | "outer" | "cross" => Product,
        "div" => Quotient,
        "pow" => Dimensionless,
        "solve" => SolveDiv,
        "sqrt" => Sqrt,
        "square" => Square,
        "zeros" | "ones" | "full" | "eye" | "linspace" => Nullary,
        "prod" => ProdRule,
        _ => return None,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use crate::check::{CheckOptions, check_operator};
    use crate::operator::Operator;
    use crate::tensor::Tensor;
    use std::sync::Arc;

    /// Tolerance against central differences (h = 1e-6 max(|x|, 1)).
    pub(crate) const FD_TOL: f64 = 1e-6;
    /// Tolerance of reverse against forward mode and of the dot-product test.
    pub(crate) const AD_TOL: f64 = 1e-12;

    /// Checks an operator's derivatives in both modes.
    pub(crate) fn check_op(op: Arc<dyn Operator>, inputs: &[Tensor], label: &str) {
        let r = check_operator(op, inputs, &CheckOptions::default())
            .unwrap_or_else(|e| panic!("{label}: {e}"));
        r.verify_both_modes(FD_TOL, AD_TOL)
            .unwrap_or_else(|e| panic!("{label}: {e}"));
    }

    /// Checks an operator that has no forward mode.
    #[allow(dead_code)]
    pub(crate) fn check_op_reverse(op: Arc<dyn Operator>, inputs: &[Tensor], label: &str) {
        let r = check_operator(op, inputs, &CheckOptions::default())
            .unwrap_or_else(|e| panic!("{label}: {e}"));
        r.verify(FD_TOL, AD_TOL)
            .unwrap_or_else(|e| panic!("{label}: {e}"));
    }

    /// Runs `forward` once on output buffers pre-filled with NaN (so an element the
    /// operator forgets to write shows up) and returns the first output.
    pub(crate) fn forward(op: &dyn Operator, xs: &[&Tensor]) -> Tensor {
        let shapes: Vec<&crate::shape::Shape> = xs.iter().map(|t| t.shape()).collect();
        let s = op.output_shapes(&shapes).unwrap().remove(0);
        let mut out = vec![Tensor::full(s, f64::NAN)];
        op.forward(xs, &mut out, false).unwrap();
        out.remove(0)
    }

    pub(crate) fn assert_close(a: f64, b: f64, tol: f64) {
        assert!(
            (a - b).abs() <= tol * b.abs().max(1.0),
            "{a} != {b} (tol {tol})"
        );
    }
}
