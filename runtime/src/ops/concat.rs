//! Joining tensors along an axis: `concat` (along an existing axis) and `stack` (along a
//! new axis).
//!
//! - concat(x_0, ..., x_{K-1}; axis): all inputs have the same rank and agree on every
//!   dimension but `axis`; `y[o, c_k + p, i] = x_k[o, p, i]` with `c_k = Σ_{l<k} n_l` the
//!   offset of input `k` (`n_l` its length on the axis).
//! - stack(x_0, ..., x_{K-1}; axis): all inputs have the same shape; a new axis of length
//!   `K` is inserted at `axis` (which may equal the rank, appending it):
//!   `y[o, k, i] = x_k[o, i]`.
//!
//! Both are linear: the jvp joins the tangents the same way (a missing tangent is zero) and
//! the vjp splits the cotangent back into pieces, `x̄_k[o, p, i] = ȳ[o, c_k + p, i]`.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses};
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// `out[o, c_k .. c_k + chunk_k] = part_k[o, ..]`: each input is `outer` rows of `chunk_k`
/// elements, `None` is zero.
fn join(parts: &[Option<&[f64]>], chunks: &[usize], outer: usize, out: &mut [f64]) {
    let total: usize = chunks.iter().sum();
    for o in 0..outer {
        let mut d = o * total;
        for (p, &c) in parts.iter().zip(chunks) {
            let dst = &mut out[d..d + c];
            match p {
                Some(x) => dst.copy_from_slice(&x[o * c..(o + 1) * c]),
                None => dst.fill(0.0),
            }
            d += c;
        }
    }
}

/// Piece `k` of `g`, the inverse of [`join`].
fn split(g: &[f64], chunks: &[usize], outer: usize, k: usize) -> Vec<f64> {
    let total: usize = chunks.iter().sum();
    let off: usize = chunks[..k].iter().sum();
    let c = chunks[k];
    let mut r = Vec::with_capacity(outer * c);
    for o in 0..outer {
        let s = o * total + off;
        r.extend_from_slice(&g[s..s + c]);
    }
    r
}

/// How the inputs are laid out in the output.
struct Plan {
    outer: usize,
    chunks: Vec<usize>,
    out: Shape,
}

/// `concat` or `stack` of any number of tensors along an axis.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Concat {
    axis: i64,
    stack: bool,
}

impl Concat {
    /// Concatenation along the existing `axis` (negative from the end).
    pub fn new(axis: i64) -> Self {
        Concat { axis, stack: false }
    }

    /// Stacking along a new axis inserted at `axis` (negative counts from the end of the
    /// output rank, so `-1` appends).
    pub fn stack(axis: i64) -> Self {
        Concat { axis, stack: true }
    }

    fn plan(&self, shapes: &[&Shape]) -> Result<Plan, OpError> {
        let name = self.name();
        if shapes.is_empty() {
            return Err(OpError::arity(name, "at least 1", 0));
        }
        let first = shapes[0];
        let r = first.rank();
        if self.stack {
            if let Some(s) = shapes.iter().find(|s| **s != first) {
                return Err(OpError::shape(
                    name,
                    shapes,
                    format!("all inputs must have the same shape ({first} differs from {s})"),
                ));
            }
            let a = self.axis;
            let axis = if a < 0 { a + r as i64 + 1 } else { a };
            if !(0..=r as i64).contains(&axis) {
                return Err(OpError::shape(
                    name,
                    shapes,
                    format!("axis {a} is out of range for stacking rank {r}"),
                ));
            }
            let axis = axis as usize;
            let mut dims = first.dims().to_vec();
            dims.insert(axis, shapes.len());
            let outer = first.dims()[..axis].iter().product();
            let chunk = first.dims()[axis..].iter().product();
            return Ok(Plan {
                outer,
                chunks: vec![chunk; shapes.len()],
                out: Shape::from(dims),
            });
        }
        let axis = first.axis(self.axis).ok_or_else(|| {
            OpError::shape(
                name,
                shapes,
                format!("axis {} is out of range for rank {r}", self.axis),
            )
        })?;
        let mut dims = first.dims().to_vec();
        dims[axis] = 0;
        for s in shapes {
            let same = s.rank() == r && (0..r).all(|d| d == axis || s.dim(d) == first.dim(d));
            if !same {
                return Err(OpError::shape(
                    name,
                    shapes,
                    format!("the inputs must agree on every dimension but axis {axis}"),
                ));
            }
            dims[axis] += s.dim(axis);
        }
        let outer = first.dims()[..axis].iter().product();
        let chunks = shapes
            .iter()
            .map(|s| s.dims()[axis..].iter().product())
            .collect();
        Ok(Plan {
            outer,
            chunks,
            out: Shape::from(dims),
        })
    }
}

