//! Cumulative sum along one axis: with the input viewed as `x[o, j, i]` around the axis
//! (length `n`), `y[o, j, i] = Σ_{l ≤ j} x[o, l, i]`.
//!
//! Linear, so the derivatives read nothing but the seeds: jvp `ẏ = cumsum(ẋ)`, and the vjp
//! is the reversed cumulative sum `x̄[o, l, i] = Σ_{j ≥ l} ȳ[o, j, i]`.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::slice::split_axis;
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// `out = cumsum(x)` along the middle axis of `[outer, n, inner]`, from the end if
/// `reverse`.
fn scan(x: &[f64], out: &mut [f64], (outer, n, inner): (usize, usize, usize), reverse: bool) {
    for o in 0..outer {
        let base = o * n * inner;
        for j in 0..n {
            let j = if reverse { n - 1 - j } else { j };
            let row = base + j * inner;
            let prev = if reverse {
                (j + 1 < n).then(|| row + inner)
            } else {
                (j > 0).then(|| row - inner)
            };
            match prev {
                Some(p) => {
                    for i in 0..inner {
                        out[row + i] = out[p + i] + x[row + i];
                    }
                }
                None => out[row..row + inner].copy_from_slice(&x[row..row + inner]),
            }
        }
    }
}

/// The cumulative sum along an axis.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cumsum {
    axis: i64,
}

impl Cumsum {
    /// The cumulative sum along `axis` (negative from the end).
    pub fn new(axis: i64) -> Self {
        Cumsum { axis }
    }

    fn split(&self, s: &Shape) -> Result<(usize, usize, usize), OpError> {
        let axis = s.axis(self.axis).ok_or_else(|| {
            OpError::shape(
                "cumsum",
                &[s],
                format!("axis {} is out of range for rank {}", self.axis, s.rank()),
            )
        })?;
        Ok(split_axis(s.dims(), axis))
    }
}

impl Operator for Cumsum {
    fn name(&self) -> &str {
        "cumsum"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("cumsum", inputs, 1)?;
        self.split(inputs[0])?;
        Ok(vec![inputs[0].clone()])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let dims = self.split(inputs[0].shape())?;
        scan(inputs[0].data(), outputs[0].data_mut(), dims, false);
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        if !wanted[0] {
            return Ok(smallvec![None]);
        }
        let s = args.input_shape(0);
        let mut g = Tensor::zeros(s.clone());
        scan(cot[0].data(), g.data_mut(), self.split(s)?, true);
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let s = args.output_shape(0);
        let mut out = Tensor::zeros(s.clone());
        if let Some(t) = tan[0] {
            scan(t.data(), out.data_mut(), self.split(s)?, false);
        }
        Ok(smallvec![out])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        "cumsum",
        "cumulative sum along an axis",
        Arity::Fixed(vec!["x"]),
        vec![AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0))],
        |a| Ok(Arc::new(Cumsum::new(a.int("cumsum", "axis")?)) as Arc<dyn Operator>),
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// The cumulative sum of `x` along `axis` (negative from the end):
    /// `y[..., j, ...] = Σ_{l ≤ j} x[..., l, ...]`.
    pub fn cumsum(&mut self, x: Value, axis: i64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Cumsum::new(axis)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    fn run(axis: i64, x: &Tensor) -> Tensor {
        crate::ops::tests::forward(&Cumsum::new(axis), &[x])
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::matrix(&[&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]]).unwrap();
        assert_eq!(run(0, &x).data(), &[1.0, 2.0, 3.0, 5.0, 7.0, 9.0]);
        assert_eq!(run(-1, &x).data(), &[1.0, 3.0, 6.0, 4.0, 9.0, 15.0]);
        assert_eq!(run(1, &x), run(-1, &x));
        let x = Tensor::from_fn([2, 2, 2], |i| i as f64);
        assert_eq!(
            run(1, &x).data(),
            &[0.0, 1.0, 2.0, 4.0, 4.0, 5.0, 10.0, 12.0]
        );
        // The vjp is the reversed cumulative sum.
        let mut g = vec![0.0; 3];
        scan(&[1.0, 2.0, 3.0], &mut g, (1, 3, 1), true);
        assert_eq!(g, vec![6.0, 5.0, 3.0]);
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(16);
        let cases: [(&[usize], i64); 6] = [
            (&[5], 0),
            (&[1], -1),
            (&[3, 4], 0),
            (&[3, 4], -1),
            (&[2, 3, 4], 1),
            (&[2, 3, 4], -3),
        ];
        for (shape, axis) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(Cumsum::new(axis)),
                &[x],
                &format!("cumsum {shape:?} axis {axis}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let x = g.input("x", [2, 3]).unwrap();
        let e = g.cumsum(x, 2).unwrap_err().to_string();
        assert_eq!(
            e,
            "cumsum: incompatible shapes [2, 3]: axis 2 is out of range for rank 2"
        );
        let s = g.scalar(1.0);
        let e = g.cumsum(s, 0).unwrap_err().to_string();
        assert!(e.starts_with("cumsum:"), "{e}");
        let op = Cumsum::new(0);
        assert!(
            op.output_shapes(&[])
                .unwrap_err()
                .to_string()
                .starts_with("cumsum:")
        );
    }
}
