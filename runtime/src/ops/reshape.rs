//! Shape changes that move no data or only repeat it: `reshape` and `broadcast_to`.
//!
//! - reshape(x; shape): the same row-major data under `shape`, in which at most one entry
//!   may be `-1`, inferred from the element count. Linear and a bijection of the data:
//!   jvp `ẏ = reshape(ẋ)`, vjp `x̄ = reshape(ȳ)` back to the input shape.
//! - broadcast_to(x; shape): `y[j] = x[j']` with NumPy broadcasting (`x`'s dimensions
//!   aligned to the trailing ones of `shape`, size-1 dimensions repeated). Linear:
//!   jvp `ẏ = broadcast_to(ẋ)`, vjp `x̄[k] = Σ_{j: j' = k} ȳ[j]`, the cotangent summed over
//!   the broadcast dimensions.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::broadcast::{expand, sum_to};
use crate::registry::{Arity, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// `reshape(x; shape)`: the same data under a new shape.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Reshape {
    shape: Vec<i64>,
}

impl Reshape {
    /// Views the input as `shape` (at most one `-1`, inferred); validated when applied.
    pub fn new(shape: &[i64]) -> Self {
        Reshape {
            shape: shape.to_vec(),
        }
    }

    /// Checks the target alone: entries non-negative except for at most one `-1`.
    fn validate(&self) -> Result<(), OpError> {
        if let Some(&d) = self.shape.iter().find(|&&d| d < -1) {
            return Err(OpError::invalid(
                "reshape",
                format!("shape {:?} has the negative dimension {d}", self.shape),
            ));
        }
        if self.shape.iter().filter(|&&d| d == -1).count() > 1 {
            return Err(OpError::invalid(
                "reshape",
                format!("shape {:?} has more than one -1", self.shape),
            ));
        }
        Ok(())
    }

    /// The output shape for input shape `s`.
    fn target(&self, s: &Shape) -> Result<Shape, OpError> {
        self.validate()?;
        let n = s.numel();
        let bad = |why: String| {
            OpError::shape(
                "reshape",
                &[s],
                format!("cannot reshape {n} elements into {:?}: {why}", self.shape),
            )
        };
        let known = self
            .shape
            .iter()
            .filter(|&&d| d >= 0)
            .try_fold(1usize, |p, &d| p.checked_mul(usize::try_from(d).ok()?))
            .ok_or_else(|| bad("that overflows".into()))?;
        let dims: Vec<usize> = match self.shape.iter().position(|&d| d == -1) {
            None if known != n => return Err(bad(format!("that holds {known}"))),
            None => self.shape.iter().map(|&d| d as usize).collect(),
            Some(_) if known == 0 => {
                return Err(bad("the -1 is ambiguous next to a zero dimension".into()));
            }
            Some(_) if n % known != 0 => {
                return Err(bad(format!("{n} is not a multiple of {known}")));
            }
            Some(_) => self
                .shape
                .iter()
                .map(|&d| if d == -1 { n / known } else { d as usize })
                .collect(),
        };
        Ok(Shape::from(dims))
    }
}

/// Copies `t` into a tensor of shape `s` (same element count).
fn copy_as(t: &Tensor, s: &Shape) -> Result<Tensor, OpError> {
    Tensor::new(s.clone(), t.data().to_vec())
}