impl Operator for Concat {
    fn name(&self) -> &str {
        if self.stack { "stack" } else { "concat" }
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        Ok(vec![self.plan(inputs)?.out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let shapes: Vec<&Shape> = inputs.iter().map(|t| t.shape()).collect();
        let p = self.plan(&shapes)?;
        let parts: Vec<Option<&[f64]>> = inputs.iter().map(|t| Some(t.data())).collect();
        join(&parts, &p.chunks, p.outer, outputs[0].data_mut());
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
        let shapes: Vec<&Shape> = (0..args.n_inputs()).map(|i| args.input_shape(i)).collect();
        let p = self.plan(&shapes)?;
        let g = cot[0].data();
        shapes
            .iter()
            .enumerate()
            .map(|(k, s)| {
                wanted[k]
                    .then(|| Tensor::new((*s).clone(), split(g, &p.chunks, p.outer, k)))
                    .transpose()
            })
            .collect()
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let shapes: Vec<&Shape> = (0..args.n_inputs()).map(|i| args.input_shape(i)).collect();
        let p = self.plan(&shapes)?;
        let parts: Vec<Option<&[f64]>> = tan.iter().map(|t| t.map(|t| t.data())).collect();
        let mut out = Tensor::zeros(p.out);
        join(&parts, &p.chunks, p.outer, out.data_mut());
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
        "concat",
        "joins tensors along an existing axis",
        Arity::Variadic(1),
        vec![AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0))],
        |a| Ok(Arc::new(Concat::new(a.int("concat", "axis")?)) as Arc<dyn Operator>),
    ))
    .expect("primitive names are unique");
    r.register(OpInfo::new(
        "stack",
        "joins tensors of one shape along a new axis",
        Arity::Variadic(1),
        vec![AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0))],
        |a| Ok(Arc::new(Concat::stack(a.int("stack", "axis")?)) as Arc<dyn Operator>),
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// Concatenates `xs` along their existing `axis` (negative from the end); they must
    /// agree on every other dimension.
    pub fn concat(&mut self, xs: &[Value], axis: i64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Concat::new(axis)), xs)
    }

    /// Stacks `xs` (all of one shape) along a new axis inserted at `axis` (from `-(r+1)`
    /// to `r` for inputs of rank `r`).
    pub fn stack(&mut self, xs: &[Value], axis: i64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Concat::stack(axis)), xs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    fn run(op: &Concat, xs: &[Tensor]) -> Tensor {
        let refs: Vec<&Tensor> = xs.iter().collect();
        crate::ops::tests::forward(op, &refs)
    }

    #[test]
    fn closed_form_values() {
        let a = Tensor::matrix(&[&[1.0, 2.0], &[3.0, 4.0]]).unwrap();
        let b = Tensor::matrix(&[&[5.0], &[6.0]]).unwrap();
        let y = run(&Concat::new(-1), &[a.clone(), b]);
        assert_eq!(y.dims(), &[2, 3]);
        assert_eq!(y.data(), &[1.0, 2.0, 5.0, 3.0, 4.0, 6.0]);
        let c = Tensor::matrix(&[&[7.0, 8.0]]).unwrap();
        let y = run(&Concat::new(0), &[a.clone(), c]);
        assert_eq!(y.dims(), &[3, 2]);
        assert_eq!(y.data(), &[1.0, 2.0, 3.0, 4.0, 7.0, 8.0]);

        let d = Tensor::matrix(&[&[5.0, 6.0], &[7.0, 8.0]]).unwrap();
        let y = run(&Concat::stack(0), &[a.clone(), d.clone()]);
        assert_eq!(y.dims(), &[2, 2, 2]);
        assert_eq!(y.data(), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        let y = run(&Concat::stack(2), &[a.clone(), d.clone()]);
        assert_eq!(y.dims(), &[2, 2, 2]);
        assert_eq!(y.data(), &[1.0, 5.0, 2.0, 6.0, 3.0, 7.0, 4.0, 8.0]);
        assert_eq!(run(&Concat::stack(-1), &[a.clone(), d]), y);
        let s = [
            Tensor::scalar(1.0),
            Tensor::scalar(2.0),
            Tensor::scalar(3.0),
        ];
        let y = run(&Concat::stack(0), &s);
        assert_eq!(y.dims(), &[3]);
        assert_eq!(y.data(), &[1.0, 2.0, 3.0]);
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(15);
        let cases: [(&[&[usize]], i64); 5] = [
            (&[&[3]], 0),
            (&[&[2], &[3], &[1]], 0),
            (&[&[2, 3], &[2, 1]], -1),
            (&[&[1, 3], &[2, 3]], -2),
            (&[&[2, 1, 2], &[2, 3, 2], &[2, 2, 2]], 1),
        ];
        for (shapes, axis) in cases {
            let xs: Vec<Tensor> = shapes.iter().map(|s| rng.tensor(*s, -2.0, 2.0)).collect();
            check_op(
                Arc::new(Concat::new(axis)),
                &xs,
                &format!("concat {shapes:?} axis {axis}"),
            );
        }
        let cases: [(&[usize], usize, i64); 5] = [
            (&[], 3, 0),
            (&[3], 2, 1),
            (&[2, 3], 2, -1),
            (&[2, 3], 3, -2),
            (&[2, 1, 2], 1, 1),
        ];
        for (shape, k, axis) in cases {
            let xs: Vec<Tensor> = (0..k).map(|_| rng.tensor(shape, -2.0, 2.0)).collect();
            check_op(
                Arc::new(Concat::stack(axis)),
                &xs,
                &format!("stack {k} x {shape:?} axis {axis}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let a = g.input("a", [2, 3]).unwrap();
        let b = g.input("b", [3, 3]).unwrap();
        let e = g.concat(&[a, b], 1).unwrap_err().to_string();
        assert_eq!(
            e,
            "concat: incompatible shapes [2, 3] and [3, 3]: the inputs must agree on every \
             dimension but axis 1"
        );
        let ab = g.concat(&[a, b], 0).unwrap();
        assert_eq!(g.shape(ab).unwrap(), &Shape::new(&[5, 3]));
        let c = g.input("c", [3]).unwrap();
        let e = g.concat(&[a, c], 0).unwrap_err().to_string();
        assert!(e.starts_with("concat:"), "{e}");
        let s = g.scalar(1.0);
        let e = g.concat(&[s], 0).unwrap_err().to_string();
        assert!(
            e.starts_with("concat:") && e.contains("out of range"),
            "{e}"
        );
        let e = g.concat(&[], 0).unwrap_err().to_string();
        assert_eq!(e, "concat: expects at least 1 input(s), got 0");
        let e = g.stack(&[a, b], 0).unwrap_err().to_string();
        assert!(e.starts_with("stack:") && e.contains("same shape"), "{e}");
        let e = g.stack(&[a, a], 3).unwrap_err().to_string();
        assert!(e.starts_with("stack:") && e.contains("axis 3"), "{e}");
        let e = g.stack(&[a, a], -4).unwrap_err().to_string();
        assert!(e.starts_with("stack:") && e.contains("axis -4"), "{e}");
        let aa = g.stack(&[a, a], -3).unwrap();
        assert_eq!(g.shape(aa).unwrap(), &Shape::new(&[2, 2, 3]));
    }
}
