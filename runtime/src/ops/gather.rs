//! Gathering and scattering along one axis with a fixed list of indices.
//!
//! With the input viewed as `x[o, p, i]` around the axis (`o` over the leading, `i` over the
//! trailing dimensions) and indices `k_0, ..., k_{m-1}` (negative count from the end, may
//! repeat):
//! - gather: `y[o, j, i] = x[o, k_j, i]`, the axis gets length `m`;
//!   jvp `ẏ[o, j, i] = ẋ[o, k_j, i]`; vjp is the scatter-add `x̄[o, p, i] = Σ_{j: k_j = p}
//!   ȳ[o, j, i]`, so repeated indices accumulate;
//! - scatter (axis of length `m` in, `size` out): `y[o, p, i] = Σ_{j: k_j = p} x[o, j, i]`;
//!   jvp the same scatter of `ẋ`; vjp the gather `x̄[o, j, i] = ȳ[o, k_j, i]`.
//!
//! Both are linear, so the derivatives read nothing but the seeds. Indices are checked
//! against the axis length when the node is added.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::slice::{put_add, split_axis, take};
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// The indexed axis of one input shape: `(outer, n, inner)` of the *long* side (the input
/// of gather, the output of scatter), the normalized indices, and the output shape.
struct Plan {
    outer: usize,
    n: usize,
    inner: usize,
    pos: Vec<usize>,
    out: Shape,
}

/// Normalizes `indices` against an axis of length `n` (described by `what`), or names the
/// first bad one.
fn positions(
    op: &str,
    s: &Shape,
    what: &str,
    n: usize,
    indices: &[i64],
) -> Result<Vec<usize>, OpError> {
    indices
        .iter()
        .map(|&k| {
            let p = if k < 0 { k + n as i64 } else { k };
            if (0..n as i64).contains(&p) {
                Ok(p as usize)
            } else {
                Err(OpError::shape(
                    op,
                    &[s],
                    format!("index {k} is out of range for {what}"),
                ))
            }
        })
        .collect()
}

fn axis_of(op: &str, s: &Shape, axis: i64) -> Result<usize, OpError> {
    s.axis(axis).ok_or_else(|| {
        OpError::shape(
            op,
            &[s],
            format!("axis {axis} is out of range for rank {}", s.rank()),
        )
    })
}

/// `gather`: picks the positions `indices` of `axis`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Gather {
    axis: i64,
    indices: Vec<i64>,
}

impl Gather {
    /// Gathers positions `indices` (negative from the end, repeats allowed) of `axis`.
    pub fn new(axis: i64, indices: &[i64]) -> Self {
        Gather {
            axis,
            indices: indices.to_vec(),
        }
    }

    fn plan(&self, s: &Shape) -> Result<Plan, OpError> {
        let axis = axis_of("gather", s, self.axis)?;
        let (outer, n, inner) = split_axis(s.dims(), axis);
        let what = format!("axis {axis} of length {n}");
        let pos = positions("gather", s, &what, n, &self.indices)?;
        let mut dims = s.dims().to_vec();
        dims[axis] = pos.len();
        Ok(Plan {
            outer,
            n,
            inner,
            pos,
            out: Shape::from(dims),
        })
    }
}