impl Operator for Reshape {
    fn name(&self) -> &str {
        "reshape"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("reshape", inputs, 1)?;
        Ok(vec![self.target(inputs[0])?])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        outputs[0].data_mut().copy_from_slice(inputs[0].data());
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn flat_view(&self, _input: &Shape) -> Option<usize> {
        Some(0)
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
        // Same data, new shape: the cotangent buffer is reused.
        let g = std::mem::take(&mut cot[0]);
        Ok(smallvec![Some(g.reshaped(args.input_shape(0).clone())?)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let s = args.output_shape(0);
        Ok(smallvec![match tan[0] {
            Some(t) => copy_as(t, s)?,
            None => Tensor::zeros(s.clone()),
        }])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

/// `broadcast_to(x; shape)`: NumPy broadcasting of `x` to `shape`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BroadcastTo {
    shape: Shape,
}

impl BroadcastTo {
    /// Broadcasts the input to `shape`.
    pub fn new(shape: &[usize]) -> Self {
        BroadcastTo {
            shape: Shape::new(shape),
        }
    }
}

impl Operator for BroadcastTo {
    fn name(&self) -> &str {
        "broadcast_to"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("broadcast_to", inputs, 1)?;
        let s = inputs[0];
        if Shape::broadcast(s, &self.shape).as_ref() != Some(&self.shape) {
            return Err(OpError::shape(
                "broadcast_to",
                &[s],
                format!("it does not broadcast to {}", self.shape),
            ));
        }
        Ok(vec![self.shape.clone()])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let x = inputs[0];
        let y = expand(x.data(), x.shape(), &self.shape);
        outputs[0].data_mut().copy_from_slice(&y);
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
        let g = sum_to(cot[0].data(), &self.shape, s);
        Ok(smallvec![Some(Tensor::new(s.clone(), g)?)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        Ok(smallvec![match tan[0] {
            Some(t) => Tensor::new(
                self.shape.clone(),
                expand(t.data(), args.input_shape(0), &self.shape),
            )?,
            None => Tensor::zeros(self.shape.clone()),
        }])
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
        "reshape",
        "the same row-major data under `shape` (one -1 is inferred)",
        Arity::Fixed(vec!["x"]),
        vec![AttrSpec::required("shape", AttrKind::Ints)],
        |a| {
            let op = Reshape::new(&a.ints("reshape", "shape")?);
            op.validate()?;
            Ok(Arc::new(op) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
    r.register(OpInfo::new(
        "broadcast_to",
        "NumPy broadcasting of x to `shape`",
        Arity::Fixed(vec!["x"]),
        vec![AttrSpec::required("shape", AttrKind::Ints)],
        |a| {
            let shape = a.ints("broadcast_to", "shape")?;
            let dims = shape
                .iter()
                .map(|&d| usize::try_from(d))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|_| {
                    OpError::invalid(
                        "broadcast_to",
                        format!("shape {shape:?} has a negative dimension"),
                    )
                })?;
            Ok(Arc::new(BroadcastTo::new(&dims)) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// The same data of `x` under `shape` (at most one `-1`, inferred from the element
    /// count).
    pub fn reshape(&mut self, x: Value, shape: &[i64]) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Reshape::new(shape)), &[x])
    }

    /// Broadcasts `x` to `shape` by NumPy rules (trailing dimensions aligned, size-1
    /// dimensions repeated).
    pub fn broadcast_to(&mut self, x: Value, shape: &[usize]) -> Result<Value, GraphError> {
        self.apply1(Arc::new(BroadcastTo::new(shape)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;
    use crate::registry::{Attr, Attrs};

    fn run(op: &dyn Operator, x: &Tensor) -> Tensor {
        crate::ops::tests::forward(op, &[x])
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::from_fn([2, 3], |i| i as f64);
        let y = run(&Reshape::new(&[3, -1]), &x);
        assert_eq!(y.dims(), &[3, 2]);
        assert_eq!(y.data(), x.data());
        assert_eq!(run(&Reshape::new(&[-1]), &x).dims(), &[6]);
        let s = run(&Reshape::new(&[]), &Tensor::vector(&[4.0]));
        assert!(s.shape().is_scalar());
        let z = Shape::new(&[0, 3]);
        assert_eq!(
            Reshape::new(&[3, 0, 2]).output_shapes(&[&z]).unwrap(),
            vec![Shape::new(&[3, 0, 2])]
        );

        let y = run(
            &BroadcastTo::new(&[2, 2, 3]),
            &Tensor::vector(&[1.0, 2.0, 3.0]),
        );
        assert_eq!(
            y.data(),
            &[1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0]
        );
        let col = Tensor::new([2, 1], vec![1.0, 2.0]).unwrap();
        let y = run(&BroadcastTo::new(&[2, 3]), &col);
        assert_eq!(y.data(), &[1.0, 1.0, 1.0, 2.0, 2.0, 2.0]);
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(14);
        let cases: [(&[usize], &[i64]); 4] = [
            (&[6], &[2, 3]),
            (&[2, 3], &[-1]),
            (&[2, 3, 2], &[3, -1, 1]),
            (&[1], &[]),
        ];
        for (shape, to) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(Reshape::new(to)),
                &[x],
                &format!("reshape {shape:?} {to:?}"),
            );
        }
        let cases: [(&[usize], &[usize]); 5] = [
            (&[], &[3]),
            (&[3], &[2, 3]),
            (&[2, 1], &[2, 4]),
            (&[3, 1, 2], &[2, 3, 4, 2]),
            (&[2, 3], &[2, 3]),
        ];
        for (shape, to) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(BroadcastTo::new(to)),
                &[x],
                &format!("broadcast_to {shape:?} {to:?}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let x = g.input("x", [2, 3]).unwrap();
        let e = g.reshape(x, &[4, 2]).unwrap_err().to_string();
        assert_eq!(
            e,
            "reshape: incompatible shapes [2, 3]: cannot reshape 6 elements into [4, 2]: \
             that holds 8"
        );
        let e = g.reshape(x, &[4, -1]).unwrap_err().to_string();
        assert!(
            e.starts_with("reshape:") && e.contains("not a multiple"),
            "{e}"
        );
        let e = g.reshape(x, &[i64::MAX, i64::MAX]).unwrap_err().to_string();
        assert!(e.starts_with("reshape:") && e.contains("overflows"), "{e}");
        let e = g.reshape(x, &[-1, -1]).unwrap_err().to_string();
        assert_eq!(e, "reshape: shape [-1, -1] has more than one -1");
        let e = g.broadcast_to(x, &[3, 3]).unwrap_err().to_string();
        assert_eq!(
            e,
            "broadcast_to: incompatible shapes [2, 3]: it does not broadcast to [3, 3]"
        );
        let e = g.broadcast_to(x, &[3]).unwrap_err().to_string();
        assert!(e.starts_with("broadcast_to:"), "{e}");

        let r = Registry::with_primitives();
        let e = r
            .build(
                "reshape",
                &Attrs::new().with("shape", Attr::Ints(vec![2, -3])),
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "reshape: shape [2, -3] has the negative dimension -3"
        );
        let e = r
            .build(
                "broadcast_to",
                &Attrs::new().with("shape", Attr::Ints(vec![-2])),
            )
            .unwrap_err();
        assert!(e.to_string().starts_with("broadcast_to:"), "{e}");
    }
}
