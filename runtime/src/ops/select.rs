//! Elementwise choice by a fixed mask, with NumPy broadcasting: `select(a, b; mask)` is
//! `y[j] = mask[j] ? a[j_a] : b[j_b]`, where `j` runs over the broadcast shape of `a` and
//! `b` (row-major, which is also how `mask` is laid out) and `j_a`, `j_b` are the elements
//! of `a` and `b` that broadcast onto `j`.
//!
//! The mask is configuration, not an input, so `y` is linear in `(a, b)`:
//! jvp `ẏ[j] = mask[j] ? ȧ[j_a] : ḃ[j_b]`; vjp `ā[k] = Σ_{j: j_a = k, mask[j]} ȳ[j]` and
//! `b̄[k] = Σ_{j: j_b = k, !mask[j]} ȳ[j]` (the cotangent summed back over broadcast
//! dimensions).

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::broadcast::Bcast;
use crate::registry::{Arity, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// `out[j] = mask[j] ? a[j_a] : b[j_b]` over `out`'s shape, the broadcast shape of `a`
/// and `b` (shared with `where`, whose mask is computed).
pub(crate) fn choose(mask: &[bool], a: &Tensor, b: &Tensor, out: &mut Tensor) {
    let bc = Bcast::new(a.shape(), b.shape(), out.shape());
    let (x, y) = (a.data(), b.data());
    let o = out.data_mut();
    bc.for_each(|i, ia, ib| o[i] = if mask[i] { x[ia] } else { y[ib] });
}

/// The cotangents of `a` (shape `sa`) and `b` (shape `sb`) of [`choose`] for the output
/// cotangent `g`, those `wanted`: `g` where the mask picks the operand, summed over its
/// broadcast dimensions.
pub(crate) fn choose_vjp(
    mask: &[bool],
    sa: &Shape,
    sb: &Shape,
    g: &Tensor,
    wanted: [bool; 2],
) -> Result<(Option<Tensor>, Option<Tensor>), OpError> {
    let bc = Bcast::new(sa, sb, g.shape());
    let mut ga = wanted[0].then(|| vec![0.0; sa.numel()]);
    let mut gb = wanted[1].then(|| vec![0.0; sb.numel()]);
    let g = g.data();
    bc.for_each(|i, ia, ib| {
        if mask[i] {
            if let Some(ga) = &mut ga {
                ga[ia] += g[i];
            }
        } else if let Some(gb) = &mut gb {
            gb[ib] += g[i];
        }
    });
    Ok((
        ga.map(|d| Tensor::new(sa.clone(), d)).transpose()?,
        gb.map(|d| Tensor::new(sb.clone(), d)).transpose()?,
    ))
}

/// The tangent of [`choose`] (output shape `so`) for the operands' tangents (`None`:
/// zero).
pub(crate) fn choose_jvp(
    mask: &[bool],
    sa: &Shape,
    sb: &Shape,
    so: &Shape,
    tan: [Option<&Tensor>; 2],
) -> Result<Tensor, OpError> {
    let bc = Bcast::new(sa, sb, so);
    let (ta, tb) = (tan[0].map(|t| t.data()), tan[1].map(|t| t.data()));
    let mut out = vec![0.0; so.numel()];
    bc.for_each(|i, ia, ib| {
        out[i] = if mask[i] {
            ta.map_or(0.0, |t| t[ia])
        } else {
            tb.map_or(0.0, |t| t[ib])
        };
    });
    Tensor::new(so.clone(), out)
}

/// `select(a, b; mask)`: `mask ? a : b` elementwise.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Select {
    mask: Vec<bool>,
}

impl Select {
    /// Chooses `a` where `mask` is true and `b` elsewhere; `mask` is the row-major
    /// flattening of the broadcast shape of `a` and `b`.
    pub fn new(mask: &[bool]) -> Self {
        Select {
            mask: mask.to_vec(),
        }
    }
}

