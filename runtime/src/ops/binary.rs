//! Elementwise binary operators with NumPy broadcasting: add, sub, mul, div, pow, atan2,
//! min, max, and the smooth variants smooth_min / smooth_max with sharpness k.
//!
//! Partial derivatives (y = f(a, b)):
//! add 1, 1; sub 1, -1; mul b, a; div 1/b, -y/b;
//! pow b a^(b-1) (0 where b = 0), y ln a (0 where y = 0);
//! atan2(a, b) = angle of the point (b, a): b/(a^2+b^2), -a/(a^2+b^2);
//! min/max: 1 for the selected operand (a on ties), 0 for the other;
//! smooth_max(a, b) = ln(e^{ka} + e^{kb})/k: w = 1/(1 + e^{k(b-a)}), 1 - w;
//! smooth_min(a, b) = -smooth_max(-a, -b): w = 1/(1 + e^{k(a-b)}), 1 - w.
//! A broadcast operand's cotangent is summed over the broadcast dimensions.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, InputUse, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::broadcast::Bcast;
use crate::ops::fused::ScalarOp;
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// Which elementwise function of two operands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryKind {
    /// a + b
    Add,
    /// a - b
    Sub,
    /// a * b
    Mul,
    /// a / b
    Div,
    /// a ^ b
    Pow,
    /// atan2(a, b)
    Atan2,
    /// min(a, b)
    Min,
    /// max(a, b)
    Max,
    /// -ln(e^{-ka} + e^{-kb})/k
    SmoothMin,
    /// ln(e^{ka} + e^{kb})/k
    SmoothMax,
}

const ALL: [(BinaryKind, &str, &str); 10] = [
    (BinaryKind::Add, "add", "a + b"),
    (BinaryKind::Sub, "sub", "a - b"),
    (BinaryKind::Mul, "mul", "a * b"),
    (BinaryKind::Div, "div", "a / b"),
    (BinaryKind::Pow, "pow", "a ^ b"),
    (
        BinaryKind::Atan2,
        "atan2",
        "atan2(a, b), the angle of the point (b, a)",
    ),
    (BinaryKind::Min, "min", "elementwise minimum"),
    (BinaryKind::Max, "max", "elementwise maximum"),
    (
        BinaryKind::SmoothMin,
        "smooth_min",
        "-ln(e^{-ka} + e^{-kb})/k",
    ),
    (BinaryKind::SmoothMax, "smooth_max", "ln(e^{ka} + e^{kb})/k"),
];

/// A broadcasting elementwise binary operator.
#[derive(Clone, Debug, PartialEq)]
pub struct Binary {
    kind: BinaryKind,
    k: f64,
}

impl Binary {
    /// The operator for `kind` (`k` is the sharpness of the smooth variants).
    pub fn new(kind: BinaryKind, k: f64) -> Self {
        Binary { kind, k }
    }

    pub(crate) fn value(&self, a: f64, b: f64) -> f64 {
        use BinaryKind::*;
        match self.kind {
            Add => a + b,
            Sub => a - b,
            Mul => a * b,
            Div => a / b,
            Pow => a.powf(b),
            Atan2 => a.atan2(b),
            Min => a.min(b),
            Max => a.max(b),
            SmoothMax => smooth_max(a, b, self.k),
            SmoothMin => -smooth_max(-a, -b, self.k),
        }
    }

