//! Comparisons and elementwise choice by a computed mask, with NumPy broadcasting.
//!
//! - `less(a, b)`, `less_equal`, `greater`, `greater_equal`, `equal`, `not_equal`:
//!   `y[j] = 1` where the comparison of `a[j_a]` and `b[j_b]` holds, `0` elsewhere (`j` runs
//!   over the broadcast shape; a NaN compares false, except by `not_equal`). `y` is
//!   piecewise constant, so its derivative is zero wherever it is defined: the jvp is zero
//!   and the vjp gives zero cotangents.
//! - `where(mask, a, b)`: `y[j] = mask[j_m] != 0 ? a[j_a] : b[j_b]` over the broadcast shape
//!   of the three. For a fixed mask `y` is linear in `(a, b)`: jvp
//!   `ẏ[j] = mask ? ȧ[j_a] : ḃ[j_b]`, vjp `ā[k] = Σ_{j: j_a = k, mask[j]} ȳ[j]`,
//!   `b̄[k] = Σ_{j: j_b = k, !mask[j]} ȳ[j]`. The mask gets a zero cotangent: where it is
//!   computed from the inputs (`where(x > 0, x, -x)`), the derivative is that of the branch
//!   selected at the point, and at a switch (`x = 0` here) it is the one-sided derivative
//!   of the branch the comparison selects there.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, InputUse, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::broadcast::{Bcast, expand};
use crate::ops::select::{choose, choose_jvp, choose_vjp};
use crate::registry::{Arity, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use crate::units::{Dim, InUnit, OutUnit, UnitRule, Units};
use smallvec::smallvec;
use std::sync::Arc;

/// Which comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CmpKind {
    /// `a < b`
    Less,
    /// `a <= b`
    LessEqual,
    /// `a > b`
    Greater,
    /// `a >= b`
    GreaterEqual,
    /// `a == b`
    Equal,
    /// `a != b`
    NotEqual,
}

const ALL: [(CmpKind, &str, &str); 6] = [
    (
        CmpKind::Less,
        "less",
        "a < b elementwise: 1 or 0 (zero derivative)",
    ),
    (
        CmpKind::LessEqual,
        "less_equal",
        "a <= b elementwise: 1 or 0 (zero derivative)",
    ),
    (
        CmpKind::Greater,
        "greater",
        "a > b elementwise: 1 or 0 (zero derivative)",
    ),
    (
        CmpKind::GreaterEqual,
        "greater_equal",
        "a >= b elementwise: 1 or 0 (zero derivative)",
    ),
    (
        CmpKind::Equal,
        "equal",
        "a == b elementwise: 1 or 0 (zero derivative)",
    ),
    (
        CmpKind::NotEqual,
        "not_equal",
        "a != b elementwise: 1 or 0 (zero derivative)",
    ),
];

impl CmpKind {
    /// The registry name (`less`, ...).
    pub fn name(self) -> &'static str {
        ALL.iter()
            .find(|(k, ..)| *k == self)
            .map(|(_, n, _)| *n)
            .unwrap_or("less")
    }

    fn holds(self, a: f64, b: f64) -> bool {
        match self {
            CmpKind::Less => a < b,
            CmpKind::LessEqual => a <= b,
            CmpKind::Greater => a > b,
            CmpKind::GreaterEqual => a >= b,
            CmpKind::Equal => a == b,
            CmpKind::NotEqual => a != b,
        }
    }
}

/// An elementwise comparison (see the module docs).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Compare {
    kind: CmpKind,
}

impl Compare {
    /// The comparison `kind`.
    pub fn new(kind: CmpKind) -> Self {
        Compare { kind }
    }
}