impl Operator for Gather {
    fn name(&self) -> &str {
        "gather"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("gather", inputs, 1)?;
        Ok(vec![self.plan(inputs[0])?.out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let p = self.plan(inputs[0].shape())?;
        take(
            inputs[0].data(),
            outputs[0].data_mut(),
            p.outer,
            p.n,
            p.inner,
            &p.pos,
        );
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
        let p = self.plan(s)?;
        let mut g = Tensor::zeros(s.clone());
        put_add(cot[0].data(), g.data_mut(), p.outer, p.n, p.inner, &p.pos);
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut out = Tensor::zeros(args.output_shape(0).clone());
        if let Some(t) = tan[0] {
            let p = self.plan(args.input_shape(0))?;
            take(t.data(), out.data_mut(), p.outer, p.n, p.inner, &p.pos);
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

/// `scatter`: adds slice `j` of `axis` into position `indices[j]` of an axis of length
/// `size` (zeros elsewhere).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scatter {
    axis: i64,
    indices: Vec<i64>,
    size: usize,
}

impl Scatter {
    /// Scatters along `axis` (whose length must be `indices.len()`) into length `size`.
    pub fn new(axis: i64, indices: &[i64], size: usize) -> Self {
        Scatter {
            axis,
            indices: indices.to_vec(),
            size,
        }
    }

    fn plan(&self, s: &Shape) -> Result<Plan, OpError> {
        let axis = axis_of("scatter", s, self.axis)?;
        if s.dim(axis) != self.indices.len() {
            return Err(OpError::shape(
                "scatter",
                &[s],
                format!(
                    "axis {axis} has length {} but {} indices were given",
                    s.dim(axis),
                    self.indices.len()
                ),
            ));
        }
        let mut dims = s.dims().to_vec();
        dims[axis] = self.size;
        let (outer, n, inner) = split_axis(&dims, axis);
        let what = format!("output size {n} of axis {axis}");
        let pos = positions("scatter", s, &what, n, &self.indices)?;
        Ok(Plan {
            outer,
            n,
            inner,
            pos,
            out: Shape::from(dims),
        })
    }
}

impl Operator for Scatter {
    fn name(&self) -> &str {
        "scatter"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("scatter", inputs, 1)?;
        Ok(vec![self.plan(inputs[0])?.out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let p = self.plan(inputs[0].shape())?;
        let y = outputs[0].data_mut();
        y.fill(0.0);
        put_add(inputs[0].data(), y, p.outer, p.n, p.inner, &p.pos);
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
        let p = self.plan(s)?;
        let mut g = Tensor::zeros(s.clone());
        take(cot[0].data(), g.data_mut(), p.outer, p.n, p.inner, &p.pos);
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut out = Tensor::zeros(args.output_shape(0).clone());
        if let Some(t) = tan[0] {
            let p = self.plan(args.input_shape(0))?;
            put_add(t.data(), out.data_mut(), p.outer, p.n, p.inner, &p.pos);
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
        "gather",
        "the positions `indices` of one axis (repeats allowed)",
        Arity::Fixed(vec!["x"]),
        vec![
            AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0)),
            AttrSpec::required("indices", AttrKind::Ints),
        ],
        |a| {
            let op = Gather::new(a.int("gather", "axis")?, &a.ints("gather", "indices")?);
            Ok(Arc::new(op) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
    r.register(OpInfo::new(
        "scatter",
        "adds slice j of one axis into position indices[j] of an axis of length `size`",
        Arity::Fixed(vec!["x"]),
        vec![
            AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0)),
            AttrSpec::required("indices", AttrKind::Ints),
            AttrSpec::required("size", AttrKind::Int),
        ],
        |a| {
            let size = a.int("scatter", "size")?;
            let size = usize::try_from(size).map_err(|_| {
                OpError::invalid("scatter", format!("size must be non-negative, got {size}"))
            })?;
            let op = Scatter::new(
                a.int("scatter", "axis")?,
                &a.ints("scatter", "indices")?,
                size,
            );
            Ok(Arc::new(op) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// Positions `indices` of `axis` of `x` (negative from the end, repeats allowed):
    /// the axis gets length `indices.len()`.
    pub fn gather(&mut self, x: Value, axis: i64, indices: &[i64]) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Gather::new(axis, indices)), &[x])
    }

    /// Adds slice `j` of `axis` of `x` into position `indices[j]` of a zero tensor whose
    /// axis has length `size` (the axis of `x` must have length `indices.len()`).
    pub fn scatter(
        &mut self,
        x: Value,
        axis: i64,
        indices: &[i64],
        size: usize,
    ) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Scatter::new(axis, indices, size)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;
    use crate::registry::Attrs;

    fn run(op: &dyn Operator, x: &Tensor) -> Tensor {
        crate::ops::tests::forward(op, &[x])
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::from_fn([2, 3], |i| i as f64);
        let y = run(&Gather::new(1, &[2, 0, -1, 2]), &x);
        assert_eq!(y.dims(), &[2, 4]);
        assert_eq!(y.data(), &[2.0, 0.0, 2.0, 2.0, 5.0, 3.0, 5.0, 5.0]);
        let y = run(&Gather::new(-2, &[1]), &x);
        assert_eq!(y.data(), &[3.0, 4.0, 5.0]);
        // Repeated indices accumulate; positions not hit are zero (over a NaN buffer).
        let y = run(&Scatter::new(1, &[3, 0, -1], 4), &x);
        assert_eq!(y.dims(), &[2, 4]);
        assert_eq!(y.data(), &[1.0, 0.0, 0.0, 2.0, 4.0, 0.0, 0.0, 8.0]);
    }

    #[test]
    fn scatter_is_the_adjoint_of_gather() {
        let mut rng = Rng::new(5);
        let idx = [1, -1, 1, 0, 3];
        let x = rng.tensor([3, 4, 2], -1.0, 1.0);
        let w = rng.tensor([3, 5, 2], -1.0, 1.0);
        let gx = run(&Gather::new(1, &idx), &x);
        let sw = run(&Scatter::new(1, &idx, 4), &w);
        let (l, r) = (gx.dot(&w), x.dot(&sw));
        assert!((l - r).abs() <= 1e-14 * l.abs().max(1.0), "{l} {r}");
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(12);
        let cases: [(&[usize], i64, &[i64]); 5] = [
            (&[4], 0, &[3, 1, 1, -4]),
            (&[3, 4], 1, &[0, 0, -1]),
            (&[3, 4], -2, &[2, -3]),
            (&[2, 3, 2], -1, &[1, 1, 0, 1]),
            (&[2, 3, 2], 1, &[]),
        ];
        for (shape, axis, idx) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(Gather::new(axis, idx)),
                &[x],
                &format!("gather {shape:?} axis {axis} {idx:?}"),
            );
        }
        let cases: [(&[usize], i64, &[i64], usize); 4] = [
            (&[3], 0, &[4, 0, 4], 5),
            (&[3, 2], 1, &[-1, 0], 3),
            (&[2, 3, 2], -2, &[0, 2, 0], 3),
            (&[2, 2, 4], -1, &[1, 1, 1, 1], 2),
        ];
        for (shape, axis, idx, size) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(Scatter::new(axis, idx, size)),
                &[x],
                &format!("scatter {shape:?} axis {axis} {idx:?} size {size}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let x = g.input("x", [2, 3]).unwrap();
        let e = g.gather(x, 1, &[0, 3]).unwrap_err().to_string();
        assert_eq!(
            e,
            "gather: incompatible shapes [2, 3]: index 3 is out of range for axis 1 of length 3"
        );
        let e = g.gather(x, 0, &[-3]).unwrap_err().to_string();
        assert!(e.starts_with("gather:") && e.contains("index -3"), "{e}");
        let e = g.gather(x, -3, &[0]).unwrap_err().to_string();
        assert!(e.starts_with("gather:") && e.contains("axis -3"), "{e}");
        let e = g.scatter(x, 1, &[0, 1, 4], 4).unwrap_err().to_string();
        assert_eq!(
            e,
            "scatter: incompatible shapes [2, 3]: index 4 is out of range for output size 4 of axis 1"
        );
        let e = g.scatter(x, 1, &[0, 1], 4).unwrap_err().to_string();
        assert!(e.starts_with("scatter:") && e.contains("2 indices"), "{e}");

        let r = Registry::with_primitives();
        let e = r
            .build(
                "scatter",
                &Attrs::new()
                    .with("indices", Attr::Ints(vec![0]))
                    .with("size", Attr::Int(-1)),
            )
            .unwrap_err();
        assert_eq!(e.to_string(), "scatter: size must be non-negative, got -1");
        let e = r.build("gather", &Attrs::new()).unwrap_err();
        assert!(e.to_string().starts_with("gather: missing required"), "{e}");
    }
}