    /// (dy/da, dy/db) at (a, b) with y = f(a, b).
    #[inline]
    pub(crate) fn partials(&self, a: f64, b: f64, y: f64) -> (f64, f64) {
        use BinaryKind::*;
        match self.kind {
            Add => (1.0, 1.0),
            Sub => (1.0, -1.0),
            Mul => (b, a),
            Div => (1.0 / b, -y / b),
            Pow => {
                let da = if b == 0.0 { 0.0 } else { b * a.powf(b - 1.0) };
                let db = if y == 0.0 { 0.0 } else { y * a.ln() };
                (da, db)
            }
            Atan2 => {
                let r2 = a * a + b * b;
                (b / r2, -a / r2)
            }
            Min => {
                if a <= b {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
            Max => {
                if a >= b {
                    (1.0, 0.0)
                } else {
                    (0.0, 1.0)
                }
            }
            SmoothMax => {
                let w = 1.0 / (1.0 + (self.k * (b - a)).exp());
                (w, 1.0 - w)
            }
            SmoothMin => {
                let w = 1.0 / (1.0 + (self.k * (a - b)).exp());
                (w, 1.0 - w)
            }
        }
    }
}

impl Binary {
    /// The common cases that reuse the cotangent buffer: add, sub, mul of equal shapes,
    /// and mul / div by a one-element operand. `None` means "use the general path".
    fn vjp_in_place(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<Option<InputCotangents>, OpError> {
        use BinaryKind::*;
        let (sa, sb, so) = (
            args.input_shape(0),
            args.input_shape(1),
            args.output_shape(0),
        );
        let (same_a, same_b) = (sa == so, sb == so);
        let scaled = |mut t: Tensor, f: &[f64]| {
            t.data_mut().iter_mut().zip(f).for_each(|(g, f)| *g *= f);
            t
        };
        Ok(Some(match self.kind {
            Add | Sub if same_a && same_b => {
                let g = std::mem::take(&mut cot[0]);
                // One pass over the data per cotangent: `b`'s is `-g` written while copying.
                let negated = |g: &Tensor| {
                    let mut t = args.uninit(g.shape());
                    t.data_mut()
                        .iter_mut()
                        .zip(g.data())
                        .for_each(|(o, &v)| *o = -v);
                    t
                };
                match (wanted[0], wanted[1], self.kind == Sub) {
                    (true, true, false) => smallvec![Some(args.copy(&g)), Some(g)],
                    (true, true, true) => {
                        let gb = negated(&g);
                        smallvec![Some(g), Some(gb)]
                    }
                    (true, false, _) => smallvec![Some(g), None],
                    (false, _, false) => smallvec![None, Some(g)],
                    (false, _, true) => {
                        let mut g = g;
                        g.scale(-1.0);
                        smallvec![None, Some(g)]
                    }
                }
            }
            Add | Sub if (same_a && sb.numel() == 1) || (same_b && sa.numel() == 1) => {
                // A full-size operand and a one-element one (`x + 0.01`): the full-size
                // side's cotangent is +-g itself, the other's the sum of +-g (in order,
                // as the broadcasting loop adds it).
                let big = if same_a && sb.numel() == 1 { 0 } else { 1 };
                let small = 1 - big;
                let sign = |i: usize| {
                    if self.kind == Sub && i == 1 {
                        -1.0
                    } else {
                        1.0
                    }
                };
                let mut g = std::mem::take(&mut cot[0]);
                let mut out: InputCotangents = smallvec![None, None];
                if wanted[small] {
                    let s = sign(small);
                    let v = g.data().iter().fold(0.0, |acc, &v| acc + s * v);
                    out[small] = Some(Tensor::new(args.input_shape(small).clone(), vec![v])?);
                }
                if wanted[big] {
                    if sign(big) < 0.0 {
                        g.scale(-1.0);
                    }
                    out[big] = Some(g);
                }
                out
            }
            Mul if same_a && same_b => {
                // Only the partner of a wanted input is retained (see `uses`).
                let g = std::mem::take(&mut cot[0]);
                match (wanted[0], wanted[1]) {
                    (true, true) => {
                        // `g * b` in one pass into fresh storage, then `g *= a` in place.
                        let mut ga = args.uninit(g.shape());
                        ga.data_mut()
                            .iter_mut()
                            .zip(g.data().iter().zip(args.input(1)?.data()))
                            .for_each(|(o, (&g, &b))| *o = g * b);
                        smallvec![Some(ga), Some(scaled(g, args.input(0)?.data()))]
                    }
                    (true, false) => smallvec![Some(scaled(g, args.input(1)?.data())), None],
                    _ => smallvec![None, Some(scaled(g, args.input(0)?.data()))],
                }
            }
            Mul | Div
                if (same_a && sb.numel() == 1)
                    || (self.kind == Mul && same_b && sa.numel() == 1) =>
            {
                // The full-size side gets g * (the scalar's factor); the scalar side a sum.
                let swap = !(same_a && sb.numel() == 1);
                let (big, small) = if swap { (1, 0) } else { (0, 1) };
                let s = if self.kind == Div || wanted[big] {
                    args.input(small)?.data()[0]
                } else {
                    0.0
                };
                let mut g = std::mem::take(&mut cot[0]);
                let gs = if wanted[small] {
                    let v: f64 = if self.kind == Div {
                        -g.dot(args.output(0)?) / s
                    } else {
                        g.dot(args.input(big)?)
                    };
                    Some(Tensor::new(args.input_shape(small).clone(), vec![v])?)
                } else {
                    None
                };
                let gbig = if wanted[big] {
                    g.scale(if self.kind == Div { 1.0 / s } else { s });
                    Some(g)
                } else {
                    None
                };
                let mut out: InputCotangents = smallvec![None, None];
                out[big] = gbig;
                out[small] = gs;
                out
            }
            _ => return Ok(None),
        }))
    }
}

fn smooth_max(a: f64, b: f64, k: f64) -> f64 {
    let m = a.max(b);
    m + ((k * (a - m)).exp() + (k * (b - m)).exp()).ln() / k
}

/// `out[i] = f(a[ia], b[ib])` with fast paths for equal shapes and scalar operands.
#[inline]
fn zip_apply(bc: &Bcast, a: &[f64], b: &[f64], out: &mut [f64], f: impl Fn(f64, f64) -> f64) {
    if bc.same {
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o = f(x, y);
        }
    } else if bc.b_scalar && a.len() == out.len() {
        let y = b[0];
        for (o, &x) in out.iter_mut().zip(a) {
            *o = f(x, y);
        }
    } else if bc.a_scalar && b.len() == out.len() {
        let x = a[0];
        for (o, &y) in out.iter_mut().zip(b) {
            *o = f(x, y);
        }
    } else {
        bc.for_each(|i, ia, ib| out[i] = f(a[ia], b[ib]));
    }
}

impl Operator for Binary {
    fn name(&self) -> &str {
        ALL.iter()
            .find(|(k, _, _)| *k == self.kind)
            .map_or("binary", |e| e.1)
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 2)?;
        if matches!(self.kind, BinaryKind::SmoothMin | BinaryKind::SmoothMax)
            && (self.k.is_nan() || self.k <= 0.0)
        {
            return Err(OpError::invalid(
                self.name(),
                format!("sharpness k must be positive, got {}", self.k),
            ));
        }
        Shape::broadcast(inputs[0], inputs[1])
            .map(|s| vec![s])
            .ok_or_else(|| OpError::shape(self.name(), inputs, "they do not broadcast"))
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        use BinaryKind::*;
        let (a, b) = (inputs[0], inputs[1]);
        let bc = Bcast::new(a.shape(), b.shape(), outputs[0].shape());
        let out = outputs[0].data_mut();
        let (x, y) = (a.data(), b.data());
        match self.kind {
            Add => zip_apply(&bc, x, y, out, |a, b| a + b),
            Sub => zip_apply(&bc, x, y, out, |a, b| a - b),
            Mul => zip_apply(&bc, x, y, out, |a, b| a * b),
            Div => zip_apply(&bc, x, y, out, |a, b| a / b),
            _ => zip_apply(&bc, x, y, out, |a, b| self.value(a, b)),
        }
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        use BinaryKind::*;
        match self.kind {
            Add | Sub => Uses::NONE,
            Mul => Uses::partners(wanted),
            // d/da = 1/b; d/db = -y/b
            Div => Uses {
                inputs: InputUse::Mask(0b10),
                outputs: wanted[1],
            },
            // d/da = b a^(b-1) reads both inputs; d/db = y ln a also the output.
            Pow => Uses {
                inputs: InputUse::All,
                outputs: wanted[1],
            },
            _ => Uses::INPUTS,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        use BinaryKind::*;
        let (sa, sb, so) = (
            args.input_shape(0),
            args.input_shape(1),
            args.output_shape(0),
        );
        if let Some(fast) = self.vjp_in_place(args, cot, wanted)? {
            return Ok(fast);
        }
        let g = cot[0].data();
        let bc = Bcast::new(sa, sb, so);
        let mut ga = wanted[0].then(|| vec![0.0; sa.numel()]);
        let mut gb = wanted[1].then(|| vec![0.0; sb.numel()]);
        match self.kind {
            Add | Sub => {
                let sign = if self.kind == Sub { -1.0 } else { 1.0 };
                if bc.same {
                    if let Some(ga) = &mut ga {
                        ga.copy_from_slice(g);
                    }
                    if let Some(gb) = &mut gb {
                        gb.iter_mut().zip(g).for_each(|(o, &g)| *o = sign * g);
                    }
                } else {
                    bc.for_each(|i, ia, ib| {
                        if let Some(ga) = &mut ga {
                            ga[ia] += g[i];
                        }
                        if let Some(gb) = &mut gb {
                            gb[ib] += sign * g[i];
                        }
                    });
                }
            }
            Mul => {
                // Broadcasting product: each side reads only its partner.
                let b = if wanted[0] {
                    Some(args.input(1)?.data())
                } else {
                    None
                };
                let a = if wanted[1] {
                    Some(args.input(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    if let (Some(ga), Some(b)) = (&mut ga, b) {
                        ga[ia] += g[i] * b[ib];
                    }
                    if let (Some(gb), Some(a)) = (&mut gb, a) {
                        gb[ib] += g[i] * a[ia];
                    }
                });
            }
            Div => {
                let b = args.input(1)?.data();
                let y = if wanted[1] {
                    Some(args.output(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    if let Some(ga) = &mut ga {
                        ga[ia] += g[i] / b[ib];
                    }
                    if let (Some(gb), Some(y)) = (&mut gb, y) {
                        gb[ib] -= g[i] * y[i] / b[ib];
                    }
                });
            }
            Pow => {
                // Only the wanted partials: `b a^(b-1)` for the base, `y ln a` (and the
                // output) only when the exponent's cotangent is wanted.
                let (a, b) = (args.input(0)?.data(), args.input(1)?.data());
                let y = if wanted[1] {
                    Some(args.output(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    let (ai, bi) = (a[ia], b[ib]);
                    if let Some(ga) = &mut ga
                        && bi != 0.0
                    {
                        ga[ia] += g[i] * bi * ai.powf(bi - 1.0);
                    }
                    if let (Some(gb), Some(y)) = (&mut gb, y)
                        && y[i] != 0.0
                    {
                        gb[ib] += g[i] * y[i] * ai.ln();
                    }
                });
            }
            _ => {
                let (a, b) = (args.input(0)?.data(), args.input(1)?.data());
                let y = if self.kind == Pow {
                    Some(args.output(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    let yi = y.map_or(0.0, |y| y[i]);
                    let (da, db) = self.partials(a[ia], b[ib], yi);
                    if let Some(ga) = &mut ga {
                        ga[ia] += g[i] * da;
                    }
                    if let Some(gb) = &mut gb {
                        gb[ib] += g[i] * db;
                    }
                });
            }
        }
        Ok(smallvec![
            ga.map(|d| Tensor::new(sa.clone(), d)).transpose()?,
            gb.map(|d| Tensor::new(sb.clone(), d)).transpose()?,
        ])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        use BinaryKind::*;
        let (sa, sb, so) = (
            args.input_shape(0),
            args.input_shape(1),
            args.output_shape(0),
        );
        let bc = Bcast::new(sa, sb, so);
        let mut out = vec![0.0; so.numel()];
        let (ta, tb) = (tan[0].map(|t| t.data()), tan[1].map(|t| t.data()));
        match self.kind {
            Add | Sub => {
                let sign = if self.kind == Sub { -1.0 } else { 1.0 };
                bc.for_each(|i, ia, ib| {
                    out[i] = ta.map_or(0.0, |t| t[ia]) + sign * tb.map_or(0.0, |t| t[ib]);
                });
            }
            Mul => {
                let b = if ta.is_some() {
                    Some(args.input(1)?.data())
                } else {
                    None
                };
                let a = if tb.is_some() {
                    Some(args.input(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    let mut v = 0.0;
                    if let (Some(t), Some(b)) = (ta, b) {
                        v += t[ia] * b[ib];
                    }
                    if let (Some(t), Some(a)) = (tb, a) {
                        v += a[ia] * t[ib];
                    }
                    out[i] = v;
                });
            }
            Div => {
                let b = args.input(1)?.data();
                let y = if tb.is_some() {
                    Some(args.output(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    let mut v = ta.map_or(0.0, |t| t[ia]);
                    if let (Some(t), Some(y)) = (tb, y) {
                        v -= y[i] * t[ib];
                    }
                    out[i] = v / b[ib];
                });
            }
            _ => {
                let (a, b) = (args.input(0)?.data(), args.input(1)?.data());
                // `pow` reads its output only for the exponent's partial (see `uses`).
                let y = if self.kind == Pow && tb.is_some() {
                    Some(args.output(0)?.data())
                } else {
                    None
                };
                bc.for_each(|i, ia, ib| {
                    let (da, db) = self.partials(a[ia], b[ib], y.map_or(0.0, |y| y[i]));
                    let mut v = 0.0;
                    if let Some(t) = ta {
                        v += da * t[ia];
                    }
                    if let Some(t) = tb {
                        v += db * t[ib];
                    }
                    out[i] = v;
                });
            }
        }
        Ok(smallvec![Tensor::new(so.clone(), out)?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }

    fn fusable(&self) -> Option<ScalarOp> {
        use BinaryKind::*;
        Some(match self.kind {
            Add => ScalarOp::Add,
            Sub => ScalarOp::Sub,
            Mul => ScalarOp::Mul,
            Div => ScalarOp::Div,
            Pow => ScalarOp::Pow,
            Atan2 => ScalarOp::Atan2,
            Min => ScalarOp::Min,
            Max => ScalarOp::Max,
            SmoothMin => ScalarOp::SmoothMin(self.k),
            SmoothMax => ScalarOp::SmoothMax(self.k),
        })
    }
}

pub(crate) fn register(r: &mut Registry) {
    for (kind, name, summary) in ALL {
        let smooth = matches!(kind, BinaryKind::SmoothMin | BinaryKind::SmoothMax);
        let attrs = if smooth {
            vec![AttrSpec::optional("k", AttrKind::Float, Attr::Float(10.0))]
        } else {
            vec![]
        };
        r.register(OpInfo::new(
            name,
            summary,
            Arity::Fixed(vec!["a", "b"]),
            attrs,
            move |at| {
                let k = if smooth { at.float(name, "k")? } else { 0.0 };
                if smooth && k <= 0.0 {
                    return Err(OpError::invalid(
                        name,
                        format!("sharpness k must be positive, got {k}"),
                    ));
                }
                Ok(Arc::new(Binary::new(kind, k)) as Arc<dyn Operator>)
            },
        ))
        .expect("primitive names are unique");
    }
}

macro_rules! binary_methods {
    ($($method:ident => $kind:ident),* $(,)?) => {
        impl Graph {
            $(
                #[doc = concat!("Broadcasting elementwise `", stringify!($method), "`.")]
                pub fn $method(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
                    self.apply1(Arc::new(Binary::new(BinaryKind::$kind, 0.0)), &[a, b])
                }
            )*
        }
    };
}

binary_methods!(
    add => Add, sub => Sub, mul => Mul, div => Div, pow => Pow, atan2 => Atan2,
    minimum => Min, maximum => Max,
);

impl Graph {
    /// Broadcasting smooth maximum ln(e^{ka} + e^{kb})/k.
    pub fn smooth_max(&mut self, a: Value, b: Value, k: f64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Binary::new(BinaryKind::SmoothMax, k)), &[a, b])
    }

    /// Broadcasting smooth minimum -ln(e^{-ka} + e^{-kb})/k.
    pub fn smooth_min(&mut self, a: Value, b: Value, k: f64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Binary::new(BinaryKind::SmoothMin, k)), &[a, b])
    }

    /// `a * s` for a scalar constant `s`.
    pub fn scale(&mut self, a: Value, s: f64) -> Result<Value, GraphError> {
        let c = self.scalar(s);
        self.mul(a, c)
    }

    /// `a ^ p` for a scalar constant `p`.
    pub fn powf(&mut self, a: Value, p: f64) -> Result<Value, GraphError> {
        let c = self.scalar(p);
        self.pow(a, c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    #[test]
    fn every_binary_operator_passes_the_derivative_check_with_broadcasting() {
        let mut rng = Rng::new(2);
        let shapes: [(&[usize], &[usize]); 5] = [
            (&[2, 3], &[2, 3]),
            (&[2, 3], &[3]),
            (&[2, 1], &[1, 4]),
            (&[], &[3]),
            (&[2, 3], &[]),
        ];
        for (kind, name, _) in ALL {
            for (sa, sb) in shapes {
                let (lo, hi) = if kind == BinaryKind::Pow {
                    (0.5, 2.0)
                } else {
                    (-2.0, 2.0)
                };
                let a = rng.tensor(sa, lo, hi);
                let mut b = rng.tensor(sb, lo, hi);
                if kind == BinaryKind::Div {
                    b.data_mut().iter_mut().for_each(|v| *v += v.signum());
                }
                check_op(
                    Arc::new(Binary::new(kind, 3.0)),
                    &[a, b],
                    &format!("{name} {sa:?} {sb:?}"),
                );
            }
        }
    }

    #[test]
    fn shape_errors_name_the_operator_and_shapes() {
        let mut g = Graph::new();
        let a = g.input("a", [3]).unwrap();
        let b = g.input("b", [4]).unwrap();
        let e = g.add(a, b).unwrap_err();
        assert_eq!(
            e.to_string(),
            "add: incompatible shapes [3] and [4]: they do not broadcast"
        );
        let e = g.smooth_max(a, a, 0.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "smooth_max: sharpness k must be positive, got 0"
        );
        let e = g.smooth_min_reduce(a, &[], false, -1.0).unwrap_err();
        assert!(
            e.to_string().contains("sharpness k must be positive"),
            "{e}"
        );
        let e = g.smooth_abs(a, f64::NAN).unwrap_err();
        assert!(e.to_string().contains("eps must be positive"), "{e}");
    }

    #[test]
    fn smooth_max_approaches_max() {
        let op = Binary::new(BinaryKind::SmoothMax, 50.0);
        assert!((op.value(1.0, 3.0) - 3.0).abs() < 1e-12);
        assert!((op.value(2.0, 2.0) - (2.0 + 2f64.ln() / 50.0)).abs() < 1e-14);
        let op = Binary::new(BinaryKind::SmoothMin, 50.0);
        assert!((op.value(1.0, 3.0) - 1.0).abs() < 1e-12);
        // Large arguments do not overflow.
        assert!((op.value(1e4, 2e4) - 1e4).abs() < 1e-9);
    }
}
