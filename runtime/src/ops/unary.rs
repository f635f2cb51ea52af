//! Elementwise unary operators y = f(x): neg, sin, cos, tan, asin, acos, atan, sinh, cosh,
//! tanh, exp, log, sqrt, abs, square, and smooth_abs(x; eps) = sqrt(x^2 + eps^2).
//!
//! Derivatives (elementwise, so vjp and jvp both multiply by f'(x)):
//! neg -1; sin cos x; cos -sin x; tan 1 + y^2; asin 1/sqrt(1 - x^2); acos -1/sqrt(1 - x^2);
//! atan 1/(1 + x^2); sinh cosh x; cosh sinh x; tanh 1 - y^2; exp y; log 1/x; sqrt 1/(2y);
//! abs sign(x) (0 at 0); square 2x; smooth_abs x/y.

use crate::error::GraphError;
use crate::error::OpError;
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::fused::ScalarOp;
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// Which elementwise function.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnaryKind {
    /// -x
    Neg,
    /// sin x
    Sin,
    /// cos x
    Cos,
    /// tan x
    Tan,
    /// asin x
    Asin,
    /// acos x
    Acos,
    /// atan x
    Atan,
    /// sinh x
    Sinh,
    /// cosh x
    Cosh,
    /// tanh x
    Tanh,
    /// exp x
    Exp,
    /// natural log
    Log,
    /// square root
    Sqrt,
    /// |x|
    Abs,
    /// x^2
    Square,
    /// sqrt(x^2 + eps^2)
    SmoothAbs,
}

const ALL: [(UnaryKind, &str, &str); 16] = [
    (UnaryKind::Neg, "neg", "negation -x"),
    (UnaryKind::Sin, "sin", "sine"),
    (UnaryKind::Cos, "cos", "cosine"),
    (UnaryKind::Tan, "tan", "tangent"),
    (UnaryKind::Asin, "asin", "inverse sine"),
    (UnaryKind::Acos, "acos", "inverse cosine"),
    (UnaryKind::Atan, "atan", "inverse tangent"),
    (UnaryKind::Sinh, "sinh", "hyperbolic sine"),
    (UnaryKind::Cosh, "cosh", "hyperbolic cosine"),
    (UnaryKind::Tanh, "tanh", "hyperbolic tangent"),
    (UnaryKind::Exp, "exp", "exponential"),
    (UnaryKind::Log, "log", "natural logarithm"),
    (UnaryKind::Sqrt, "sqrt", "square root"),
    (
        UnaryKind::Abs,
        "abs",
        "absolute value (derivative sign(x), 0 at 0)",
    ),
    (UnaryKind::Square, "square", "x^2"),
    (
        UnaryKind::SmoothAbs,
        "smooth_abs",
        "sqrt(x^2 + eps^2), a differentiable |x|",
    ),
];

/// An elementwise unary operator.
#[derive(Clone, Debug, PartialEq)]
pub struct Unary {
    kind: UnaryKind,
    eps: f64,
}

impl Unary {
    /// The operator for `kind` (`eps` is used by [`UnaryKind::SmoothAbs`] only).
    pub fn new(kind: UnaryKind, eps: f64) -> Self {
        Unary { kind, eps }
    }
}

#[inline]
fn map(x: &[f64], y: &mut [f64], f: impl Fn(f64) -> f64) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = f(v);
    }
}

/// `s[i] = f(a[i], s[i])` in place.
#[inline]
fn map2(a: &[f64], s: &mut [f64], f: impl Fn(f64, f64) -> f64) {
    for (s, &a) in s.iter_mut().zip(a) {
        *s = f(a, *s);
    }
}