impl Operator for Select {
    fn name(&self) -> &str {
        "select"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("select", inputs, 2)?;
        let out = Shape::broadcast(inputs[0], inputs[1])
            .ok_or_else(|| OpError::shape("select", inputs, "they do not broadcast"))?;
        if out.numel() != self.mask.len() {
            return Err(OpError::shape(
                "select",
                inputs,
                format!(
                    "the mask has {} entries but the broadcast shape {out} has {} elements",
                    self.mask.len(),
                    out.numel()
                ),
            ));
        }
        Ok(vec![out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        choose(&self.mask, inputs[0], inputs[1], &mut outputs[0]);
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
        let (sa, sb) = (args.input_shape(0), args.input_shape(1));
        let (ga, gb) = choose_vjp(&self.mask, sa, sb, &cot[0], [wanted[0], wanted[1]])?;
        Ok(smallvec![ga, gb])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let (sa, sb) = (args.input_shape(0), args.input_shape(1));
        let t = choose_jvp(&self.mask, sa, sb, args.output_shape(0), [tan[0], tan[1]])?;
        Ok(smallvec![t])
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
        "select",
        "mask ? a : b elementwise with broadcasting (mask: row-major 0/1 list)",
        Arity::Fixed(vec!["a", "b"]),
        vec![AttrSpec::required("mask", AttrKind::Ints)],
        |at| {
            let mask = at.ints("select", "mask")?;
            let mask = mask
                .iter()
                .map(|&v| match v {
                    0 => Ok(false),
                    1 => Ok(true),
                    _ => Err(OpError::invalid(
                        "select",
                        format!("mask entries must be 0 or 1, got {v}"),
                    )),
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(Arc::new(Select::new(&mask)) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// `mask ? a : b` elementwise, with `a` and `b` broadcast together; `mask` is the
    /// row-major flattening of the broadcast shape.
    pub fn select(&mut self, mask: &[bool], a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Select::new(mask)), &[a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;
    use crate::registry::{Attr, Attrs};

    #[test]
    fn closed_form_values() {
        let op = Select::new(&[true, false, false, true, true, false]);
        let a = Tensor::vector(&[1.0, 2.0, 3.0]);
        let b = Tensor::new([2, 1], vec![-1.0, -2.0]).unwrap();
        let s = op.output_shapes(&[a.shape(), b.shape()]).unwrap().remove(0);
        assert_eq!(s, Shape::new(&[2, 3]));
        let mut out = vec![Tensor::zeros(s)];
        op.forward(&[&a, &b], &mut out, false).unwrap();
        assert_eq!(out[0].data(), &[1.0, -1.0, -1.0, 1.0, 2.0, -2.0]);
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(17);
        let shapes: [(&[usize], &[usize]); 5] = [
            (&[2, 3], &[2, 3]),
            (&[2, 3], &[3]),
            (&[2, 1], &[1, 4]),
            (&[], &[3]),
            (&[2, 2, 1], &[2]),
        ];
        for (sa, sb) in shapes {
            let n = Shape::broadcast(&Shape::new(sa), &Shape::new(sb))
                .unwrap()
                .numel();
            let mask: Vec<bool> = (0..n).map(|_| rng.next_u64() % 2 == 1).collect();
            let a = rng.tensor(sa, -2.0, 2.0);
            let b = rng.tensor(sb, -2.0, 2.0);
            check_op(
                Arc::new(Select::new(&mask)),
                &[a, b],
                &format!("select {sa:?} {sb:?} {mask:?}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let a = g.input("a", [2, 3]).unwrap();
        let b = g.input("b", [3]).unwrap();
        let e = g.select(&[true; 3], a, b).unwrap_err().to_string();
        assert_eq!(
            e,
            "select: incompatible shapes [2, 3] and [3]: the mask has 3 entries but the \
             broadcast shape [2, 3] has 6 elements"
        );
        let c = g.input("c", [2]).unwrap();
        let e = g.select(&[true; 6], a, c).unwrap_err().to_string();
        assert_eq!(
            e,
            "select: incompatible shapes [2, 3] and [2]: they do not broadcast"
        );
        let r = Registry::with_primitives();
        let e = r
            .build("select", &Attrs::new().with("mask", Attr::Ints(vec![0, 2])))
            .unwrap_err();
        assert_eq!(e.to_string(), "select: mask entries must be 0 or 1, got 2");
    }
}