impl Operator for Compare {
    fn name(&self) -> &str {
        self.kind.name()
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 2)?;
        let out = Shape::broadcast(inputs[0], inputs[1])
            .ok_or_else(|| OpError::shape(self.name(), inputs, "they do not broadcast"))?;
        Ok(vec![out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let (a, b) = (inputs[0], inputs[1]);
        let bc = Bcast::new(a.shape(), b.shape(), outputs[0].shape());
        let (x, y, k) = (a.data(), b.data(), self.kind);
        let out = outputs[0].data_mut();
        bc.for_each(|i, ia, ib| out[i] = if k.holds(x[ia], y[ib]) { 1.0 } else { 0.0 });
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        _args: &DerivArgs<'_>,
        _cot: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        // Zero cotangents (`None`).
        Ok(smallvec![None, None])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        _tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        Ok(smallvec![args.zeros(args.output_shape(0))])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

/// `where(mask, a, b)`: `mask != 0 ? a : b` elementwise (see the module docs).
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct Where;

impl Where {
    /// The output shape and the mask expanded to it, as flags.
    fn mask(shapes: [&Shape; 3], mask: &[f64]) -> Result<(Shape, Vec<bool>), OpError> {
        let out = where_shape(shapes)?;
        let m = expand(mask, shapes[0], &out)
            .iter()
            .map(|&v| v != 0.0)
            .collect();
        Ok((out, m))
    }

    /// [`Where::mask`] of a derivative call's saved mask and shapes.
    fn saved_mask(args: &DerivArgs<'_>) -> Result<(Shape, Vec<bool>), OpError> {
        let shapes = [
            args.input_shape(0),
            args.input_shape(1),
            args.input_shape(2),
        ];
        Where::mask(shapes, args.input(0)?.data())
    }
}

fn where_shape([m, a, b]: [&Shape; 3]) -> Result<Shape, OpError> {
    Shape::broadcast(a, b)
        .and_then(|ab| Shape::broadcast(m, &ab))
        .ok_or_else(|| OpError::shape("where", &[m, a, b], "they do not broadcast"))
}

impl Operator for Where {
    fn name(&self) -> &str {
        "where"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("where", inputs, 3)?;
        Ok(vec![where_shape([inputs[0], inputs[1], inputs[2]])?])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let (m, a, b) = (inputs[0], inputs[1], inputs[2]);
        let (_, mask) = Where::mask([m.shape(), a.shape(), b.shape()], m.data())?;
        choose(&mask, a, b, &mut outputs[0]);
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        // The mask decides where each cotangent goes.
        Uses {
            inputs: InputUse::Mask(0b001),
            outputs: false,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let (sa, sb) = (args.input_shape(1), args.input_shape(2));
        let (_, mask) = Where::saved_mask(args)?;
        let (ga, gb) = choose_vjp(&mask, sa, sb, &cot[0], [wanted[1], wanted[2]])?;
        // The mask's cotangent is zero.
        Ok(smallvec![None, ga, gb])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let (sa, sb) = (args.input_shape(1), args.input_shape(2));
        let (so, mask) = Where::saved_mask(args)?;
        Ok(smallvec![choose_jvp(&mask, sa, sb, &so, [tan[1], tan[2]])?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("where".into())
    }
}

pub(crate) fn register(r: &mut Registry) {
    for (kind, name, summary) in ALL {
        r.register(
            OpInfo::new(
                name,
                summary,
                Arity::Fixed(vec!["a", "b"]),
                vec![],
                move |_| Ok(Arc::new(Compare::new(kind)) as Arc<dyn Operator>),
            )
            .with_units(Units::Rule(UnitRule::SameToNone)),
        )
        .expect("primitive names are unique");
    }
    r.register(
        OpInfo::new(
            "where",
            "mask != 0 ? a : b elementwise with broadcasting (mask computed; derivative of the selected branch)",
            Arity::Fixed(vec!["mask", "a", "b"]),
            vec![],
            |_| Ok(Arc::new(Where) as Arc<dyn Operator>),
        )
        .with_unit_sig(
            &[InUnit::Is(Dim::NONE), InUnit::Any, InUnit::Like(1)],
            &[OutUnit::Like(1)],
        ),
    )
    .expect("primitive names are unique");
}

impl Graph {
    /// The elementwise comparison `kind` of `a` and `b` (1 where it holds, 0 elsewhere).
    pub fn compare(&mut self, kind: CmpKind, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Compare::new(kind)), &[a, b])
    }

    /// `mask != 0 ? a : b` elementwise, the three broadcast together.
    pub fn where_(&mut self, mask: Value, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Where), &[mask, a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    #[test]
    fn comparisons_broadcast_and_have_zero_derivatives() {
        let a = Tensor::new([2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, f64::NAN]).unwrap();
        let b = Tensor::vector(&[3.0, 2.0, 1.0]);
        let want: [(CmpKind, [f64; 6]); 6] = [
            (CmpKind::Less, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            (CmpKind::LessEqual, [1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            (CmpKind::Greater, [0.0, 0.0, 1.0, 1.0, 1.0, 0.0]),
            (CmpKind::GreaterEqual, [0.0, 1.0, 1.0, 1.0, 1.0, 0.0]),
            (CmpKind::Equal, [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
            (CmpKind::NotEqual, [1.0, 0.0, 1.0, 1.0, 1.0, 1.0]),
        ];
        for (k, w) in want {
            let op = Compare::new(k);
            let mut out = [Tensor::zeros([2, 3])];
            op.forward(&[&a, &b], &mut out, false).unwrap();
            assert_eq!(out[0].data(), &w, "{}", k.name());
        }
        // Away from ties the comparison is locally constant: zero derivatives.
        let mut rng = Rng::new(1);
        let x = rng.tensor([2, 3], -1.0, 1.0);
        let y = rng.tensor([3], -1.0, 1.0);
        check_op(Arc::new(Compare::new(CmpKind::Less)), &[x, y], "less");
    }

    #[test]
    fn where_picks_by_a_broadcast_mask_and_differentiates_the_picked_branch() {
        let m = Tensor::vector(&[1.0, 0.0, 1.0]);
        let a = Tensor::new([2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let b = Tensor::scalar(-1.0);
        let mut out = [Tensor::zeros([2, 3])];
        Where.forward(&[&m, &a, &b], &mut out, false).unwrap();
        assert_eq!(out[0].data(), &[1.0, -1.0, 3.0, 4.0, -1.0, 6.0]);
        let mut rng = Rng::new(2);
        let mask = Tensor::new([2, 1], vec![1.0, 0.0]).unwrap();
        let a = rng.tensor([3], -1.0, 1.0);
        let b = rng.tensor([2, 3], -1.0, 1.0);
        check_op(Arc::new(Where), &[mask, a, b], "where");
        let e = Where
            .output_shapes(&[&Shape::new(&[2]), &Shape::new(&[3]), &Shape::new(&[3])])
            .unwrap_err();
        assert!(e.to_string().contains("do not broadcast"), "{e}");
    }
}