impl Unary {
    /// `seed *= f'(x)` elementwise, in place (vjp and jvp are the same for elementwise
    /// maps).
    fn times_derivative(&self, args: &DerivArgs<'_>, seed: &mut Tensor) -> Result<(), OpError> {
        use UnaryKind::*;
        let s = seed.data_mut();
        match self.kind {
            Neg => s.iter_mut().for_each(|g| *g = -*g),
            Tan => map2(args.output(0)?.data(), s, |y, g| g * (1.0 + y * y)),
            Tanh => map2(args.output(0)?.data(), s, |y, g| g * (1.0 - y * y)),
            Exp => map2(args.output(0)?.data(), s, |y, g| g * y),
            Sqrt => map2(args.output(0)?.data(), s, |y, g| g * 0.5 / y),
            SmoothAbs => {
                let (x, y) = (args.input(0)?.data(), args.output(0)?.data());
                for ((g, x), y) in s.iter_mut().zip(x).zip(y) {
                    *g *= x / y;
                }
            }
            kind => {
                let x = args.input(0)?.data();
                match kind {
                    Sin => map2(x, s, |x, g| g * x.cos()),
                    Cos => map2(x, s, |x, g| -g * x.sin()),
                    Asin => map2(x, s, |x, g| g / (1.0 - x * x).sqrt()),
                    Acos => map2(x, s, |x, g| -g / (1.0 - x * x).sqrt()),
                    Atan => map2(x, s, |x, g| g / (1.0 + x * x)),
                    Sinh => map2(x, s, |x, g| g * x.cosh()),
                    Cosh => map2(x, s, |x, g| g * x.sinh()),
                    Log => map2(x, s, |x, g| g / x),
                    Abs => map2(x, s, |x, g| {
                        if x > 0.0 {
                            g
                        } else if x < 0.0 {
                            -g
                        } else {
                            0.0
                        }
                    }),
                    Square => map2(x, s, |x, g| 2.0 * g * x),
                    _ => unreachable!("handled above"),
                }
            }
        }
        Ok(())
    }
}

impl Operator for Unary {
    fn name(&self) -> &str {
        ALL.iter()
            .find(|(k, _, _)| *k == self.kind)
            .map_or("unary", |e| e.1)
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 1)?;
        if self.kind == UnaryKind::SmoothAbs && (self.eps.is_nan() || self.eps <= 0.0) {
            return Err(OpError::invalid(
                self.name(),
                format!("eps must be positive, got {}", self.eps),
            ));
        }
        Ok(vec![inputs[0].clone()])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        use UnaryKind::*;
        let x = inputs[0].data();
        let y = outputs[0].data_mut();
        let eps2 = self.eps * self.eps;
        match self.kind {
            Neg => map(x, y, |v| -v),
            Sin => map(x, y, f64::sin),
            Cos => map(x, y, f64::cos),
            Tan => map(x, y, f64::tan),
            Asin => map(x, y, f64::asin),
            Acos => map(x, y, f64::acos),
            Atan => map(x, y, f64::atan),
            Sinh => map(x, y, f64::sinh),
            Cosh => map(x, y, f64::cosh),
            Tanh => map(x, y, f64::tanh),
            Exp => map(x, y, f64::exp),
            Log => map(x, y, f64::ln),
            Sqrt => map(x, y, f64::sqrt),
            Abs => map(x, y, f64::abs),
            Square => map(x, y, |v| v * v),
            SmoothAbs => map(x, y, |v| (v * v + eps2).sqrt()),
        }
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        use UnaryKind::*;
        match self.kind {
            Neg => Uses::NONE,
            Tan | Tanh | Exp | Sqrt => Uses::OUTPUTS,
            SmoothAbs => Uses::ALL,
            _ => Uses::INPUTS,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let mut g = std::mem::take(&mut cot[0]);
        self.times_derivative(args, &mut g)?;
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        match tan[0] {
            Some(t) => {
                let mut t = args.copy(t);
                self.times_derivative(args, &mut t)?;
                Ok(smallvec![t])
            }
            None => Ok(smallvec![Tensor::zeros(args.output_shape(0).clone())]),
        }
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }

    fn fusable(&self) -> Option<ScalarOp> {
        use UnaryKind::*;
        Some(match self.kind {
            Neg => ScalarOp::Neg,
            Sin => ScalarOp::Sin,
            Cos => ScalarOp::Cos,
            Tan => ScalarOp::Tan,
            Asin => ScalarOp::Asin,
            Acos => ScalarOp::Acos,
            Atan => ScalarOp::Atan,
            Sinh => ScalarOp::Sinh,
            Cosh => ScalarOp::Cosh,
            Tanh => ScalarOp::Tanh,
            Exp => ScalarOp::Exp,
            Log => ScalarOp::Log,
            Sqrt => ScalarOp::Sqrt,
            Abs => ScalarOp::Abs,
            Square => ScalarOp::Square,
            SmoothAbs => ScalarOp::SmoothAbs(self.eps),
        })
    }
}

pub(crate) fn register(r: &mut Registry) {
    for (kind, name, summary) in ALL {
        let attrs = if kind == UnaryKind::SmoothAbs {
            vec![AttrSpec::optional(
                "eps",
                AttrKind::Float,
                Attr::Float(1e-6),
            )]
        } else {
            vec![]
        };
        r.register(OpInfo::new(
            name,
            summary,
            Arity::Fixed(vec!["x"]),
            attrs,
            move |a| {
                let eps = if kind == UnaryKind::SmoothAbs {
                    a.float(name, "eps")?
                } else {
                    0.0
                };
                if kind == UnaryKind::SmoothAbs && eps <= 0.0 {
                    return Err(OpError::invalid(
                        name,
                        format!("eps must be positive, got {eps}"),
                    ));
                }
                Ok(Arc::new(Unary::new(kind, eps)) as Arc<dyn Operator>)
            },
        ))
        .expect("primitive names are unique");
    }
}

macro_rules! unary_methods {
    ($($method:ident => $kind:ident),* $(,)?) => {
        impl Graph {
            $(
                #[doc = concat!("Elementwise `", stringify!($method), "`.")]
                pub fn $method(&mut self, x: Value) -> Result<Value, GraphError> {
                    self.apply1(Arc::new(Unary::new(UnaryKind::$kind, 0.0)), &[x])
                }
            )*
        }
    };
}

unary_methods!(
    neg => Neg, sin => Sin, cos => Cos, tan => Tan, asin => Asin, acos => Acos, atan => Atan,
    sinh => Sinh, cosh => Cosh, tanh => Tanh, exp => Exp, log => Log, sqrt => Sqrt, abs => Abs,
    square => Square,
);

impl Graph {
    /// Elementwise sqrt(x^2 + eps^2).
    pub fn smooth_abs(&mut self, x: Value, eps: f64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Unary::new(UnaryKind::SmoothAbs, eps)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::tests::{assert_close, check_op};

    #[test]
    fn every_unary_operator_passes_the_derivative_check() {
        let mut rng = crate::check::Rng::new(1);
        for (kind, name, _) in ALL {
            let (lo, hi) = match kind {
                UnaryKind::Asin | UnaryKind::Acos => (-0.9, 0.9),
                UnaryKind::Log | UnaryKind::Sqrt => (0.2, 3.0),
                UnaryKind::Tan => (-1.2, 1.2),
                _ => (-2.0, 2.0),
            };
            let mut x = rng.tensor([2, 3], lo, hi);
            if kind == UnaryKind::Abs {
                // Keep away from the kink where central differences straddle it.
                x.data_mut().iter_mut().for_each(|v| *v += v.signum() * 0.1);
            }
            check_op(Arc::new(Unary::new(kind, 0.3)), &[x], name);
        }
    }

    #[test]
    fn closed_form_values() {
        let op = Unary::new(UnaryKind::SmoothAbs, 0.75);
        let mut out = vec![Tensor::zeros([1])];
        op.forward(&[&Tensor::vector(&[1.0])], &mut out, false)
            .unwrap();
        assert_close(out[0].data()[0], 1.25, 1e-15);
        let op = Unary::new(UnaryKind::Atan, 0.0);
        op.forward(&[&Tensor::vector(&[1.0])], &mut out, false)
            .unwrap();
        assert_close(out[0].data()[0], std::f64::consts::FRAC_PI_4, 1e-15);
    }
}
