//! Cross product of 3-vectors along the last axis: a, b of equal shape [..., 3],
//! y = a × b. vjp: ga = b × g, gb = g × a. jvp: dy = da × b + a × db.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::registry::{Arity, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// Cross product along the last axis.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Cross;

/// `out[i] = a[i] × b[i]` for every 3-vector, optionally accumulating.
fn cross_into(a: &[f64], b: &[f64], out: &mut [f64], acc: bool) {
    for ((o, a), b) in out
        .chunks_exact_mut(3)
        .zip(a.chunks_exact(3))
        .zip(b.chunks_exact(3))
    {
        let c = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        for j in 0..3 {
            if acc {
                o[j] += c[j];
            } else {
                o[j] = c[j];
            }
        }
    }
}

impl Operator for Cross {
    fn name(&self) -> &str {
        "cross"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("cross", inputs, 2)?;
        if inputs[0] != inputs[1] || inputs[0].dims().last() != Some(&3) {
            return Err(OpError::shape(
                "cross",
                inputs,
                "operands must have equal shapes [..., 3]",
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
        cross_into(
            inputs[0].data(),
            inputs[1].data(),
            outputs[0].data_mut(),
            false,
        );
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        Uses::partners(wanted)
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let s = args.input_shape(0);
        let g = cot[0].data();
        let ga = if wanted[0] {
            let mut d = vec![0.0; s.numel()];
            cross_into(args.input(1)?.data(), g, &mut d, false);
            Some(Tensor::new(s.clone(), d)?)
        } else {
            None
        };
        let gb = if wanted[1] {
            let mut d = vec![0.0; s.numel()];
            cross_into(g, args.input(0)?.data(), &mut d, false);
            Some(Tensor::new(s.clone(), d)?)
        } else {
            None
        };
        Ok(smallvec![ga, gb])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let s = args.output_shape(0);
        let mut out = vec![0.0; s.numel()];
        if let Some(t) = tan[0] {
            cross_into(t.data(), args.input(1)?.data(), &mut out, true);
        }
        if let Some(t) = tan[1] {
            cross_into(args.input(0)?.data(), t.data(), &mut out, true);
        }
        Ok(smallvec![Tensor::new(s.clone(), out)?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("cross".into())
    }
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        "cross",
        "cross product of 3-vectors along the last axis",
        Arity::Fixed(vec!["a", "b"]),
        vec![],
        |_| Ok(Arc::new(Cross) as Arc<dyn Operator>),
    ))
    .expect("unique");
}

impl Graph {
    /// Cross product along the last axis (size 3).
    pub fn cross(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Cross), &[a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    #[test]
    fn unit_vectors_and_derivatives() {
        let mut out = vec![Tensor::zeros([3])];
        Cross
            .forward(
                &[
                    &Tensor::vector(&[1.0, 0.0, 0.0]),
                    &Tensor::vector(&[0.0, 1.0, 0.0]),
                ],
                &mut out,
                false,
            )
            .unwrap();
        assert_eq!(out[0].data(), &[0.0, 0.0, 1.0]);
        let mut rng = Rng::new(8);
        check_op(
            Arc::new(Cross),
            &[rng.tensor([4, 3], -1.0, 1.0), rng.tensor([4, 3], -1.0, 1.0)],
            "cross",
        );
        assert!(
            Cross
                .output_shapes(&[&Shape::new(&[2]), &Shape::new(&[2])])
                .is_err()
        );
    }
}
